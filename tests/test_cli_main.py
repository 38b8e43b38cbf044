"""Tests of rcm_cosim.cli.main: run writes its files (scenario or any FMU); bad input gives one clear
message and exit status 2."""

import json
import re

import pytest

from rcm_cosim.cli.main import build_parser, main
from rcm_cosim.cosim import Recording, describe
from rcm_cosim.cosim import master as master_mod
from rcm_cosim.model.lwr4plus import LWR4PLUS
from rcm_cosim.plants.build import ensure_fmus, ensure_fmus3
from test_system import declared_toy


def test_run_writes_signals_summary_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "experiment-one-sine", "--out", str(out), "--stop-time", "0.4", "--quiet",
                 "--set", "controller.dt=0.002"]) == 0
    assert "RMSE traj" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["configuration"]["controller"]["dt"] == 0.002
    for name in ("signals.csv", "path.png", "errors.png"):
        assert (out / name).stat().st_size > 0


@pytest.mark.parametrize("argv,needle", [
    (["run", "no-such-scenario"], "unknown scenario"),
    (["run", "experiment-one-sine", "--set", "controller.kind=pid"], "controller.kind"),
    (["run", "experiment-one-sine", "--set", "nonsense"], "FIELD=VALUE"),
], ids=["unknown-scenario", "bad-field", "bad-set"])
def test_bad_input_is_reported(tmp_path, capsys, argv, needle):
    assert main(argv + ["--out", str(tmp_path / "x")]) == 2
    assert needle in capsys.readouterr().err


# -- any FMU through the master ------------------------------------------------------------------


@pytest.fixture(scope="module")
def plants():
    return ensure_fmus(), ensure_fmus3()


