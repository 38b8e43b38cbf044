"""The compiled controller core's parts against their numpy counterparts (rcm_cosim.model, rcm_cosim.laws), on
random inputs, and its errors. The whole sample against the numpy block is in test_blocks_mpc_fuzzy.py."""

import ctypes
import dataclasses

import numpy as np
import pytest

from rcm_cosim import scenario
from rcm_cosim.app import closedloop
from rcm_cosim.blocks.mpc_fuzzy import make_fuzzy_params
from rcm_cosim.laws import feedforward as ff, fuzzy, mpc
from rcm_cosim.model import geometry, ik, trajectory
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.native import controller as native
from rcm_cosim.native.controller import ptr

TOL = 1e-12


@pytest.fixture(scope="module")
def setup():
    s = scenario.load("experiment-two-sine")
    robot = robot_mod.load(s.tool_length)
    ref = closedloop.reference_of(s)
    params = mpc.MPCParams(dt=s.controller.dt, **s.controller.mpc_law())
    gains = mpc.gains(params)
    fp = make_fuzzy_params(ref, s.controller.dt, s.controller.fuzzy)
    servo = ff.servo_model(friction_scale=1.0)
    ik_params = closedloop._ik_params(s)
    q0 = closedloop.start_configuration(s, robot)
    c = native.make_params(robot, ref, gains, fp, ik_params, q0, servo=servo)
    return dict(s=s, robot=robot, data=robot.new_data(), ref=ref, gains=gains, fp=fp, servo=servo, ik=ik_params,
                q0=q0, model=native.Model(c), lib=native.library())


def msg():
    return ctypes.create_string_buffer(native.MSG)


def near_q(setup, rng, spread=0.15):
    """A configuration near the start one (the controller's working region), rad."""
    return setup["q0"] + rng.uniform(-spread, spread, 7)


@pytest.mark.parametrize("kind", trajectory.KINDS)
def test_path_matches_trajectory(setup, kind):
    traj = dataclasses.replace(setup["ref"].trajectory, kind=kind)
    ref = dataclasses.replace(setup["ref"], trajectory=traj)
    model = native.Model(native.make_params(setup["robot"], ref, setup["gains"]))
    p, v = np.empty(3), np.empty(3)
    for t in np.random.default_rng(1).uniform(-1.0, traj.end_time + 1.0, 200):
        setup["lib"].ctrl_path(model.ptr, t, ptr(p), ptr(v))
        p_np, v_np = trajectory.path(traj, t)
        assert np.abs(p - p_np).max() < TOL and np.abs(v - v_np).max() < TOL


def random_tool(rng, p_rcm):
    """A tip below the RCM point and the unit axis through it, perturbed (m, -)."""
    tip = p_rcm + np.array([-0.05, 0.0, -0.12]) + rng.uniform(-0.03, 0.03, 3)
    u = geometry.desired_axis(tip, p_rcm) + rng.uniform(-0.05, 0.05, 3)
    return tip, u / np.linalg.norm(u)


def test_geometry_matches_numpy(setup):
    lib, rng, p_rcm = setup["lib"], np.random.default_rng(2), setup["ref"].rcm()
    X, dX, p, u, out = np.empty(6), np.empty(6), np.empty(3), np.empty(3), np.empty(12)
    for _ in range(100):
        tip, axis = random_tool(rng, p_rcm)
        v_tip, v_rcm = rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.01, 0.01, 3)
        assert lib.ctrl_plane_states(ptr(tip), ptr(axis), geometry.UX_MIN, ptr(X), msg()) == 0
        assert np.abs(X - np.concatenate(geometry.plane_states(tip, axis))).max() < TOL
        assert lib.ctrl_desired_plane_states(ptr(tip), ptr(p_rcm), geometry.UX_MIN, ptr(X), msg()) == 0
        assert np.abs(X - np.concatenate(geometry.desired_plane_states(tip, p_rcm))).max() < TOL
        assert lib.ctrl_desired_plane_rates(ptr(tip), ptr(v_tip), ptr(p_rcm), ptr(v_rcm), geometry.UX_MIN,
                                            ptr(dX), msg()) == 0
        assert np.abs(dX - np.concatenate(geometry.desired_plane_rates(tip, v_tip, p_rcm, v_rcm))).max() < TOL
        assert lib.ctrl_from_plane_states(ptr(X), geometry.UX_MIN, ptr(p), ptr(u), msg()) == 0
        p_np, u_np = geometry.from_plane_states(X[:3], X[3:])
        assert np.abs(p - p_np).max() < TOL and np.abs(u - u_np).max() < TOL
        V = rng.uniform(-0.1, 0.1, 6)
        assert lib.ctrl_velocity_map(ptr(X), ptr(V), 0.3, ptr(out), msg()) == 0
        assert np.abs(out - np.concatenate(geometry.velocity_map(X[:3], X[3:], V[:3], V[3:], 0.3))).max() < TOL


