"""Smoke tests of the LWR4plusElastic plant FMU as built (rcm_cosim/plants/sources/LWR4plusElastic).

What the FMU's author checks while building it: it builds and validates for FMI 2.0 and 3.0, has the
interface's variables, holds the arm at rest when the plant is the controller's own model, settles where
the joint-impedance structure says when the plant's links differ from the controller's (the runtime link
set of dynamics.c, with Pinocchio on each set and scipy's root finder as the oracle), refuses bad
commanded gains and timings with messages naming them, and reproduces its noise through an FMU state.
The physics oracles (energy, modes, deflection, statistics, latency, the velocity stop) are in
test_lwr4plus_elastic_fmu.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from rcm_cosim.model import lwr4plus, robot
from rcm_cosim.plants.build import fmu_path

from fmi2_slave import Slave  # noqa: E402  (tests/ is on sys.path)

NJ = 7
Q = [f"q[{i}]" for i in range(1, NJ + 1)]


@pytest.fixture(scope="module")
def path():
    return fmu_path("LWR4plusElastic")


def _names(md):
    return {v.name: v for v in md.modelVariables}


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_builds_and_validates(version):
    p = fmu_path("LWR4plusElastic", fmi_version=version)
    assert validate_fmu(str(p)) == []
    md = read_model_description(str(p))
    assert md.coSimulation is not None and md.modelExchange is not None
    assert md.numberOfEventIndicators == 14


def test_variables_are_a_superset_of_lwr4plus_with_the_interface_names(path):
    """Every input and output of LWR4plus, same causality and unit, plus the interface's new ones."""
    ideal, elastic = (_names(read_model_description(str(p))) for p in (fmu_path("LWR4plus"), path))
    for name, v in ideal.items():
        if v.causality in ("input", "output"):
            assert name in elastic, name
            assert (elastic[name].causality, elastic[name].unit) == (v.causality, v.unit), name
    expected = {
        "input": ["q_ref[7]", "qd_ref[7]", "f_tip[3]", "f_wall[3]", "s_wall", "tau_ref[7]"],
        "output": ["q[7]", "qd[7]", "tau[7]", "p_tip[3]", "v_tip[3]", "p_flange[3]", "u_tool[3]", "limit[7]",
                   "v_flange[3]", "theta[7]", "thetad[7]", "tau_J[7]", "q_msr[7]", "tau_msr[7]", "safety_stop"],
        "parameter": ["tool_length", "q0[7]", "qd0[7]", "gravity[3]", "h_internal", "friction_scale",
                      "endstop_scale", "servo_on", "K[7]", "damping_ratio[7]", "joint_stiffness[7]",
                      "joint_damping[7]", "rotor_inertia[7]", "torque_loop_scale", "friction_coulomb[7]",
                      "friction_viscous[7]", "friction_smoothing", "link_mass[7]", "link_com[21]",
                      "link_inertia[42]", "control_rate", "fri_period", "command_latency",
                      "measurement_latency", "noise_on", "seed", "position_quantum", "position_noise",
                      "torque_noise[7]", "torque_quantum", "saturate"],
    }
    for causality, names in expected.items():
        for name in names:
            assert name in elastic and elastic[name].causality == causality, name
    assert elastic["safety_stop"].type == "Integer"
    assert elastic["command_latency"].type == elastic["seed"].type == "Integer"
    assert elastic["noise_on"].type == elastic["saturate"].type == "Boolean"


def test_start_values_are_the_parameter_table(path):
    """The FMU's defaults are the ELASTIC set (links, drives) of rcm_cosim.model.lwr4plus."""
    md = _names(read_model_description(str(path)))
    for name, value in lwr4plus.fmu_link_parameters(lwr4plus.ELASTIC).items():
        assert float(md[name].start) == pytest.approx(value, rel=1e-15, abs=0.0), name
    for i, drive in enumerate(lwr4plus.ELASTIC.drives, start=1):
        assert float(md[f"joint_stiffness[{i}]"].start) == drive.joint_stiffness
        assert float(md[f"rotor_inertia[{i}]"].start) == pytest.approx(drive.rotor_inertia, rel=1e-15)


def _run(path, start, t_end, h=0.001, names=Q):
    s = Slave(path)
    try:
        s.init(start)
        t = 0.0
        while t < t_end - 1e-12:
            s.fmu.doStep(t, h)
            t += h
        return s.real(names)
    finally:
        s.close()


def test_holds_the_arm_at_rest_when_the_plant_is_the_controllers_model(path):
    """Plant links = the compiled set the controller compensates: the arm stays at q_start (1e-9 rad)."""
    q = _run(path, {"noise_on": False}, 0.3)
    np.testing.assert_allclose(q, lwr4plus.LWR4PLUS.q_start, rtol=0, atol=1e-9)


