"""Table 1 bookkeeping (rcm_cosim.app.table1): the cases, the paper's values, the plants and seeds, the
statistics over the seeds, the verdicts, the JSON form, bad input, and short runs of the whole pipeline
(the Markdown is in test_reporting_table1, the study in test_studies_table1)."""

import json
import math

import numpy as np

import pytest

from rcm_cosim.app import table1
from rcm_cosim.app.closedloop import SafetyStop


def test_eight_cases_with_the_papers_values():
    assert len(table1.CASES) == 8
    assert {c.controller for c in table1.CASES} == {"decoupled", "mpc", "mpc-nofuzzy", "mpc-fuzzy"}
    assert table1.PAPER[("two", "sine", "mpc-fuzzy")] == (0.25, 0.15)
    for case in table1.CASES:
        s = table1.case_scenario(case, stop_time=1.0)
        assert s.trajectory.kind == case.trajectory
        assert s.controller.kind == table1.KIND[case.controller]
        assert s.disturbance.kind == ("none" if case.experiment == "one" else "paper")


def test_plant_overrides_name_the_interfaces_fields():
    # the earlier plant: the whole [plant] and [patient] sections, no wall
    assert table1.plant_overrides("ideal", 3, 0.2) == {"plant": {"profile": "ideal"}, "patient": {"wall": False}}
    assert table1.plant_overrides("lwr4plus", 3, 0.2) == {
        "plant.profile": "lwr4plus", "plant.seed": 3, "plant.mismatch_seed": 3, "plant.mass_scale": 0.2}
    with pytest.raises(table1.Table1Error, match="unknown plant 'rigid'; known: ideal, lwr4plus"):
        table1.plant_overrides("rigid", 1)
    # a scenario that sets the realistic arm's fields still runs on the ideal plant (which refuses them)
    from rcm_cosim.scenario import load, replace

    s = replace(load("experiment-one-sine"), **{"plant.mass_scale": 0.05, "plant.seed": 4,
                                                "patient.wall_stiffness": 800.0})
    ideal = replace(s, **table1.plant_overrides("ideal"))
    assert ideal.config["plant"]["profile"] == "ideal" and ideal.config["patient"]["wall"] is False
    real = replace(s, **table1.plant_overrides("lwr4plus", 3, 0.2))
    assert (real.config["plant"]["seed"], real.config["plant"]["mass_scale"]) == (3, 0.2)


class _Scenario:  # what mass_scale_for reads of a scenario: its resolved configuration
    def __init__(self, config):
        self.config = config


def test_mass_scale_comes_from_the_caller_the_scenario_or_the_stated_default():
    assert table1.mass_scale_for(_Scenario({}), None) == (table1.DEFAULT_MASS_SCALE, "table1 default")
    assert table1.mass_scale_for(_Scenario({"plant": {"mass_scale": 0.0}}), None) == (
        table1.DEFAULT_MASS_SCALE, "table1 default")
    assert table1.mass_scale_for(_Scenario({"plant": {"mass_scale": 0.03}}), None) == (0.03, "scenario")
    assert table1.mass_scale_for(_Scenario({"plant": {"mass_scale": 0.03}}), 0.0) == (0.0, "given")
    assert table1.DEFAULT_MASS_SCALE > 0


def _runs(values, errors=()):
    """Per-seed records: seed i+1 has RMSEs values[i] (mm) and a wall force of 10 * values[i] N."""
    return [{"seed": i + 1, "rmse_traj_mm": v, "rmse_rcm_mm": 2 * v, "max_traj_mm": 3 * v, "max_rcm_mm": 4 * v,
             "peak_wall_force_n": 10 * v, "error": "safety stop: joint 4" if i in errors else None}
            for i, v in enumerate(values)]


