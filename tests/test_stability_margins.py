"""Margins of discrete loops, z = -1 included (rcm_cosim.stability.margins)."""

import math

import control as ct
import numpy as np
import pytest

from rcm_cosim.stability import margins as mg

GAINS = [0.05, 0.3, 0.9, 1.5]
IDS = [f"k{k:g}" for k in GAINS]


def _L(num, den, dt=1.0):
    return ct.ss(ct.tf(num, den, dt))


@pytest.mark.parametrize("k", GAINS, ids=IDS)
def test_integrator_margins_match_closed_forms(k):
    # L = k/(z-1): L(-1) = -k/2 -> GM = 2/k; |L| = 1 at w = 2 asin(k/2), phase -(pi/2 + w/2)
    m = mg.margins(_L([k], [1, -1]), closed_loop_poles=[1 - k])
    w_gc = 2 * math.asin(k / 2)
    assert m.gain_margin == pytest.approx(2 / k, rel=1e-12)
    assert m.gm_at_nyquist and m.omega_phase_crossover == pytest.approx(math.pi)
    assert m.L_nyquist.real == pytest.approx(-k / 2)
    assert m.omega_gain_crossover == pytest.approx(w_gc, rel=1e-9)
    assert m.phase_margin_deg == pytest.approx(math.degrees(math.pi / 2 - math.asin(k / 2)), rel=1e-9)
    assert m.delay_margin_s == pytest.approx((math.pi / 2 - w_gc / 2) / w_gc, rel=1e-9)
    assert m.stable is True


def test_python_control_misses_the_crossover_at_z_minus_1():
    m = mg.margins(_L([0.3], [1, -1]))
    assert math.isinf(m.python_control["gm"])  # what stability_margins alone says
    assert m.gain_margin_db == pytest.approx(20 * math.log10(2 / 0.3))


@pytest.mark.parametrize("k", [0.05, 0.3, 0.6], ids=["k0.05", "k0.3", "k0.6"])
def test_integrator_with_delay_closed_forms(k):
    # L = k/(z(z-1)): phase -(pi/2 + 3w/2): crossover at w = pi/3 where |L| = k -> GM = 1/k
    m = mg.margins(_L([k], [1, -1, 0]))
    w_gc = 2 * math.asin(k / 2)
    assert m.gain_margin == pytest.approx(1 / k, rel=1e-9)
    assert m.omega_phase_crossover == pytest.approx(math.pi / 3, rel=1e-9)
    assert not m.gm_at_nyquist
    assert m.phase_margin_deg == pytest.approx(math.degrees(math.pi / 2 - 1.5 * w_gc), rel=1e-9)


def test_sample_time_scales_frequencies():
    dt = 0.001
    k = 50.0
    m = mg.margins(_L([k * dt], [1, -1], dt))
    assert m.gain_margin == pytest.approx(2 / (k * dt), rel=1e-12)
    assert m.omega_gain_crossover == pytest.approx(2 * math.asin(k * dt / 2) / dt, rel=1e-9)
    assert m.delay_margin_s == pytest.approx(math.radians(m.phase_margin_deg) / m.omega_gain_crossover)


def test_mismatch_switches_stability_at_the_gain_margin():
    k = 0.4  # GM = 5
    pts = {p.gain_scale: p for p in mg.mismatch(_L([k], [1, -1]), gain_scales=(4.9, 5.1), extra_delays=(0,))}
    assert pts[4.9].stable and not pts[5.1].stable
    d = mg.mismatch(_L([k], [1, -1]), gain_scales=(1.0,), extra_delays=(1,))[0]
    assert d.gain_margin_db == pytest.approx(20 * math.log10(1 / k), rel=1e-9)  # with one extra sample


def test_sensitivities_add_to_one():
    L = _L([0.2, 0.05], [1, -1.5, 0.5])
    w = np.geomspace(1e-3, 3.0, 50)
    S, T = mg.sensitivity_response(L, w)
    s = np.asarray(S.complex).reshape(-1) + np.asarray(T.complex).reshape(-1)
    assert s == pytest.approx(np.ones_like(s), abs=1e-12)


def test_disk_margin_of_integrator():
    # balanced disk margin of L = k/(z-1): alpha = 1/max|(1 - L)/(2 (1 + L))|... evaluated on the grid
    k = 0.3
    L = _L([k], [1, -1])
    m = mg.margins(L)
    w = mg.frequency_grid(1.0)
    Lw = mg.evaluate(L, w)
    alpha = 1.0 / np.max(np.abs(0.5 * (1 - Lw) / (1 + Lw)))
    assert m.disk_margin == pytest.approx(alpha, rel=1e-6)


def test_bad_loops_are_rejected():
    with pytest.raises(ValueError, match="discrete"):
        mg.margins(ct.ss(ct.tf([1], [1, 1])))
    with pytest.raises(ValueError, match="SISO"):
        mg.margins(ct.ss(np.eye(2) * 0.5, np.eye(2), np.eye(2), np.zeros((2, 2)), 1.0))
    with pytest.raises(ValueError, match="increasing"):
        mg.margins(_L([0.3], [1, -1]), omega=[1.0, 0.5])


