"""Tests of the LWR4plus FMU (rcm_cosim/plants/sources/LWR4plus) through its FMI 2.0 interface, against independent oracles.

Oracles: Pinocchio on the shipped URDF (energy, kinematics), exact time arithmetic, the FMI state machine,
Model Exchange integrated by FMPy's CVode, and a second importer (libcosim). The checks that hold for any
arm FMU with LWR4plus's inputs and outputs run on both arms, the ideal LWR4plus and the realistic
LWR4plusElastic (``arm_path``); the elastic arm's own oracles are in test_lwr4plus_elastic_fmu.py.

Error cases run in a subprocess (this file is also a script: ``python test_lwr4plus_fmu.py CASE``) so that a
crash of the FMU fails the test instead of killing pytest.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu

from rcm_cosim.model import lwr4plus
from rcm_cosim.plants.build import fmu_path

from fmi2_slave import Slave  # noqa: E402  (tests/ is on sys.path)
from fmu_errors import check_error, run_fmi2_case, run_script  # noqa: E402

NJ = 7
Q = [f"q[{i}]" for i in range(1, NJ + 1)]
QD = [f"qd[{i}]" for i in range(1, NJ + 1)]


#: Both arm FMUs: the ideal rigid one and the realistic elastic one (issue 11), same inputs and outputs.
ARMS = ("LWR4plus", "LWR4plusElastic")


@pytest.fixture(scope="module")
def path():
    return fmu_path("LWR4plus")


@pytest.fixture(scope="module")
def unzipdir(path, tmp_path_factory):
    d = extract(str(path), unzipdir=str(tmp_path_factory.mktemp("lwr")))
    return d


def large_steps(path) -> dict:
    """Start values that let a large command step run on either arm: the realistic arm would pass its
    velocity limits and make a safety stop, so there its command's rate is clipped instead."""
    return {"saturate": True} if Path(path).stem == "LWR4plusElastic" else {}


@pytest.fixture(scope="module", params=ARMS)
def arm_path(request):
    """Each arm FMU in turn (for the checks that hold for both)."""
    return fmu_path(request.param)


@pytest.fixture(scope="module")
def arm_dir(arm_path, tmp_path_factory):
    return extract(str(arm_path), unzipdir=str(tmp_path_factory.mktemp(arm_path.stem)))


@pytest.fixture
def pin_model():
    """Pinocchio and a fresh model of the shipped URDF (tests may change its gravity)."""
    pin = pytest.importorskip("pinocchio")
    return pin, pin.buildModelFromUrdf(str(lwr4plus.urdf_path()))


# ----------------------------------------------------------------------------- energy and kinematics


def test_free_motion_conserves_energy(path, pin_model):
    """Servo off, no friction, end stops off (they are damped, hence dissipative): total energy is constant.

    The arm hangs from a ceiling mount (gravity +z), a bounded conservative motion; it starts away from
    the hanging pose with joint rates. Default h_internal (5e-4 s): measured drift ~4e-9 of the largest
    kinetic energy; 1e-3 s gives ~2e-7. Energy from Pinocchio on the shipped URDF, from the FMU's q, qd.
    """
    pin, model = pin_model
    data = model.createData()
    model.gravity.linear[:] = [0.0, 0.0, 9.81]
    q0 = [0.2, 0.4, -0.3, -0.5, 0.3, 0.4, 0.1]
    qd0 = [0.3, -0.2, 0.5, 0.1, -0.6, 0.4, 1.0]
    start = {"servo_on": False, "friction_scale": 0.0, "endstop_scale": 0.0, "gravity[3]": 9.81}
    start.update({f"q0[{i + 1}]": v for i, v in enumerate(q0)})
    start.update({f"qd0[{i + 1}]": v for i, v in enumerate(qd0)})
    res = simulate_fmu(str(path), stop_time=10.0, output_interval=0.01, start_values=start, output=Q + QD)
    q = np.column_stack([res[n] for n in Q])
    qd = np.column_stack([res[n] for n in QD])
    assert res["time"][-1] == pytest.approx(10.0)
    np.testing.assert_allclose(q[0], q0, atol=0)
    kinetic = np.array([pin.computeKineticEnergy(model, data, a, b) for a, b in zip(q, qd)])
    total = kinetic + np.array([pin.computePotentialEnergy(model, data, a) for a in q])
    assert kinetic.max() > 1.0  # a real motion: several joules exchanged with the potential
    assert np.ptp(kinetic) > 0.5
    drift = np.abs(total - total[0]).max() / kinetic.max()
    assert drift < 1e-6, drift