def test_a_row_holds_means_and_sample_std_over_the_finished_seeds():
    case = table1.CASES[0]
    values = [0.1, 0.4, 0.25, 1e6]  # the last seed failed: its number must not count
    row = table1.make_row(case, "lwr4plus", _runs(values, errors=(3,)))
    done = np.array(values[:3])
    assert row.plant == "lwr4plus" and row.seeds == 4 and row.failed == 1
    assert row.rmse_traj_mm == pytest.approx(done.mean(), rel=1e-15)
    assert row.rmse_traj_mm_std == pytest.approx(done.std(ddof=1), rel=1e-14)
    assert row.rmse_rcm_mm_std == pytest.approx((2 * done).std(ddof=1), rel=1e-14)
    assert row.max_rcm_mm == pytest.approx(4 * done.mean()) and row.peak_wall_force_n == pytest.approx(10 * done.mean())
    assert (row.paper_rmse_traj_mm, row.paper_rmse_rcm_mm) == table1.PAPER[
        (case.experiment, case.trajectory, case.controller)]
    one = table1.make_row(case, "ideal", [{"seed": None, "rmse_traj_mm": 0.2, "rmse_rcm_mm": 0.1,
                                           "max_traj_mm": 0.3, "max_rcm_mm": 0.2, "error": None}])
    assert one.seeds == 1 and one.rmse_traj_mm_std is None and one.peak_wall_force_n is None  # no wall
    none = table1.make_row(case, "lwr4plus", _runs([0.1, 0.2], errors=(0, 1)))
    assert none.rmse_traj_mm is None and none.rmse_traj_mm_std is None and none.failed == 2


def _pair(plant, exp, traj, better, worse, b_values, w_values, b_errors=()):
    cases = {c.controller: c for c in table1.CASES if (c.experiment, c.trajectory) == (exp, traj)}
    return [table1.make_row(cases[better], plant, _runs(b_values, b_errors)),
            table1.make_row(cases[worse], plant, _runs(w_values))]


def test_verdicts_on_the_mean_and_seed_by_seed():
    # lwr4plus: mpc wins in seeds 1 and 3, loses badly in seed 2: it loses on the mean, holds in 2 of 3
    rows = (_pair("lwr4plus", "one", "sine", "mpc", "decoupled", [0.1, 2.0, 0.1], [0.2, 0.2, 0.2])
            + _pair("ideal", "one", "sine", "mpc", "decoupled", [0.1], [0.2]))
    vs = {(v.plant, v.metric): v for v in table1.verdicts(rows)}
    assert len(vs) == 4
    real = vs[("lwr4plus", "rmse_traj_mm")]
    assert real.holds is False and (real.holds_in_seeds, real.seeds) == (2, 3)
    assert real.value == pytest.approx(2.2 / 3) and real.value_std == pytest.approx(np.std([0.1, 2.0, 0.1], ddof=1))
    ideal = vs[("ideal", "rmse_traj_mm")]
    assert ideal.holds is True and (ideal.holds_in_seeds, ideal.seeds) == (1, 1)
    changed = table1.changed_verdicts(table1.verdicts(rows))
    assert [(c["metric"], c["ideal"], c["lwr4plus"]) for c in changed] == [
        ("rmse_traj_mm", True, False), ("rmse_rcm_mm", True, False)]


def test_a_failed_run_loses_its_seed():
    rows = _pair("lwr4plus", "two", "zigzag", "mpc-fuzzy", "mpc-nofuzzy", [0.1, 0.1], [0.5, 0.5], b_errors=(1,))
    v = table1.verdicts(rows)[0]
    assert v.holds is True and (v.holds_in_seeds, v.seeds) == (1, 2)
    rows = _pair("lwr4plus", "two", "zigzag", "mpc-fuzzy", "mpc-nofuzzy", [0.1, 0.1], [0.5, 0.5], b_errors=(0, 1))
    v = table1.verdicts(rows)[0]
    assert v.holds is False and v.value is None and v.holds_in_seeds == 0


