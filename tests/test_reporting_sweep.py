"""A sweep's report (rcm_cosim.reporting.sweep) from rows made here: the statistics per grid point
against NumPy's, the failures listed, the figures and sweep.md written."""

import numpy as np
import pytest

from rcm_cosim.reporting import sweep as report
from rcm_cosim.scenario.sweep import expand, parse_sweep

TEXT = """\
scenario = "experiment-two-sine"
[grid]
"controller.kind" = ["mpc", "mpc-fuzzy"]
[random]
"plant.mass_scale" = { uniform = [0.0, 0.2] }
[sweep]
samples = 5
"""


def _rows(sweep):
    rows = []
    for r in expand(sweep):
        ms = r.values["plant.mass_scale"]
        failed = r.index in (3, 7)
        rows.append({"index": r.index, "point": r.point, "sample": r.sample, **r.values,
                     "rmse_traj_mm": None if failed else 0.2 + ms + r.point, "rmse_rcm_mm": None if failed else 0.1,
                     "max_traj_mm": None, "max_rcm_mm": None, "peak_wall_force_n": None, "rms_wall_force_n": None,
                     "status": "diverged" if r.index == 7 else ("failed" if failed else "ok"),
                     "message": "boom\nmore" if failed else "", "wall_time_s": 1.0, "worker": "w"})
    return rows


def test_the_response_holds_each_points_statistics_and_failures():
    sweep = parse_sweep(TEXT, "r.toml")
    rows = _rows(sweep)
    res = report.sweep_response(sweep, rows)
    assert res.points == ["kind = mpc", "kind = mpc-fuzzy"]
    assert res.metrics == ("rmse_traj_mm", "rmse_rcm_mm")  # the others have no value
    mpc = [r["rmse_traj_mm"] for r in rows if r["point"] == 0 and r["status"] == "ok"]
    s = res.stats["rmse_traj_mm"]["kind = mpc"]
    assert s["n"] == 4 and s["mean"] == pytest.approx(np.mean(mpc)) and s["std"] == pytest.approx(np.std(mpc, ddof=1))
    assert s["median"] == pytest.approx(np.median(mpc)) and (s["min"], s["max"]) == (min(mpc), max(mpc))
    assert res.counts == {"kind = mpc": {"ok": 4, "failed": 1, "diverged": 0},
                          "kind = mpc-fuzzy": {"ok": 4, "failed": 0, "diverged": 1}}
    assert [(f["index"], f["status"], f["message"]) for f in res.failures] == [(3, "failed", "boom"),
                                                                                (7, "diverged", "boom")]
    assert res.axes["plant.mass_scale"]["kind = mpc"] == [r["plant.mass_scale"] for r in rows
                                                          if r["point"] == 0 and r["status"] == "ok"]


def test_the_report_and_its_figures_are_written(tmp_path):
    sweep = parse_sweep(TEXT, "r.toml")
    path = report.write_sweep_report(sweep, _rows(sweep), tmp_path)
    md = path.read_text()
    for name in ("sweep-by-point.png", "sweep-vs-plant.mass_scale.png", "sweep-status.png"):
        assert (tmp_path / name).stat().st_size > 1000 and f"]({name})" in md
    assert "10 runs (2 grid points x 5 samples, seed 0)" in md and "8 ok, 1 failed, 1 diverged" in md
    assert "| 7 | kind = mpc-fuzzy | diverged | boom |" in md