def test_kinematics_match_pinocchio(arm_path, arm_dir, pin_model):
    """Flange, tip, tool axis and tip velocity at 30 random states vs Pinocchio (1e-12 m, 1e-12 m/s)."""
    pin, model = pin_model
    data = model.createData()
    flange = model.getFrameId("flange")
    rng = np.random.default_rng(7)
    lo, hi = lwr4plus.c_arrays()["LWR_Q_MIN"], lwr4plus.c_arrays()["LWR_Q_MAX"]
    s = Slave(arm_path, arm_dir)
    try:
        for k in range(30):
            q = rng.uniform(lo, hi)
            qd = rng.uniform(-1.0, 1.0, NJ)
            tool = rng.uniform(0.05, 0.6)
            s.fmu.reset()
            start = {"tool_length": tool, **{f"q0[{i + 1}]": q[i] for i in range(NJ)},
                     **{f"qd0[{i + 1}]": qd[i] for i in range(NJ)}}
            s.init(start)
            pin.forwardKinematics(model, data, q, qd)
            pin.updateFramePlacements(model, data)
            pose = data.oMf[flange]
            z = pose.rotation[:, 2]
            tip = pose.translation + tool * z
            np.testing.assert_allclose(s.real([f"p_flange[{i}]" for i in (1, 2, 3)]), pose.translation, rtol=0, atol=1e-12)
            np.testing.assert_allclose(s.real([f"p_tip[{i}]" for i in (1, 2, 3)]), tip, rtol=0, atol=1e-12)
            np.testing.assert_allclose(s.real([f"u_tool[{i}]" for i in (1, 2, 3)]), -z, rtol=0, atol=1e-12)
            v = pin.getFrameVelocity(model, data, flange, pin.LOCAL_WORLD_ALIGNED)
            v_tip = v.linear + np.cross(v.angular, tool * z)
            np.testing.assert_allclose(s.real([f"v_tip[{i}]" for i in (1, 2, 3)]), v_tip, rtol=0, atol=1e-12)
    finally:
        s.close()


# ----------------------------------------------------------------------------- servo, limits, ME vs CS


def _grid_rows(res, h, n):
    """Rows of an FMPy result at t = k h (ME results also hold event instants)."""
    k = np.rint(res["time"] / h)
    on_grid = np.abs(res["time"] - k * h) < 1e-12
    rows, idx = np.unique(k[on_grid].astype(int), return_index=True)
    assert rows.size == n + 1
    return np.flatnonzero(on_grid)[idx]