def test_json_fields():
    rows = (_pair("ideal", "one", "zigzag", "mpc", "decoupled", [0.1], [0.2])
            + _pair("lwr4plus", "one", "zigzag", "mpc", "decoupled", [0.1, 0.3], [0.2, 0.4]))
    table = table1.Table1(rows=rows, verdicts=table1.verdicts(rows), version="x", scenarios=["a"])
    d = json.loads(json.dumps(table.as_dict(), allow_nan=False))
    assert list(d) == ["rows", "verdicts", "findings", "version", "scenarios", "note", "setup"]  # no extras
    for key in ("experiment", "trajectory", "controller", "rmse_traj_mm", "rmse_rcm_mm", "max_traj_mm",
                "max_rcm_mm", "paper_rmse_traj_mm", "paper_rmse_rcm_mm", "plant", "seeds",
                "rmse_traj_mm_std", "rmse_rcm_mm_std", "peak_wall_force_n"):
        assert all(key in r for r in d["rows"]), key
    assert [r["plant"] for r in d["rows"]] == ["ideal", "ideal", "lwr4plus", "lwr4plus"]
    assert d["rows"][2]["seeds"] == 2 and d["rows"][2]["rmse_traj_mm_std"] == pytest.approx(math.sqrt(0.02))
    assert d["rows"][0]["rmse_traj_mm_std"] is None  # one run: no sample std
    assert d["verdicts"][0]["holds"] is True and d["note"] == table1.NOTE and "ddof = 1" in d["note"]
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


def test_the_papers_mpc_cost_is_a_variant_of_the_mpc_cases():
    assert table1.VARIANTS["paper-mpc-cost"] == {"controller.mpc.feedforward": False}
    groups = [(g, c.controller) for g, c, _, _ in table1._groups(table1.CASES, ("paper-mpc-cost",))]
    assert [ctl for g, ctl in groups if g == "paper-mpc-cost"] == [
        c.controller for c in table1.CASES if c.controller != "decoupled"]
    mpc_case = next(c for c in table1.CASES if c.controller == "mpc-fuzzy")
    s = table1.case_scenario(mpc_case, overrides=table1.VARIANTS["paper-mpc-cost"])
    assert s.controller.mpc["feedforward"] is False
    assert table1.case_scenario(mpc_case).controller.mpc["feedforward"] is True  # the main table's


def test_run_count():
    # per case: one ideal run and N realistic ones; the extras: every case without the servo feedforward,
    # the six MPC cases with the paper's cost, experiment one at equal gains, the pivot command
    assert table1.run_count() == 8 * (1 + 10) + (8 + 6 + 4 + 2) * (1 + 10)
    assert table1.run_count(seeds=2, extra_seeds=1) == 8 * 3 + 20 * 2
    assert table1.run_count(extras=False, seeds=2, plants=["ideal"]) == 8
    assert table1.run_count(extras=["pivot"], seeds=3) == 8 * 4 + 2 * 4


@pytest.mark.parametrize("kwargs,message", [
    ({"seeds": 0}, "seeds must be a whole number >= 1 .* got 0"),
    ({"seeds": -3}, "seeds must be a whole number >= 1 .* got -3"),
    ({"seeds": 2.5}, "seeds must be a whole number >= 1 .* got 2.5"),
    ({"seeds": True}, "seeds must be a whole number >= 1 .* got True"),
    ({"extra_seeds": 0}, "extra_seeds must be a whole number >= 1 .* got 0"),
    ({"mass_scale": -0.1}, r"mass_scale \(relative std of the plant's mismatch\) must be a finite number >= 0, got -0.1"),
    ({"mass_scale": float("nan")}, "mass_scale .* must be a finite number >= 0, got nan"),
    ({"extras": ["paper-cost"]}, "unknown extras 'paper-cost'; known: no-servo-feedforward, paper-mpc-cost, "
                                 "equal-gain, pivot"),
    ({"plants": []}, "plants must be some of ideal, lwr4plus, got none"),
    ({"plants": ["ideal", "real"]}, "plants must be some of ideal, lwr4plus, got 'ideal', 'real'"),
], ids=["seeds-0", "seeds-negative", "seeds-fraction", "seeds-bool", "extra-seeds-0", "mass-scale-negative",
        "mass-scale-nan", "extras-unknown", "plants-none", "plants-unknown"])
def test_bad_arguments_are_refused_before_any_run(tmp_path, kwargs, message):
    with pytest.raises(table1.Table1Error, match=message):
        table1.run_table1(tmp_path / "t", **kwargs)
    assert not (tmp_path / "t").exists()


