"""The robustness study (rcm_cosim.studies.robustness): the packaged sweep run short, its report written."""

import pyarrow.parquet as pq

from rcm_cosim.studies import robustness


def test_the_study_runs_the_packaged_sweep_and_writes_its_report(tmp_path):
    seen = []
    files = robustness.run_study(tmp_path, on_progress=lambda *a: seen.append(a), workers=2,
                                 overrides={"run.stop_time": 0.05})
    assert files[0] == tmp_path / "sweep.md" and all(f.is_file() for f in files)
    rows = pq.read_table(tmp_path / "runs.parquet").to_pylist()
    assert len(rows) == 32 and {r["controller.kind"] for r in rows} == {"mpc", "mpc-fuzzy"}
    assert all(r["status"] == "ok" for r in rows), [r["message"] for r in rows if r["status"] != "ok"]
    assert seen[-1][1:] == (32, 32)
    assert "Sweep robustness" in files[0].read_text()