@pytest.mark.parametrize("arm, q_ref, h_internal, tol_q, tol_qd", [
    # small step: no torque saturation, RK4 is 4th order; CS error at 1e-4 s measured 1e-9 rad and
    # 1.1e-6 rad/s (against 5e-6 s), ME (rtol 1e-10) 8e-11 rad and 1.6e-8 rad/s: bounds with a x10 margin
    ("LWR4plus", [0.015, 0.62, -0.02, -1.38, 0.03, 0.92, 0.04], 1e-4, 1e-8, 1e-5),
    # large step: torques saturate, the kinks cut RK4 to low order; CS error at 2e-5 s measured
    # 8e-8 rad and 1.6e-5 rad/s, ME 1e-9 rad and 4e-7 rad/s
    ("LWR4plus", [0.3, 0.8, -0.2, -1.2, 0.3, 1.1, 0.5], 2e-5, 1e-6, 1e-4),
    # the elastic arm (command rate clipped at the velocity limits, `saturate`): the largest difference is
    # in the wrist's 1 kHz joint modes in the first milliseconds; CS - ME measured 9.7e-7 rad, 4.8e-4 rad/s
    # at the default 6.7e-5 s, 7.7e-8 rad at 3.3e-5 s, 3.8e-9 rad and 2.0e-6 rad/s at 1.6e-5 s (RK4's
    # 4th order), in both cases: bounds with a x10 margin
    ("LWR4plusElastic", [0.015, 0.62, -0.02, -1.38, 0.03, 0.92, 0.04], 1.6e-5, 4e-8, 2e-5),
    ("LWR4plusElastic", [0.3, 0.8, -0.2, -1.2, 0.3, 1.1, 0.5], 1.6e-5, 4e-8, 2e-5),
], ids=["smooth", "saturating", "elastic-smooth", "elastic-saturating"])
def test_model_exchange_agrees_with_co_simulation(arm, q_ref, h_internal, tol_q, tol_qd):
    """A servo step response with gravity, friction and a tip force, integrated by the FMU's RK4 (CS) and
    by FMPy's CVode on the Model Exchange interface (rtol 1e-10), compared at every 1 ms output."""
    path = fmu_path(arm)
    start = {f"q_ref[{i + 1}]": v for i, v in enumerate(q_ref)}
    start.update({"f_tip[1]": 5.0, "f_tip[3]": -3.0, **large_steps(path)})
    outputs = Q + QD + [f"p_tip[{i}]" for i in (1, 2, 3)]
    h, stop = 1e-3, 0.5
    cs = simulate_fmu(str(path), stop_time=stop, output_interval=h, output=outputs,
                      start_values={**start, "h_internal": h_internal})
    me = simulate_fmu(str(path), stop_time=stop, output_interval=h, output=outputs, start_values=start,
                      fmi_type="ModelExchange", relative_tolerance=1e-10)
    n = int(round(stop / h))
    a, b = cs[_grid_rows(cs, h, n)], me[_grid_rows(me, h, n)]
    dq = max(np.abs(a[name] - b[name]).max() for name in Q)
    dqd = max(np.abs(a[name] - b[name]).max() for name in QD)
    assert dq < tol_q and dqd < tol_qd, (dq, dqd)
    assert np.abs(a["q[2]"][-1] - 0.6) > 0.01  # the step response really moved


def test_servo_holds_reference_and_compensates_gravity(path, unzipdir, pin_model):
    """Started at q_ref, the servo holds the arm still with tau = g(q) (Pinocchio's generalized gravity)."""
    pin, model = pin_model
    q_start = lwr4plus.c_arrays()["LWR_Q_START"]
    s = Slave(path, unzipdir)
    try:
        s.init()
        for k in range(200):
            s.fmu.doStep(k * 1e-3, 1e-3)
        assert np.abs(s.real(QD)).max() < 1e-10
        np.testing.assert_allclose(s.real(Q), q_start, rtol=0, atol=1e-10)
        gravity = pin.computeGeneralizedGravity(model, model.createData(), q_start)
        assert np.abs(gravity).max() > 1.0  # holding against gravity
        np.testing.assert_allclose(s.real([f"tau[{i}]" for i in range(1, 8)]), gravity, rtol=1e-9, atol=1e-9)
    finally:
        s.close()


def test_position_limit_clamps_command_and_reports(arm_path, arm_dir):
    """A command beyond the joint 2 limit is clamped: the joint settles at the limit, and flag 1 is set at
    exactly the communication points where joint 2 is at or beyond its limit (the ideal arm rests on
    its end stop 4e-16 rad beyond; the elastic arm overshoots by about 1 mrad and comes to rest 5e-11 rad
    inside, its links placed by its gravity compensation)."""
    q_max = lwr4plus.c_arrays()["LWR_Q_MAX"][1]
    s = Slave(arm_path, arm_dir)
    q2, flag = [], []
    try:
        s.init({"q_ref[2]": q_max + 0.5, **large_steps(arm_path)})
        limit_vr = [s.vr[f"limit[{i}]"] for i in range(1, 8)]
        assert s.fmu.getInteger(limit_vr) == [0] * 7
        for k in range(3000):
            s.fmu.doStep(k * 1e-3, 1e-3)
            q2.append(s.real(["q[2]"])[0])
            flag.append(s.fmu.getInteger(limit_vr)[1] & 1)
    finally:
        s.close()
    q2, flag = np.array(q2), np.array(flag)
    assert abs(q2[-1] - q_max) < 0.02  # servo (and end stop) hold it at the limit, not 0.5 rad beyond
    assert flag.any() and np.array_equal(flag == 1, q2 >= q_max)