def test_jobs_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="jobs must be >= 1, got 0"):
        table1.run_table1(tmp_path, jobs=0)


@pytest.mark.parametrize("jobs", [1, 2], ids=["in-process", "two-workers"])
def test_every_finished_run_is_reported_in_the_parent(tmp_path, jobs):
    cases = table1.CASES[:2]
    calls = []
    table = table1.run_table1(tmp_path, stop_time=0.05, jobs=jobs, cases=cases, extras=False, seeds=2,
                              on_progress=lambda *a: calls.append(a))
    total = table1.run_count(cases, extras=False, seeds=2)
    assert total == 6 and len(table.rows) == 4 and len(table.runs) == 6
    assert [(r.plant, r.seeds) for r in table.rows] == [("ideal", 1), ("ideal", 1), ("lwr4plus", 2), ("lwr4plus", 2)]
    assert all(t == total for _, _, t in calls) and [d for _, d, _ in calls][-1] == total
    labels = {f"main/{plant}/{c.id}" for c in cases for plant in ("ideal", "lwr4plus-seed01", "lwr4plus-seed02")}
    if jobs == 1:  # each run as it starts, then the end
        assert [label for label, _, _ in calls] == [r.group + "/" + r.out_dir.parent.name + "/" + r.case.id
                                                    for r in table.runs] + ["done"]
    else:  # each run as it finishes (in any order)
        assert [d for _, d, _ in calls] == list(range(1, total + 1)) and {lab for lab, _, _ in calls} == labels
    for run in table.runs:  # the folders, and which keep their signals for the figures
        assert run.out_dir.parent.parent == tmp_path / "cases" and (run.out_dir / "summary.json").exists()
        assert (run.out_dir / "signals.csv").exists() is (run.seed in (None, 1)) is run.figures
        config = json.loads((run.out_dir / "summary.json").read_text())["configuration"]
        assert config["plant"]["profile"] == run.plant
        if run.plant == "lwr4plus":
            assert config["plant"]["seed"] == config["plant"]["mismatch_seed"] == run.seed
            assert config["plant"]["mass_scale"] == table1.DEFAULT_MASS_SCALE
    setup = table.setup
    assert setup["seeds"] == [1, 2] and setup["mass_scale"] == table1.DEFAULT_MASS_SCALE
    assert setup["mass_scale_source"] == ["table1 default"] and "ddof = 1" in setup["statistics"]


def test_a_failed_run_is_a_result_and_the_others_go_on(tmp_path, monkeypatch):
    real = table1.simulate

    def stop_seed_two(scenario, out_dir=None, **kw):
        if "lwr4plus-seed02" in str(out_dir):
            raise SafetyStop("safety stop: joint 4 at 2.31 rad/s exceeds its limit 2.23 rad/s (128 deg/s) "
                             "at t = 0.012 s", component="lwr", time=0.012)
        result = real(scenario, out_dir=out_dir, **kw)
        if "lwr4plus-seed01" in str(out_dir):  # a stand-in for the patient's wall force in summary.json
            path = out_dir / "summary.json"
            path.write_text(json.dumps({**json.loads(path.read_text()), "peak_wall_force_n": 2.5}))
        return result

    monkeypatch.setattr(table1, "simulate", stop_seed_two)
    table = table1.run_table1(tmp_path, stop_time=0.05, jobs=1, cases=table1.CASES[:1], extras=False, seeds=2)
    real_row = next(r for r in table.rows if r.plant == "lwr4plus")
    assert real_row.failed == 1 and real_row.seeds == 2 and real_row.rmse_traj_mm is not None
    assert "safety stop: joint 4" in real_row.runs[1]["error"] and real_row.runs[0]["error"] is None
    assert real_row.peak_wall_force_n == 2.5 and real_row.runs[0]["peak_wall_force_n"] == 2.5  # seed 1 only
    stopped = tmp_path / "cases" / "lwr4plus-seed02" / table1.CASES[0].id
    assert json.loads((stopped / "run_error.json").read_text())["exception"] == "SafetyStop"
