"""Oracle tests of the LWR4plusElastic FMU (rcm_cosim/plants/sources/LWR4plusElastic), the realistic arm of
issue 11, through its FMI 2.0 interface.

Oracles: Pinocchio on the plant's own link set (tests/elastic_oracle.py: mass matrix, gravity, energy,
locked-motor modes), the ideal LWR4plus FMU (the rigid limit), closed-form statistics of the sensor
noise, exact sample arithmetic (quantisation, latency) and the FMI state machine.

Error cases run in a subprocess (this file is also a script: ``python test_lwr4plus_elastic_fmu.py
CASE PATH``) so that a crash of the FMU fails the test instead of killing pytest.
"""

from __future__ import annotations

import ctypes
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Model

from rcm_cosim.model import lwr4plus, robot
from rcm_cosim.plants.build import fmu_path

import elastic_oracle as oracle  # noqa: E402  (tests/ is on sys.path)
from fmi2_slave import Slave  # noqa: E402

NJ = 7
H = 1e-3  # s, the FRI period and communication step


def names(base: str, n: int = NJ) -> list[str]:
    return [f"{base}[{i}]" for i in range(1, n + 1)]


def array_start(base: str, values) -> dict:
    """Start values ``base[1..n]`` of an array parameter."""
    return {f"{base}[{i}]": float(v) for i, v in enumerate(values, start=1)}


Q, QD, THETA, THETAD = names("q"), names("qd"), names("theta"), names("thetad")
TAU_J, Q_MSR, TAU_MSR = names("tau_J"), names("q_msr"), names("tau_msr")
QUIET = {"noise_on": False, "command_latency": 0, "measurement_latency": 0}


@pytest.fixture(scope="module")
def path():
    return fmu_path("LWR4plusElastic")


@pytest.fixture(scope="module")
def unzipdir(path, tmp_path_factory):
    return extract(str(path), unzipdir=str(tmp_path_factory.mktemp("lwre")))


@pytest.fixture(scope="module")
def defaults(path):
    """Start values of the FMU's model description, by name (floats; Integer and Boolean as numbers)."""
    out = {}
    for v in read_model_description(str(path)).modelVariables:
        if v.start is not None:
            out[v.name] = float(v.start in ("true", True)) if v.type == "Boolean" else float(v.start)
    return out


def run(path, unzipdir, start: dict, n: int, outputs: list[str], commands=None, h: float = H) -> np.ndarray:
    """Rows of ``outputs`` at t = 0, h, ..., n h of one CS run; ``commands(k)`` -> inputs set before step k."""
    s = Slave(path, unzipdir)
    try:
        s.init(start)
        rows = [s.real(outputs)]
        for k in range(n):
            if commands is not None:
                s.set(commands(k))
            s.fmu.doStep(k * h, h)
            rows.append(s.real(outputs))
    finally:
        s.close()
    return np.array(rows)


# ----------------------------------------------------------------------------- the oracle itself


def test_oracle_rebuilds_the_urdf_from_table_values():
    """The oracle's link placement reproduces the shipped URDF's inertias exactly (nominal table)."""
    pin = pytest.importorskip("pinocchio")
    urdf = pin.buildModelFromUrdf(str(lwr4plus.urdf_path()))
    urdf.gravity.linear[:] = lwr4plus.GRAVITY
    ours = oracle.plant_model(oracle.table_values())
    q = np.random.default_rng(3).uniform(-1.0, 1.0, (5, NJ))
    for a in q:
        np.testing.assert_allclose(oracle.mass_matrix(ours, a), oracle.mass_matrix(urdf, a), rtol=0, atol=1e-14)
        np.testing.assert_allclose(oracle.gravity_torque(ours, a), oracle.gravity_torque(urdf, a), rtol=0, atol=1e-12)


