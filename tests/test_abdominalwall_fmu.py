"""Tests of the AbdominalWall FMU (rcm_cosim/plants/sources/AbdominalWall) through its FMI 2.0 interface.

Oracles: the RCM error of rcm_cosim.model.geometry (an independent formula: |(p_rcm - p_tip) x u|),
Pythagoras for the tool point, the rigid-body velocity field written here in numpy, the closed forms of the
damper and of the seal friction, and the FMI error paths (subprocess per case, as the other plant FMUs).
validate_fmu, the archive layout and FMI 3.0 agreement run for every plant in tests/test_fmu_build.py and
tests/test_fmi3.py (parametrised over FMU_NAMES).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from rcm_cosim.model import geometry
from rcm_cosim.plants.build import fmu_path

from fmi2_slave import Slave  # noqa: E402  (tests/ is on sys.path)
from fmu_errors import check_error, run_fmi2_case, run_script  # noqa: E402

XYZ = (1, 2, 3)
OUTPUTS = [f"f_wall[{i}]" for i in XYZ] + ["s_wall", "wall_force"] + [f"e_wall[{i}]" for i in XYZ]


def vec(name, v):
    return {f"{name}[{i}]": float(v[i - 1]) for i in XYZ}


@pytest.fixture(scope="module")
def path():
    return fmu_path("AbdominalWall")


@pytest.fixture(scope="module")
def starts(path):
    return {v.name: v.start for v in read_model_description(str(path)).modelVariables}


def wall(path, start):
    """(f_wall, s_wall, wall_force, e_wall) of one evaluation at t = 0 with these start values."""
    s = Slave(path)
    try:
        s.init(start)
        out = s.real(OUTPUTS)
    finally:
        s.close()
    return out[:3], out[3], out[4], out[5:]


def _random_pose(rng, trocar, tool):
    """A tool through a point near the trocar: tip, unit axis (tip -> flange), inserted 30-70 % of it."""
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    depth = rng.uniform(0.3, 0.7) * tool
    miss = np.cross(u, rng.normal(size=3))
    miss *= rng.uniform(0.0, 0.01) / np.linalg.norm(miss)  # the line passes up to 1 cm beside the trocar
    return trocar + miss - depth * u, u


def test_defaults_within_cited_ranges(starts):
    """docs/realistic-plant.md sec. 9: k 200-3000 N/m, c 2-50 N s/m (assumptions), seal 0.25-3 N (Dob07)."""
    assert 200.0 <= float(starts["k_wall"]) <= 3000.0
    assert 2.0 <= float(starts["c_wall"]) <= 50.0
    assert 0.25 <= float(starts["f_seal"]) <= 3.0
    assert float(starts["v_seal"]) == 0.001 and float(starts["c_seal"]) == 5.0
    assert starts["wall_on"] == "true"


def test_static_wall_force_is_stiffness_times_rcm_error(path):
    """At rest: |f_wall| = k e_rcm (e_rcm from geometry.rcm_error), f_wall = -k e_wall points from the tool
    line to the trocar perpendicular to the tool, and s_wall^2 + e_rcm^2 = |trocar - tip|^2."""
    rng = np.random.default_rng(3)
    k, tool = 1300.0, 0.4
    for _ in range(12):
        trocar = rng.uniform(-0.5, 0.5, 3)
        breath = rng.uniform(-0.005, 0.005, 3)
        c = trocar + breath
        tip, u = _random_pose(rng, c, tool)
        start = {"k_wall": k, "tool_length": tool, **vec("trocar_point", trocar), **vec("d_trocar", breath),
                 **vec("p_tip", tip), **vec("u_tool", 2.5 * u)}  # any length of u_tool: normalised
        f, s, mag, e = wall(path, start)
        e_rcm = geometry.rcm_error(c, tip, u)
        assert e_rcm > 1e-5
        assert mag == pytest.approx(k * e_rcm, rel=1e-12)
        assert np.linalg.norm(f) == pytest.approx(mag, rel=1e-14)
        assert np.linalg.norm(e) == pytest.approx(e_rcm, rel=1e-11)
        assert abs(f @ u) < 1e-12 * mag  # lateral
        point = tip + s * u
        np.testing.assert_allclose(point + f / k, c, rtol=0, atol=1e-13)  # towards the trocar, by e_rcm
        assert s == pytest.approx(math.sqrt(geometry.insertion_depth(tip, c) ** 2 - e_rcm**2), rel=1e-10)


def _moving(path, v_tip, v_flange, v_trocar=(0.0, 0.0, 0.0), extra=None):
    """The tool exactly through the trocar (no offset), tip at the origin along +z, L = 0.35, trocar at
    z = 0.1 (s = 0.1): only the velocity terms act."""
    start = {"tool_length": 0.35, **vec("trocar_point", (0.0, 0.0, 0.1)), **vec("p_tip", (0.0, 0.0, 0.0)),
             **vec("u_tool", (0.0, 0.0, 1.0)), **vec("v_tip", v_tip), **vec("v_flange", v_flange),
             **vec("v_trocar", v_trocar), **(extra or {})}
    return wall(path, start)


def test_lateral_damping_of_the_tool_point_velocity(path, starts):
    """f = -c_wall v_lat with v_lat the lateral velocity of the tool point s = 0.1 m relative to the trocar:
    a sideways translation (both ends alike), a rotation about the tip (v_s = (s/L) v_flange, the rigid
    body's field) and the trocar moving instead of the tool (the same force, opposite sign)."""
    c, a = float(starts["c_wall"]), 0.1 / 0.35
    f, s, _, e = _moving(path, (0.02, -0.01, 0.0), (0.02, -0.01, 0.0))
    assert s == pytest.approx(0.1, abs=1e-15) and not e.any()
    np.testing.assert_allclose(f, [-c * 0.02, c * 0.01, 0.0], rtol=1e-14, atol=1e-15)
    omega = np.array([0.3, -0.2, 0.0])  # rad/s about the tip
    v_flange = np.cross(omega, [0.0, 0.0, 0.35])
    f, _, _, _ = _moving(path, (0.0, 0.0, 0.0), v_flange)
    np.testing.assert_allclose(f, -c * np.cross(omega, [0.0, 0.0, 0.1]), rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(f, -c * a * v_flange, rtol=1e-13, atol=1e-15)
    g, _, _, _ = _moving(path, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), v_trocar=a * v_flange)
    np.testing.assert_allclose(g, -f, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("v", [0.05, -0.03, 0.0004, -1e-6, 0.0], ids=["out", "in", "slow", "creep", "rest"])
def test_axial_seal_friction_closed_form(path, starts, v):
    """Sliding along the tool at v (m/s): f = -(f_seal tanh(v/v_seal) + c_seal v) u, against the motion,
    never above f_seal + c_seal |v|; zero at rest (smooth through zero)."""
    f_c, c_ax, v_s = (float(starts[n]) for n in ("f_seal", "c_seal", "v_seal"))
    f, _, mag, _ = _moving(path, (0.0, 0.0, v), (0.0, 0.0, v))
    axial = f_c * math.tanh(v / v_s) + c_ax * v
    np.testing.assert_allclose(f, [0.0, 0.0, -axial], rtol=1e-14, atol=1e-16)
    assert mag <= f_c + c_ax * abs(v) and f[2] * v <= 0.0


def test_forces_add_and_wall_off(path):
    """Offset, lateral and axial motion together are the sum of the parts; wall_on = false: no force, the
    geometry still reported."""
    extra = {"k_wall": 900.0, "c_wall": 20.0, "f_seal": 2.0}
    offset = {**vec("trocar_point", (0.003, -0.002, 0.1))}
    both, _, _, _ = _moving(path, (0.01, 0.0, 0.004), (0.01, 0.0, 0.004), extra={**extra, **offset})
    lat, _, _, _ = _moving(path, (0.01, 0.0, 0.0), (0.01, 0.0, 0.0), extra=extra)
    ax, _, _, _ = _moving(path, (0.0, 0.0, 0.004), (0.0, 0.0, 0.004), extra=extra)
    static, _, _, _ = _moving(path, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), extra={**extra, **offset})
    np.testing.assert_allclose(both, lat + ax + static, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(static, [900.0 * 0.003, -900.0 * 0.002, 0.0], rtol=1e-13)
    f, s, mag, e = _moving(path, (0.01, 0.0, 0.004), (0.01, 0.0, 0.004), extra={**offset, "wall_on": False})
    assert not f.any() and mag == 0.0 and s == pytest.approx(0.1) and e == pytest.approx([-0.003, 0.002, 0.0])


def test_breathing_trocar_moves_the_rest_point(path):
    """The trocar displaced by d_trocar: the wall pushes towards trocar_point + d_trocar."""
    f, s, _, e = _moving(path, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), extra={**vec("d_trocar", (0.0, 0.002, 0.003))})
    np.testing.assert_allclose(e, [0.0, -0.002, 0.0], atol=1e-16)
    np.testing.assert_allclose(f, [0.0, 1000.0 * 0.002, 0.0], rtol=1e-13)
    assert s == pytest.approx(0.103, abs=1e-15)


# ----------------------------------------------------------------------------- bad inputs


def _case_nan_tip(s):
    s.init()
    s.set({"p_tip[2]": math.nan})


def _case_zero_axis(s):
    s.init({"u_tool[1]": 0.0, "u_tool[2]": 0.0, "u_tool[3]": 0.0})
    s.real(["f_wall[1]"])


def _case_beyond_tip(s):
    s.init({"p_tip[3]": 0.12})  # the trocar (z = 0.1) is behind the tip: the tool has left the patient
    s.real(["f_wall[1]"])


def _case_beyond_flange(s):
    s.init({"trocar_point[3]": 0.5})  # farther than the 0.35 m tool reaches
    s.real(["f_wall[1]"])


def _case_zero_v_seal(s):
    s.set({"v_seal": 0.0})


def _case_zero_tool_length(s):
    s.set({"tool_length": 0.0})


def _case_negative_stiffness(s):
    s.set({"k_wall": -1.0})


ERROR_CASES = {
    "nan-tip": (_case_nan_tip, ["fmi2SetReal", "p_tip[2]", "NaN"]),
    "zero-axis": (_case_zero_axis, ["u_tool", "zero length"]),
    "trocar-beyond-tip": (_case_beyond_tip, ["beyond the tool tip", "s_wall = -0.02", "t = 0"]),
    "trocar-beyond-flange": (_case_beyond_flange, ["beyond the flange", "s_wall = 0.5", "tool_length = 0.35"]),
    "zero-v-seal": (_case_zero_v_seal, ["v_seal", "> 0"]),
    "zero-tool-length": (_case_zero_tool_length, ["tool_length", "> 0"]),
    "negative-stiffness": (_case_negative_stiffness, ["fmi2SetReal", "k_wall", "minimum"]),
}


def run_error_case(name: str, path: str) -> dict:
    """Run one error case in this process."""
    return run_fmi2_case(path, ERROR_CASES[name][0])


@pytest.mark.parametrize("case", list(ERROR_CASES), ids=list(ERROR_CASES))
def test_error_returns_fmi2error_with_message(case, path):
    check_error(run_script(str(Path(__file__).resolve()), case, str(path)), ERROR_CASES[case][1])


if __name__ == "__main__":  # error cases, one per process
    print(json.dumps(run_error_case(sys.argv[1], sys.argv[2])))
