"""Sweep files (rcm_cosim.scenario.sweep): reading, the malformed-sweep messages naming the line, the
expansion into runs and its seeding (no run is made here; tests/test_app_sweep.py runs them)."""

import numpy as np
import pytest

from rcm_cosim.scenario.sweep import SweepError, draw, expand, line_of, load_sweep, packaged_sweeps, parse_sweep

GOOD = """\
scenario = "experiment-two-sine"
[set]
"run.stop_time" = 0.2
[grid]
"controller.kind" = ["mpc", "mpc-fuzzy"]
"plant.command_latency" = [1, 2, 3]
[random]
"plant.mass_scale" = { uniform = [0.05, 0.15] }
"plant.seed" = { integers = [0, 1000000] }
[sweep]
samples = 4
seed = 1
"""


def test_a_good_sweep_reads_with_its_axes_and_size():
    s = parse_sweep(GOOD, "good.toml")
    assert s.axes == ("controller.kind", "plant.command_latency", "plant.mass_scale", "plant.seed")
    assert (s.points, s.samples, len(s)) == (6, 4, 24)
    assert s.base.stop_time == 0.2 and s.fixed == {"run.stop_time": 0.2}
    assert s.random["plant.mass_scale"] == ("uniform", (0.05, 0.15))


def test_runs_cover_the_grid_in_order_with_the_same_draws_at_every_point():
    s = parse_sweep(GOOD, "good.toml")
    runs = expand(s)
    assert [r.index for r in runs] == list(range(24))
    assert [r.values["controller.kind"] for r in runs[:12]] == ["mpc"] * 12  # the first axis slowest
    assert [r.values["plant.command_latency"] for r in runs[:12:4]] == [1, 2, 3]
    by_sample = {}
    for r in runs:
        draws = (r.values["plant.mass_scale"], r.values["plant.seed"])
        by_sample.setdefault(r.sample, set()).add(draws)
    assert all(len(d) == 1 for d in by_sample.values())  # common random numbers across grid points
    assert len({d for v in by_sample.values() for d in v}) == 4  # samples differ
    for r in runs:
        assert 0.05 <= r.values["plant.mass_scale"] < 0.15
        assert isinstance(r.values["plant.seed"], int) and 0 <= r.values["plant.seed"] < 1_000_000
    # each run's scenario carries its values
    sc = runs[13].scenario(s)
    assert sc.controller.kind == "mpc-fuzzy" and sc.plant.command_latency == runs[13].values["plant.command_latency"]
    assert sc.plant.mass_scale == runs[13].values["plant.mass_scale"] and sc.stop_time == 0.2


def test_a_draw_depends_on_the_seed_sample_and_axis_only():
    a = draw("uniform", (0.0, 1.0), 1, 3, "plant.mass_scale")
    assert a == draw("uniform", (0.0, 1.0), 1, 3, "plant.mass_scale")  # whatever was drawn before
    assert a != draw("uniform", (0.0, 1.0), 2, 3, "plant.mass_scale")
    assert a != draw("uniform", (0.0, 1.0), 1, 4, "plant.mass_scale")
    assert a != draw("uniform", (0.0, 1.0), 1, 3, "plant.other")
    # adding an axis leaves the other axes' draws as they were
    more = GOOD.replace('[sweep]', '"plant.mismatch_seed" = { integers = [0, 9] }\n[sweep]')
    old, new = expand(parse_sweep(GOOD, "a.toml")), expand(parse_sweep(more, "b.toml"))
    assert [r.values["plant.mass_scale"] for r in old] == [r.values["plant.mass_scale"] for r in new]
    # the distributions: normal and choice
    xs = [draw("normal", (2.0, 0.5), 0, j, "x") for j in range(2000)]
    assert abs(np.mean(xs) - 2.0) < 0.05 and abs(np.std(xs) - 0.5) < 0.05
    assert {draw("choice", ("a", "b"), 0, j, "x") for j in range(50)} == {"a", "b"}