def test_oracle_agrees_with_the_package_model_of_the_realistic_set():
    """Two routes to the plant's Pinocchio model agree: the oracle's (FMU start values put into the
    shipped URDF's model) and the package's (robot.load_arm: a URDF written from the set)."""
    values = lwr4plus.fmu_link_parameters(lwr4plus.ELASTIC)
    ours = oracle.plant_model(values)
    theirs = robot.load_arm(lwr4plus.ELASTIC)
    data = theirs.new_data()
    for a in np.random.default_rng(4).uniform(-1.0, 1.0, (5, NJ)):
        np.testing.assert_allclose(oracle.mass_matrix(ours, a), robot.mass_matrix(theirs, data, a), rtol=1e-12,
                                   atol=1e-14)
        np.testing.assert_allclose(oracle.gravity_torque(ours, a), robot.gravity_torque(theirs, data, a),
                                   rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- statics and modes


def _plant_values(defaults: dict, start: dict) -> dict:
    """The FMU's parameter values of a run: its defaults overridden by the start values."""
    return {**defaults, **start}


def test_static_deflection_is_gravity_over_joint_stiffness(path, unzipdir, defaults):
    """Held still by its controller, each joint spring carries the link side's gravity torque:
    theta - q = K_J^-1 g(q) and tau_J = g(q), with g from Pinocchio on the plant's link set.

    The plant's links are made 15 % heavier than the joint controller's compiled gravity model (link
    masses 2-4), so the arm settles off its command and g must be the plant's, not the controller's.
    """
    start = {**QUIET, **{f"link_mass[{i}]": 1.15 * defaults[f"link_mass[{i}]"] for i in (2, 3, 4)}}
    rows = run(path, unzipdir, start, 3000, Q + QD + THETA + TAU_J)
    q, qd, theta, tau_j = (rows[-1, k * NJ:(k + 1) * NJ] for k in range(4))
    assert np.abs(qd).max() < 1e-9, qd  # at rest
    values = _plant_values(defaults, start)
    model = oracle.plant_model(values, oracle.vector(values, "gravity", 3))
    stiffness = oracle.vector(values, "joint_stiffness")
    expected = oracle.static_deflection(model, q, stiffness)
    assert np.abs(expected).max() > 1e-3  # millirad deflections: the check is not trivial
    np.testing.assert_allclose(theta - q, expected, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(tau_j, oracle.gravity_torque(model, q), rtol=1e-6, atol=1e-9)
    q_ref = oracle.vector(defaults, "q_ref")
    assert np.abs(q - q_ref).max() > 1e-4  # the heavier plant does sag below its command


def test_gravity_compensation_settles_the_links_at_the_command(path, unzipdir, defaults):
    """When the plant's links are the joint controller's model (the default set), the motor-side
    gravity compensation theta_d = q_c + K_J^-1 g(q_c) puts the links at rest exactly at the command,
    although every spring is deflected by K_J^-1 g (millirad): measured 2e-11 rad, the residual of the
    controller's two fixed-point steps for q_bar. (The command's rate is clipped, `saturate`, so that
    the light wrist does not over-speed on the step.)"""
    q_ref = oracle.vector(defaults, "q_ref") + np.array([0.02, -0.03, 0.02, 0.03, -0.02, 0.02, 0.03])
    rows = run(path, unzipdir, {**QUIET, "saturate": True, **array_start("q_ref", q_ref)}, 3000, Q + QD + THETA)
    q, qd, theta = (rows[-1, k * NJ:(k + 1) * NJ] for k in range(3))
    assert np.abs(qd).max() < 1e-9
    assert np.abs(theta - q).max() > 1e-3  # deflected springs
    np.testing.assert_allclose(q, q_ref, rtol=0, atol=1e-9)


class MEPoint:
    """The FMU's Model Exchange derivatives as a function of its continuous states (FMPy, raw)."""

    def __init__(self, path, unzipdir, start: dict):
        self.md = read_model_description(str(path))
        vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU2Model(guid=self.md.guid, unzipDirectory=unzipdir,
                             modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName="me")
        self.fmu.instantiate()
        types = {v.name: v.type for v in self.md.modelVariables}
        for name, value in start.items():
            if types[name] == "Real":
                self.fmu.setReal([vr[name]], [float(value)])
            elif types[name] == "Integer":
                self.fmu.setInteger([vr[name]], [int(value)])
            else:
                self.fmu.setBoolean([vr[name]], [bool(value)])
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        info = self.fmu.newDiscreteStates()
        while info[0]:  # newDiscreteStatesNeeded
            info = self.fmu.newDiscreteStates()
        self.fmu.enterContinuousTimeMode()
        self.nx = len(self.md.derivatives)
        self.order = [d.variable.derivative.name for d in self.md.derivatives]  # x[k] is this state

    def derivatives(self, x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=float)
        dx = np.zeros(self.nx)
        ptr = ctypes.POINTER(ctypes.c_double)
        self.fmu.setContinuousStates(x.ctypes.data_as(ptr), self.nx)
        self.fmu.getDerivatives(dx.ctypes.data_as(ptr), self.nx)
        return dx

    def index(self, base: str) -> list[int]:
        return [self.order.index(n) for n in names(base)]

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


def _link_jacobian(me: MEPoint, x0: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """d(qd, qdd)/d(q, qd) at x0 by central differences, theta and thetad held (the motors locked)."""
    link = me.index("q") + me.index("qd")
    rows = np.array(link)
    J = np.zeros((2 * NJ, 2 * NJ))
    for c, k in enumerate(link):
        xp, xm = x0.copy(), x0.copy()
        xp[k] += eps
        xm[k] -= eps
        J[:, c] = (me.derivatives(xp)[rows] - me.derivatives(xm)[rows]) / (2 * eps)
    return J


@pytest.mark.parametrize("case", ["undamped-no-gravity", "damped-with-gravity"])
def test_locked_motor_modes_match_pinocchio(path, unzipdir, defaults, case):
    """The links' modes with the motors held, from the FMU's ME derivatives (central differences in q
    and qd at a rest point, theta and thetad fixed), against Pinocchio's M(q) and K_J: the frequencies of
    K_J v = w^2 M v without damping and gravity, the eigenvalues of the damped system with gravity's
    stiffness dg/dq otherwise. Plant links: the nominal table's (not the default set), so the FMU's
    run-time link set is what is checked."""
    q0 = np.array([0.3, 0.7, -0.4, -1.2, 0.5, 0.8, -0.2])
    start = {**QUIET, **oracle.table_values(), **array_start("q0", q0), **array_start("q_ref", q0)}
    if case == "undamped-no-gravity":
        start.update({**array_start("gravity", [0.0, 0.0, 0.0]), **array_start("joint_damping", [0.0] * NJ)})
    values = _plant_values(defaults, start)
    model = oracle.plant_model(values, oracle.vector(values, "gravity", 3))
    stiffness, damping = oracle.vector(values, "joint_stiffness"), oracle.vector(values, "joint_damping")
    me = MEPoint(path, unzipdir, start)
    try:
        x0 = np.zeros(me.nx)
        x0[me.index("q")] = q0
        x0[me.index("theta")] = q0 + oracle.static_deflection(model, q0, stiffness)  # links at rest
        assert np.abs(me.derivatives(x0)[me.index("qd")]).max() < 1e-9  # a rest point indeed
        eig = np.linalg.eigvals(_link_jacobian(me, x0))
    finally:
        me.close()
    if case == "undamped-no-gravity":
        assert np.abs(eig.real).max() < 1e-6 * np.abs(eig).max()
        measured = np.sort(np.abs(eig.imag[eig.imag > 0])) / (2 * np.pi)
        expected = oracle.locked_motor_frequencies(model, q0, stiffness)
        np.testing.assert_allclose(measured, expected, rtol=1e-6)
    else:
        expected = oracle.locked_motor_eigenvalues(model, q0, stiffness, damping)
        key = lambda z: (round(z.imag, 3), z.real)  # noqa: E731
        np.testing.assert_allclose(sorted(eig, key=key), sorted(expected, key=key), rtol=1e-6,
                                   atol=1e-6 * np.abs(expected).max())


# ----------------------------------------------------------------------------- the rigid limit

RIGID_STEP = {1: 0.05, 2: 0.04, 4: -0.05}  # rad: command steps of the rigid-limit comparison
RIGID_K = [2000.0, 2000.0, 1000.0, 1000.0, 100.0, 100.0, 20.0]  # N m/rad, both arms' commanded stiffness
RIGID = {"zeta": 0.3, "rate": 1e5, "rotor_min": 2e-4}  # 1, Hz, kg m^2: the elastic arm's drives


def _controller_damping(model, q, rotor) -> np.ndarray:
    """The elastic joint controller's damping D_c = 2 d_j sqrt(k_c (M_jj(q) + B_theta)) (N m s/rad)."""
    d_j = float(lwr4plus.ELASTIC.drives[0].commanded_damping)
    return 2.0 * d_j * np.sqrt(np.array(RIGID_K) * (np.diag(oracle.mass_matrix(model, q)) + rotor))


def _rigid_start(stiffness_scale: float, p: dict):
    """Start values of the ideal and the elastic arm for the rigid-limit comparison (see below)."""
    q0 = np.array(lwr4plus.LWR4PLUS.q_start)
    controller = oracle.plant_model(lwr4plus.fmu_link_parameters(lwr4plus.ELASTIC))
    # the lightest rotors the sampled controller's damping tolerates (D_c / (B rate) = 0.4)
    rotor = np.maximum(2.5 * _controller_damping(controller, q0, 0.0) / p["rate"], p["rotor_min"])
    common = {**array_start("gravity", [0.0, 0.0, 0.0]), **array_start("q0", q0), **array_start("q_ref", q0),
              **array_start("K", RIGID_K)}
    ideal = {**common, "friction_scale": 0.0}
    k_joint = stiffness_scale * lwr4plus.ELASTIC.column("joint_stiffness")
    elastic = {**common, **QUIET, **oracle.table_values(), "torque_loop_scale": 1.0, "friction_scale": 0.0,
               **array_start("rotor_inertia", rotor), **array_start("joint_stiffness", k_joint),
               **array_start("damping_ratio", [lwr4plus.ELASTIC.drives[0].commanded_damping] * NJ),
               **array_start("joint_damping", 2 * p["zeta"] * np.sqrt(k_joint * rotor)), "control_rate": p["rate"],
               "h_internal": min(1e-5, 0.25 / np.sqrt(k_joint / rotor).max())}
    return ideal, elastic, controller, rotor


def _rigid_runs(ideal_fmu: tuple, elastic_fmu: tuple, stiffness_scale: float, n: int = 300, **over):
    """The ideal arm and the elastic arm with joint stiffness K_J = scale * default, same command.

    Alike on purpose: the nominal links on both (the elastic arm's run-time link set), no gravity (the
    joint controller's gravity model is the compiled Gaz16 set, the ideal servo's the plant's), no
    friction, no latency, no noise, same stiffness k_c = K, qd_ref = 0 (the KUKA law has no velocity
    command), and the ideal servo's damping D set before every 1 ms step to the elastic controller's
    D_c at the ideal arm's q (M_jj of the joint controller's model). The elastic arm's rotors are the
    lightest its sampled damping allows at 100 kHz (the fastest control rate), the torque loop scale 1,
    the joint damping D_J = 2 zeta sqrt(K_J B) damps each motor against its spring, and RK4 takes 1/4
    of the fastest motor mode's period / 2 pi.
    """
    p = {**RIGID, **over}
    ideal, elastic, controller, rotor = _rigid_start(stiffness_scale, p)
    q_ref = oracle.vector(ideal, "q_ref")
    for j, dq in RIGID_STEP.items():
        q_ref[j - 1] += dq
    outputs = Q + names("p_tip", 3)
    rows = []
    s = Slave(*ideal_fmu)
    try:
        s.init({**ideal, **array_start("D", _controller_damping(controller, oracle.vector(ideal, "q0"), rotor))})
        rows.append(s.real(outputs))
        s.set(array_start("q_ref", q_ref))
        for k in range(n):
            s.set(array_start("D", _controller_damping(controller, rows[-1][:NJ], rotor)))
            s.fmu.doStep(k * H, H)
            rows.append(s.real(outputs))
    finally:
        s.close()
    command = lambda k: array_start("q_ref", q_ref) if k == 0 else {}  # noqa: E731
    return np.array(rows), run(*elastic_fmu, elastic, n, outputs, command)


def _differences(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
    """Largest |ideal - elastic| per joint relative to the largest joint motion, and of the tip (m)."""
    motion = np.abs(a[:, :NJ] - a[0, :NJ]).max()
    return np.abs(a[:, :NJ] - b[:, :NJ]).max(axis=0) / motion, float(np.abs(a[:, NJ:] - b[:, NJ:]).max())


def test_converges_to_the_ideal_arm_as_joint_stiffness_grows(path, unzipdir, tmp_path):
    """As K_J grows (x 1, 10, 100, 1000 the default) the elastic arm's joint and tip trajectories approach
    the ideal arm's over a 0.3 s step response of joints 1, 2 and 4: the largest difference falls
    monotonically, first as 1 / K_J (measured, relative to the 0.05 rad motion: 4.9e-2, 4.7e-3, 6e-4,
    3e-4 on the commanded joints; tip 2.6 mm, 0.28 mm, 47 um, 29 um).

    What remains at the stiffest springs is what the two models still differ in by design: the rotor
    inertia, which the sampled joint controller needs (its damping acts on the motor; on the wrist the
    2e-4 kg m^2 floor equals joint 7's link inertia, hence joint 7's 0.3 %: halving the wrist rotors
    lowers the wrist's remainder), the 100 kHz sampling of the controller and the 1 ms update of the
    ideal servo's configuration-dependent damping.
    """
    ideal_path = fmu_path("LWR4plus")
    ideal = (ideal_path, extract(str(ideal_path), unzipdir=str(tmp_path / "ideal")))
    joints, tips = [], []
    for scale in (1.0, 10.0, 100.0, 1000.0):
        joint, tip = _differences(*_rigid_runs(ideal, (path, unzipdir), scale))
        joints.append(joint)
        tips.append(tip)
    joints = np.array(joints)
    commanded = joints[:, [0, 1, 3]].max(axis=1)
    worst = joints.max(axis=1)
    assert np.all(np.diff(worst) < 0) and np.all(np.diff(tips) < 0), (worst, tips)
    assert np.all(np.diff(commanded) < 0), commanded
    assert commanded[0] / commanded[1] > 5 and tips[0] / tips[1] > 5, (commanded, tips)  # about 1 / K_J
    assert commanded[-1] < 1e-3 and tips[-1] < 5e-5, (commanded, tips)
    wrist, _ = _differences(*_rigid_runs(ideal, (path, unzipdir), 100.0, rotor_min=1e-4))
    assert wrist[4:].max() < 0.8 * joints[2, 4:].max(), (wrist, joints[2])  # the rotors are the remainder


# ----------------------------------------------------------------------------- energy


def test_free_motion_conserves_energy(path, unzipdir, defaults):
    """Controller off (tau_m = 0), no friction, D_J = 0, end stops off: links, motors and springs
    exchange energy without loss. Links from Pinocchio on the plant's set, motors 1/2 thetad^T B thetad,
    springs 1/2 (theta - q)^T K_J (theta - q). The arm hangs from a ceiling mount (gravity +z), a bounded
    motion started away from the hanging pose with joint rates, for 10 s."""
    q0 = [0.2, 0.4, -0.3, -0.5, 0.3, 0.4, 0.1]
    qd0 = [0.3, -0.2, 0.5, 0.1, -0.6, 0.4, 1.0]
    # saturate: no safety stop (a falling arm passes its speed limits); with the controller off the
    # command's rate limiter does nothing
    start = {**QUIET, "servo_on": False, "saturate": True, "endstop_scale": 0.0,
             **array_start("gravity", [0.0, 0.0, 9.81]),
             **array_start("friction_coulomb", [0.0] * NJ), **array_start("friction_viscous", [0.0] * NJ),
             **array_start("joint_damping", [0.0] * NJ), **array_start("q0", q0), **array_start("qd0", qd0)}
    every = 10  # record every 10 ms
    s = Slave(path, unzipdir)
    rows = []
    try:
        s.init(start)
        rows.append(s.real(Q + QD + THETA + THETAD))
        for k in range(10_000):
            s.fmu.doStep(k * H, H)
            if (k + 1) % every == 0:
                rows.append(s.real(Q + QD + THETA + THETAD))
    finally:
        s.close()
    rows = np.array(rows)
    q, qd, theta, thetad = (rows[:, k * NJ:(k + 1) * NJ] for k in range(4))
    values = _plant_values(defaults, start)
    model = oracle.plant_model(values, oracle.vector(values, "gravity", 3))
    stiffness, rotor = oracle.vector(values, "joint_stiffness"), oracle.vector(values, "rotor_inertia")
    total = oracle.total_energy(model, q, qd, theta, thetad, rotor, stiffness)
    kinetic = total - oracle.total_energy(model, q, 0 * qd, theta, 0 * thetad, rotor, stiffness)
    spring = 0.5 * np.sum(stiffness * (theta - q) ** 2, axis=1)
    np.testing.assert_allclose(q[0], q0, atol=0)
    assert kinetic.max() > 1.0 and np.ptp(kinetic) > 0.5  # a real motion: joules exchanged
    assert spring.max() > 1e-4  # the springs take part
    drift = np.abs(total - total[0]).max() / kinetic.max()
    print(f"energy drift {drift:.3g} of the largest kinetic energy {kinetic.max():.3g} J; "
          f"largest spring energy {spring.max():.3g} J")
    assert drift < 1e-6, drift


# ----------------------------------------------------------------------------- sensors


def _step_command(k0: int, joint: int, value: float):
    """Commands: q_ref[joint] = value from FRI sample k0 on (nothing before)."""
    return lambda k: {f"q_ref[{joint}]": value} if k == k0 else {}


def test_quantisation_step_is_exact(path, unzipdir, defaults):
    """Noise on with zero noise amplitudes: the measured link positions and joint torques are integer
    multiples of their quanta (bit for bit), within half a quantum of the true values, and not finer
    (the error reaches most of the half quantum). Coarse quanta so the steps are visible."""
    dq, dt = 1e-4, 0.05  # rad, N m
    start = {**QUIET, "noise_on": True, "position_noise": 0.0, **array_start("torque_noise", [0.0] * NJ),
             "position_quantum": dq, "torque_quantum": dt}
    q_ref = defaults["q_ref[2]"] + 0.05
    rows = run(path, unzipdir, start, 300, Q + Q_MSR + TAU_J + TAU_MSR, _step_command(0, 2, q_ref))
    q, q_msr, tau_j, tau_msr = (rows[:, k * NJ:(k + 1) * NJ] for k in range(4))
    for measured, true, quantum in ((q_msr, q, dq), (tau_msr, tau_j, dt)):
        assert np.array_equal(np.rint(measured / quantum) * quantum, measured)
        err = np.abs(measured - true)
        assert err.max() <= 0.5 * quantum * (1 + 1e-9)
        assert err.max() > 0.4 * quantum  # quantised, not passed through
    assert np.unique(q_msr[:, 1]).size > 50  # joint 2 moved through many steps
    # the default sensors (noise, then quantisation): still whole quanta
    rows = run(path, unzipdir, {}, 100, Q_MSR + TAU_MSR)
    for measured, quantum in ((rows[:, :NJ], defaults["position_quantum"]), (rows[:, NJ:], defaults["torque_quantum"])):
        assert quantum > 0 and np.array_equal(np.rint(measured / quantum) * quantum, measured)


def _noise_run(path, unzipdir, seed: int, n: int, extra=None) -> dict:
    """n FRI samples of the arm held still, noise on, no quantisation, no measurement latency."""
    start = {**QUIET, "noise_on": True, "seed": seed, "position_quantum": 0.0, "torque_quantum": 0.0,
             **(extra or {})}
    rows = run(path, unzipdir, start, n, Q + Q_MSR + TAU_J + TAU_MSR)
    q, q_msr, tau_j, tau_msr = (rows[1:, k * NJ:(k + 1) * NJ] for k in range(4))
    return {"position": q_msr - q, "torque": tau_msr - tau_j, "q_msr": q_msr, "tau_msr": tau_msr}


def _assert_white_noise(e: np.ndarray, sigma: np.ndarray, label: str):
    """Sample mean and std of each column within 5 standard deviations of their estimators.

    For n independent samples of std sigma: sd(mean) = sigma / sqrt(n); by the delta method
    sd(s) = sigma sqrt((kappa - 1) / (4 n)) with kappa the kurtosis (3 for a Gaussian, where this is
    sigma / sqrt(2 n)), estimated from the samples, so the bound holds whatever the distribution.
    Also white: the lag-1 autocorrelation within 5 / sqrt(n) of 0.
    """
    n = e.shape[0]
    mean, std = e.mean(axis=0), e.std(axis=0, ddof=1)
    kurt = ((e - mean) ** 4).mean(axis=0) / std**4
    assert np.all(np.abs(mean) < 5 * sigma / math.sqrt(n)), (label, mean, sigma)
    assert np.all(np.abs(std - sigma) < 5 * sigma * np.sqrt((kurt - 1) / (4 * n))), (label, std, sigma)
    lag1 = np.sum((e[1:] - mean) * (e[:-1] - mean), axis=0) / ((n - 1) * std**2)
    assert np.all(np.abs(lag1) < 5 / math.sqrt(n)), (label, lag1)


def test_noise_mean_and_std_within_their_statistical_bounds(path, unzipdir, defaults):
    """15000 FRI samples of all 7 joints (105000 position and 105000 torque samples): per joint and
    pooled, mean and standard deviation of measured - true within 5 sigma of their estimators."""
    run_ = _noise_run(path, unzipdir, seed=11, n=15_000)
    sigma_q = np.full(NJ, defaults["position_noise"])
    sigma_t = oracle.vector(defaults, "torque_noise")
    assert sigma_q.min() > 0 and sigma_t.min() > 0
    _assert_white_noise(run_["position"], sigma_q, "position")
    _assert_white_noise(run_["torque"], sigma_t, "torque")
    _assert_white_noise(run_["position"].reshape(-1, 1), sigma_q[:1], "position, pooled")
    _assert_white_noise((run_["torque"] / sigma_t).reshape(-1, 1), np.ones(1), "torque / sigma, pooled")
    corr = np.corrcoef(run_["position"].T)[np.triu_indices(NJ, 1)]
    assert np.abs(corr).max() < 5 / math.sqrt(run_["position"].shape[0])  # joints independent


def test_same_seed_same_run_other_seed_other_noise(path, unzipdir):
    a = _noise_run(path, unzipdir, seed=5, n=2000)
    b = _noise_run(path, unzipdir, seed=5, n=2000)
    c = _noise_run(path, unzipdir, seed=6, n=2000)
    for key in ("q_msr", "tau_msr"):
        assert np.array_equal(a[key], b[key])  # bit for bit
    for key in ("position", "torque"):
        assert np.mean(a[key] != c[key]) > 0.99
        r = np.corrcoef(a[key].ravel(), c[key].ravel())[0, 1]
        assert abs(r) < 5 / math.sqrt(a[key].size), r  # independent draws


def test_true_signals_do_not_see_the_sensor_noise(path, unzipdir, defaults):
    """The noise is on the FRI measurements only: with it on (two seeds) or off, the true link and motor
    states and the joint torque of a step response are the same bit for bit, the measured ones are not."""
    true, measured = Q + QD + THETA + THETAD + TAU_J, Q_MSR + TAU_MSR
    command = _step_command(0, 2, defaults["q_ref[2]"] + 0.02)
    runs = [run(path, unzipdir, {"noise_on": on, "seed": seed}, 200, true + measured, command)
            for on, seed in ((False, 1), (True, 1), (True, 2))]
    n = len(true)
    assert np.ptp(runs[0][:, 1]) > 0.01  # joint 2 moved
    for other in runs[1:]:
        assert np.array_equal(other[:, :n], runs[0][:, :n])
        assert np.mean(other[:, n:] != runs[0][:, n:]) > 0.9

def test_fmu_state_restores_the_noise_generator(path, unzipdir):
    """Rewinding to a saved (or serialised and restored) state reproduces the next steps bit for bit,
    the measured (noisy, delayed) signals included: the generator's state and the latency buffers are
    part of the FMU state."""
    outputs = Q + QD + THETA + Q_MSR + TAU_MSR + ["time"]
    s = Slave(path, unzipdir)
    try:
        s.init({"noise_on": True, "seed": 9, "command_latency": 2, "measurement_latency": 2, "q_ref[2]": 0.61})
        for k in range(100):
            s.fmu.doStep(k * H, H)
        state = s.fmu.getFMUstate()
        blob = s.fmu.serializeFMUstate(state)
        first = []
        for k in range(100, 150):
            s.set({"q_ref[4]": -1.4 + 1e-3 * (k - 100)})
            s.fmu.doStep(k * H, H)
            first.append(s.real(outputs))
        for restored in (state, s.fmu.deSerializeFMUstate(blob)):
            s.fmu.setFMUstate(restored)
            again = []
            for k in range(100, 150):
                s.set({"q_ref[4]": -1.4 + 1e-3 * (k - 100)})
                s.fmu.doStep(k * H, H)
                again.append(s.real(outputs))
            assert np.array_equal(np.array(again), np.array(first))
            s.fmu.freeFMUstate(restored)
        assert np.ptp(np.array(first)[:, 3 * NJ:4 * NJ]) > 0  # the noisy signals did change
    finally:
        s.close()

# ----------------------------------------------------------------------------- FRI latency


def _first_difference(a: np.ndarray, b: np.ndarray) -> int:
    """First row index where two runs' rows differ at all (bit level)."""
    rows = np.flatnonzero(np.any(a != b, axis=1))
    assert rows.size, "the runs never differ"
    return int(rows[0])


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_command_latency_is_n_fri_samples(path, unzipdir, defaults, latency):
    """A command given at FRI sample k0 first moves the arm in the step after sample k0 + N: against a
    run without it, the true states are identical bit for bit up to sample k0 + N and differ after."""
    k0 = 20
    start = {**QUIET, "command_latency": latency}
    outputs = Q + QD + THETA + THETAD
    still = run(path, unzipdir, start, 40, outputs)
    moved = run(path, unzipdir, start, 40, outputs, _step_command(k0, 2, defaults["q_ref[2]"] + 0.01))
    assert _first_difference(still, moved) == k0 + latency + 1


def _best_lag(measured: np.ndarray, true: np.ndarray, max_lag: int = 6) -> tuple[int, list[float]]:
    """Lag L (samples) minimising max |measured[k] - true[k - L]|, with the error at every lag."""
    errors = [np.abs(measured[max_lag:] - true[max_lag - lag:len(true) - lag]).max() for lag in range(max_lag + 1)]
    return int(np.argmin(errors)), errors


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_measurement_latency_is_n_fri_samples(path, unzipdir, defaults, latency):
    """Noise off: the measured link position and joint torque at sample k are the true ones of sample
    k - N exactly, and no other lag fits (the arm moves by far more than rounding in a sample)."""
    start = {**QUIET, "measurement_latency": latency}
    rows = run(path, unzipdir, start, 200, Q + Q_MSR + TAU_J + TAU_MSR,
               _step_command(0, 2, defaults["q_ref[2]"] + 0.05))
    q, q_msr, tau_j, tau_msr = (rows[:, k * NJ:(k + 1) * NJ] for k in range(4))
    for measured, true in ((q_msr, q), (tau_msr, tau_j)):
        lag, errors = _best_lag(measured, true)
        assert lag == latency, errors
        assert errors[lag] == 0.0, errors
        assert min(e for i, e in enumerate(errors) if i != lag) > 1e-7, errors
        np.testing.assert_array_equal(measured[:latency + 1], np.tile(true[0], (latency + 1, 1)))


# ----------------------------------------------------------------------------- velocity limits

STOP_MESSAGE = re.compile(r"safety stop: joint (\d) at ([-\d.e+]+) rad/s exceeds its limit ([\d.e+]+) rad/s "
                          r"\((\d+) deg/s\) at t = ([\d.e+-]+) s")


def _overspeed_start(defaults, saturate: bool) -> dict:
    """Joint 4 commanded 0.5 rad away at once at high stiffness: it would pass its 128 deg/s limit."""
    return {**QUIET, "saturate": saturate, "K[4]": 5000.0, "q_ref[4]": defaults["q_ref[4]"] + 0.5}


def test_velocity_stop_ends_the_run_with_its_message(path, unzipdir, defaults):
    """Over-speed stops the arm: the step ends with fmi2Discard and fmi2Terminated between the last
    joint-control tick within the limit and the first one beyond it (communication steps of one tick,
    so every tick's speed is seen), the log names joint, speed (the speed at the stop), limit and time
    (the FMU's time), and `safety_stop` holds the joint."""
    qd_max = lwr4plus.c_arrays()["LWR_QD_MAX"]
    h = 1.0 / defaults["control_rate"]
    s = Slave(path, unzipdir)
    speeds = [np.zeros(NJ)]
    try:
        s.init(_overspeed_start(defaults, saturate=False))
        with pytest.raises(FMICallException) as err:
            for k in range(3000):
                s.fmu.doStep(k * h, h)
                speeds.append(s.real(QD))
        assert err.value.status == 2  # fmi2Discard
        assert s.fmu.getBooleanStatus(3)  # fmi2Terminated
        t_stop = s.fmu.getRealStatus(2)  # fmi2LastSuccessfulTime
        stop_joint = s.fmu.getInteger([s.vr["safety_stop"]])[0]
        qd_at_stop = s.real(QD)
        time_out = s.real(["time"])[0]
    finally:
        s.close()
    found = [m for m in (STOP_MESSAGE.search(m) for _, m in s.messages) if m]
    assert len(found) == 1, s.messages
    joint, speed, limit, limit_deg, t_msg = found[0].groups()
    assert int(joint) == 4 == stop_joint
    assert float(limit) == pytest.approx(qd_max[3], rel=1e-6) and int(limit_deg) == 128
    assert abs(float(speed)) == pytest.approx(abs(qd_at_stop[3]), rel=1e-5) and abs(qd_at_stop[3]) >= qd_max[3]
    assert float(t_msg) == pytest.approx(t_stop, rel=1e-8) and time_out == t_stop
    k = len(speeds) - 1  # ticks completed within the limits
    assert np.all(np.abs(np.array(speeds)) <= qd_max), "a limit was passed earlier without a stop"
    assert k * h < t_stop <= (k + 1) * h * (1 + 1e-12)
    assert 0.005 < t_stop < 0.5


def test_saturate_clips_instead_of_stopping(path, unzipdir, defaults):
    """With `saturate` the same command runs to the end: no stop, the joint's progress is bounded by its
    limit times the time (the command's rate is clipped; the link lags it, measured 2.2 mrad), and it
    arrives at the command. The link's own speed may pass the limit while it catches up with the
    ramp (measured 1.07 times the limit): clipping the command does not clip the link."""
    qd_max = lwr4plus.c_arrays()["LWR_QD_MAX"][3]
    start = _overspeed_start(defaults, saturate=True)
    s = Slave(path, unzipdir)
    rows = []
    try:
        s.init(start)
        for k in range(1000):
            s.fmu.doStep(k * H, H)
            rows.append(s.real(["q[4]", "qd[4]"]))
        assert s.fmu.getInteger([s.vr["safety_stop"]])[0] == 0
        assert not [m for st, m in s.messages if "safety stop" in m]
    finally:
        s.close()
    q4, qd4 = np.array(rows).T
    t = H * np.arange(1, q4.size + 1)
    travel = np.abs(q4 - defaults["q0[4]"])
    assert np.all(travel <= qd_max * t + 1e-9), (travel - qd_max * t).max()
    assert np.abs(qd4).max() <= 1.1 * qd_max, np.abs(qd4).max() / qd_max
    assert abs(q4[-1] - start["q_ref[4]"]) < 1e-3


# ----------------------------------------------------------------------------- refused commands


def _case_stiffness_above(s):
    s.set({"K[3]": 6000.0})
    s.init()


def _case_stiffness_below(s):
    s.set({"K[1]": 0.005})
    s.init()


def _case_damping_above(s):
    s.set({"damping_ratio[5]": 1.2})
    s.init()


def _case_damping_below(s):
    s.set({"damping_ratio[2]": 0.05})
    s.init()


def _case_stiffness_after_init(s):
    s.init()
    s.fmu.doStep(0.0, H)
    s.set({"K[6]": 7500.0})


def _case_damping_after_init(s):
    s.init()
    s.fmu.doStep(0.0, H)
    s.set({"damping_ratio[7]": 0.0})


RANGE_CASES = {
    "stiffness-above": (_case_stiffness_above, ["K[3]", "6000"]),
    "stiffness-below": (_case_stiffness_below, ["K[1]", "0.005"]),
    "damping-above": (_case_damping_above, ["damping_ratio[5]", "1.2"]),
    "damping-below": (_case_damping_below, ["damping_ratio[2]", "0.05"]),
    "stiffness-after-init": (_case_stiffness_after_init, ["K[6]", "7500"]),
    "damping-after-init": (_case_damping_after_init, ["damping_ratio[7]", "0"]),
}


def run_range_case(name: str, path: str) -> dict:
    """Run one refused-command case in this process; report the failed call and the error log."""
    func, _ = RANGE_CASES[name]
    s = Slave(path)
    raised = ""
    try:
        func(s)
    except FMICallException as exc:
        raised = f"{exc.function}:{exc.status}"
    messages = [m for st, m in s.messages if st == 3]  # fmi2Error
    s.close()
    return {"raised": raised, "messages": messages}


@pytest.mark.parametrize("case", list(RANGE_CASES), ids=list(RANGE_CASES))
def test_commanded_stiffness_and_damping_outside_their_ranges_are_refused(case, path):
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), case, str(path)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, f"host process died or failed: {proc.returncode}\n{proc.stderr[-2000:]}"
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["raised"].endswith(":3"), result  # fmi2Error
    text = " | ".join(result["messages"])
    for word in RANGE_CASES[case][1]:
        assert word in text, (word, text)


def test_accepted_range_bounds_are_the_interface_ones(path, unzipdir):
    """The bounds themselves (0.01 and 5000 N m/rad, 0.1 and 1.0) are accepted, before and after
    initialisation; the first values beyond them are not."""
    lo_k, hi_k = lwr4plus.ELASTIC.stiffness_range
    lo_d, hi_d = lwr4plus.ELASTIC.damping_range
    assert (lo_k, hi_k, lo_d, hi_d) == (0.01, 5000.0, 0.1, 1.0)
    s = Slave(path, unzipdir)
    try:
        s.init({"K[1]": lo_k, "K[2]": hi_k, "damping_ratio[3]": lo_d, "damping_ratio[4]": hi_d})
        s.fmu.doStep(0.0, H)
        s.set({"K[5]": lo_k, "K[6]": hi_k, "damping_ratio[1]": lo_d, "damping_ratio[2]": hi_d})
        s.fmu.doStep(H, H)
        for name, value in (("K[3]", math.nextafter(hi_k, math.inf)), ("damping_ratio[5]", math.nextafter(lo_d, 0))):
            with pytest.raises(FMICallException):
                s.set({name: value})
    finally:
        s.close()

if __name__ == "__main__":  # refused-command cases, one per process
    print(json.dumps(run_range_case(sys.argv[1], sys.argv[2])))


# ----------------------------------------------------------------------------- the Co-Simulation integrator

FINE = {"integrator": 0, "h_internal": 1.0 / 150000.0}  # classical RK4 at 1/10 of the step it needs (1/15000 s)


def test_exponential_rk4_matches_the_fine_reference_at_low_speed(path, unzipdir, defaults):
    """Creep at low speed, the stiff regime of the smoothed Coulomb friction: servo off, no gravity, a
    0.5 N push at the tip, so every motor creeps with |thetad| well below v_s (the friction's slope
    f_c / v_s then sets a 1/(10-40 us) rate). The default step (exponential RK4, 1/6000 s) agrees with
    classical RK4 at 1/150000 s to 1e-7 rad (the aim the docs state; measured 3.5e-9 rad, and 3.2e-8 at
    1/3000 s), the creep rate to 1e-6 relative (measured 1.5e-7; 1.5e-6 at 1/3000 s), and the
    creep is the quasi-steady one of the closed form, the friction carrying the joint torque:
    f_c tanh(thetad / v_s) + f_v thetad = -tau_J (B thetadd is small against it)."""
    assert defaults["integrator"] == 1 and defaults["h_internal"] == pytest.approx(1.0 / 6000.0)
    start = {**QUIET, "servo_on": False, **array_start("gravity", [0.0, 0.0, 0.0])}
    push = {**array_start("f_tip", [0.3, 0.0, -0.4])}
    outputs = Q + THETA + THETAD + TAU_J
    default = run(path, unzipdir, start, 300, outputs, commands=lambda k: push)
    fine = run(path, unzipdir, {**start, **FINE}, 300, outputs, commands=lambda k: push)
    assert np.abs(default[:, :14] - fine[:, :14]).max() < 1e-7
    thetad, tau_j = default[-1, 14:21], default[-1, 21:]
    vs = defaults["friction_smoothing"]
    assert 1e-5 < np.abs(thetad).max() < 0.3 * vs  # it creeps, inside the smoothing band
    f_c = oracle.vector(defaults, "friction_coulomb")
    f_v = oracle.vector(defaults, "friction_viscous")
    friction = f_c * np.tanh(thetad / vs) + f_v * thetad
    assert np.abs(friction + tau_j).max() < 1e-3 * np.abs(tau_j).max()
    assert np.abs(thetad - fine[-1, 14:21]).max() < 1e-6 * np.abs(thetad).max()


def _init_messages(path, unzipdir, start: dict) -> list[str]:
    s = Slave(path, unzipdir)
    try:
        s.init(start)
    finally:
        s.close()
    return [m for _, m in s.messages]


def test_step_warning_follows_the_integrator(path, unzipdir):
    """The initialisation warns when the internal step is beyond the scheme's stability limit: not at
    the defaults; classical RK4 at the default 1/6000 s is beyond its friction limit (2.785 / 30335 s, joint
    7's, the stiffest at the defaults); the exponential RK4 has no friction limit (none even with
    friction_scale 10),
    only the wrist's link-side mode's, and reaches it only when the ticks are slower than h_internal."""
    assert not any("stability limit" in m for m in _init_messages(path, unzipdir, {}))
    assert not any("stability limit" in m for m in _init_messages(path, unzipdir, {"friction_scale": 10.0}))
    rk4 = _init_messages(path, unzipdir, {"integrator": 0})
    assert any("RK4 stability limit" in m and "joint 7's motor friction" in m for m in rk4), rk4
    slow = {"control_rate": 1000.0, "h_internal": 1.0 / 2000.0}
    link = _init_messages(path, unzipdir, slow)
    assert any("link-side mode of joint 7" in m for m in link), link
    assert not any("stability limit" in m for m in _init_messages(path, unzipdir, {**slow, "h_internal": 1 / 2500}))
