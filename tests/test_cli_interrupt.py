"""The command line in a child process: SIGINT and SIGTERM stop `run` and `table1` cleanly (exit 130 /
143, one line, run_error.json, no temporary folder left); two runs into one folder; a stale folder;
--out problems; export-ssp leaves no .part file.

Each child gets a private TMPDIR, so that what it leaves in the temporary directory can be checked.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from rcm_cosim.app import outdir
from rcm_cosim.plants.build import ensure_fmus


@pytest.fixture(scope="module", autouse=True)
def fmus():
    return ensure_fmus()  # built once here, not in the children


#: the console script's body (``python -m rcm_cosim.cli.main`` warns about the package's import order)
CLI = "import sys; sys.argv[0] = 'rcm-cosim'; from rcm_cosim.cli.main import main; sys.exit(main())"


def _start(args, tmp, **kw):
    env = dict(os.environ, TMPDIR=str(tmp))
    return subprocess.Popen([sys.executable, "-c", CLI, *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def _rows(csv):
    try:
        return csv.read_text().count("\n") - 1
    except OSError:
        return -1


def _wait_rows(proc, csvs, rows=20, timeout=120.0):
    """Wait until one of the files `csvs` (a callable giving paths) has `rows` data rows."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        if any(_rows(c) >= rows for c in csvs()):
            return
        time.sleep(0.2)
    proc.kill()
    pytest.fail("the child wrote no rows in time")


def _private_tmp(tmp_path):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    return tmp


@pytest.mark.parametrize("sig,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"])
def test_run_interrupted_exits_with_one_line_and_the_error_record(tmp_path, sig, status):
    tmp, out = _private_tmp(tmp_path), tmp_path / "run"
    proc = _start(["run", "--stop-time", "600", "--out", str(out), "--quiet"], tmp)
    _wait_rows(proc, lambda: [out / "signals.csv"])
    assert [p.name for p in tmp.iterdir() if p.name.startswith("rcm_cosim_")], "FMUs not extracted in TMPDIR"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == status
    lines = err.strip().splitlines()
    name = signal.Signals(sig).name
    assert lines == [f"rcm-cosim run: interrupted by {name}; partial results in {out} (see run_error.json)"]
    record = json.loads((out / "run_error.json").read_text())
    assert record["exception"] == "Interrupted" and f"interrupted by {name}" in record["message"]
    assert record["rows"] == _rows(out / "signals.csv") > 0
    assert not outdir.is_complete(out) and not (out / "summary.json").exists()
    assert not (out / outdir.LOCK_NAME).exists()
    assert list(tmp.iterdir()) == []  # the FMUs' unzip folders are gone


def test_table1_interrupted_keeps_every_case_marked(tmp_path):
    tmp, out = _private_tmp(tmp_path), tmp_path / "t1"
    # its own session: the signal goes to the whole group, as Ctrl-C in a terminal does
    proc = _start(["table1", "--out", str(out), "--stop-time", "6", "--jobs", "2", "--no-extras", "--seeds", "2"],
                  tmp, start_new_session=True)
    end = time.monotonic() + 300
    while not list(out.glob("cases/*/*/summary.json")):  # interrupt once a run has finished
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    finished = sorted(p.parent for p in out.glob("cases/*/*/summary.json"))
    total = 8 * (1 + 2)  # each case on the ideal plant and on two seeds of the realistic one
    assert 1 <= len(finished) < total
    assert err.strip().splitlines() == [
        f"rcm-cosim table1: interrupted by SIGINT; {len(finished)} of {total} runs finished (kept, each with its "
        f"summary.json); partial results in {out} (see run_error.json)"], err
    for run in out.glob("cases/*/*"):  # a run is finished (summary.json) or says why not: never a bare csv
        if run in finished:
            assert json.loads((run / "summary.json").read_text())["rmse_traj_mm"] >= 0
            assert not (run / "run_error.json").exists()
        else:
            assert json.loads((run / "run_error.json").read_text())["exception"] == "Interrupted"
    assert (out / "run_error.json").exists() and not outdir.is_complete(out)
    assert list(tmp.iterdir()) == []


def test_a_second_run_into_a_busy_folder_is_refused(tmp_path):
    tmp, out = _private_tmp(tmp_path), tmp_path / "run"
    first = _start(["run", "--stop-time", "600", "--out", str(out), "--quiet"], tmp)
    try:
        _wait_rows(first, lambda: [out / "signals.csv"])
        second = _start(["run", "experiment-one-sine", "--stop-time", "0.1", "--out", str(out), "--quiet"], tmp)
        _, err = second.communicate(timeout=120)
        assert second.returncode == 2
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"rcm-cosim run: error: --out {out}: in use by another run")
        assert f"(pid {first.pid} on {os.uname().nodename}, " in lines[0]
        assert f"`rcm-cosim run --stop-time 600 --out {out} --quiet`, started 20" in lines[0]
        header = (out / "signals.csv").read_text().splitlines()[0]
        assert "organ." in header  # still the first run's file (breathing has the organ FMU)
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)
    assert first.returncode == 143


