"""Cost per control step of the full closed loop, beside bare FMPy stepping of the same plant FMUs,
and where the loop's time goes.

Measured in one run, on the same scenario (the paper controller with fuzzy, MPC + fuzzy + IK, on the
realistic plant ``plant.profile = lwr4plus``):

1. bare stepping: the loop's FMUs (same start values) driven through FMPy's FMU2Slave with constant
   inputs: setReal of the inputs, doStep, getReal of the outputs;
2. the full loop at controller sample times of 1 ms and 10 ms, as ``rcm-cosim run`` runs it
   (``closedloop.simulate``, recording in memory; includes the start-configuration solve, a few ms),
   its real-time factor (simulated time / wall time) against the issue's targets (10 must, 40 aim)
   and its ratio to the bare stepping (the 10 ms run uses its own scenario, whose weights are tuned for
   10 ms);
3. the rest of the loop: the same system with the controller replaced by a block of the same ports
   whose outputs are constant (the start configuration held): what the master, the FMUs, the
   reference and the recording cost, the floor a faster controller can reach;
4. the breakdown: one more run of the same system with the master's timers on
   (``Master(profile=True)``): each FMU's get/set calls (with what the FMU computes in them: the
   plants compute their outputs when read after an input changed) and doStep, each block (``ctrl``
   the controller, ``ref`` the reference), the recording, and ``master`` the rest of the loop. The timers
   cost a few tenths of a microsecond per timed call, about a dozen calls a step, counted in
   ``master``: their cost per step is printed (the timed calls per step times the cost of one timed
   empty call, measured beside);
5. with ``--table1``: the wall time of ``rcm-cosim table1`` with the eight cases (``--no-extras
   --seeds 1`` by default: each case once on the ideal and once on the realistic plant; see
   ``--table1-args``), run as a subprocess, printed beside the rest.

Each figure is the best of ``--repeat`` runs (default 3), the bare stepping and the loops
interleaved, so that the load of a shared machine disturbs the ratios as little as possible; they
still vary by some 10 % between invocations. With ``--cpu`` every clock of the process (the
master's too) reads the process's CPU time instead of the wall clock: steadier on a machine shared with
other work (the real-time factor is then of CPU time; the timers cost more, about 1 us per timed call);
table1's time is then its processes' CPU time.

Usage::

    python benchmarks/bench_closedloop.py [--scenario experiment-two-sine]
        [--scenario-10ms experiment-two-sine-10ms] [--stop-time 3] [--table1]
        [--table1-args "--no-extras --seeds 1"] [--repeat 3] [--cpu]
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from rcm_cosim import scenario
from rcm_cosim.app import closedloop
from rcm_cosim.cosim import DiscreteBlock, Master
from rcm_cosim.plants.build import ensure_fmus

#: Real-time factors the issue asks of the full loop at 1 ms: must, aim.
TARGETS = (10.0, 40.0)


def bare_fmus(system, stop_time: float, h: float) -> float:
    """Wall time (s) of stepping the system's FMUs alone with FMPy, inputs set and outputs read each step."""
    slaves = []
    for spec in system.fmus.values():
        md = read_model_description(str(spec.path))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        unzip = extract(str(spec.path))
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName=spec.name)
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        for name, value in spec.start.items():
            if isinstance(value, bool):
                fmu.setBoolean([vr[name]], [value])
            elif isinstance(value, int):
                fmu.setInteger([vr[name]], [value])
            else:
                fmu.setReal([vr[name]], [float(value)])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        reals = [v for v in md.modelVariables if v.type == "Real"]
        vin = [v.valueReference for v in reals if v.causality == "input"]
        vout = [v.valueReference for v in reals if v.causality == "output"]
        values = fmu.getReal(vin)
        slaves.append((fmu, vin, vout, values, unzip))
    n = int(round(stop_time / h))
    t0 = time.perf_counter()
    for k in range(n):
        t = k * h
        for fmu, vin, vout, values, _ in slaves:
            fmu.setReal(vin, values)
            fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            fmu.getReal(vout)
    wall = time.perf_counter() - t0
    for fmu, *_, unzip in slaves:
        fmu.terminate()
        fmu.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    return wall


