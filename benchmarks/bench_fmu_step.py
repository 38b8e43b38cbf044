"""Cost of one 1 ms communication step of the arm FMUs, the ideal LWR4plus and the realistic
LWR4plusElastic, measured two ways in the same run.

1. A hand-written master over FMPy's ``FMU2Slave``: per step ``setReal`` of the 17 inputs (q_ref, qd_ref,
   f_tip), ``doStep``, ``getReal`` of 41 outputs (q, qd, tau, p_tip, v_tip, p_flange, u_tool, time), the
   inputs and outputs both FMUs have.
2. FMPy's own ``simulate_fmu`` on the same FMU and horizon (Co-Simulation, output every step).

Each FMU runs with its own default internal step (``h_internal``; LWR4plusElastic also its joint
controller at its ``control_rate``), default sensors and latency, unless ``--h-internal`` is given.

Usage::

    python benchmarks/bench_fmu_step.py [--stop-time 10] [--h-internal H] [--repeat 3]

Prints the best-of-``repeat`` wall time per step of each, the ratio simulate_fmu / loop per FMU, and the
ratio LWR4plusElastic / LWR4plus of each way.
"""

from __future__ import annotations

import argparse
import math
import shutil
import time

from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi2 import FMU2Slave

from rcm_cosim.plants.build import fmu_path

ARMS = ("LWR4plus", "LWR4plusElastic")


def run_slave(path, unzipdir, stop_time: float, h: float, h_internal: float | None) -> float:
    """Wall time [s] of the FMU2Slave loop (instantiate/initialise excluded)."""
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    inputs = ([f"q_ref[{i}]" for i in range(1, 8)] + [f"qd_ref[{i}]" for i in range(1, 8)]
              + [f"f_tip[{i}]" for i in range(1, 4)])
    outputs = ([f"{n}[{i}]" for n in ("q", "qd", "tau") for i in range(1, 8)]
               + [f"{n}[{i}]" for n in ("p_tip", "v_tip", "p_flange", "u_tool") for i in range(1, 4)] + ["time"])
    vin, vout = [vr[n] for n in inputs], [vr[n] for n in outputs]
    q_start = [float(v.start) for v in md.modelVariables if v.name.startswith("q0[")]
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="bench")
    fmu.instantiate()
    if h_internal is not None:
        fmu.setReal([vr["h_internal"]], [h_internal])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    n = int(round(stop_time / h))
    t0 = time.perf_counter()
    for k in range(n):
        t = k * h
        s = 0.05 * math.sin(2.0 * math.pi * 0.5 * t)
        c = 0.05 * 2.0 * math.pi * 0.5 * math.cos(2.0 * math.pi * 0.5 * t)
        fmu.setReal(vin, [q + s for q in q_start] + [c] * 7 + [0.0, 0.0, -1.0])
        fmu.doStep(t, h)
        fmu.getReal(vout)
    elapsed = time.perf_counter() - t0
    fmu.terminate()
    fmu.freeInstance()
    return elapsed


def run_simulate(path, stop_time: float, h: float, h_internal: float | None) -> float:
    """Wall time [s] of fmpy.simulate_fmu (includes its extraction, loading and recording)."""
    start = {} if h_internal is None else {"h_internal": h_internal}
    t0 = time.perf_counter()
    simulate_fmu(str(path), stop_time=stop_time, step_size=h, output_interval=h, start_values=start,
                 fmi_type="CoSimulation")
    return time.perf_counter() - t0


def measure(name: str, stop_time: float, h: float, h_internal: float | None, repeat: int) -> tuple[float, float]:
    """Best-of-``repeat`` wall times [s] of the loop and of simulate_fmu for one FMU."""
    path = fmu_path(name)
    unzipdir = extract(str(path))
    try:
        slave = min(run_slave(path, unzipdir, stop_time, h, h_internal) for _ in range(repeat))
        sim = min(run_simulate(path, stop_time, h, h_internal) for _ in range(repeat))
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
    return slave, sim


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stop-time", type=float, default=10.0, help="horizon, s")
    parser.add_argument("--h-internal", type=float, default=None,
                        help="internal step of both FMUs, s (default: each FMU's own)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    h = 1e-3
    n = int(round(args.stop_time / h))
    times = {name: measure(name, args.stop_time, h, args.h_internal, args.repeat) for name in ARMS}
    internal = "each FMU's default" if args.h_internal is None else f"{args.h_internal:g} s"
    print(f"{n} steps of {h * 1e3:g} ms, h_internal = {internal}, best of {args.repeat}")
    for name, (slave, sim) in times.items():
        md = read_model_description(str(fmu_path(name)))
        own = {v.name: v.start for v in md.modelVariables}
        detail = f"h_internal {args.h_internal or float(own['h_internal']):g} s"
        if "control_rate" in own:
            detail += f", joint control {float(own['control_rate']):g} Hz"
        print(f"{name} ({detail}):")
        print(f"  FMU2Slave loop (setReal 17, doStep, getReal 41): {slave / n * 1e6:8.2f} us/step")
        print(f"  fmpy.simulate_fmu (same FMU and horizon):        {sim / n * 1e6:8.2f} us/step")
        print(f"  ratio simulate_fmu / FMU2Slave loop:            {sim / slave:8.2f}")
    (ideal_loop, ideal_sim), (real_loop, real_sim) = times["LWR4plus"], times["LWR4plusElastic"]
    print("ratio LWR4plusElastic / LWR4plus:")
    print(f"  FMU2Slave loop:                                 {real_loop / ideal_loop:8.2f}")
    print(f"  fmpy.simulate_fmu:                              {real_sim / ideal_sim:8.2f}")


if __name__ == "__main__":
    main()
