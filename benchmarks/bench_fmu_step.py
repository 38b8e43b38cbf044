"""Cost of one 1 ms communication step of the arm FMUs, the ideal LWR4plus and the realistic
LWR4plusElastic, measured two ways in the same run.

1. A hand-written master over FMPy's ``FMU2Slave``: per step ``setReal`` of the 17 inputs (q_ref, qd_ref,
   f_tip), ``doStep``, ``getReal`` of 41 outputs (q, qd, tau, p_tip, v_tip, p_flange, u_tool, time), the
   inputs and outputs both FMUs have.
2. FMPy's own ``simulate_fmu`` on the same FMU and horizon (Co-Simulation, output every step).

Each FMU runs with its own default internal step (``h_internal``; LWR4plusElastic also its joint
controller at its ``control_rate``), default sensors and latency, unless ``--h-internal`` is given.

Before/after: with ``--baseline REV`` (default ``main``) the arm FMUs are also built from the plant
sources of git revision REV of this checkout (``git archive``; the common FMI plumbing and the generated
parameter files are this tree's) into a temporary folder, and measured in the same run, interleaved with
this tree's, so that the figures side by side see the same machine load. ``--baseline none`` skips it.

Usage::

    python benchmarks/bench_fmu_step.py [--stop-time 10] [--h-internal H] [--repeat 3] [--baseline main]
    python benchmarks/bench_fmu_step.py --accuracy 10 [--stop-time 2] [--amplitude 0.05] [--friction-scale 1]
    python benchmarks/bench_fmu_step.py --accuracy 10 --stop-time 2 --closed-loop experiment-one-sine

Prints the best-of-``repeat`` wall time per step of each (and the CPU time of the loop's doStep calls
alone, less sensitive to the machine's load), the ratio simulate_fmu / loop per FMU, the
ratio LWR4plusElastic / LWR4plus of each way, and with a baseline the ratio baseline / this tree.

Accuracy (``--accuracy N``, no timing): max |q - q_ref| and |theta - theta_ref| of each arm at its defaults
against classical RK4 at 1/N of the step RK4 needs (LWR4plusElastic with ``integrator`` 0 at 1/15000 s / N),
over the sine command of ``--amplitude``; with ``--closed-loop SCENARIO`` over that packaged scenario's
closed loop instead (max |q - q_ref| of the realistic arm).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import subprocess
import tarfile
import tempfile
import time
from pathlib import Path

from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from rcm_cosim.plants.build import build_fmu, fmu_path

ARMS = ("LWR4plus", "LWR4plusElastic")


def run_slave(path, unzipdir, stop_time: float, h: float, h_internal: float | None,
              record: list | None = None, start: dict | None = None, amplitude: float = 0.05) -> tuple[float, float]:
    """Wall time [s] of the FMU2Slave loop (instantiate/initialise excluded) and CPU time [s] of this thread
    in its doStep calls alone (the FMU's own step plus one ctypes call; CPU time, so that other processes on
    a loaded machine count less than in the wall time); with ``record``, the link angles q [rad] after every step
    are appended to it, and the motor angles theta [rad] after them where the FMU has them (inside the timed loop:
    for accuracy runs only); ``start`` holds further parameter start values by name (Integer or Real). The
    command is q_start plus a sine of ``amplitude`` [rad] at 0.5 Hz on every joint."""
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    inputs = ([f"q_ref[{i}]" for i in range(1, 8)] + [f"qd_ref[{i}]" for i in range(1, 8)]
              + [f"f_tip[{i}]" for i in range(1, 4)])
    outputs = ([f"{n}[{i}]" for n in ("q", "qd", "tau") for i in range(1, 8)]
               + [f"{n}[{i}]" for n in ("p_tip", "v_tip", "p_flange", "u_tool") for i in range(1, 4)] + ["time"])
    recorded = [vr[f"{n}[{i}]"] for n in ("q", "theta") for i in range(1, 8) if f"{n}[{i}]" in vr]
    vin, vout = [vr[n] for n in inputs], [vr[n] for n in outputs]
    integer = {v.name for v in md.modelVariables if v.type == "Integer"}
    q_start = [float(v.start) for v in md.modelVariables if v.name.startswith("q0[")]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    fmu.instantiate()
    if h_internal is not None:
        fmu.setReal([vr["h_internal"]], [h_internal])
    for name, value in (start or {}).items():
        (fmu.setInteger if name in integer else fmu.setReal)([vr[name]], [value])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    n = int(round(stop_time / h))
    in_step = 0.0
    t0 = time.perf_counter()
    for k in range(n):
        t = k * h
        s = amplitude * math.sin(2.0 * math.pi * 0.5 * t)
        c = amplitude * 2.0 * math.pi * 0.5 * math.cos(2.0 * math.pi * 0.5 * t)
        fmu.setReal(vin, [q + s for q in q_start] + [c] * 7 + [0.0, 0.0, -1.0])
        ta = time.thread_time()
        fmu.doStep(t, h)
        in_step += time.thread_time() - ta
        values = fmu.getReal(vout)
        if record is not None:
            record.append(fmu.getReal(recorded))
    elapsed = time.perf_counter() - t0
    fmu.terminate()
    fmu.freeInstance()
    return elapsed, in_step


def run_simulate(path, stop_time: float, h: float, h_internal: float | None) -> float:
    """Wall time [s] of fmpy.simulate_fmu (includes its extraction, loading and recording)."""
    start = {} if h_internal is None else {"h_internal": h_internal}
    t0 = time.perf_counter()
    simulate_fmu(str(path), stop_time=stop_time, step_size=h, output_interval=h, start_values=start,
                 fmi_type="CoSimulation")
    return time.perf_counter() - t0


def measure(path, stop_time: float, h: float, h_internal: float | None, repeat: int) -> tuple[float, float, float]:
    """Best-of-``repeat`` wall times [s] of the loop, of simulate_fmu and of doStep alone for one FMU file."""
    unzipdir = extract(str(path))
    try:
        loops = [run_slave(path, unzipdir, stop_time, h, h_internal) for _ in range(repeat)]
        slave, do_step = min(x[0] for x in loops), min(x[1] for x in loops)
        sim = min(run_simulate(path, stop_time, h, h_internal) for _ in range(repeat))
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
    return slave, sim, do_step


#: The reference of ``--accuracy``: classical RK4 (LWR4plusElastic's integrator 0) at the step it needs for
#: stability, s (LWR4plusElastic: 1/15000 s, its motor friction's limit, description.json; LWR4plus, which has
#: only RK4: its default h_internal), divided by the refinement.
RK4_STEP = {"LWR4plusElastic": 1.0 / 15000.0}


def rk4_step(name: str) -> float:
    """The classical RK4 step [s] the reference of ``--accuracy`` refines, for arm ``name``."""
    if name in RK4_STEP:
        return RK4_STEP[name]
    md = read_model_description(str(fmu_path(name)))
    return float(next(v.start for v in md.modelVariables if v.name == "h_internal"))


def _max_difference(a: list | None, b: list | None) -> float:
    """Max |a - b| over two recorded runs (rows of values); inf when either run failed."""
    if a is None or b is None:
        return math.inf
    return max(abs(x - y) for ra, rb in zip(a, b) for x, y in zip(ra, rb))


def accuracy(paths: dict, stop_time: float, h: float, refine: int, amplitude: float = 0.05,
             friction_scale: float = 1.0) -> dict[str, tuple[float, float]]:
    """Per arm: max |q - q_ref| and |theta - theta_ref| [rad] over all steps and joints of this tree's FMU
    at its defaults against a reference run with classical RK4 at ``rk4_step(name) / refine`` (the integration
    error), and against the FMU of ``paths`` at its defaults (the change of the outputs between the two builds;
    inf where a run failed, with its error printed);
    ``amplitude`` [rad] of the sine command, ``friction_scale`` [1] on every run."""
    out = {}
    for name in ARMS:
        runs = {}
        common = {"friction_scale": friction_scale}
        reference = {**common, "integrator": 0} if name == "LWR4plusElastic" else common
        for key, path, h_int, start in (("default", fmu_path(name), None, common),
                                        ("other", paths[name], None, common),
                                        ("reference", fmu_path(name), rk4_step(name) / refine, reference)):
            unzipdir = extract(str(path))
            try:
                runs[key] = []
                run_slave(path, unzipdir, stop_time, h, h_int, record=runs[key], start=start, amplitude=amplitude)
            except FMICallException as exc:  # e.g. RK4 beyond its stability limit: the state turned non-finite
                print(f"  {name} ({key} run) failed: {exc}")
                runs[key] = None
            finally:
                shutil.rmtree(unzipdir, ignore_errors=True)
        out[name] = (_max_difference(runs["default"], runs["reference"]),
                     _max_difference(runs["default"], runs["other"]))
    return out


def closed_loop_accuracy(scenario: str, duration: float, refine: int) -> float:
    """Max |q - q_ref| [rad] over the closed loop of packaged ``scenario`` (its trajectory and run ``duration``
    [s] long, the realistic arm of its plant profile) at the arm FMU's defaults against the same loop with the
    arm on classical RK4 at ``rk4_step / refine`` (the loop's other parts unchanged)."""
    from rcm_cosim.app.closedloop import build_system
    from rcm_cosim.cosim.master import Master
    from rcm_cosim.scenario.loader import load, replace

    sc = replace(load(scenario), **{"trajectory.duration": duration, "run.stop_time": duration})
    q = []
    for start in ({}, {"integrator": 0, "h_internal": rk4_step(sc.plant.arm_fmu) / refine}):
        system, _ = build_system(sc)
        lwr = system.fmus["lwr"]
        system.fmus["lwr"] = dataclasses.replace(lwr, start={**lwr.start, **start})
        q.append(Master(progress=False).run(system, sc.stop_time, sc.step).vector("lwr.q"))
    return float(abs(q[0] - q[1]).max())


def build_baseline(rev: str, out: Path) -> dict[str, Path]:
    """The arm FMUs built from the plant sources of git revision ``rev`` into ``out``."""
    root = Path(__file__).resolve().parents[1]
    archive = subprocess.run(["git", "-C", str(root), "archive", rev, "rcm_cosim/plants/sources"],
                             capture_output=True, check=False)
    if archive.returncode != 0:
        raise SystemExit(f"--baseline {rev}: git archive failed: {archive.stderr.decode().strip()}")
    src = out / "src"
    src.mkdir()
    tar = src / "sources.tar"
    tar.write_bytes(archive.stdout)
    with tarfile.open(tar) as t:
        t.extractall(src, filter="data")
    folder = src / "rcm_cosim" / "plants" / "sources"
    return {name: build_fmu(folder / name, out / "fmus", force=True) for name in ARMS}


def report(label: str, times: dict, stop_time: float, h: float, h_internal: float | None) -> None:
    n = int(round(stop_time / h))
    print(label)
    for name, (slave, sim, do_step) in times.items():
        md = read_model_description(str(fmu_path(name)))
        own = {v.name: v.start for v in md.modelVariables}
        detail = f"h_internal {h_internal or float(own['h_internal']):g} s"
        if "control_rate" in own:
            detail += f", joint control {float(own['control_rate']):g} Hz"
        print(f"  {name} ({detail}):")
        print(f"    FMU2Slave loop (setReal 17, doStep, getReal 41): {slave / n * 1e6:8.2f} us/step")
        print(f"    fmpy.simulate_fmu (same FMU and horizon):        {sim / n * 1e6:8.2f} us/step")
        print(f"    ratio simulate_fmu / FMU2Slave loop:            {sim / slave:8.2f}")
        print(f"    doStep alone, thread CPU time (inside the loop): {do_step / n * 1e6:8.2f} us/step")
    (ideal_loop, ideal_sim, _), (real_loop, real_sim, _) = times["LWR4plus"], times["LWR4plusElastic"]
    print("  ratio LWR4plusElastic / LWR4plus:")
    print(f"    FMU2Slave loop:                                 {real_loop / ideal_loop:8.2f}")
    print(f"    fmpy.simulate_fmu:                              {real_sim / ideal_sim:8.2f}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=10.0, help="horizon, s")
    parser.add_argument("--h-internal", type=float, default=None,
                        help="internal step of both FMUs, s (default: each FMU's own)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--baseline", default="main",
                        help="git revision whose plant sources are measured beside this tree's ('none': skip)")
    parser.add_argument("--accuracy", type=int, default=0, metavar="N",
                        help="instead of timing: max |dq|, |dtheta| of the defaults against classical RK4 at "
                             "its RK4 step / N, and against the baseline build")
    parser.add_argument("--amplitude", type=float, default=0.05, help="--accuracy: the sine command's amplitude, rad")
    parser.add_argument("--friction-scale", type=float, default=1.0, help="--accuracy: friction_scale of every run")
    parser.add_argument("--closed-loop", metavar="SCENARIO", default=None,
                        help="--accuracy: instead, the closed loop of this packaged scenario (LWR4plusElastic's "
                             "plant profile), trajectory and run --stop-time long")
    args = parser.parse_args(argv)
    if args.accuracy and args.closed_loop:
        err = closed_loop_accuracy(args.closed_loop, args.stop_time, args.accuracy)
        print(f"closed loop of {args.closed_loop} ({args.stop_time:g} s trajectory): max |dq| of the arm's defaults "
              f"against RK4 at its RK4 step / {args.accuracy}: {err:.3e} rad")
        return
    if args.accuracy:
        if args.baseline == "none":
            parser.error("--accuracy compares with the baseline build: give --baseline REV")
        with tempfile.TemporaryDirectory() as tmp:
            result = accuracy(build_baseline(args.baseline, Path(tmp)), args.stop_time, 1e-3, args.accuracy,
                              args.amplitude, args.friction_scale)
        print(f"{args.stop_time:g} s of the {args.amplitude:g} rad sine command, 1 ms steps; max |dq| and |dtheta| "
              "over all steps and joints, rad")
        for name, (err, change) in result.items():
            print(f"  {name}: defaults vs RK4 at {rk4_step(name):.4g} s / {args.accuracy}: {err:.3e}; "
                  f"this tree vs baseline {args.baseline} (both default): {change:.3e}")
        return
    h = 1e-3
    n = int(round(args.stop_time / h))
    with tempfile.TemporaryDirectory() as tmp:
        builds = {"this tree": {name: fmu_path(name) for name in ARMS}}
        if args.baseline != "none":
            builds[f"baseline {args.baseline}"] = build_baseline(args.baseline, Path(tmp))
        times: dict = {label: {} for label in builds}
        for name in ARMS:  # interleaved: each arm of every build before the next arm
            for label, paths in builds.items():
                times[label][name] = measure(paths[name], args.stop_time, h, args.h_internal, args.repeat)
    internal = "each FMU's default" if args.h_internal is None else f"{args.h_internal:g} s"
    print(f"{n} steps of {h * 1e3:g} ms, h_internal = {internal}, best of {args.repeat}")
    for label in builds:
        report(label, times[label], args.stop_time, h, args.h_internal)
    if len(builds) == 2:
        base = times[f"baseline {args.baseline}"]
        print(f"ratio baseline {args.baseline} / this tree (> 1: this tree is faster):")
        for name in ARMS:
            ours = times["this tree"][name]
            print(f"  {name}: FMU2Slave loop {base[name][0] / ours[0]:6.2f}, simulate_fmu "
                  f"{base[name][1] / ours[1]:6.2f}, doStep alone {base[name][2] / ours[2]:6.2f}")


if __name__ == "__main__":
    main()