def _static_solution(plant, ctrl, q_c, K_J, k_c, g_vec):
    """Rest point of the joint-impedance structure (description.json), solved independently.

    Link: K_J (theta - q) = g_p(q); motor at rest (tau_m = tau_J, no friction): u = tau_J with
    u = -k_c (theta - theta_d) + g_c(q_bar), theta_d = q_c + K_J^-1 g_c(q_c), q_bar = theta - K_J^-1 g_c(q_bar).
    """
    pin = pytest.importorskip("pinocchio")
    from scipy.optimize import fsolve  # noqa: PLC0415  (scipy only for this oracle)

    def grav(rb, q):
        rb.model.gravity.linear[:] = g_vec
        return pin.computeGeneralizedGravity(rb.model, rb.model.createData(), np.asarray(q, float))

    theta_d = q_c + grav(ctrl, q_c) / K_J

    def residual(x):
        q, theta, q_bar = x[:NJ], x[NJ:2 * NJ], x[2 * NJ:]
        tau_J = K_J * (theta - q)
        u = -k_c * (theta - theta_d) + grav(ctrl, q_bar)
        return np.concatenate([tau_J - grav(plant, q), u - tau_J, q_bar - theta + grav(ctrl, q_bar) / K_J])

    x0 = np.concatenate([q_c, q_c, q_c])
    x = fsolve(residual, x0, xtol=1e-13)
    assert np.abs(residual(x)).max() < 1e-9  # N m and rad: solved to rounding
    return x[:NJ]


def test_plant_links_differ_from_the_controllers_and_it_settles_where_the_structure_says(path):
    """Runtime link set: the plant runs link_* (here the nominal table's links, 7-12 % lighter in gravity),
    the joint controller keeps its compiled Gaz16 model; the arm settles off the command by the stiffness
    k_c and the gravity mismatch, at the rest point of the control law (oracle: Pinocchio + fsolve)."""
    start = {"noise_on": False, "friction_scale": 0.0, "command_latency": 0, "measurement_latency": 0}
    start.update({f"K[{i}]": 500.0 for i in range(1, NJ + 1)})
    start.update(lwr4plus.fmu_link_parameters(lwr4plus.LWR4PLUS))
    q = _run(path, start, 2.0)
    q_c = np.array(lwr4plus.LWR4PLUS.q_start)
    K_J = lwr4plus.ELASTIC.column("joint_stiffness")
    expected = _static_solution(robot.load_arm(lwr4plus.LWR4PLUS), robot.load_arm(lwr4plus.ELASTIC), q_c, K_J,
                                500.0, np.array(lwr4plus.GRAVITY))
    assert np.abs(expected - q_c).max() > 1e-3  # the mismatch is visible
    np.testing.assert_allclose(q, expected, rtol=0, atol=1e-8)


def _refused(path, start, needle):
    s = Slave(path)
    try:
        with pytest.raises(FMICallException):
            s.init(start)
        text = " ".join(m for _, m in s.messages)
        assert needle in text, text
        return text
    finally:
        s.close()


@pytest.mark.parametrize("name, value, needle", [
    ("K[3]", 6000.0, "K[3] = 6000 N m/rad: the commanded stiffness of joint 3 must be in [0.01, 5000]"),
    ("K[5]", 0.001, "K[5] = 0.001 N m/rad: the commanded stiffness of joint 5"),
    ("damping_ratio[2]", 1.5, "damping_ratio[2] = 1.5: the commanded normalized damping of joint 2 must be in [0.1, 1]"),
    ("joint_stiffness[6]", 0.0, "joint_stiffness[6] = 0 N m/rad: must be > 0 (joint 6)"),
])
def test_bad_gains_are_refused_naming_the_joint_and_value(path, name, value, needle):
    _refused(path, {name: value}, needle)


def test_fri_period_must_be_whole_joint_control_ticks(path):
    _refused(path, {"fri_period": 0.0015}, "fri_period = 0.0015 s is not a whole number of joint-control ticks")


def test_tunable_stiffness_refused_during_the_run(path):
    s = Slave(path)
    try:
        s.init()
        s.fmu.doStep(0.0, 0.001)
        with pytest.raises(FMICallException):
            s.set({"K[1]": 1e5})
        assert any("K[1] = 100000 N m/rad" in m for _, m in s.messages)
    finally:
        s.close()