def test_velocity_limit_is_reported(arm_path, arm_dir):
    """Free wrist spun faster than its limit: flag 2 (over-speed is reported, not stopped; the elastic
    arm with `saturate`, without which it makes a safety stop, see test_lwr4plus_elastic_fmu)."""
    qd_max = lwr4plus.c_arrays()["LWR_QD_MAX"][6]
    s = Slave(arm_path, arm_dir)
    try:
        s.init({"servo_on": False, "qd0[7]": 1.5 * qd_max, "friction_scale": 0.0, **large_steps(arm_path)})
        s.fmu.doStep(0.0, 1e-3)
        assert s.fmu.getInteger([s.vr["limit[7]"]])[0] & 2 == 2
    finally:
        s.close()


def test_tip_force_enters_as_jacobian_transpose(arm_path, arm_dir):
    """Servo off, no gravity, at rest: qdd = M^-1 J^T f, so der(qd) is linear in f_tip (superposition)."""
    base = {"servo_on": False, "gravity[3]": 0.0}
    acc = {}
    for label, f in (("x", (4.0, 0.0, 0.0)), ("z", (0.0, 0.0, -6.0)), ("xz", (4.0, 0.0, -6.0))):
        s = Slave(arm_path, arm_dir)
        try:
            s.init({**base, "f_tip[1]": f[0], "f_tip[2]": f[1], "f_tip[3]": f[2]})
            acc[label] = s.real([f"der(qd[{i}])" for i in range(1, 8)])
        finally:
            s.close()
    assert np.abs(acc["x"]).max() > 1e-3
    np.testing.assert_allclose(acc["xz"], acc["x"] + acc["z"], rtol=0, atol=1e-9 * np.abs(acc["xz"]).max())


def test_flange_velocity_matches_pinocchio(path, unzipdir, pin_model):
    """v_flange (the new output the abdominal wall needs) at 20 random states vs Pinocchio (1e-12 m/s)."""
    pin, model = pin_model
    data = model.createData()
    flange = model.getFrameId("flange")
    rng = np.random.default_rng(11)
    lo, hi = lwr4plus.c_arrays()["LWR_Q_MIN"], lwr4plus.c_arrays()["LWR_Q_MAX"]
    s = Slave(path, unzipdir)
    try:
        for _ in range(20):
            q, qd = rng.uniform(lo, hi), rng.uniform(-1.0, 1.0, NJ)
            s.fmu.reset()
            s.init({**{f"q0[{i + 1}]": q[i] for i in range(NJ)}, **{f"qd0[{i + 1}]": qd[i] for i in range(NJ)}})
            pin.forwardKinematics(model, data, q, qd)
            pin.updateFramePlacements(model, data)
            v = pin.getFrameVelocity(model, data, flange, pin.LOCAL_WORLD_ALIGNED).linear
            np.testing.assert_allclose(s.real([f"v_flange[{i}]" for i in (1, 2, 3)]), v, rtol=0, atol=1e-12)
    finally:
        s.close()


def _acceleration(path, unzipdir, start):
    """der(qd) at t = 0, servo off, no gravity, at rest: M(q)^-1 times the external forces' torques."""
    s = Slave(path, unzipdir)
    try:
        s.init({"servo_on": False, "gravity[3]": 0.0, **start})
        return s.real([f"der(qd[{i}])" for i in range(1, NJ + 1)])
    finally:
        s.close()


