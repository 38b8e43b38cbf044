"""The native controller FMU (rcm_cosim.exchange.native_fmu): validation, no Python in the binary, the same
results as the Python block (the compiled core through ctypes) in a closed loop and sample by sample,
timing, parameter checks at initialisation, a failed step, the build cache."""

from __future__ import annotations

import shutil
import subprocess
import zipfile

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from rcm_cosim.app import closedloop
from rcm_cosim.exchange import controller_fmu as cfmu
from rcm_cosim.exchange import native_fmu

from fmi2_slave import Slave  # noqa: E402  (tests/ is on sys.path)
from fmpy_loop import CASES, fmpy_loop, scenario  # noqa: E402

FMI2_ERROR = 3


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """kind -> {FMI version: path}; both versions for mpc-fuzzy, FMI 2.0 for the others."""
    out = tmp_path_factory.mktemp("native_ctrl")
    return {k: native_fmu.export_native_controller_fmu(
        k, out, scenario(k), fmi_versions=("2.0", "3.0") if k == "mpc-fuzzy" else ("2.0",)) for k in CASES}


def _starts(path) -> dict:
    md = fmpy.read_model_description(str(path))
    start = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
    return {k: (v == "true") if v in ("true", "false") else float(v) for k, v in start.items()}


def test_both_fmi_versions_validate(exported):
    paths = exported["mpc-fuzzy"]
    assert paths["3.0"].parent.name == "fmi3" and paths["2.0"].name == "MPCFuzzyController.fmu"
    for version, path in paths.items():
        assert validate_fmu(str(path)) == [], version
        md = fmpy.read_model_description(str(path))
        assert md.fmiVersion == version and md.modelExchange is None  # Co-Simulation only
        assert not md.coSimulation.canGetAndSetFMUstate  # the controller's state is not in its variables


@pytest.mark.parametrize("kind", list(CASES))
def test_interface_is_the_pythonfmu_one_without_scenario(exported, kind):
    md = fmpy.read_model_description(str(exported[kind]["2.0"]))
    names = [v.name for v in md.modelVariables if v.name != "time"]
    python = [s.name for s in cfmu.interface(kind) if s.name != "scenario"]
    extra = list(native_fmu.IK_PARAMETERS) if kind != "decoupled" else []
    assert sorted(names) == sorted(python + extra)
    units = {v.name: v.unit for v in md.modelVariables}
    assert all(units[s.name] == (s.unit or "1") for s in cfmu.interface(kind) if s.type == "Real")  # "1": no unit


def test_binary_needs_no_python(exported):
    with zipfile.ZipFile(exported["mpc-fuzzy"]["2.0"]) as z:
        names = z.namelist()
        binary = z.read("binaries/linux64/MPCFuzzyController.so")
    assert "sources/ctrl.c" in names and "sources/ctrl_config.c" in names and "sources/controller_fmu.c" in names
    if shutil.which("nm") is None or shutil.which("readelf") is None:
        pytest.skip("binutils (nm, readelf) not installed")
    import tempfile

    with tempfile.NamedTemporaryFile(suffix=".so") as f:
        f.write(binary)
        f.flush()
        undefined = subprocess.run(["nm", "-D", "--undefined-only", f.name], capture_output=True, text=True,
                                   check=True).stdout.split()
        needed = subprocess.run(["readelf", "-d", f.name], capture_output=True, text=True, check=True).stdout
    assert "fmi2DoStep" not in undefined and any(s.startswith("sin") for s in undefined)  # the listing works
    assert not [s for s in undefined if s.startswith(("Py", "_Py"))]
    assert "NEEDED" in needed and "libpython" not in needed


@pytest.mark.parametrize("kind", list(CASES))
def test_closed_loop_in_fmpy_matches_the_block_run(exported, kind):
    sc = scenario(kind, **{"run.stop_time": 0.2})
    path = exported[kind]["2.0"]
    tips = fmpy_loop(sc, path, _starts(path), 0.2)
    block = closedloop.simulate(sc, progress=False, check=False).recording.vector("lwr.p_tip", 3)
    assert np.abs(block - block[0]).max() > 1e-6  # the loop does something over 0.2 s
    assert np.abs(tips - block).max() < 1e-9


