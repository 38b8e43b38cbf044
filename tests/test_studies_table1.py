"""The Table 1 study (rcm_cosim.studies.table1) end to end on two cases, two seeds and one variant, with
very short runs: the files it writes and what table1.json records (the full study runs in `rcm-cosim
report`)."""

import json

import pytest

from rcm_cosim.app import table1 as app
from rcm_cosim.studies import table1


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    calls = []
    cases = [c for c in app.CASES if (c.experiment, c.trajectory) == ("one", "zigzag")]
    table, files = table1.run(out, stop_time=0.05, jobs=2, extras=["paper-mpc-cost"], seeds=2, cases=cases,
                              mass_scale=0.05, on_progress=lambda *a: calls.append(a))
    return out, table, files, calls


def test_files_and_progress(study):
    out, _, files, calls = study
    names = [f.name for f in files]
    assert names == ["table1.md", "table1.json", "experiment-one-zigzag.png", "experiment-one-zigzag-lwr4plus.png"]
    assert all(f.exists() for f in files)
    total = 2 * 3 + 1 * 3 + 2  # two cases and the MPC's paper cost, each ideal + 2 seeds; margins; files
    assert [d for _, d, _ in calls][-1] == total and all(t == total for _, _, t in calls)
    # the figures of the ideal runs and of the first seed; the second seed keeps only its summary
    assert (out / "cases" / "lwr4plus-seed01" / "one-zigzag-mpc" / "path.png").exists()
    second = out / "cases" / "lwr4plus-seed02" / "one-zigzag-mpc"
    assert (second / "summary.json").exists() and not (second / "signals.csv").exists()
    assert not (second / "path.png").exists()


def test_table1_json_records_both_plants_and_the_spread(study):
    out, table, _, _ = study
    data = json.loads((out / "table1.json").read_text())
    assert [(r["plant"], r["controller"], r["seeds"]) for r in data["rows"]] == [
        ("ideal", "decoupled", 1), ("ideal", "mpc", 1), ("lwr4plus", "decoupled", 2), ("lwr4plus", "mpc", 2)]
    for r in data["rows"]:
        assert set(app.MEAN_FIELDS) | {"rmse_traj_mm_std", "rmse_rcm_mm_std"} <= set(r)
        if r["plant"] == "lwr4plus":  # the mean and the sample std of the seeds' own summaries
            seeds = [json.loads((out / "cases" / f"lwr4plus-seed0{i}" / f"one-zigzag-{r['controller']}"
                                 / "summary.json").read_text())["rmse_traj_mm"] for i in (1, 2)]
            assert r["rmse_traj_mm"] == pytest.approx(sum(seeds) / 2, rel=1e-12)
            assert r["rmse_traj_mm_std"] == pytest.approx(abs(seeds[0] - seeds[1]) / 2 ** 0.5, rel=1e-9)
    setup = data["setup"]
    assert setup["mass_scale"] == 0.05 and setup["mass_scale_source"] == ["given"] and setup["seeds"] == [1, 2]
    variant = data["variants"]["paper-mpc-cost"]
    assert variant["overrides"] == {"controller.mpc.feedforward": False}
    assert {r["controller"] for r in variant["rows"]} == {"mpc"}
    assert {(v["plant"], v["better"], v["than"]) for v in variant["verdicts"]} == {
        ("ideal", "mpc", "decoupled"), ("lwr4plus", "mpc", "decoupled")}
    assert "margins" in data and "findings" in data
    md = (out / "table1.md").read_text()
    assert "## Variant paper-mpc-cost" in md and "over 2 seeds per case" in md and "plant.mass_scale = 0.05" in md


def test_run_study_lists_its_files(tmp_path, monkeypatch):
    seen = {}

    def fake_run(out, on_progress=None):
        seen["out"] = out
        for name in ("table1.md", "table1.json", "experiment-one-sine.png", "experiment-one-sine-lwr4plus.png"):
            (out / name).write_text("x")

    monkeypatch.setattr(table1, "run", fake_run)
    files = table1.run_study(tmp_path)
    assert seen["out"] == tmp_path
    assert [f.name for f in files] == ["table1.md", "table1.json", "experiment-one-sine-lwr4plus.png",
                                       "experiment-one-sine.png"]