def test_projection_error_is_named(setup):
    lib, X, m = setup["lib"], np.empty(6), msg()
    assert lib.ctrl_plane_states(ptr(np.zeros(3)), ptr(np.array([-1.0, 0.0, 0.0])), 0.1, ptr(X), m) != 0
    assert "u_x = -1 < ux_min = 0.1" in m.value.decode()


def test_mpc_move_matches_closed_form(setup):
    g, rng, u = setup["gains"], np.random.default_rng(3), np.empty(3)
    for _ in range(50):
        x, W, V = rng.normal(size=3), rng.normal(size=g.K_w.shape[1]), rng.normal(size=g.K_v.shape[1])
        setup["lib"].ctrl_mpc_move(setup["model"].ptr, ptr(x), ptr(W), ptr(V), ptr(u))
        assert np.abs(u - mpc.control(g, x, W, V)).max() < TOL * (1 + np.abs(u).max())
        setup["lib"].ctrl_mpc_move(setup["model"].ptr, ptr(x), ptr(W), None, ptr(u))
        assert np.abs(u - mpc.control(g, x, W)).max() < TOL * (1 + np.abs(u).max())


@pytest.mark.parametrize("M", [1, 4])
def test_bounded_mpc_matches_daqp(setup, M):
    """The C active-set QP against DAQP, with bounds active (the reference far from the state)."""
    base = setup["gains"].params
    g = mpc.gains(dataclasses.replace(base, M=M, v_max=0.004, w_max=0.05))
    model = native.Model(native.make_params(setup["robot"], setup["ref"], g))
    rng, u, active = np.random.default_rng(4), np.empty(3), 0
    for _ in range(200):
        x = rng.normal(scale=0.01, size=3)
        W = np.tile(x, base.p) + rng.normal(scale=0.02, size=3 * base.p)
        V = rng.normal(scale=0.005, size=3 * M)
        assert setup["lib"].ctrl_mpc_move_qp(model.ptr, ptr(x), ptr(W), ptr(V), ptr(u), msg()) == 0
        sol = mpc.solve_qp(g, x, W, V)
        active += sol.active
        assert np.abs(u - sol.u).max() < 1e-9
    assert active > 100  # most draws hit a bound: the test is about the constrained case


def test_fuzzy_basis_matches_numpy(setup):
    fp, rng = setup["fp"], np.random.default_rng(5)
    xi = np.empty(fp.n_rules)
    for axis in range(3):
        rg = np.array(fp.ranges)[axis]
        for _ in range(30):
            z = rng.uniform(rg[:, 0] - 0.5 * (rg[:, 1] - rg[:, 0]), rg[:, 1] + 0.5 * (rg[:, 1] - rg[:, 0]))
            setup["lib"].ctrl_fuzzy_basis(setup["model"].ptr, axis, ptr(z), ptr(xi))
            assert np.abs(xi - fuzzy.basis(z, fp, axis)).max() < TOL


def test_ik_track_and_differential_map_match_numpy(setup):
    robot, data, lib, m = setup["robot"], setup["data"], setup["lib"], setup["model"]
    rng, q, qd = np.random.default_rng(6), np.empty(7), np.empty(7)
    for _ in range(50):
        q_prev = near_q(setup, rng)
        kin = robot_mod.kinematics(robot, data, q_prev + rng.uniform(-0.01, 0.01, 7), jacobians=False)
        assert lib.ctrl_ik_track(m.ptr, ptr(q_prev), ptr(kin.p_flange), ptr(kin.u), ptr(q), msg()) == 0
        q_np = ik.track(robot, data, q_prev, kin.p_flange, kin.u, setup["s"].controller.dt, setup["ik"])
        assert np.abs(q - q_np).max() < TOL
        v_w, om = rng.normal(scale=0.05, size=3), rng.normal(scale=0.2, size=3)
        assert lib.ctrl_differential_qd(m.ptr, ptr(q_prev), ptr(v_w), ptr(om), ptr(qd), msg()) == 0
        assert np.abs(qd - ik.differential_map(robot, data, q_prev, setup["ik"]).qd(v_w, om)).max() < TOL