@pytest.mark.parametrize("old, new, line, words", [
    ('"controller.kind" = ["mpc", "mpc-fuzzy"]', '"controller.kin" = ["mpc"]', 5,
     "[grid] 'controller.kin': unknown scenario field"),
    ('"controller.kind" = ["mpc", "mpc-fuzzy"]', '"controller.kind" = []', 5, "empty grid axis"),
    ('"controller.kind" = ["mpc", "mpc-fuzzy"]', '"controller.kind" = "mpc"', 5, "a grid axis is a list"),
    ('"controller.kind" = ["mpc", "mpc-fuzzy"]', '"controller.kind" = ["mpc", "mpc"]', 5, "repeated value"),
    ('"controller.kind" = ["mpc", "mpc-fuzzy"]', '"controller.kind" = ["mpc", "pid"]', 5,
     "'pid' is not one of decoupled, mpc, mpc-fuzzy"),
    ('{ uniform = [0.05, 0.15] }', '{ uniform = [0.5, 0.15] }', 8, "low = 0.5 must be < high = 0.15"),
    ('{ uniform = [0.05, 0.15] }', '{ gauss = [0.5, 0.15] }', 8, "a random axis is one distribution"),
    ('{ uniform = [0.05, 0.15] }', '{ uniform = [0.05] }', 8, "two finite numbers"),
    ('{ uniform = [0.05, 0.15] }', '{ uniform = [0.05, 1.5] }', 8, "must be <= 1"),
    ('{ integers = [0, 1000000] }', '{ integers = [0.5, 10] }', 9, "whole numbers"),
    ('{ integers = [0, 1000000] }', '{ normal = [0, -1] }', 9, "std = -1 must be > 0"),
    ('"run.stop_time" = 0.2', '"run.stop_time" = -1', 3, "[set] 'run.stop_time'"),
    ('"run.stop_time" = 0.2', '"run.stop_time" = 0.2\n"plant.seed" = 3', 4, "swept and also fixed"),
    ("samples = 4", "samples = 0", 11, "[sweep] 'samples': must be a whole number >= 1"),
    ("seed = 1", "sed = 1", 12, "[sweep] 'sed': unknown key"),
    ("[sweep]", "[sweeps]", 10, "'sweeps': unknown key"),
    ('scenario = "experiment-two-sine"', 'scenario = "no-such-scenario"', 1, "unknown scenario 'no-such-scenario'"),
])
def test_malformed_sweeps_are_refused_naming_the_line(old, new, line, words):
    assert old in GOOD
    with pytest.raises(SweepError) as exc:
        parse_sweep(GOOD.replace(old, new), "bad.toml")
    assert str(exc.value).startswith(f"bad.toml, line {line}: "), str(exc.value)
    assert words in str(exc.value)


def test_sweeps_with_nothing_to_sweep_or_repeated_samples_are_refused():
    with pytest.raises(SweepError, match="nothing to sweep"):
        parse_sweep('scenario = "experiment-two-sine"\n', "none.toml")
    with pytest.raises(SweepError, match=r"line 5: \[sweep\] 'samples': samples = 3 but no \[random\] axis"):
        parse_sweep('scenario = "experiment-two-sine"\n[grid]\n"controller.kind" = ["mpc"]\n[sweep]\nsamples = 3\n',
                    "s.toml")
    with pytest.raises(SweepError, match="not valid TOML"):
        parse_sweep("scenario = \n", "t.toml")


def test_unquoted_dotted_names_and_free_form_fmu_tables_are_fields():
    s = parse_sweep('scenario = "experiment-two-sine"\n[grid]\nrun.stop_time = [0.1, 0.2]\n'
                    '"robot.fmu.damping_ratio[1]" = [0.7]\n', "u.toml")
    assert s.axes == ("run.stop_time", "robot.fmu.damping_ratio[1]")


def test_command_line_overrides_join_the_fixed_fields_but_not_the_axes():
    s = parse_sweep(GOOD, "good.toml", overrides={"run.stop_time": 0.1})
    assert s.base.stop_time == 0.1 and s.overrides == {"run.stop_time": 0.1}
    with pytest.raises(SweepError, match=r"line 5: \[grid\] 'controller.kind': is swept by this file"):
        parse_sweep(GOOD, "good.toml", overrides={"controller.kind": "mpc"})


def test_line_of_finds_keys_in_their_table():
    text = 'a = 1\n[grid]\n"x.y" = [1]\n[random]\n"x.y" = 2\n'
    assert line_of(text, "grid", "x.y") == 3 and line_of(text, "random", "x.y") == 5
    assert line_of(text, "", "a") == 1 and line_of(text, "grid", "nope") == 2


def test_the_packaged_robustness_sweep_reads(tmp_path):
    assert "robustness" in packaged_sweeps()
    s = load_sweep("robustness")
    assert s.source == "rcm_cosim/scenario/sweeps/robustness.toml"
    assert set(s.grid) == {"controller.kind", "plant.command_latency"}
    assert {"plant.mass_scale", "plant.seed", "plant.mismatch_seed"} <= set(s.random)
    with pytest.raises(SweepError, match="unknown sweep 'robust'"):
        load_sweep("robust")
    path = tmp_path / "mine.toml"
    path.write_text(GOOD)
    assert len(load_sweep(path)) == 24
    with pytest.raises(SweepError, match="cannot read"):
        load_sweep(tmp_path / "missing.toml")
