"""Table 1 bookkeeping (rcm_cosim.app.table1): the cases, the paper's values, the verdicts, the JSON
form (the runs themselves are in test_closedloop and `rcm-cosim table1`; the Markdown in
test_reporting_table1)."""

import json

import numpy as np

import pytest

from rcm_cosim.app import table1


def test_eight_cases_with_the_papers_values():
    assert len(table1.CASES) == 8
    assert {c.controller for c in table1.CASES} == {"decoupled", "mpc", "mpc-nofuzzy", "mpc-fuzzy"}
    assert table1.PAPER[("two", "sine", "mpc-fuzzy")] == (0.25, 0.15)
    for case in table1.CASES:
        s = table1.case_scenario(case, stop_time=1.0)
        assert s.trajectory.kind == case.trajectory
        assert s.controller.kind == table1.KIND[case.controller]
        assert s.disturbance.kind == ("none" if case.experiment == "one" else "paper")


def fake_rows(better_by):
    rows = []
    for c in table1.CASES:
        good = c.controller in ("mpc", "mpc-fuzzy")
        v = 0.1 if good else 0.1 + better_by
        rows.append(table1._row(c, {"rmse_traj_mm": v, "rmse_rcm_mm": v, "max_traj_mm": v, "max_rcm_mm": v}))
    return rows


@pytest.mark.parametrize("better_by,holds", [(0.05, True), (-0.05, False)], ids=["claims-hold", "claims-fail"])
def test_verdicts(better_by, holds):
    v = table1.verdicts(fake_rows(better_by))
    assert len(v) == 8 and all(x.holds is holds for x in v)


def test_json_fields():
    rows = fake_rows(0.05)
    table = table1.Table1(rows=rows, verdicts=table1.verdicts(rows), version="x", scenarios=["a"])
    d = json.loads(json.dumps(table.as_dict()))
    assert list(d) == ["rows", "verdicts", "version", "scenarios", "note"]  # no extras: no extras' keys
    for key in ("experiment", "trajectory", "controller", "rmse_traj_mm", "rmse_rcm_mm",
                "paper_rmse_traj_mm", "paper_rmse_rcm_mm"):
        assert key in d["rows"][0]
    assert d["verdicts"][0]["holds"] is True and d["note"] == table1.NOTE
    extra = table1.Table1(rows=rows, verdicts=[], version="x", scenarios=["a"],
                          equal_gain={"gain_per_s": 15.0, "rows": rows[:1], "verdicts": []})
    assert extra.as_dict()["equal_gain"]["rows"][0]["experiment"] == rows[0].experiment


def test_equal_gain_overrides_give_the_gain_on_every_axis():
    from rcm_cosim.laws import mpc
    from rcm_cosim.stability import models

    for case in table1.CASES:
        if case.experiment != "one":
            continue
        s = table1.case_scenario(case, overrides=table1.equal_gain_overrides(case))
        if case.controller == "decoupled":
            assert s.controller.decoupled["k_tip"] == s.controller.decoupled["k_rcm"] == table1.EQUAL_GAIN
        else:
            k = mpc.gains(models.mpc_params(s)).k_axis
            np.testing.assert_allclose(k, table1.EQUAL_GAIN, rtol=1e-9)


@pytest.mark.parametrize("jobs", [1, 2], ids=["in-process", "two-workers"])
def test_every_finished_case_is_reported_in_the_parent(tmp_path, jobs):
    cases = table1.CASES[:3]
    calls = []
    table = table1.run_table1(tmp_path, stop_time=0.05, jobs=jobs, cases=cases, extras=False,
                              on_progress=lambda *a: calls.append(a))
    assert len(table.rows) == 3 and table1.run_count(cases, extras=False) == 3
    assert all(total == 3 for _, _, total in calls)
    assert [done for _, done, _ in calls][-1] == 3
    ids = {f"main/{c.id}" for c in cases}
    if jobs == 1:  # each case as it starts, then the end
        assert calls == [(f"main/{c.id}", i, 3) for i, c in enumerate(cases)] + [("done", 3, 3)]
    else:  # each case as it finishes (in any order)
        assert [done for _, done, _ in calls] == [1, 2, 3] and {label for label, _, _ in calls} == ids


def test_run_count_with_extras():
    # the cases, again without the servo feedforward, experiment one at equal gains, the pivot command
    assert table1.run_count() == 8 + 8 + 4 + 2


def test_jobs_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="jobs must be >= 1, got 0"):
        table1.run_table1(tmp_path, jobs=0)
