"""Tests of the OrganMotion FMU (rcm_cosim/plants/sources/OrganMotion) through its FMI 2.0 interface.

Oracles: the closed forms of the motion models (Lujan et al. 1999, sinusoids) evaluated here in numpy,
finite differences for the velocities, the contact law and its tangential friction, seeds, and a second
importer (libcosim).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu

from rcm_cosim.plants.build import fmu_path

from fmi2_slave import Slave  # noqa: E402  (tests/ is on sys.path)
from fmu_errors import check_error, run_fmi2_case, run_script  # noqa: E402

XYZ = (1, 2, 3)


def vec(name):
    return [f"{name}[{i}]" for i in XYZ]


@pytest.fixture(scope="module")
def path():
    return fmu_path("OrganMotion")


@pytest.fixture(scope="module")
def start_values(path):
    return {v.name: v.start for v in read_model_description(str(path)).modelVariables}


def sim(path, start=None, stop=12.0, h=0.01, outputs=None, fmi_type="CoSimulation"):
    outputs = outputs or vec("d_tissue") + vec("v_tissue") + vec("d_trocar") + vec("d_paper") + vec("v_paper")
    return simulate_fmu(str(path), stop_time=stop, output_interval=h, start_values=start or {}, output=outputs,
                        fmi_type=fmi_type)


def test_defaults_within_cited_ranges(start_values):
    """Lujan et al. 1999 / George et al. 2005 ranges (docs/plants.md): SI 10-25 mm, AP/ML about 8-9 mm,
    period 3.5-5 s; trocar a few mm; cardiac 1-1.5 Hz (assumptions)."""
    s = {k: float(v) if v not in ("true", "false") else v for k, v in start_values.items() if v is not None}
    assert 0.010 <= s["b_resp[1]"] <= 0.025  # superior-inferior (x)
    assert 0.005 <= s["b_resp[2]"] <= 0.010 and 0.005 <= s["b_resp[3]"] <= 0.010
    assert 3.5 <= s["period_resp"] <= 5.0
    assert max(abs(s[n]) for n in vec("b_trocar")) <= 0.005
    assert 1.0 <= s["f_cardiac"] <= 1.5
    assert s["mode"] == 0.0 and s["amp_variation"] == 0.0 and s["period_variation"] == 0.0


@pytest.mark.parametrize("n, phase, period", [(2, math.pi / 2, 4.0), (3, 0.7, 3.6), (1, 2.5, 5.0)],
                         ids=["default", "n3-early", "n1-late"])
def test_respiration_is_lujan_closed_form(path, n, phase, period):
    """Lujan et al. 1999: z(t) = z0 - b cos^(2n)(pi t/tau - phi); displacement from end-exhale z0."""
    b = np.array([0.02, -0.004, 0.009])  # displacement at end-inhale, i.e. -b of Lujan's form
    start = {"n_resp": n, "phase_resp": phase, "period_resp": period,
             **{f"b_resp[{i}]": b[i - 1] for i in XYZ}, "b_trocar[3]": 0.002}
    res = sim(path, start)
    t = res["time"]
    shape = np.cos(np.pi * t / period - phase) ** (2 * n)
    for i in XYZ:
        np.testing.assert_allclose(res[f"d_tissue[{i}]"], b[i - 1] * shape, rtol=0, atol=1e-14)
    np.testing.assert_allclose(res["d_trocar[3]"], 0.002 * shape, rtol=0, atol=1e-14)
    for name in vec("d_paper"):
        assert not res[name].any()  # mode 0: no paper disturbance


@pytest.mark.parametrize("start", [{}, {"amp_variation": 0.3, "period_variation": 0.25, "seed": 11},
                                   {"cardiac_on": True}], ids=["nominal", "variation", "cardiac"])
def test_velocity_is_derivative_of_displacement(path, start):
    """v_tissue against central differences of d_tissue (also across the varied cycles' boundaries)."""
    h = 2e-4
    res = sim(path, start, stop=9.0, h=h)  # two or more cycle boundaries
    for i in XYZ:
        d, v = res[f"d_tissue[{i}]"], res[f"v_tissue[{i}]"]
        fd = (d[2:] - d[:-2]) / (2 * h)
        scale = np.abs(v).max()
        assert scale > 1e-4
        assert np.abs(fd - v[1:-1]).max() < 1e-4 * scale  # O(h^2) difference error


def test_same_seed_same_motion_different_seed_different(path):
    var = {"amp_variation": 0.3, "period_variation": 0.2}
    a = sim(path, {**var, "seed": 5}, stop=40.0)
    b = sim(path, {**var, "seed": 5}, stop=40.0)
    c = sim(path, {**var, "seed": 6}, stop=40.0)
    nominal = sim(path, {}, stop=40.0)
    assert np.array_equal(a["d_tissue[1]"], b["d_tissue[1]"])
    assert np.abs(a["d_tissue[1]"] - c["d_tissue[1]"]).max() > 1e-3
    assert np.abs(a["d_tissue[1]"] - nominal["d_tissue[1]"]).max() > 1e-3


def test_cycle_amplitudes_within_variation(path):
    """Amplitude variation only: cycle k spans [4k, 4k + 4) s and peaks at 4k + 2 s with b s_k,
    s_k in 1 +- amp_variation, varying from cycle to cycle."""
    av, b1 = 0.3, 0.015
    res = sim(path, {"amp_variation": av, "seed": 21}, stop=200.0, h=0.5)
    peaks = res["d_tissue[1]"][np.isclose(res["time"] % 4.0, 2.0)] / b1
    assert len(peaks) == 50
    assert peaks.min() >= 1 - av and peaks.max() <= 1 + av
    assert peaks.std() > 0.05
    assert res["d_tissue[1]"].min() >= -1e-15  # displacement from end-exhale is never negative
    np.testing.assert_allclose(res["d_tissue[1]"][np.isclose(res["time"] % 4.0, 0.0)], 0.0, atol=1e-15)


def test_cycle_periods_within_variation(path):
    """End-exhale instants (d = 0) are spaced by tau (1 +- period_variation)."""
    tau, pv = 4.0, 0.2
    res = sim(path, {"period_variation": pv, "seed": 3, "b_resp[1]": 0.02}, stop=200.0, h=0.005)
    d = res["d_tissue[1]"]
    # local minima near zero mark the cycle boundaries
    idx = np.flatnonzero((d[1:-1] <= d[:-2]) & (d[1:-1] <= d[2:]) & (d[1:-1] < 1e-6)) + 1
    t = res["time"][idx]
    t = t[np.concatenate([[True], np.diff(t) > 0.5])]
    periods = np.diff(t)
    assert len(periods) > 30
    assert periods.min() >= tau * (1 - pv) - 0.02 and periods.max() <= tau * (1 + pv) + 0.02
    assert periods.std() > 0.05 * tau  # they do vary


def test_output_is_a_pure_function_of_time(path):
    """Cached cycles give the same value as a fresh instance, whatever the stepping (CS) or ME."""
    start = {"amp_variation": 0.25, "period_variation": 0.25, "seed": 9, "cardiac_on": True}
    cs = sim(path, start, stop=30.0, h=0.01)
    coarse = sim(path, start, stop=30.0, h=0.37)
    me = sim(path, start, stop=30.0, h=0.01, fmi_type="ModelExchange")
    assert np.array_equal(cs["time"], me["time"])
    for name in vec("d_tissue") + vec("v_tissue") + vec("d_trocar"):
        np.testing.assert_allclose(me[name], cs[name], rtol=0, atol=1e-15)
    # the coarse run's points (multiples of 0.37 s) are also on the fine grid: same values
    k = np.rint(coarse["time"] / 0.01).astype(int)
    on = np.abs(coarse["time"] - k * 0.01) < 1e-9
    assert on.sum() == len(coarse["time"])
    for name in vec("d_tissue"):
        np.testing.assert_allclose(coarse[name][on], cs[name][k[on]], rtol=0, atol=1e-14)


@pytest.mark.parametrize("amp, freq", [((0.002, 0.002, 0.002), 0.2), ((0.0, 0.003, -0.001), 1.3)],
                         ids=["default", "custom"])
def test_paper_mode_is_the_sinusoid(path, amp, freq):
    start = {"mode": 1, "paper_frequency": freq, **{f"paper_amplitude[{i}]": amp[i - 1] for i in XYZ}}
    res = sim(path, start)
    t = res["time"]
    for i in XYZ:
        np.testing.assert_allclose(res[f"d_paper[{i}]"], amp[i - 1] * np.sin(2 * np.pi * freq * t), rtol=0, atol=1e-15)
        np.testing.assert_allclose(res[f"v_paper[{i}]"], amp[i - 1] * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t),
                                   rtol=0, atol=1e-14)
    for name in vec("d_tissue") + vec("v_tissue") + vec("d_trocar"):
        assert not res[name].any()  # mode 1: no physiological motion