TUNED = [  # kind, scenario field, how it is scaled, the FMU parameters of that field
    ("mpc-fuzzy", "controller.fuzzy.gamma", 50.0, "fuzzy.gamma[{i}]"),
    ("mpc-fuzzy", "controller.ik.k_null", 4.0, "ik.k_null"),
    ("decoupled", "controller.decoupled.k_tip", 2.0, "decoupled.k_tip"),
]


@pytest.mark.parametrize("kind, field, scale, name", TUNED, ids=[t[1] for t in TUNED])
def test_tuned_parameter_matches_the_block_built_with_it(exported, kind, field, scale, name):
    """A tunable parameter set at initialisation runs as the block built from a scenario with that value."""
    base = scenario(kind, **{"run.stop_time": 0.2})
    node = base.config
    for key in field.split("."):
        node = node[key]
    value = [scale * v for v in node] if isinstance(node, (list, tuple)) else scale * node
    sc = scenario(kind, **{"run.stop_time": 0.2, field: value})
    path = exported[kind]["2.0"]
    tuned = ({name.format(i=i + 1): v for i, v in enumerate(value)} if isinstance(value, list) else {name: value})
    tips = fmpy_loop(sc, path, {**_starts(path), **tuned}, 0.2)
    block = closedloop.simulate(sc, progress=False, check=False).recording.vector("lwr.p_tip", 3)
    untuned = closedloop.simulate(base, progress=False, check=False).recording.vector("lwr.p_tip", 3)
    assert np.abs(block - untuned).max() > 1e-12  # the parameter matters over this run
    assert np.abs(tips - block).max() < 1e-9


def _block(kind):
    sc = scenario(kind)
    q_start = cfmu._export_q_start(sc, None)
    table, source = cfmu.scenario_table(kind, sc.raw, {}, "test")
    block, _ = cfmu.build_block(kind, table, source, q_start)
    return block, q_start


def test_q_ref_equals_the_compiled_core_sample_by_sample(exported):
    """The same inputs into the FMU and into the Python block's core: q_ref and qd_ref equal to 1e-12."""
    block, q_start = _block("mpc-fuzzy")
    s = Slave(exported["mpc-fuzzy"]["2.0"])
    try:
        s.init()
        start = cfmu.default_values("mpc-fuzzy", scenario("mpc-fuzzy"), q_start)
        u0 = np.array([start[n] for n in block.input_names])
        h, worst, moved = 0.001, 0.0, 0.0
        outs = [f"q_ref[{i}]" for i in range(1, 8)] + [f"qd_ref[{i}]" for i in range(1, 8)]
        for k in range(150):
            t = k * h
            u = u0.copy()
            u[block.input_names.index("d_paper[1]")] = 0.002 * np.sin(20 * t)
            s.set(dict(zip(block.input_names, u)))
            s.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
            y = block.compute_array(t, u)[:14]
            worst = max(worst, np.abs(s.real(outs) - y).max())
            moved = max(moved, np.abs(y[:7] - q_start).max())
    finally:
        s.close()
    assert moved > 1e-6 and worst < 1e-12


def test_delay_timing_with_two_steps_per_sample(exported):
    """dt = 1 ms, h = 0.5 ms: the sample at 0 shows after the first step, with delay after the second."""
    path = exported["mpc-fuzzy"]["2.0"]
    seen = {}
    for delay in (False, True):
        s = Slave(path)
        try:
            s.init({"delay": delay})
            s.set({"d_paper[1]": 0.001})  # shifts the commanded tip by 1 mm at the first sample
            p0 = s.real(["p_cmd[1]"])[0]
            out = []
            for k in range(3):
                s.fmu.doStep(currentCommunicationPoint=k * 0.0005, communicationStepSize=0.0005)
                out.append(s.real(["p_cmd[1]"])[0] - p0)
        finally:
            s.close()
        seen[delay] = np.round(np.array(out) * 1e3, 6)
    assert seen[False][0] == pytest.approx(1.0, abs=1e-3)
    assert seen[True][0] == 0.0 and seen[True][1] == pytest.approx(1.0, abs=1e-3)