def test_differential_map_against_finite_differences(setup):
    """Without null-space motion the map's joint rate moves the C kinematics' flange with v_w and turns
    the axis with omega (across it): central differences of ctrl_tool along qd."""
    c = native.make_params(setup["robot"], setup["ref"], setup["gains"], ik_params=dataclasses.replace(
        setup["ik"], k_null=0.0))
    m, lib, l = native.Model(c), setup["lib"], setup["robot"].tool_length
    rng, qd, h = np.random.default_rng(7), np.empty(7), 1e-6
    for _ in range(10):
        q = near_q(setup, rng)
        tip, u = np.empty(3), np.empty(3)
        lib.ctrl_tool(m.ptr, ptr(q), ptr(tip), ptr(u))
        om = np.cross(u, rng.normal(size=3)) * 0.2  # across the axis
        v_w = rng.normal(scale=0.05, size=3)
        assert lib.ctrl_differential_qd(m.ptr, ptr(q), ptr(v_w), ptr(om), ptr(qd), msg()) == 0
        ends = []
        for sgn in (1, -1):
            lib.ctrl_tool(m.ptr, ptr(q + sgn * h * qd), ptr(tip), ptr(u))
            ends.append((tip + l * u, u.copy()))
        v_fd, du_fd = (ends[0][0] - ends[1][0]) / (2 * h), (ends[0][1] - ends[1][1]) / (2 * h)
        lib.ctrl_tool(m.ptr, ptr(q), ptr(tip), ptr(u))
        assert np.abs(v_fd - v_w).max() < 1e-7 and np.abs(du_fd - np.cross(om, u)).max() < 1e-7


def test_path_offset_matches_feedforward(setup):
    robot, data, lib, m, ref = setup["robot"], setup["data"], setup["lib"], setup["model"], setup["ref"]
    rng, off = np.random.default_rng(8), np.empty(7)
    for _ in range(30):
        q = near_q(setup, rng)
        tips, vels = ref.tip(rng.uniform(0.5, 10.0) + 0.001 * np.arange(2))
        v_rcm = rng.normal(scale=0.003, size=3)
        tips, vels = np.ascontiguousarray(tips), np.ascontiguousarray(vels)
        assert lib.ctrl_path_offset(m.ptr, ptr(q), ptr(tips), ptr(vels), ptr(ref.rcm()), ptr(v_rcm), ptr(off),
                                    msg()) == 0
        off_np = ff.path_offset(robot, data, q, tips, vels, ref.rcm(), v_rcm, setup["s"].controller.dt,
                                setup["servo"], setup["ik"])
        assert np.abs(off - off_np).max() < TOL


def core_of(setup, **kw):
    c = native.make_params(setup["robot"], setup["ref"], setup["gains"], setup["fp"], setup["ik"], setup["q0"],
                           pose_from_q=True, **kw)
    return native.Core(c, "ctrl")


def test_nan_input_names_the_input_and_the_time(setup):
    core = core_of(setup, disturbed=True)
    u = np.concatenate([setup["q0"], [0.0, np.nan, 0.0]])
    with pytest.raises(native.ControllerError, match=r"block 'ctrl' \(bad input\): input d_paper\[2\] = nan "
                                                     r"at t = 0.25 s is not finite"):
        core.step(0.25, u)


def test_time_must_advance(setup):
    core = core_of(setup)
    core.step(0.0, setup["q0"])
    with pytest.raises(native.ControllerError, match="does not follow the previous sample"):
        core.step(0.0, setup["q0"])
    core.reset()
    core.step(0.0, setup["q0"])  # after a reset the run restarts


def test_bad_parameters_are_refused(setup):
    c = native.make_params(setup["robot"], setup["ref"], setup["gains"], setup["fp"])
    c.n_sets = 1
    with pytest.raises(native.ControllerError, match="fuzzy n_sets = 1"):
        native.Model(c)
    c = native.make_params(setup["robot"], setup["ref"], setup["gains"])
    c.dt = float("nan")
    with pytest.raises(native.ControllerError, match="dt = nan must be positive"):
        native.Model(c)
    with pytest.raises(native.ControllerError, match="at most 9"):
        native.make_params(setup["robot"], setup["ref"], setup["gains"], dataclasses.replace(setup["fp"], n_sets=10))


def test_other_kinematics_are_refused(setup, monkeypatch):
    native.check_robot(setup["robot"])  # the parameter table's URDF: the core's own kinematics
    forward = robot_mod.forward

    def shifted(robot, data, q):  # an arm whose tip is 1 mm off the table's
        p_f, R, tip, u = forward(robot, data, q)
        return p_f, R, tip + 1e-3, u

    monkeypatch.setattr(robot_mod, "forward", shifted)
    with pytest.raises(native.ControllerError, match="uses the LWR4\\+ parameter table's kinematics"):
        native.check_robot(setup["robot"])


def test_non_finite_output_names_the_output_and_the_time(setup):
    """A servo stiffness that underflows the feedforward's division (K = 1e-320 N m/rad passes as > 0)
    makes q_ref infinite: the core names the output instead of returning it."""
    servo = ff.ServoModel(K=np.full(7, 1e-320), viscous=np.zeros(7))
    c = native.make_params(setup["robot"], setup["ref"], setup["gains"], setup["fp"], setup["ik"], setup["q0"],
                           servo=servo, pose_from_q=True)
    with pytest.raises(native.ControllerError, match=r"\(bad output\): output q_ref\[\d\] = -?inf at t = 2 s"):
        native.Core(c).step(2.0, setup["q0"])  # on the path: the joints move
