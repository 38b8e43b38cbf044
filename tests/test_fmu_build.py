"""Tests of rcm_cosim.plants.build: archives, validation, staleness, compiler errors, package data."""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from rcm_cosim.plants import build as fmu_build
from rcm_cosim.model import lwr4plus
from rcm_cosim.plants.build import FMU_NAMES, FmuBuildError, build_fmus, ensure_fmus

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fmus():
    return ensure_fmus()


@pytest.mark.parametrize("name", FMU_NAMES)
def test_archive_layout(fmus, name):
    with zipfile.ZipFile(fmus[name]) as zf:
        names = set(zf.namelist())
        md = zf.read("modelDescription.xml").decode()
    assert "modelDescription.xml" in names
    assert f"binaries/linux64/{name}.so" in names
    for f in ("fmi2.c", "model_common.c", "model.h", "model.c", "model_vars.c", "model_vars.h", "README.txt"):
        assert f"sources/{f}" in names
    if name.startswith("LWR4plus"):  # both arm FMUs
        for f in ("dynamics.c", "dynamics.h", "lwr4plus_params.c", "lwr4plus_params.h"):
            assert f"sources/{f}" in names
    assert not any(n.startswith("sources/fmi2Function") for n in names)  # FMI headers are not shipped
    # every C file the binary was built from is listed for importers that rebuild
    listed = {line.split('"')[1] for line in md.splitlines() if "<File name=" in line}
    assert listed == {n[len("sources/"):] for n in names if n.startswith("sources/") and n.endswith(".c")}


@pytest.mark.parametrize("name", FMU_NAMES)
def test_validate_fmu_reports_no_problem(fmus, name):
    assert validate_fmu(str(fmus[name])) == []


@pytest.mark.parametrize("name", FMU_NAMES)
def test_both_interfaces_and_units(fmus, name):
    md = read_model_description(str(fmus[name]))
    assert md.coSimulation is not None and md.modelExchange is not None
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in units, v.name
    assert float(md.defaultExperiment.stopTime) > 0


def test_parameters_generated_from_the_table(fmus):
    with zipfile.ZipFile(fmus["LWR4plus"]) as zf:
        for fname, text in lwr4plus.c_sources().items():
            assert zf.read(f"sources/{fname}").decode() == text
    md = read_model_description(str(fmus["LWR4plus"]))
    start = {v.name: v.start for v in md.modelVariables}
    arrays = lwr4plus.c_arrays()
    for name, key in (("K", "LWR_SERVO_K"), ("D", "LWR_SERVO_D"), ("q0", "LWR_Q_START"), ("q_ref", "LWR_Q_START")):
        for i, value in enumerate(arrays[key], start=1):
            assert float(start[f"{name}[{i}]"]) == value
    for i, value in enumerate(arrays["LWR_GRAVITY"], start=1):
        assert float(start[f"gravity[{i}]"]) == value
    assert float(start["tool_length"]) == lwr4plus.LWR4PLUS.tool_length


def test_elastic_parameters_generated_from_the_realistic_set(fmus):
    """LWR4plusElastic's start values are the realistic set's (lwr4plus.ELASTIC), element by element."""
    with zipfile.ZipFile(fmus["LWR4plusElastic"]) as zf:
        for fname, text in lwr4plus.c_sources().items():
            assert zf.read(f"sources/{fname}").decode() == text
    start = {v.name: v.start for v in read_model_description(str(fmus["LWR4plusElastic"])).modelVariables}
    plant = lwr4plus.ELASTIC
    expected = {**lwr4plus.fmu_link_parameters(plant)}
    for name, column in (("K", "commanded_stiffness"), ("damping_ratio", "commanded_damping"),
                         ("joint_stiffness", "joint_stiffness"), ("joint_damping", "joint_damping"),
                         ("rotor_inertia", "rotor_inertia"), ("torque_noise", "torque_noise")):
        expected.update({f"{name}[{i}]": v for i, v in enumerate(plant.column(column), 1)})
    expected.update({f"q0[{i}]": v for i, v in enumerate(plant.arm.q_start, 1)})
    expected.update({f"q_ref[{i}]": v for i, v in enumerate(plant.arm.q_start, 1)})
    for name in ("friction_smoothing", "torque_loop_scale", "control_rate", "fri_period", "command_latency",
                 "measurement_latency", "position_quantum", "position_noise", "torque_quantum"):
        expected[name] = getattr(plant, name)
    expected["tool_length"] = plant.arm.tool_length
    assert len(expected) == 150  # 70 link values, 10 arrays of 7, 10 scalars
    for name, value in expected.items():
        assert float(start[name]) == pytest.approx(value, rel=1e-15, abs=0), name