def _init_error(path, values) -> str:
    s = Slave(path)
    try:
        s.set(values)
        s.fmu.setupExperiment(startTime=0.0)
        s.fmu.enterInitializationMode()
        with pytest.raises(FMICallException) as err:
            s.fmu.exitInitializationMode()
        assert err.value.status == FMI2_ERROR
        return "\n".join(m for _, m in s.messages)
    finally:
        s.close()


@pytest.mark.parametrize("values, message", [
    ({"mpc.q[1]": 123.0}, "mpc.q[1] = 123: fixed at export"),
    ({"fuzzy.gamma[2]": -1.0}, "fuzzy.gamma[2] = -1: must be > 0"),
    ({"q_start[4]": 10.0}, "q_start[4] = 10 rad: outside the joint limits"),
    ({"ik.sigma_min": -0.5}, "ik.sigma_min = -0.5: must be >= 0"),
])
def test_bad_parameter_fails_exit_initialisation_naming_it(exported, values, message):
    assert message in _init_error(exported["mpc-fuzzy"]["2.0"], values)


def test_bad_decoupled_gain_is_named(exported):
    assert "decoupled.k_tip = -2: must be >= 0" in _init_error(exported["decoupled"]["2.0"], {"decoupled.k_tip": -2.0})


def test_nan_input_is_refused_naming_it(exported):
    s = Slave(exported["mpc-fuzzy"]["2.0"])
    try:
        s.init()
        with pytest.raises(FMICallException):
            s.set({"q[3]": float("nan")})
        assert "q[3]" in "\n".join(m for _, m in s.messages)
    finally:
        s.close()


def test_failed_step_is_fmi2error_with_the_core_reason(exported):
    s = Slave(exported["mpc-fuzzy"]["2.0"])
    try:
        s.init()
        s.set({"u_tool[1]": -1.0, "u_tool[2]": 0.0, "u_tool[3]": 0.0})
        with pytest.raises(FMICallException) as err:
            s.fmu.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.001)
        assert err.value.status == FMI2_ERROR
        text = "\n".join(m for _, m in s.messages)
        assert "the controller failed at t = 0 s" in text and "u_x = -1 < ux_min" in text
    finally:
        s.close()


def test_second_export_reuses_the_cached_build(exported, tmp_path, capsys):
    path = native_fmu.export_native_controller_fmu("mpc", tmp_path, scenario("mpc"), fmi_versions=("2.0",))["2.0"]
    assert "built the native controller FMU" not in capsys.readouterr().err
    assert path.read_bytes() == exported["mpc"]["2.0"].read_bytes()


def _run3(path, n, h, d_paper):
    """Outputs q_ref, qd_ref of the FMI 3.0 FMU after each of n steps, with d_paper[1] = d_paper(t)."""
    from fmpy.fmi3 import FMU3Slave

    md = fmpy.read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    f = FMU3Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c3")
    f.instantiate()
    f.enterInitializationMode(startTime=0.0)
    f.exitInitializationMode()
    outs = [vr[f"{b}[{i}]"] for b in ("q_ref", "qd_ref") for i in range(1, 8)]
    rows = []
    for k in range(n):
        f.setFloat64([vr["d_paper[1]"]], [d_paper(k * h)])
        f.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
        rows.append(f.getFloat64(outs))
    f.terminate()
    f.freeInstance()
    return np.array(rows)


def test_fmi3_fmu_gives_the_fmi2_outputs(exported):
    paths, n, h = exported["mpc-fuzzy"], 100, 0.001
    d_paper = lambda t: 0.002 * np.sin(20 * t)  # noqa: E731
    s = Slave(paths["2.0"])
    try:
        s.init()
        rows = []
        for k in range(n):
            s.set({"d_paper[1]": d_paper(k * h)})
            s.fmu.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            rows.append(s.real([f"{b}[{i}]" for b in ("q_ref", "qd_ref") for i in range(1, 8)]))
    finally:
        s.close()
    two, three = np.array(rows), _run3(paths["3.0"], n, h, d_paper)
    assert np.abs(np.diff(two, axis=0)).max() > 0 and np.array_equal(two, three)