@pytest.mark.parametrize("version", [0, 1], ids=["fmi2", "fmi3"])
@pytest.mark.parametrize("me", [False, True], ids=["cs", "me"])
def test_run_any_fmu_writes_every_output(plants, tmp_path, capsys, version, me):
    fmu = plants[version]["OrganMotion"]
    out = tmp_path / "fmu"
    argv = ["run", str(fmu), "--out", str(out), "--stop-time", "0.05", "--quiet"]
    if me:
        argv += ["--model-exchange", "--integrator", "rk4"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "step 0.001 s (step 0.001 s from the FMU's default experiment)" in text and "51 rows" in text
    rec = Recording.from_csv(out / "signals.csv")
    info = describe(fmu)
    assert list(rec.names) == [v.name for v in info.variables.values() if v.causality == "output"]
    assert rec.unit("f_contact[1]") == "N" and rec.time[-1] == 0.05


def test_fmu_that_asks_to_terminate_exits_0(tmp_path, capsys, monkeypatch):
    from test_master import StopsAt

    toy = declared_toy(tmp_path / "toy")
    real = master_mod.open_fmu
    monkeypatch.setattr(master_mod, "open_fmu", lambda p, n, **kw: StopsAt(real(p, n, **kw), 0.5, 1.0))
    assert main(["run", str(toy), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "FMU 'Toy' asked to end the simulation at t = 0.501 s; last row at t = 0.501 s" in text
    assert Recording.from_csv(tmp_path / "out" / "signals.csv").time[-1] == 0.501
    assert not (tmp_path / "out" / "run_error.json").exists()


@pytest.mark.parametrize("argv,needle", [
    (["run", "experiment-one-sine", "--step", "0.01"], "rcm-cosim run: error: --step: only for an FMU (MODEL.fmu)"),
    (["run", "x.fmu", "--set", "run.stop_time=1"], "rcm-cosim run: error: --set: only for a scenario"),
    (["run", "missing.fmu"], "rcm-cosim run: error: FMU file not found"),
    (["run", "FMU", "--integrator", "rk4"], "rcm-cosim run: error: --integrator: only with --model-exchange"),
], ids=["step-for-scenario", "set-for-fmu", "missing-fmu", "integrator-without-me"])
def test_fmu_options_are_checked(plants, tmp_path, capsys, argv, needle):
    argv = [str(plants[0]["LWR4plus"]) if a == "FMU" else a for a in argv]
    assert main(argv + ["--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_failed_run_exits_2_with_the_fmu_error(tmp_path, capsys):
    toy = declared_toy(tmp_path / "toy")
    assert main(["run", str(toy), "--out", str(tmp_path / "out"), "--stop-time", "0.01", "--step", "0.003"]) == 2
    assert "is not an integer multiple of h = 0.003 s" in capsys.readouterr().err


def test_help_documents_the_exit_status(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "exit status: 0 done" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "2 user, scenario or run error" in text and "--model-exchange" in text and "span / 500" in text


def test_stair_fmu_that_terminates_exits_0(test_fmus, tmp_path, capsys):
    out = tmp_path / "stair"
    assert main(["run", str(test_fmus[("Stair", "3.0")]), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "FMU 'Stair' asked to end the simulation at t = 3.5 s" in text and "36 rows" in text
    assert not (out / "run_error.json").exists()


def test_jobs_must_be_at_least_one(tmp_path, capsys):
    assert main(["table1", "--jobs", "0", "--out", str(tmp_path / "t")]) == 2
    assert "rcm-cosim table1: error: --jobs must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "t").exists()


@pytest.mark.parametrize("argv,message", [
    (["--seeds", "0"], "--seeds must be >= 1 (the realistic plant's noise and mismatch draws per case), got 0"),
    (["--seeds", "-2"], "--seeds must be >= 1 (the realistic plant's noise and mismatch draws per case), got -2"),
    (["--extra-seeds", "0"], "--extra-seeds must be >= 1"),
    (["--mass-scale", "-0.1"], "--mass-scale must be a finite number >= 0 (relative std of the plant's mismatch), "
                               "got -0.1"),
    (["--mass-scale", "nan"], "--mass-scale must be a finite number >= 0"),
    (["--no-extras", "--extras", "pivot"], "--no-extras and --extras: give one of them"),
], ids=["seeds-0", "seeds-negative", "extra-seeds-0", "mass-scale-negative", "mass-scale-nan", "extras-twice"])
def test_table1_refuses_bad_seeds_and_mass_scale(tmp_path, capsys, argv, message):
    assert main(["table1", *argv, "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"rcm-cosim table1: error: {message}") and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "t").exists()


def test_table1_seeds_must_be_a_number(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:  # argparse's own message and status 2
        main(["table1", "--seeds", "ten", "--out", str(tmp_path / "t")])
    assert exc.value.code == 2 and "--seeds: invalid int value: 'ten'" in capsys.readouterr().err


def test_long_commands_take_quiet():
    for argv in (["table1", "--quiet"], ["report", "--quiet"], ["analyse", "--out", "x", "--quiet"]):
        assert build_parser().parse_args(argv).quiet


def test_a_safety_stop_of_the_arm_exits_1_with_its_message_and_the_partial_signals(tmp_path, capsys):
    """A path ten times too fast for the realistic arm (the zig-zag in 0.3 s instead of 10 s): a joint
    passes its speed limit, the arm's safety stop ends the run."""
    out = tmp_path / "stop"
    status = main(["run", "experiment-one-zigzag", "--out", str(out), "--stop-time", "1", "--quiet",
                   "--set", "trajectory.duration=0.3", "--set", "trajectory.hold=0.1"])
    err = capsys.readouterr().err
    assert status == 1
    line = next(x for x in err.splitlines() if x.startswith("rcm-cosim run: "))
    m = re.search(r"the arm's safety stop ended the run: joint (\d) at (-?[0-9.]+) rad/s exceeds its limit "
                  r"([0-9.]+) rad/s \(\d+ deg/s\) at t = ([0-9.]+) s; signals.csv \((\d+) rows up to t = ([0-9.]+) s\) "
                  r"kept in ", line)
    assert m, line
    joint, speed, limit, t_stop, rows, t_last = (int(m[1]), float(m[2]), float(m[3]), float(m[4]), int(m[5]),
                                                 float(m[6]))
    assert limit == pytest.approx(LWR4PLUS.links[joint - 1].qd_max, rel=1e-5) and abs(speed) > limit
    assert "Traceback" not in err and 0.1 < t_stop < 1.0 and t_last <= t_stop < t_last + 0.001 + 1e-9
    rec = Recording.from_csv(out / "signals.csv")
    assert len(rec) == rows and rec.time[-1] == pytest.approx(t_last)
    # the joint was already close to its limit in the last row recorded (true link velocity)
    assert abs(rec[f"lwr.qd[{joint}]"][-1]) > 0.8 * limit
    assert (out / "run_error.json").exists() and not (out / "complete.json").exists()
    assert not (out / "summary.json").exists()