def test_a_stale_folder_is_set_aside_before_the_run(tmp_path):
    tmp, out = _private_tmp(tmp_path), tmp_path / "run"
    out.mkdir()
    for name, text in (("signals.csv", "time [s],x\n0.0,1"), ("summary.json", "{}"), ("path.png", "old"),
                       ("errors.png", "old"), ("replay.html", "old"), ("run_error.json", "{}"),
                       (outdir.LOCK_NAME, "{}")):  # an interrupted run's and a killed one's leftovers
        (out / name).write_text(text)
    proc = _start(["run", "experiment-one-sine", "--stop-time", "0.2", "--out", str(out), "--quiet"], tmp)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted([outdir.MARKER, "previous", "signals.csv",
                                                            "summary.json", "path.png", "errors.png"])
    assert sorted(p.name for p in (out / "previous").iterdir()) == sorted(
        ["signals.csv", "summary.json", "path.png", "errors.png", "replay.html", "run_error.json"])
    marker = json.loads((out / outdir.MARKER).read_text())
    assert marker["files"] == ["errors.png", "path.png", "signals.csv", "summary.json"]
    assert json.loads((out / "summary.json").read_text())["scenario"] == "experiment-one-sine"
    assert list(tmp.iterdir()) == []


@pytest.mark.parametrize("make,needle", [
    (lambda p: "", "--out: empty path"),
    (lambda p: (p / "f").write_text("x") and str(p / "f"), "is a file, not a folder"),
    (lambda p: (p / "f").write_text("x") and str(p / "f" / "run"), "is a file, so no folder can be made"),
], ids=["empty", "a-file", "under-a-file"])
@pytest.mark.parametrize("command", ["run", "table1", "analyse", "report"])
def test_out_problems_are_one_line_and_exit_2(tmp_path, capsys, make, needle, command):
    from rcm_cosim.cli.main import main
    assert main([command, "--out", make(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"rcm-cosim {command}: error: --out") and needle in err[0]


def test_export_ssp_into_a_folder_is_refused_and_leaves_no_part_file(tmp_path, capsys):
    from rcm_cosim.cli.main import main
    folder = tmp_path / "ssp"
    folder.mkdir()
    for out in (f"{folder}/", str(folder)):
        assert main(["export-ssp", "--out", out]) == 2
        assert "a folder: give a file name" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [folder] and list(folder.iterdir()) == []


def _wait_for(proc, path, timeout=120.0):
    end = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < end, f"{path} did not appear"
        time.sleep(0.1)


def test_analyse_interrupted_exits_130_with_the_error_record(tmp_path):
    tmp, out = _private_tmp(tmp_path), tmp_path / "an"
    proc = _start(["analyse", "experiment-two-sine", "--out", str(out)], tmp)
    _wait_for(proc, out / outdir.LOCK_NAME)  # the folder is held: the analysis is under way
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert err.strip().splitlines() == [f"rcm-cosim analyse: interrupted by SIGINT; partial results in {out} "
                                        "(see run_error.json)"]
    assert json.loads((out / "run_error.json").read_text())["signal"] == signal.SIGINT
    assert list(tmp.iterdir()) == [] and not (out / outdir.LOCK_NAME).exists()


def test_report_sigterm_keeps_the_finished_study(tmp_path):
    studies = tmp_path / "studies"
    studies.mkdir()
    (studies / "a_quick.py").write_text(
        "from pathlib import Path\n\ndef run_study(out_dir):\n    out = Path(out_dir)\n"
        "    out.mkdir(parents=True, exist_ok=True)\n    (out / 'a.md').write_text('# a')\n    return [out / 'a.md']\n")
    (studies / "b_slow.py").write_text(
        "import time\nfrom pathlib import Path\n\ndef run_study(out_dir):\n"
        "    Path(out_dir).mkdir(parents=True, exist_ok=True)\n    (Path(out_dir) / 'started').write_text('')\n"
        "    time.sleep(600)\n")
    tmp, out = _private_tmp(tmp_path), tmp_path / "rep"
    proc = _start(["report", "--out", str(out), "--studies", str(studies)], tmp)
    _wait_for(proc, out / "b_slow" / "started")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143
    assert err.strip().splitlines() == [f"rcm-cosim report: interrupted by SIGTERM; partial results in {out} "
                                        "(see run_error.json)"]
    assert (out / "a_quick" / "a.md").read_text() == "# a" and not outdir.is_complete(out)
    assert json.loads((out / "run_error.json").read_text())["signal"] == signal.SIGTERM