def full_loop(s, fmus) -> tuple[float, float]:
    """Wall time [s] of the scenario's closed loop as ``rcm-cosim run`` runs it (in memory), and of the
    master's loop alone within it (without the set-up: start configuration, FMU instantiation)."""
    t0 = time.perf_counter()
    result = closedloop.simulate(s, progress=False, fmus=fmus, check=False)
    return time.perf_counter() - t0, result.recording.meta["loop_time_s"]


class Frozen(DiscreteBlock):
    """The controller's ports, its outputs constant: ``q_ref`` the start configuration, the rest 0."""

    def __init__(self, ctrl: DiscreteBlock, q_start):
        super().__init__(ctrl.name, ctrl.dt, ctrl.inputs, ctrl.outputs, delay=ctrl.delay)
        held = dict.fromkeys(self.output_names, 0.0) | {f"q_ref[{i}]": float(q) for i, q in enumerate(q_start, 1)}
        self.held, self.y = held, np.array([held[n] for n in self.output_names])

    def compute(self, t, inputs):
        return self.held

    def compute_array(self, t, u):
        return self.y

    def initial_outputs(self, t, inputs):
        return self.held


@contextlib.contextmanager
def frozen_controller():
    """``closedloop.build_system`` builds the loop with :class:`Frozen` in place of the controller."""
    make = closedloop.make_controller
    closedloop.make_controller = lambda scen, robot, q_start: Frozen(make(scen, robot, q_start), q_start)
    try:
        yield
    finally:
        closedloop.make_controller = make


def rest_of_loop(s, fmus) -> float:
    """Loop time [s] of the scenario's system with :class:`Frozen` as its controller."""
    with frozen_controller():
        system, _ = closedloop.build_system(s, fmus)
    return Master(progress=False).run(system, s.stop_time, s.step).meta["loop_time_s"]


def breakdown(s, fmus) -> tuple[float, dict[str, float], int]:
    """Loop time [s] of a run with the master's timers on (``Master(profile=True)``), its seconds per
    part, and the number of timed calls."""
    system, _ = closedloop.build_system(s, fmus)
    rec = Master(progress=False, profile=True).run(system, s.stop_time, s.step)
    return rec.meta["loop_time_s"], rec.meta["profile"], sum(rec.meta["profile_calls"].values())


def timer_cost(n: int = 200_000) -> float:
    """Cost of the master's timer around one call [s]: a timed empty call less an untimed one (best of 5)."""
    from rcm_cosim.cosim.master import _Profile  # the timers the master puts in place

    timers = _Profile.__new__(_Profile)  # only its wrap, without a run to wrap
    timers.seconds, timers.calls = {}, {}

    def empty():
        return None

    best = []
    for fn in (empty, timers.wrap("empty", empty)):
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            times.append(time.perf_counter() - t0)
        best.append(min(times) / n)
    return best[1] - best[0]


def against_targets(rtf: float) -> str:
    """How far a real-time factor is from the issue's targets."""
    return ", ".join(f"target {t:g}: " + ("met" if rtf >= t else f"{t / rtf:.1f}x short") for t in TARGETS)


def print_breakdown(parts: dict[str, float], timed: float, calls: int, n: int) -> None:
    """The parts of a timed run, biggest first, its total and the timers' own cost (in ``master``)."""
    for part, sec in sorted(parts.items(), key=lambda kv: -kv[1]):
        print(f"    {part:<18s} {sec / n * 1e6:8.1f} us/step  {100 * sec / timed:5.1f} %")
    cost = calls / n * timer_cost()
    print(f"    {'total (timed run)':<18s} {timed / n * 1e6:8.1f} us/step; the timers' own cost, in master: about "
          f"{cost * 1e6:.1f} us/step ({calls / n:.1f} timed calls a step)")


