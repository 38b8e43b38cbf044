"""Cost per call of the controller's parts, beside the 1 ms sample time they must fit in.

Measured in one run on the packaged experiment-two-sine set-up (start configuration, weights, fuzzy
ranges): the fuzzy basis of one axis and a 3-axis compensator step (3 and 5 sets per input), the per-plane
MPC law (closed form, bounded QP with no bound active and with bounds active), the IK update and its
differential map, the servo feedforward (these parts are the numpy implementations, which the blocks now
run only as the tests' oracles), a whole sample of each controller block, and the blocks' samples
compiled against numpy: the inputs of every sample of one 0.5 s closed-loop run recorded once, then fed to
the compiled block (``compute_array``, and ``compute`` with its mapping) and to the numpy oracle
(tests/mpc_fuzzy_oracle.py, tests/decoupled_oracle.py), side by side. Each figure is the best of 3 repetitions; printed in
microseconds and as a fraction of a 1 ms sample.

Usage::

    python benchmarks/bench_controller.py [--calls 2000]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from rcm_cosim.app import closedloop
from rcm_cosim.laws import feedforward as ff, fuzzy, mpc
from rcm_cosim.model import geometry, ik
from rcm_cosim import scenario
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.blocks.mpc_fuzzy import make_fuzzy_params
from rcm_cosim.cosim.block import pack
from rcm_cosim.stability.models import mpc_params

SAMPLE = 1e-3  # s
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # the numpy oracle lives with the tests
import decoupled_oracle  # noqa: E402
import mpc_fuzzy_oracle  # noqa: E402
from rcm_cosim.blocks.decoupled import DecoupledController  # noqa: E402
from rcm_cosim.blocks.mpc_fuzzy import MPCFuzzyController  # noqa: E402

#: block class, numpy oracle and recorded scenario of each controller kind (the decoupled block has no input
#: for experiment two's disturbance: experiment one's path)
KINDS = {"mpc-fuzzy": (MPCFuzzyController, mpc_fuzzy_oracle.oracle_of, "experiment-two-sine"),
         "mpc": (MPCFuzzyController, mpc_fuzzy_oracle.oracle_of, "experiment-two-sine"),
         "decoupled": (DecoupledController, decoupled_oracle.oracle_of, "experiment-one-sine")}


def best_of(fn, calls: int, repeats: int = 3) -> float:
    """Smallest mean wall time of `calls` calls of `fn(k)` over `repeats` repetitions (s)."""
    best = math.inf
    for rep in range(repeats):
        t0 = time.perf_counter()
        for k in range(calls):
            fn(rep * calls + k)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000)
    args = parser.parse_args(argv)
    n = args.calls
    s = scenario.load("experiment-two-sine")
    ref = closedloop.reference_of(s)
    robot = robot_mod.load(s.tool_length)
    data = robot.new_data()
    q0 = closedloop.start_configuration(s, robot)
    kin = robot_mod.kinematics(robot, data, q0)
    X = geometry.plane_states(kin.p_tip, kin.u)[0]
    results = {}

    for sets in (3, 5):
        fp = make_fuzzy_params(ref, s.controller.dt, {**s.controller.fuzzy, "n_sets": sets})
        comp = fuzzy.FuzzyCompensator(fp)
        z = np.array([X[0], 0.0, X[0], 0.0])
        inp = {"X_d": X, "dX_d": np.zeros(3), "X": X + 1e-4, "dX": np.zeros(3)}
        results[f"fuzzy basis, one axis, {sets} sets per input"] = best_of(lambda k: fuzzy.basis(z, fp, 0), n)
        results[f"fuzzy step, 3 axes, {sets} sets per input"] = best_of(
            lambda k: comp.step(k * fp.dt, inp), n)

    params = mpc_params(s)
    g = mpc.gains(params)
    gb = mpc.gains(dataclasses.replace(params, v_max=0.05, w_max=0.4))
    W = np.tile(X + 1e-5, params.p)
    results["MPC closed form"] = best_of(lambda k: mpc.control(g, X, W), n)
    results["MPC bounded QP, no bound active"] = best_of(lambda k: mpc.control_qp(gb, X, W), n)
    results["MPC bounded QP, bounds active"] = best_of(lambda k: mpc.control_qp(gb, X, np.tile(X + 0.02, params.p)), n)

    p_w, u = kin.p_flange + np.array([1e-5, 0.0, 0.0]), kin.u
    results["IK track (one Newton step)"] = best_of(lambda k: ik.track(robot, data, q0, p_w, u, SAMPLE), n)
    v_w, omega = np.array([0.01, 0.02, 0.0]), np.array([0.0, 0.1, 0.05])
    results["IK differential map (qd_ref)"] = best_of(lambda k: ik.qd_ref(robot, data, q0, v_w, omega), n)
    servo = ff.servo_model()

    tips, vels = ref.tip(SAMPLE * np.arange(2))

    def feedforward(k):
        ff.path_offset(robot, data, q0, tips, vels, np.asarray(s.rcm_point), np.zeros(3), SAMPLE, servo)

    results["servo feedforward (joint motion + torque)"] = best_of(feedforward, n)

    meas = {**pack("q", q0), **pack("p_tip", kin.p_tip), **pack("u_tool", kin.u), **pack("d_paper", np.zeros(3))}
    for kind in ("mpc-fuzzy", "mpc", "decoupled"):
        blk = closedloop.make_controller(scenario.replace(s, **{"controller.kind": kind}), robot, q0)
        blk.reset()
        results[f"whole sample of the {kind} block"] = best_of(
            lambda k: blk.step(k * blk.dt, meas), max(n // 4, 10), repeats=1)

    results.update(compiled_against_numpy())
    width = max(map(len, results))
    print(f"controller parts on {s.name}, best of 3 (the block samples: one pass of {max(n // 4, 10)} samples)")
    for name, sec in results.items():
        print(f"{name:<{width}}  {sec * 1e6:8.1f} us  {sec / SAMPLE:6.3f} of a 1 ms sample")


def recorded_samples(s, cls):
    """The controller block (of class ``cls``) of a short closed-loop run of ``s`` and the (t, u) of its every
    sample."""
    samples, blocks = [], []
    compute_array = cls.compute_array

    def spy(self, t, u):
        blocks.append(self)
        samples.append((t, np.array(u, dtype=float)))
        return compute_array(self, t, u)

    cls.compute_array = spy
    try:
        closedloop.simulate(scenario.replace(s, **{"run.stop_time": 0.5}), progress=False)
    finally:
        cls.compute_array = compute_array
    return blocks[0], samples


def compiled_against_numpy() -> dict:
    """Cost per sample of the compiled blocks and of their numpy oracles over the same recorded inputs (s)."""
    out = {}
    for kind, (cls, oracle_of, name) in KINDS.items():
        block, samples = recorded_samples(scenario.replace(scenario.load(name), **{"controller.kind": kind}), cls)
        oracle = oracle_of(block)
        maps = [dict(zip(block.input_names, u)) for _, u in samples]
        runs = {"compiled, compute_array": lambda k: block.compute_array(*samples[k % len(samples)]),
                "compiled, compute (mapping)": lambda k: block.compute(samples[k % len(samples)][0],
                                                                       maps[k % len(samples)]),
                "numpy oracle": lambda k: oracle.compute_array(*samples[k % len(samples)])}
        for label, fn in runs.items():
            best = math.inf
            for _ in range(3):  # each pass replays the run from its start
                block.reset()
                oracle.reset()
                t0 = time.perf_counter()
                for k in range(len(samples)):
                    fn(k)
                best = min(best, (time.perf_counter() - t0) / len(samples))
            out[f"{kind} sample over a recorded run, {label}"] = best
        ratio = out[f"{kind} sample over a recorded run, numpy oracle"] / out[
            f"{kind} sample over a recorded run, compiled, compute_array"]
        print(f"{kind}: numpy oracle / compiled compute_array = {ratio:.1f} ({len(samples)} samples)")
    return out


if __name__ == "__main__":
    main()