@pytest.mark.parametrize("k", [0.05, 0.3, 0.9], ids=["k0.05", "k0.3", "k0.9"])
def test_disk_margins_of_integrator_closed_form_and_python_control(k):
    # L = k/(z-1): |S - 1/2| = |z - 1 - k| / (2 |z - 1 + k|) peaks at z = -1: alpha = 2 (2 - k)/(2 + k),
    # so the disk GM is (1 + alpha/2)/(1 - alpha/2) = 2/k and the disk PM 2 atan((2 - k)/(2 + k))
    m = mg.margins(_L([k], [1, -1]), full=True)
    assert m.disk_margin == pytest.approx(2 * (2 - k) / (2 + k), rel=1e-9)
    assert m.disk_gain_margin_db == pytest.approx(20 * math.log10(2 / k), rel=1e-9)
    assert m.disk_phase_margin_deg == pytest.approx(math.degrees(2 * math.atan((2 - k) / (2 + k))), rel=1e-9)
    pc = m.python_control  # python-control's disk_margins on the same grid
    assert pc["disk_gm_db"] == pytest.approx(m.disk_gain_margin_db, rel=1e-6)
    assert pc["disk_pm_deg"] == pytest.approx(m.disk_phase_margin_deg, rel=1e-6)


def test_disk_margins_of_a_resonant_loop_match_python_control():
    # the peak of |S - 1/2| sits between grid points: the refined value is at most python-control's
    L = ct.ss(ct.tf([0.02, 0.01], [1, -2.6, 2.44, -0.84], 1.0))
    m = mg.margins(L, full=True)
    assert m.disk_margin <= m.python_control["disk_margin"] * (1 + 1e-12)
    assert m.disk_margin == pytest.approx(m.python_control["disk_margin"], rel=1e-3)
    assert m.disk_gain_margin_db <= m.gain_margin_db and m.disk_phase_margin_deg <= m.phase_margin_deg


def _diag(ks, dt=1.0, mix=None):
    """Loop with eigen-loops k_i/(z-1), optionally mixed by M: L = M diag(k_i/(z-1)) M^-1."""
    n = len(ks)
    M = np.eye(n) if mix is None else np.asarray(mix, dtype=float)
    return ct.ss(np.eye(n), np.linalg.inv(M), M @ np.diag(ks), np.zeros((n, n)), dt)


def test_simultaneous_margins_of_decoupled_loops_are_the_worst_loop():
    ks = [0.2, 0.6]
    s = mg.simultaneous_margins(_diag(ks))
    assert s.stable and s.gain_decrease == 0.0
    assert s.gain_increase == pytest.approx(2 / 0.6, rel=1e-6)  # L(-1) = -k/2 on the faster loop
    assert s.omega_gain == pytest.approx(math.pi, rel=1e-6)
    # uniform phase lag: the faster loop's crossover, PM = 90 deg - asin(k/2)
    assert s.phase_margin_deg == pytest.approx(90 - math.degrees(math.asin(0.3)), abs=1e-4)  # rel_tol 1e-6 rad


def test_simultaneous_gain_margin_is_below_the_loop_at_a_time_ones_when_loops_are_coupled():
    # same eigen-loops, mixed: the simultaneous margins are still those of the eigen-loops, while one loop
    # broken with the other closed sees something else
    mix = [[1.0, 0.9], [0.2, 1.0]]
    L = _diag([0.2, 0.6], mix=mix)
    s = mg.simultaneous_margins(L)
    assert s.gain_increase == pytest.approx(2 / 0.6, rel=1e-6)
    w, loci = mg.characteristic_loci_response(L)
    assert np.sort(loci[:, -1].real) == pytest.approx([-0.3, -0.1])  # eigenvalues of L(-1)
    one = ct.feedback(L, np.array([[0.0, 0.0], [0.0, 1.0]]))[0, 0]  # loop 0 broken, loop 1 closed
    assert mg.margins(ct.ss(one)).gain_margin != pytest.approx(s.gain_margin, rel=1e-2)


def test_unstable_multi_loop_has_no_margins_and_bad_loops_are_refused():
    s = mg.simultaneous_margins(_diag([0.2, 2.5]))
    assert not s.stable and math.isnan(s.gain_margin_db) and s.spectral_radius > 1
    with pytest.raises(ValueError, match="square"):
        mg.simultaneous_margins(ct.ss(np.eye(2) * 0.5, np.eye(2), np.ones((1, 2)), np.zeros((1, 2)), 1.0))
    with pytest.raises(ValueError, match="discrete"):
        mg.simultaneous_margins(ct.ss(-np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2))))


def test_requirement_slack_is_the_worst_margin():
    r = mg.Requirement()
    assert r.slack([9.0, 6.5], [50.0, 47.0]) == pytest.approx(0.5)
    assert r.slack([9.0], [40.0]) == pytest.approx(-5.0)
    assert r.slack([math.nan], [50.0]) == -math.inf