@pytest.mark.parametrize("s_wall", [0.0, 0.12, 0.3], ids=["tip", "middle", "flange"])
def test_wall_force_enters_through_the_jacobian_of_its_tool_point(path, unzipdir, pin_model, s_wall):
    """f_wall at s_wall from the tip: qdd = M^-1 J_p^T f with J_p Pinocchio's linear Jacobian of that tool
    point (the flange frame's Jacobian shifted by (L - s_wall) z_flange) and M^-1 from Pinocchio's ABA; at
    s_wall = 0 it is the tip force, at s_wall = L the flange's."""
    pin, model = pin_model
    model.gravity.linear[:] = 0.0
    data = model.createData()
    flange = model.getFrameId("flange")
    q = np.array([0.3, 0.7, -0.4, -1.3, 0.5, 0.9, -0.2])
    tool, f = 0.3, np.array([3.0, -2.0, 5.0])
    start = {"tool_length": tool, "s_wall": s_wall, **{f"q0[{i + 1}]": q[i] for i in range(NJ)},
             **{f"f_wall[{i}]": f[i - 1] for i in (1, 2, 3)}}
    qdd = _acceleration(path, unzipdir, start)
    J6 = pin.computeFrameJacobian(model, data, q, flange, pin.LOCAL_WORLD_ALIGNED)
    z = data.oMf[flange].rotation[:, 2]
    offset = (tool - s_wall) * z  # from the flange to the tool point
    J_point = J6[:3] - pin.skew(offset) @ J6[3:]  # v_p = v_flange + omega x offset
    want = pin.aba(model, data, q, np.zeros(NJ), J_point.T @ f)
    assert np.abs(want).max() > 1e-2
    np.testing.assert_allclose(qdd, want, rtol=0, atol=1e-9 * np.abs(want).max())
    if s_wall == 0.0:  # the same force as f_tip, to rounding
        tip = _acceleration(path, unzipdir, {**start, "f_wall[1]": 0.0, "f_wall[2]": 0.0, "f_wall[3]": 0.0,
                                             **{f"f_tip[{i}]": f[i - 1] for i in (1, 2, 3)}})
        np.testing.assert_allclose(qdd, tip, rtol=0, atol=1e-13 * np.abs(tip).max())


def test_model_exchange_reports_limit_at_event(path):
    """ME: the joint 2 limit crossing is an event; the Integer flag changes there and stays set."""
    q_max = lwr4plus.c_arrays()["LWR_Q_MAX"][1]
    res = simulate_fmu(str(path), stop_time=2.0, output_interval=1e-2, fmi_type="ModelExchange",
                       start_values={"q_ref[2]": q_max + 0.5}, output=["q[2]", "limit[2]"])
    first = np.flatnonzero(res["limit[2]"] & 1)
    assert first.size > 0 and res["limit[2]"][-1] & 1 == 1
    assert np.all(res["q[2]"][: first[0]] < q_max + 1e-9)  # flag set only once the limit was reached
    assert np.abs(res["q[2]"] - q_max).min() < 1e-6  # the event was located on the limit
    assert abs(res["q[2]"][-1] - q_max) < 0.02


def test_tunable_gains_can_change_after_init(path, unzipdir):
    """K and D are tunable (the robot's joint impedance can be changed on line); fixed parameters are not."""
    s = Slave(path, unzipdir)
    try:
        s.init({"q_ref[2]": 0.605})  # small error: no torque saturation
        s.fmu.doStep(0.0, 1e-3)
        tau_before = s.real(["tau[2]"])[0]
        s.set({"K[2]": 2.0 * lwr4plus.c_arrays()["LWR_SERVO_K"][1]})
        s.fmu.doStep(1e-3, 1e-3)
        assert s.real(["tau[2]"])[0] > tau_before + 20.0  # stiffer servo, larger torque on about the same error
    finally:
        s.close()