def table1_time(extra: str, cpu: bool) -> tuple[str, float, int]:
    """Command, wall time (``cpu``: its processes' CPU time) [s] and exit status of ``rcm-cosim table1``
    into a temporary folder."""
    out = tempfile.mkdtemp(prefix="bench_table1_")
    cli = "import sys; from rcm_cosim.cli import main; sys.exit(main())"  # the console script, this Python
    cmd = [sys.executable, "-c", cli, "table1", "--quiet", "--out", out, *shlex.split(extra)]
    before, t0 = _children_cpu(), time.perf_counter()
    rc = subprocess.run(cmd, stdout=subprocess.DEVNULL).returncode
    wall = _children_cpu() - before if cpu else time.perf_counter() - t0
    shutil.rmtree(out, ignore_errors=True)
    return "rcm-cosim table1 " + extra, wall, rc


def _children_cpu() -> float:
    """CPU time [s] of the finished child processes (user + system)."""
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="experiment-two-sine", help="the 1 ms run")
    parser.add_argument("--scenario-10ms", default="experiment-two-sine-10ms",
                        help="the 10 ms run (its weights are tuned for 10 ms)")
    parser.add_argument("--stop-time", type=float, default=3.0)
    parser.add_argument("--repeat", type=int, default=3, help="runs of each measurement (the best is printed)")
    parser.add_argument("--table1", action="store_true", help="also time rcm-cosim table1 (minutes)")
    parser.add_argument("--table1-args", default="--no-extras --seeds 1",
                        help="options of the timed table1 run (default: the eight cases, one seed)")
    parser.add_argument("--cpu", action="store_true", help="CPU time instead of wall time (a shared machine)")
    args = parser.parse_args(argv)
    if args.cpu:  # every clock of the process, the master's timers included
        time.perf_counter = time.process_time
    fmus = ensure_fmus()
    over = {"run.stop_time": args.stop_time, "plant.profile": "lwr4plus"}
    base = scenario.replace(scenario.load(args.scenario), **over, **{"controller.dt": 0.001})
    slow = scenario.replace(scenario.load(args.scenario_10ms), **over)
    system, _ = closedloop.build_system(base, fmus)
    n = int(round(args.stop_time / base.step))

    runs = [(bare_fmus(system, args.stop_time, base.step), rest_of_loop(base, fmus),
             [(full_loop(s, fmus), breakdown(s, fmus)) for s in (base, slow)])
            for _ in range(max(args.repeat, 1))]
    bare, rest = min(r[0] for r in runs), min(r[1] for r in runs)
    print(f"clock: {'process CPU time' if args.cpu else 'wall time'}")
    print(f"scenario {base.name} (controller {base.controller.kind}, plant {base.plant.profile}), "
          f"{args.stop_time} s, communication step {base.step * 1e3:g} ms, {n} steps")
    print(f"bare FMPy stepping of {', '.join(system.fmus)}: {bare / n * 1e6:8.1f} us/step "
          f"(best of {len(runs)}, as every figure below)")
    print(f"the loop with a constant controller (master, FMUs, reference, recording): {rest / n * 1e6:8.1f} "
          f"us/step, ratio to bare {rest / bare:5.2f}, real-time factor {args.stop_time / rest:5.1f}")
    for i, s in enumerate((base, slow)):
        wall, loop = min(r[2][i][0] for r in runs)
        timed, parts, calls = min((r[2][i][1] for r in runs), key=lambda x: x[0])
        rtf = args.stop_time / wall
        print(f"full closed loop, controller dt = {s.controller.dt * 1e3:4g} ms: {wall / n * 1e6:8.1f} us/step, "
              f"ratio to bare {wall / bare:5.2f}, real-time factor {rtf:5.2f} ({against_targets(rtf)}); "
              f"the loop alone {loop / n * 1e6:.1f} us/step")
        print("  where the time goes (the best timed run):")
        print_breakdown(parts, timed, calls, n)
    if args.table1:
        cmd, wall, rc = table1_time(args.table1_args, args.cpu)
        print(f"{cmd}: {wall:.1f} s {'CPU' if args.cpu else 'wall'}" + ("" if rc == 0 else f" (FAILED, exit status {rc})"))


if __name__ == "__main__":
    main()
