"""Servo feedforward: the pose rates against finite differences, the torque against the LWR4plus FMU's own
dynamics (its Model Exchange derivatives), and the effect in a closed loop."""

import numpy as np
import pytest

from rcm_cosim.app import closedloop
from rcm_cosim.laws import feedforward as ff
from rcm_cosim.model import geometry, robot as robot_mod
from rcm_cosim import scenario
from rcm_cosim.cosim.me import MEModel
from rcm_cosim.plants.build import ensure_fmus
from rcm_cosim.model.lwr4plus import LWR4PLUS

P_RCM = np.array([0.5, 0.0, 0.2])


def _pose(p_tip, p_rcm, l):
    u = geometry.desired_axis(p_tip, p_rcm)
    return geometry.wrist_position(p_tip, u, l), u


@pytest.mark.parametrize("v_tip,v_rcm", [
    ((0.02, -0.01, 0.005), (0.0, 0.0, 0.0)),
    ((0.0, 0.03, 0.0), (0.004, -0.002, 0.003)),
    ((0.0, 0.0, 0.0), (0.0, 0.01, 0.0)),
], ids=["tip-moves", "both-move", "trocar-moves"])
def test_tool_rates_match_finite_differences(v_tip, v_rcm):
    p_tip, l, h = np.array([0.44, 0.01, 0.06]), 0.35, 1e-6
    v_tip, v_rcm = np.array(v_tip), np.array(v_rcm)
    v_w, omega = ff.tool_rates(p_tip, v_tip, P_RCM, v_rcm, l)
    (w1, u1), (w0, u0) = (_pose(p_tip + s * h * v_tip, P_RCM + s * h * v_rcm, l) for s in (1, -1))
    u = geometry.desired_axis(p_tip, P_RCM)
    np.testing.assert_allclose(v_w, (w1 - w0) / (2 * h), atol=1e-9)
    np.testing.assert_allclose(np.cross(omega, u), (u1 - u0) / (2 * h), atol=1e-9)  # du = omega x u
    assert abs(omega @ u) < 1e-12  # no spin about the axis


def test_tool_rates_refuse_tip_on_rcm_point():
    with pytest.raises(ValueError, match="coincides"):
        ff.tool_rates(P_RCM, np.zeros(3), P_RCM, np.zeros(3), 0.35)


def test_joint_motion_is_the_forward_difference_along_the_motion():
    # a velocity field that depends on the configuration and the sample: the difference is taken at
    # q + dt qd, one sample later
    A = np.diag(np.arange(1.0, 8.0))

    def qd_at(q, j):
        return A @ q + j * np.ones(7)

    q, dt = np.linspace(-0.3, 0.3, 7), 1e-3
    qd, qdd = ff.joint_motion(qd_at, q, dt)
    np.testing.assert_allclose(qd, A @ q)
    np.testing.assert_allclose(qdd, (A @ (q + dt * A @ q) + 1.0 - A @ q) / dt)


@pytest.mark.parametrize("seed", [0, 1, 2], ids=["state-0", "state-1", "state-2"])
def test_offset_gives_the_motions_acceleration_in_the_fmu(seed):
    # independent oracle: the FMU's C dynamics. With q_ref = q + offset and qd_ref = qd, its servo torque
    # must produce exactly the acceleration the offset was computed for.
    rng = np.random.default_rng(seed)
    robot = robot_mod.load(LWR4PLUS.tool_length)
    data = robot.new_data()
    q = np.array(LWR4PLUS.q_start) + rng.uniform(-0.3, 0.3, 7)
    qd, qdd = rng.uniform(-0.3, 0.3, 7), rng.uniform(-1.0, 1.0, 7)
    servo = ff.servo_model()
    offset = ff.reference_offset(robot, data, q, qd, qdd, servo)
    start = {}
    for i in range(7):
        start.update({f"q0[{i + 1}]": q[i], f"qd0[{i + 1}]": qd[i], f"q_ref[{i + 1}]": q[i] + offset[i],
                      f"qd_ref[{i + 1}]": qd[i]})
    with MEModel(ensure_fmus()["LWR4plus"], name="lwr") as model:
        model.initialize(start)
        got = model.get([f"der(qd[{i}])" for i in range(1, 8)])
    np.testing.assert_allclose(list(got.values()), qdd, rtol=1e-9, atol=1e-9)


def test_servo_model_takes_the_scenario_servo():
    base = ff.servo_model()
    np.testing.assert_array_equal(base.K, LWR4PLUS.column("servo_k"))
    K = base.K.copy()
    K[1] = 1234.0
    changed = ff.servo_model(K=K, friction_scale=2.0)
    assert changed.K[1] == 1234.0 and changed.K[0] == base.K[0]
    np.testing.assert_allclose(changed.viscous, 2.0 * base.viscous)
    K[2] = 0.0
    with pytest.raises(ValueError, match="K must be > 0"):
        ff.servo_model(K=K)


@pytest.mark.parametrize("kind", ["mpc", "decoupled"])
def test_feedforward_removes_most_of_the_servo_lag(kind):
    s = scenario.replace(scenario.load("experiment-one-sine"), **{"run.stop_time": 3.0, "controller.kind": kind,
                                                                   "plant.profile": "ideal"})  # the servo it models
    on = closedloop.simulate(scenario.replace(s, **{"controller.servo_feedforward": True}), progress=False)
    off = closedloop.simulate(scenario.replace(s, **{"controller.servo_feedforward": False}), progress=False)
    assert on.metrics.rmse_traj_mm < off.metrics.rmse_traj_mm / 5
    assert on.metrics.rmse_rcm_mm < off.metrics.rmse_rcm_mm / 5
