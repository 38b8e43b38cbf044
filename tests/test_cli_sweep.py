"""`rcm-cosim sweep`: a sweep through --scheduler, the report it writes, bad input as one line and exit
status 2, and Ctrl-C to the whole terminal group (exit 130, finished runs kept, no worker traceback)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rcm_cosim.cli.main import main

distributed = pytest.importorskip("distributed")

SWEEP = """\
scenario = "experiment-two-sine"
[set]
"run.stop_time" = 0.1
[grid]
"controller.kind" = ["mpc", "mpc-fuzzy"]
[random]
"plant.mass_scale" = { uniform = [0.0, 0.1] }
[sweep]
samples = 2
seed = 3
"""


@pytest.fixture(scope="module")
def scheduler(dask_cluster):
    return dask_cluster.scheduler_address


def test_a_sweep_on_a_running_scheduler_writes_its_tables_and_report(scheduler, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(SWEEP)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--scheduler", scheduler, "--out", str(out), "--quiet"]) == 0
    said = capsys.readouterr().out
    assert "s: 4 runs: 4 ok, 0 failed, 0 diverged" in said
    for name in ("runs.parquet", "runs.csv", "sweep.md", "sweep-by-point.png", "sweep-status.png",
                 "sweep-vs-plant.mass_scale.png", "sweep.json", "complete.json"):
        assert (out / name).is_file(), name
    md = (out / "sweep.md").read_text()
    assert "| kind = mpc | 2 |" in md and "## Runs that did not finish" in md
    # --resume: nothing left to run
    assert main(["sweep", str(path), "--scheduler", scheduler, "--out", str(out), "--quiet", "--resume"]) == 0
    assert "(4 finished before, skipped)" in capsys.readouterr().out


@pytest.mark.parametrize("args, words", [
    (["--workers", "0"], "--workers must be >= 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--workers and --scheduler: give one of them"),
    (["--stop-time", "-1"], "--stop-time must be a finite number > 0"),
])
def test_bad_options_are_one_line_and_status_2(tmp_path, capsys, args, words):
    path = tmp_path / "s.toml"
    path.write_text(SWEEP)
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()  # refused before anything ran


def test_a_malformed_sweep_is_refused_naming_the_line_before_anything_runs(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(SWEEP.replace('"controller.kind"', '"controller.knd"'))
    assert main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{path}, line 5: [grid] 'controller.knd': unknown scenario field" in err
    assert not (tmp_path / "o").exists()
    assert main(["sweep", "no-such-sweep", "--out", str(tmp_path / "o")]) == 2
    assert "unknown sweep 'no-such-sweep'" in capsys.readouterr().err


def test_ctrl_c_stops_the_sweep_keeping_the_finished_runs(tmp_path):
    path = tmp_path / "long.toml"
    path.write_text(SWEEP.replace('"run.stop_time" = 0.1', '"run.stop_time" = 1.0').replace("samples = 2",
                                                                                         "samples = 6"))
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "rcm_cosim.cli.main", "sweep", str(path), "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    end = time.monotonic() + 120
    while time.monotonic() < end and not list(out.glob("runs/*/run.json")):
        time.sleep(0.2)
    assert list(out.glob("runs/*/run.json")), "no run finished"
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal does: to every process of the group
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted by SIGINT" in stderr and "of 12 runs finished" in stderr
    assert "Traceback" not in stderr
    assert (out / "run_error.json").is_file() and not (out / "complete.json").exists()
    rows = (out / "runs.csv").read_text().splitlines()
    assert len(rows) >= 2 and all(",ok," in r for r in rows[1:])
    assert Path(out / "runs.parquet").is_file()


def test_table1_takes_the_sweep_engines_options(tmp_path, capsys):
    out = tmp_path / "t"
    assert main(["table1", "--jobs", "3", "--scheduler", "tcp://127.0.0.1:1", "--out", str(out)]) == 2
    assert "--jobs and --scheduler: give one of them" in capsys.readouterr().err
    assert not out.exists()