def test_up_to_date_fmu_is_not_rebuilt(fmus):
    before = {n: p.stat().st_mtime_ns for n, p in fmus.items()}
    again = build_fmus()
    assert {n: p.stat().st_mtime_ns for n, p in again.items()} == before


def test_stale_fmu_is_rebuilt(tmp_path, monkeypatch):
    out = build_fmus(tmp_path, names=("OrganMotion",))["OrganMotion"]
    stamp = fmu_build._stamp_of(out)
    assert stamp is not None
    monkeypatch.setattr(fmu_build, "BUILD_FORMAT", fmu_build.BUILD_FORMAT + 1000)  # any input change
    out2 = build_fmus(tmp_path, names=("OrganMotion",))["OrganMotion"]
    assert fmu_build._stamp_of(out2) != stamp
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".OrganMotion-")]  # temp dirs cleaned


def test_missing_compiler_gives_one_clear_message(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/bin/gcc")
    with pytest.raises(FmuBuildError, match="apt-get install gcc"):
        build_fmus(tmp_path, force=True, names=("OrganMotion",))
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path))  # no compiler on PATH
    with pytest.raises(FmuBuildError, match="No C compiler found.*apt-get install gcc.*CC"):
        build_fmus(tmp_path, force=True, names=("OrganMotion",))


def test_out_dir_override(monkeypatch, tmp_path):
    monkeypatch.setenv(fmu_build.ENV_OUT_DIR, str(tmp_path / "x"))
    assert fmu_build.default_out_dir() == tmp_path / "x"
    monkeypatch.delenv(fmu_build.ENV_OUT_DIR)
    assert fmu_build.default_out_dir() == REPO / "build" / "fmus"  # source checkout


def test_bad_variable_table_names_file_and_variable(tmp_path, monkeypatch):
    root = tmp_path / "src"
    shutil.copytree(fmu_build.source_dir(), root, symlinks=True,
                    ignore=shutil.ignore_patterns("__pycache__"))
    table = root / "OrganMotion" / "variables.json"
    data = json.loads(table.read_text())
    data["variables"][2]["unit"] = "furlong"
    table.write_text(json.dumps(data))
    monkeypatch.setattr(fmu_build, "source_dir", lambda: root)
    with pytest.raises(FmuBuildError, match=r"variables.json.*b_resp.*unit 'furlong'"):
        fmu_build.load_spec("OrganMotion")
    data["variables"][2]["unit"] = "m"
    del data["variables"][2]["start"]
    table.write_text(json.dumps(data))
    with pytest.raises(FmuBuildError, match=r"b_resp.*needs a start value"):
        fmu_build.load_spec("OrganMotion")


def test_compile_error_is_reported(tmp_path, monkeypatch):
    root = tmp_path / "src"
    shutil.copytree(fmu_build.source_dir(), root, symlinks=True, ignore=shutil.ignore_patterns("__pycache__"))
    model = root / "OrganMotion" / "model.c"
    model.write_text(model.read_text() + "\nstatic int unused_thing;\n")
    monkeypatch.setattr(fmu_build, "source_dir", lambda: root)
    with pytest.raises(FmuBuildError, match=r"(?s)compiling OrganMotion failed.*model.c:\d+:\d+: error.*unused_thing"):
        build_fmus(tmp_path / "out", names=("OrganMotion",))


def test_no_fmi_headers_in_the_repository():
    assert not list((REPO / "rcm_cosim" / "plants" / "sources").rglob("fmi2*.h"))


def test_cli_build_fmus(tmp_path, capsys):
    from rcm_cosim.cli.main import main

    assert main(["build-fmus", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for name in FMU_NAMES:
        assert (tmp_path / f"{name}.fmu").is_file()
        assert f"{name}: {tmp_path / (name + '.fmu')}" in out