def _contact(path, p_tip, v_tip, t_end=0.0, extra=None):
    s = Slave(path)
    try:
        s.init({**{f"p_tip[{i}]": p_tip[i - 1] for i in XYZ}, **{f"v_tip[{i}]": v_tip[i - 1] for i in XYZ},
                **(extra or {})})
        if t_end > 0:
            s.fmu.doStep(0.0, t_end)
        return s.real(vec("f_contact")), s.real(["penetration"])[0], s.real(vec("d_tissue")), s.real(vec("v_tissue"))
    finally:
        s.close()


def test_contact_force(path, start_values):
    k, c = float(start_values["k_tissue"]), float(start_values["c_tissue"])
    point = np.array([float(start_values[n]) for n in vec("surface_point")])
    tilt = np.array([0.3, -0.2, 1.0])
    n = tilt / np.linalg.norm(tilt)
    normal = {f"surface_normal[{i}]": tilt[i - 1] for i in XYZ}
    # out of contact: zero force
    f, pen, _, _ = _contact(path, point + 0.01 * n, (0, 0, 0), extra=normal)
    assert not f.any() and pen == pytest.approx(-0.01, abs=1e-15)
    # in contact, moving in: f = (k delta + c delta_dot) n, along the normal, pushing out
    f, pen, _, _ = _contact(path, point - 0.004 * n + [0.01, 0.02, 0], -0.05 * n, extra=normal)
    delta = 0.004 - n @ np.array([0.01, 0.02, 0.0])
    assert pen == pytest.approx(delta, abs=1e-15)
    np.testing.assert_allclose(f, (k * delta + c * 0.05) * n, rtol=1e-13, atol=1e-15)
    # in contact but withdrawing fast: the tissue does not pull
    f, pen, _, _ = _contact(path, point - 0.001 * n, 2.0 * n, extra=normal)
    assert pen > 0 and not f.any()
    # the surface moves with the tissue: at t = 2 s (end-inhale), the tissue pushes a resting tip
    f, pen, d, v = _contact(path, point + [0, 0, 0.004], (0, 0, 0), t_end=2.0)
    assert d[2] == pytest.approx(0.008, abs=1e-12)
    assert pen == pytest.approx(0.004, abs=1e-12)
    np.testing.assert_allclose(f, [0, 0, k * 0.004 + c * v[2]], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("v_t", [(0.02, -0.01, 0.0), (0.0004, 0.0, 0.0), (1e-9, 2e-9, 0.0), (0.0, 0.0, 0.0)],
                         ids=["sliding", "slow", "creep", "sticking"])
def test_tissue_friction_closed_form(path, start_values, v_t):
    """A tip pressed 4 mm into a tilted surface and sliding along it at v_t (tangent part of the given
    velocity): f_contact = F_n n - mu F_n tanh(|v_t|/v_s) v_t/|v_t|, |tangential| <= mu F_n, 0 at rest."""
    k, c = float(start_values["k_tissue"]), float(start_values["c_tissue"])
    mu, v_s = float(start_values["mu_tissue"]), float(start_values["v_tissue_slip"])
    point = np.array([float(start_values[n]) for n in vec("surface_point")])
    tilt = np.array([0.3, -0.2, 1.0])
    n = tilt / np.linalg.norm(tilt)
    v = np.array(v_t) - (np.array(v_t) @ n) * n  # tangent to the surface
    f, pen, _, _ = _contact(path, point - 0.004 * n, v, extra={f"surface_normal[{i}]": tilt[i - 1] for i in XYZ})
    f_n = k * 0.004  # v is tangent: no damping term
    speed = np.linalg.norm(v)
    friction = -mu * f_n * math.tanh(speed / v_s) * v / speed if speed > 0 else np.zeros(3)
    assert pen == pytest.approx(0.004, abs=1e-15)
    np.testing.assert_allclose(f, f_n * n + friction, rtol=1e-12, atol=1e-15)
    assert f @ n == pytest.approx(f_n, rel=1e-12)  # the normal push is unchanged
    assert np.linalg.norm(f - (f @ n) * n) <= mu * f_n * (1 + 1e-12)


def test_tissue_friction_is_relative_to_the_moving_tissue(path, start_values):
    """At t = 1 s the breathing tissue moves sideways under a resting tip: friction drags the tip along with
    the tissue (v_t = -v_tissue's tangent part); no friction without contact or with mu_tissue = 0."""
    k, c, mu = (float(start_values[n]) for n in ("k_tissue", "c_tissue", "mu_tissue"))
    v_s = float(start_values["v_tissue_slip"])
    point = np.array([float(start_values[n]) for n in vec("surface_point")])
    f, pen, d, v = _contact(path, point + [0.0, 0.0, d_at_1s(start_values) - 0.003], (0, 0, 0), t_end=1.0)
    assert pen == pytest.approx(0.003, abs=1e-12)
    f_n = k * 0.003 + c * v[2]
    v_t = -v[:2]  # the tip's velocity relative to the tissue, tangent part (normal +z)
    speed = np.linalg.norm(v_t)
    assert speed > 1e-3
    np.testing.assert_allclose(f[:2], -mu * f_n * math.tanh(speed / v_s) * v_t / speed, rtol=1e-10, atol=1e-15)
    assert f[0] * v[0] > 0 and f[1] * v[1] > 0  # along the tissue's motion
    f0, _, _, _ = _contact(path, point + [0.0, 0.0, d_at_1s(start_values) - 0.003], (0, 0, 0), t_end=1.0,
                           extra={"mu_tissue": 0.0})
    assert not f0[:2].any() and f0[2] == pytest.approx(f[2], rel=1e-15)
    f_out, _, _, _ = _contact(path, point + [0.0, 0.0, 0.05], (0.05, 0.0, 0.0), t_end=1.0)
    assert not f_out.any()


def d_at_1s(start_values):
    """The tissue's z displacement at t = 1 s (Lujan's shape, default n = 2, tau = 4 s, end-exhale at 0)."""
    return float(start_values["b_resp[3]"]) * math.sin(math.pi * 1.0 / 4.0) ** 4


def _case_nan_tip(s):
    s.init()
    s.set({"p_tip[2]": math.nan})


def _case_zero_normal(s):
    s.set({"surface_normal[1]": 0.0, "surface_normal[2]": 0.0, "surface_normal[3]": 0.0})
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.fmu.exitInitializationMode()


def _case_bad_mode(s):
    s.set({"mode": 2})


def _case_zero_slip_speed(s):
    s.set({"v_tissue_slip": 0.0})


def _case_wrong_point(s):
    s.init()
    s.fmu.doStep(0.0, 0.1)
    s.fmu.doStep(0.05, 0.1)


ERROR_CASES = {
    "nan-tip": (_case_nan_tip, ["fmi2SetReal", "p_tip[2]", "NaN"]),
    "zero-normal": (_case_zero_normal, ["fmi2ExitInitializationMode", "surface_normal"]),
    "mode-out-of-range": (_case_bad_mode, ["fmi2SetInteger", "mode", "maximum"]),
    "zero-slip-speed": (_case_zero_slip_speed, ["v_tissue_slip", "> 0"]),
    "doStep-wrong-point": (_case_wrong_point, ["fmi2DoStep", "currentCommunicationPoint"]),
}


def run_error_case(name: str, path: str) -> dict:
    """Run one error case in this process."""
    return run_fmi2_case(path, ERROR_CASES[name][0])


@pytest.mark.parametrize("case", list(ERROR_CASES), ids=list(ERROR_CASES))
def test_error_returns_fmi2error_with_message(case, path):
    check_error(run_script(str(Path(__file__).resolve()), case, str(path)), ERROR_CASES[case][1])


def test_libcosim_gives_the_same_outputs_as_fmpy(path):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    start = {"amp_variation": 0.2, "period_variation": 0.2, "cardiac_on": True, "p_tip[1]": -0.68,
             "p_tip[3]": 0.005, "v_tip[3]": -0.01}
    names = vec("d_tissue") + vec("v_tissue") + vec("d_trocar") + vec("f_contact") + ["penetration"]
    steps, h = 3000, 1e-3
    s = Slave(path)
    try:
        s.set({k: v for k, v in start.items() if k != "cardiac_on"})
        s.set({"cardiac_on": True})
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        s.fmu.exitInitializationMode()
        ref = []
        for k in range(steps):
            s.fmu.doStep(k * h, h)
            ref.append(s.real(names))
    finally:
        s.close()
    ex = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))
    idx = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(path), instance_name="organ"))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    for name, value in start.items():
        if name == "cardiac_on":
            assert ex.boolean_initial_value(idx, vr[name], value)
        else:
            assert ex.real_initial_value(idx, vr[name], value)
    got = []
    for _ in range(steps):
        assert ex.step()
        got.append(obs.last_real_values(idx, [vr[n] for n in names]))
    ref, got = np.array(ref), np.array(got)
    assert np.abs(ref[:, 9:12]).max() > 0.1  # the tissue came into contact
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


if __name__ == "__main__":  # error cases, one per process
    print(json.dumps(run_error_case(sys.argv[1], sys.argv[2])))
