"""``export-fmu``, ``export-ssp`` and ``compare-engines`` registered by add_exchange_parsers."""

from __future__ import annotations

import argparse

import pytest
from fmpy.validation import validate_fmu

from rcm_cosim.exchange import ssp
from rcm_cosim.cli.common import run_command
from rcm_cosim.cli.exchange import add_exchange_parsers


def main(argv):
    parser = argparse.ArgumentParser(prog="rcm-cosim")
    sub = parser.add_subparsers(dest="command", required=True)
    add_exchange_parsers(sub)
    return run_command(parser.parse_args(argv))


def test_export_fmu_is_native_by_default(tmp_path, capsys):
    assert main(["export-fmu", "--controller", "decoupled", "--out", str(tmp_path)]) == 0
    paths = [tmp_path / "DecoupledController.fmu", tmp_path / "fmi3" / "DecoupledController.fmu"]
    assert all(p.is_file() and validate_fmu(str(p)) == [] for p in paths)
    out = capsys.readouterr().out
    assert "FMI 2.0 Co-Simulation, native" in out and "FMI 3.0 Co-Simulation, native" in out
    with pytest.raises(SystemExit):
        main(["export-fmu", "--controller", "pid", "--out", str(tmp_path)])


def test_export_fmu_python_controller(tmp_path, capsys):
    pytest.importorskip("pythonfmu")
    assert main(["export-fmu", "--controller", "decoupled", "--out", str(tmp_path), "--python-controller"]) == 0
    path = tmp_path / "DecoupledController.fmu"
    assert path.is_file() and validate_fmu(str(path)) == [] and not (tmp_path / "fmi3").exists()
    assert "rcm_cosim installed" in capsys.readouterr().out


def test_export_ssp_and_compare(tmp_path, capsys):
    out = tmp_path / "loop.ssp"
    assert main(["export-ssp", "experiment-one-sine", "--out", str(out), "--stop-time", "0.05"]) == 0
    text = capsys.readouterr().out
    # no disturbance: no OrganMotion FMU; the abdominal wall is there (patient.wall, default on)
    assert "4 components" not in text and "3 components (lwr, wall, ctrl)" in text and "SSP 1.0 schemas" in text
    assert ssp.experiment(out).stop_time == 0.05
    assert main(["compare-engines", str(out), "--engines", "master", "fmpy"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2 and "fmpy vs master: max |d p_tip| 0.000e+00 m" in lines[1]


def test_errors_exit_2_with_a_message(tmp_path, capsys):
    assert main(["export-ssp", "no-such-scenario", "--out", str(tmp_path / "x.ssp")]) == 2
    assert "unknown scenario 'no-such-scenario'" in capsys.readouterr().err
    bad = tmp_path / "bad.ssp"
    bad.write_text("not a zip")
    assert main(["compare-engines", str(bad)]) == 2
    assert "bad.ssp: not a zip archive" in capsys.readouterr().err
