"""Study: the packaged sweep ``robustness`` (both MPC controllers under model mismatch, latency and noise).

Calls the package only: rcm_cosim.scenario.sweep reads the sweep file
(``rcm_cosim/scenario/sweeps/robustness.toml``), rcm_cosim.app.sweep runs it on a local Dask cluster (one
worker process per core), rcm_cosim.reporting.sweep writes sweep.md and its figures. `rcm-cosim report`
runs `run_study(out_dir)`; ``rcm-cosim sweep robustness`` runs the same sweep from the command line.
"""

from __future__ import annotations

import sys
from pathlib import Path

from rcm_cosim.app.sweep import run_sweep
from rcm_cosim.reporting.sweep import write_sweep_report
from rcm_cosim.scenario.sweep import load_sweep

TITLE = "Robustness: MPC and MPC + fuzzy under model mismatch, command latency and sensor noise (a sweep)"

#: The packaged sweep this study runs.
SWEEP = "robustness"


def run_study(out_dir, on_progress=None, workers: int | None = None, overrides: dict | None = None) -> list:
    """Run the sweep into ``out_dir``; return the files written (sweep.md first).

    Parameters
    ----------
    out_dir : path-like
    on_progress : callable or None
        ``on_progress(label, done, total)`` per finished run (:data:`rcm_cosim.app.progress.ProgressFn`).
    workers : int or None
        Worker processes (default: one per core).
    overrides : dict or None
        Fields fixed for every run (a shorter ``run.stop_time`` for a quick look).
    """
    out = Path(out_dir)
    sweep = load_sweep(SWEEP, overrides)
    outcome = run_sweep(sweep, out, workers=workers, on_progress=on_progress)
    md = write_sweep_report(sweep, outcome.rows, out)
    return [md, out / "runs.csv", out / "runs.parquet"] + sorted(out.glob("sweep-*.png"))


if __name__ == "__main__":
    for f in run_study(sys.argv[1] if len(sys.argv) > 1 else "reports/robustness"):
        print(f)