def test_fmu_state_get_set_and_serialize(arm_path, arm_dir):
    """Rewinding to a saved (or serialised and restored) state reproduces the same steps bit for bit."""
    s = Slave(arm_path, arm_dir)
    try:
        s.init({"q_ref[2]": 0.9, "f_tip[1]": 3.0, **large_steps(arm_path)})
        h = 1e-3
        for k in range(100):
            s.fmu.doStep(k * h, h)
        state = s.fmu.getFMUstate()
        blob = s.fmu.serializeFMUstate(state)
        for k in range(100, 200):
            s.fmu.doStep(k * h, h)
        first = s.real(Q + QD + ["time"])
        s.fmu.setFMUstate(state)
        assert s.real(["time"])[0] == pytest.approx(0.1, abs=1e-15)
        for k in range(100, 200):
            s.fmu.doStep(k * h, h)
        assert np.array_equal(s.real(Q + QD + ["time"]), first)
        restored = s.fmu.deSerializeFMUstate(blob)
        s.fmu.setFMUstate(restored)
        for k in range(100, 200):
            s.fmu.doStep(k * h, h)
        assert np.array_equal(s.real(Q + QD + ["time"]), first)
        s.fmu.freeFMUstate(state)
        s.fmu.freeFMUstate(restored)
    finally:
        s.close()


# ----------------------------------------------------------------------------- time and errors


def test_100000_steps_end_exactly_at_100_s(arm_path, arm_dir):
    s = Slave(arm_path, arm_dir)
    try:
        s.init({"h_internal": 1e-3})  # one RK4 sub-step per communication step keeps this test fast
        h = 1e-3
        for k in range(100_000):
            s.fmu.doStep(k * h, h)  # FMPy raises on any status other than OK/warning
        t = s.real(["time"])[0]
        assert t == 100.0
        assert s.fmu.getRealStatus(2) == 100.0  # fmi2LastSuccessfulTime
        assert not [m for st, m in s.messages if st >= 2]
    finally:
        s.close()


def test_variable_step_lands_on_communication_points(arm_path, arm_dir):
    """Steps that are not multiples of h_internal end exactly on the master's points."""
    s = Slave(arm_path, arm_dir)
    try:
        s.init({"h_internal": 4e-4})
        times = [0.0, 0.00125, 0.0031, 0.0031 + 1e-6, 0.01, 0.37]
        for a, b in zip(times, times[1:]):
            s.fmu.doStep(a, b - a)
            assert s.real(["time"])[0] == a + (b - a)
    finally:
        s.close()


def _case_dostep_wrong_point(s):
    s.init()
    s.fmu.doStep(0.5, 1e-3)


def _case_dostep_negative(s):
    s.init()
    s.fmu.doStep(0.0, -1e-3)


def _case_dostep_zero(s):
    s.init()
    s.fmu.doStep(0.0, 0.0)


def _case_dostep_in_init_mode(s):
    s.fmu.setupExperiment(startTime=0.0)
    s.fmu.enterInitializationMode()
    s.fmu.doStep(0.0, 1e-3)


def _case_set_fixed_parameter_after_init(s):
    s.init()
    s.set({"tool_length": 0.3})


def _case_set_output(s):
    s.init()
    s.set({"q[1]": 0.1})


def _case_nan_input(s):
    s.init()
    s.set({"q_ref[3]": math.nan})


def _case_inf_input(s):
    s.init()
    s.set({"f_tip[2]": math.inf})


def _case_negative_tool_length(s):
    s.set({"tool_length": -0.1})


def _case_zero_tool_length(s):
    s.set({"tool_length": 0.0})


def _case_q0_beyond_limit(s):
    s.set({"q0[2]": 3.0})


def _case_bad_value_reference(s):
    s.init()
    s.fmu.getReal([100000])


def _case_get_before_init(s):
    s.fmu.getReal([s.vr["q[1]"]])


def _case_non_finite_dynamics(s):
    s.init()
    s.set({"f_tip[1]": 1e308})  # finite input, but J^T f overflows: the step must fail, not return NaN
    s.fmu.doStep(0.0, 1e-3)


