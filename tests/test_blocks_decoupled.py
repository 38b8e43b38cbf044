"""The decoupled baseline as a block, on a kinematic arm (measured q = last q_ref)."""

import numpy as np
import pytest

from decoupled_oracle import oracle_of
from oracle_runs import recorded_run, replay
from rcm_cosim.blocks.decoupled import DecoupledController
from rcm_cosim.laws.decoupled import DecoupledGains, decoupled_qd
from rcm_cosim.native import controller as native
from rcm_cosim.model import geometry, robot as robot_mod
from rcm_cosim.app.closedloop import make_controller, reference_of, start_configuration
from rcm_cosim.cosim.block import pack
from rcm_cosim.scenario import load, replace


def test_kinematic_loop_tracks_path_and_keeps_rcm():
    s = replace(load("experiment-one-sine"), **{"controller.kind": "decoupled", "controller.delay": False,
                                                "controller.servo_feedforward": False})
    robot = robot_mod.load(s.tool_length)
    data = robot.new_data()
    q = start_configuration(s, robot)
    block = make_controller(s, robot, q)
    ref = reference_of(s)
    e_traj, e_rcm = [], []
    for k in range(2500):
        t = k * s.controller.dt
        out = block.step(t, pack("q", q))
        q = np.array([out[f"q_ref[{i}]"] for i in range(1, 8)])
        kin = robot_mod.kinematics(robot, data, q, jacobians=False)
        e_traj.append(np.linalg.norm(kin.p_tip - ref.tip(t + s.controller.dt)[0]))
        e_rcm.append(geometry.rcm_error(ref.rcm(), kin.p_tip, kin.u))
    assert max(e_traj) < 5e-5 and max(e_rcm) < 5e-5
    assert np.linalg.norm(ref.tip(2.5)[0] - ref.tip(0.0)[0]) > 5e-3  # it did move


@pytest.mark.parametrize("name,over", [
    ("experiment-one-sine", {"controller.kind": "decoupled"}),  # realistic arm, servo feedforward
    ("experiment-one-zigzag", {"controller.kind": "decoupled", "plant.profile": "ideal"}),
    ("breathing", {"controller.kind": "decoupled"}),  # tissue and trocar motion
    ("experiment-one-sine", {"controller.kind": "decoupled", "controller.servo_feedforward": False,
                             "controller.decoupled.k_null": 0.0}),
], ids=["sine", "zigzag-ideal", "breathing", "no-feedforward-no-null"])
def test_compiled_block_agrees_with_the_numpy_oracle(monkeypatch, name, over):
    """0.5 s of closed loop: every sample's q_ref and qd_ref from the compiled core equal the numpy
    oracle's, fed the same inputs, to 1e-9."""
    block, samples = recorded_run(monkeypatch, DecoupledController, name, 0.5, **over)
    assert replay(oracle_of(block), samples) < 1e-9


def test_decoupled_qd_matches_the_law():
    s = load("experiment-one-sine")
    robot = robot_mod.load(s.tool_length)
    data, ref, gains = robot.new_data(), reference_of(s), DecoupledGains()
    block = DecoupledController("ctrl", robot, ref, s.controller.dt, gains)
    q0, rng, qd = start_configuration(s, robot), np.random.default_rng(9), np.empty(7)
    for _ in range(50):
        q = q0 + rng.uniform(-0.1, 0.1, 7)
        p_des, v_des = ref.tip(rng.uniform(0.0, 10.0))
        v_rcm = rng.normal(scale=0.003, size=3)
        args = [np.ascontiguousarray(a, dtype=float) for a in (q, p_des, v_des, ref.rcm(), v_rcm)]
        m = native.ctypes.create_string_buffer(native.MSG)
        assert native.library().ctrl_decoupled_qd(block.core.model.ptr, *map(native.ptr, args), native.ptr(qd), m) == 0
        expected = decoupled_qd(robot, data, q, p_des, v_des, ref.rcm(), gains, v_rcm)
        assert np.abs(qd - expected).max() < 1e-11
