"""Sweep throughput on Dask with 1 and 2 worker processes, in one run, on the same small sweep.

The sweep: experiment two's sine path, both MPC controllers, ``--samples`` sensor-noise seeds each,
``--stop-time`` s per run (default 16 runs of 1 s). For each worker count a fresh LocalCluster is
started and every worker is warmed up first (one short closed loop: imports, FMU loading), so the
timed part is the sweep alone: from the first submit to the last row written (rcm_cosim.app.sweep).

Printed per worker count: the sweep's wall time, its throughput (runs per minute) and Dask's overhead
per run, ``(wall time x workers - the runs' own wall time) / runs`` (s): what the engine costs beyond
the runs (scheduling, transfers, the results tables) when every worker is busy; then the ratio of the
throughputs (2 workers / 1; at most 2 on 2 cores, less when other work shares the cores) and the round
trip of an empty task (submit to result) on the 2-worker cluster.

Usage::

    python benchmarks/bench_sweep.py [--stop-time 1.0] [--samples 8]
"""

from __future__ import annotations

import argparse
import logging
import statistics
import tempfile
import time

from distributed import Client, LocalCluster

from rcm_cosim.app.sweep import run_sweep
from rcm_cosim.plants.build import ensure_fmus
from rcm_cosim.scenario.sweep import parse_sweep

SWEEP = """\
scenario = "experiment-two-sine"
[set]
"run.stop_time" = {stop_time}
[grid]
"controller.kind" = ["mpc", "mpc-fuzzy"]
[random]
"plant.seed" = {{ integers = [0, 1000000] }}
[sweep]
samples = {samples}
seed = 1
"""


def _warm_up() -> None:
    """One short closed loop in a worker: the imports and the FMUs' first load happen here."""
    from rcm_cosim.app.closedloop import simulate  # noqa: PLC0415 - runs in the worker
    from rcm_cosim.scenario import load, replace  # noqa: PLC0415

    simulate(replace(load("experiment-two-sine"), **{"run.stop_time": 0.02}), progress=False)


def _noop(i):
    return i


def timed(sweep, workers: int) -> dict:
    """Wall time (s) of the sweep on a fresh cluster of ``workers`` warmed-up processes, and its rows."""
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.run(_warm_up)
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            outcome = run_sweep(sweep, out, client=client)
            wall = time.perf_counter() - t0
        trip = None
        if workers > 1:
            times = []
            for i in range(50):
                t = time.perf_counter()
                client.submit(_noop, i, pure=False).result()
                times.append(time.perf_counter() - t)
            trip = statistics.median(times)
    bad = [r for r in outcome.rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"{len(bad)} runs did not finish: {bad[0]['message']}")
    busy = sum(r["wall_time_s"] for r in outcome.rows)
    n = len(outcome.rows)
    return {"wall": wall, "per_min": 60.0 * n / wall, "overhead": (wall * workers - busy) / n, "run": busy / n,
            "trip": trip}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stop-time", type=float, default=1.0, help="simulated time per run (s)")
    ap.add_argument("--samples", type=int, default=8, help="noise seeds per controller")
    args = ap.parse_args()
    ensure_fmus()
    sweep = parse_sweep(SWEEP.format(stop_time=args.stop_time, samples=args.samples), "bench_sweep")
    print(f"sweep: {len(sweep)} runs of {args.stop_time:g} s (experiment-two-sine, mpc and mpc-fuzzy)")
    res = {w: timed(sweep, w) for w in (1, 2)}
    for w, r in res.items():
        print(f"{w} worker{'s' if w > 1 else ' '}: {r['wall']:.1f} s, {r['per_min']:.1f} runs/min, run "
              f"{r['run']:.2f} s on average, Dask's overhead {1e3 * r['overhead']:.0f} ms per run")
    print(f"throughput ratio 2 workers / 1: {res[2]['per_min'] / res[1]['per_min']:.2f}")
    print(f"empty task round trip (2 workers): {1e3 * res[2]['trip']:.1f} ms (median of 50)")


if __name__ == "__main__":
    main()