ERROR_CASES = {
    "doStep-wrong-point": (_case_dostep_wrong_point, ["fmi2DoStep", "currentCommunicationPoint"]),
    "doStep-negative-step": (_case_dostep_negative, ["fmi2DoStep", "communicationStepSize"]),
    "doStep-zero-step": (_case_dostep_zero, ["fmi2DoStep", "communicationStepSize"]),
    "doStep-in-init-mode": (_case_dostep_in_init_mode, ["fmi2DoStep", "initializationMode"]),
    "fixed-parameter-after-init": (_case_set_fixed_parameter_after_init, ["fmi2SetReal", "tool_length", "fixed"]),
    "set-output": (_case_set_output, ["fmi2SetReal", "q[1]", "output"]),
    "nan-input": (_case_nan_input, ["fmi2SetReal", "q_ref[3]", "NaN"]),
    "inf-input": (_case_inf_input, ["fmi2SetReal", "f_tip[2]", "Inf"]),
    "negative-tool-length": (_case_negative_tool_length, ["fmi2SetReal", "tool_length"]),
    "zero-tool-length": (_case_zero_tool_length, ["fmi2SetReal", "tool_length", "> 0"]),
    "q0-beyond-limit": (_case_q0_beyond_limit, ["fmi2SetReal", "q0[2]", "maximum"]),
    "bad-value-reference": (_case_bad_value_reference, ["fmi2GetReal", "value reference 100000"]),
    "get-before-init": (_case_get_before_init, ["fmi2GetReal", "instantiated"]),
    "non-finite-dynamics": (_case_non_finite_dynamics, ["fmi2DoStep", "der(qd[", "not finite"]),
}


def run_error_case(name: str, path: str) -> dict:
    """Run one error case in this process; the instance must refuse a step after the error."""
    return run_fmi2_case(path, ERROR_CASES[name][0], probe=lambda s: s.fmu.doStep(0.0, 1e-3))


@pytest.mark.parametrize("case", list(ERROR_CASES), ids=list(ERROR_CASES))
def test_error_returns_fmi2error_with_message(case, arm_path):
    check_error(run_script(str(Path(__file__).resolve()), case, str(arm_path)), ERROR_CASES[case][1], refused=True)


# ----------------------------------------------------------------------------- second importer


def test_libcosim_gives_the_same_outputs_as_fmpy(arm_path, arm_dir):
    cosim = pytest.importorskip("libcosimpy")
    from libcosimpy.CosimEnums import CosimVariableType  # noqa: F401  (import check)
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    del cosim
    log_output_level(CosimLogLevel.ERROR)
    start = {"q_ref[2]": 0.9, "q_ref[4]": -1.0, "f_tip[3]": -4.0, "tool_length": 0.3, **large_steps(arm_path)}
    names = Q + QD + [f"tau[{i}]" for i in range(1, 8)] + [f"p_tip[{i}]" for i in (1, 2, 3)]
    steps, h = 300, 1e-3

    s = Slave(arm_path, arm_dir)
    try:
        s.init(start)
        ref = []
        for k in range(steps):
            s.fmu.doStep(k * h, h)
            ref.append(s.real(names))
    finally:
        s.close()

    ex = CosimExecution.from_step_size(step_size=int(round(h * 1e9)))
    idx = ex.add_local_slave(local_slave=CosimLocalSlave(fmu_path=str(arm_path), instance_name="arm"))
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    variables = {v.name: v for v in read_model_description(str(arm_path)).modelVariables}
    vr = {name: v.valueReference for name, v in variables.items()}
    for name, value in start.items():
        setter = ex.boolean_initial_value if variables[name].type == "Boolean" else ex.real_initial_value
        assert setter(idx, vr[name], value)
    got = []
    for _ in range(steps):
        assert ex.step()
        got.append(obs.last_real_values(idx, [vr[n] for n in names]))
    ref, got = np.array(ref), np.array(got)
    assert np.abs(ref[-1, 1] - 0.6) > 0.05  # joint 2 moved towards 0.9
    # the ideal arm: the same numbers; the elastic arm: its joint-control ticks split the RK4 sub-steps at
    # times libcosim (integer nanoseconds) and FMPy (k h) may place an ulp apart, and its stiff joint
    # springs carry that rounding into the states (measured: 1e-11 N m on torques of about 1 N m)
    tol = 1e-12 if Path(arm_path).stem == "LWR4plus" else 1e-9
    np.testing.assert_allclose(got, ref, rtol=tol, atol=tol)


if __name__ == "__main__":  # error cases, one per process
    print(json.dumps(run_error_case(sys.argv[1], sys.argv[2])))