def test_fmu_state_and_reset_reproduce_the_noise_bit_for_bit(path):
    """The noise counter lives in the model's variables: a restored FMU state and a reset replay the
    same measured values exactly."""
    names = [f"q_msr[{i}]" for i in range(1, NJ + 1)] + [f"tau_msr[{i}]" for i in range(1, NJ + 1)]
    s = Slave(path)
    try:
        s.init({"seed": 7})
        t = 0.0
        for _ in range(5):
            s.fmu.doStep(t, 0.001)
            t += 0.001
        state = s.fmu.getFMUstate()
        t_state = t
        first = []
        for _ in range(20):
            s.fmu.doStep(t, 0.001)
            t += 0.001
            first.append(s.real(names))
        s.fmu.setFMUstate(state)
        t = t_state
        again = []
        for _ in range(20):
            s.fmu.doStep(t, 0.001)
            t += 0.001
            again.append(s.real(names))
        assert np.array_equal(np.array(first), np.array(again))
        assert np.ptp(np.array(first)[:, NJ:], axis=0).min() > 0.0  # the torque noise is on
        s.fmu.freeFMUstate(state)
        s.fmu.reset()
        s.init({"seed": 7})
        t = 0.0
        for _ in range(25):
            s.fmu.doStep(t, 0.001)
            t += 0.001
        assert np.array_equal(s.real(names), first[-1])
    finally:
        s.close()


def _me_derivatives(path, x, inputs):
    """der(x) of the Model Exchange FMU at state x with the given inputs."""
    import ctypes  # noqa: PLC0415  (only for the raw state arrays)

    from fmpy import extract  # noqa: PLC0415
    from fmpy.fmi2 import FMU2Model  # noqa: PLC0415

    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    d = extract(str(path))
    fmu = FMU2Model(guid=md.guid, unzipDirectory=d, modelIdentifier=md.modelExchange.modelIdentifier,
                    instanceName="me")
    ptr = ctypes.POINTER(ctypes.c_double)
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.newDiscreteStates()
        fmu.enterContinuousTimeMode()
        fmu.setReal([vr[k] for k in inputs], list(inputs.values()))
        x = np.ascontiguousarray(x, float)
        fmu.setContinuousStates(x.ctypes.data_as(ptr), x.size)
        dx = np.zeros(x.size)
        fmu.getDerivatives(dx.ctypes.data_as(ptr), dx.size)
        tau = np.array(fmu.getReal([vr[f"tau[{i}]"] for i in range(1, NJ + 1)]))
        fmu.terminate()
        return dx, tau
    finally:
        fmu.freeInstance()


def test_tip_and_wall_forces_enter_through_the_jacobians_of_their_points(path):
    """der(qd), der(thetad) against Pinocchio on the plant's links: M qdd = tau_J + J_tip^T f_tip +
    J_wall^T f_wall - C qd - g, J_wall the Jacobian of the tool point s_wall from the tip; B thetadd =
    tau_m - tau_J - tau_f with the held motor torque."""
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(11)
    el = lwr4plus.ELASTIC
    model = pin.buildModelFromXML(lwr4plus.urdf_text(el.arm))
    fl = model.getFrameId("flange")
    L, s_wall = el.arm.tool_length, 0.12
    frames = {}
    for name, offset in (("tip", L), ("wall", L - s_wall)):
        placement = model.frames[fl].placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, offset]))
        frames[name] = model.addFrame(pin.Frame(name, model.frames[fl].parentJoint, fl, placement,
                                                pin.FrameType.OP_FRAME))
    data = model.createData()
    q = np.array(el.arm.q_start) + rng.uniform(-0.3, 0.3, NJ)
    qd, theta, thetad = rng.uniform(-0.5, 0.5, NJ), q + rng.uniform(-2e-3, 2e-3, NJ), rng.uniform(-0.5, 0.5, NJ)
    f_tip, f_wall = np.array([3.0, -2.0, 5.0]), np.array([-4.0, 6.0, 1.5])
    inputs = {**{f"f_tip[{k}]": f_tip[k - 1] for k in (1, 2, 3)}, **{f"f_wall[{k}]": f_wall[k - 1] for k in (1, 2, 3)},
              "s_wall": s_wall}
    dx, tau_m = _me_derivatives(path, np.concatenate([q, qd, theta, thetad]), inputs)
    K_J, D_J, B = el.column("joint_stiffness"), el.column("joint_damping"), el.column("rotor_inertia")
    tau_J = K_J * (theta - q) + D_J * (thetad - qd)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    J = {n: pin.getFrameJacobian(model, data, f, pin.LOCAL_WORLD_ALIGNED)[:3] for n, f in frames.items()}
    tau = tau_J + J["tip"].T @ f_tip + J["wall"].T @ f_wall
    qdd = pin.aba(model, data, q, qd, tau)
    np.testing.assert_allclose(dx[NJ:2 * NJ], qdd, rtol=1e-9, atol=1e-7)
    f_c, f_v, v_s = el.arm.column("friction_coulomb"), el.arm.column("friction_viscous"), el.friction_smoothing
    thdd = (tau_m - tau_J - (f_c * np.tanh(thetad / v_s) + f_v * thetad)) / B
    np.testing.assert_allclose(dx[3 * NJ:], thdd, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(dx[:NJ], qd)
    np.testing.assert_array_equal(dx[2 * NJ:3 * NJ], thetad)
