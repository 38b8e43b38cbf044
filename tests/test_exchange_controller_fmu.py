"""The controller block exported as an FMI 2.0 CS FMU (PythonFMU): model description, FMPy validation,
and a closed loop of the controller FMU with the plant FMUs in FMPy's FMU2Slave classes against our
master running the controller block."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

pytest.importorskip("pythonfmu")

import fmpy  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from rcm_cosim.app import closedloop  # noqa: E402
from rcm_cosim.exchange.controller_fmu import MODEL_NAMES, ExportError, export_controller_fmu, interface
from rcm_cosim.plants.build import ensure_fmus  # noqa: E402

from fmpy_loop import CASES, fmpy_loop as _fmpy_loop, scenario  # noqa: E402  (tests/ is on sys.path)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("ctrl_fmus")
    return {k: export_controller_fmu(k, out, scenario(k)) for k in CASES}


@pytest.mark.parametrize("kind", list(CASES), ids=list(CASES))
def test_fmu_is_valid_and_names_match_the_plants(exported, kind):
    path = exported[kind]
    assert path.name == f"{MODEL_NAMES[kind]}.fmu"
    assert validate_fmu(str(path)) == []
    md = fmpy.read_model_description(str(path), validate=True)
    assert md.fmiVersion == "2.0" and md.coSimulation is not None and md.modelExchange is None
    assert "rcm_cosim installed" in md.description
    vs = {v.name: v for v in md.modelVariables}
    assert [v.name for v in md.modelVariables] == [s.name for s in interface(kind)]
    # every output is an initial unknown and depends on no input
    outs = {v.name for v in md.modelVariables if v.causality == "output"}
    assert {u.variable.name for u in md.outputs} == outs == {u.variable.name for u in md.initialUnknowns}
    assert all(u.dependencies == [] for u in md.outputs)
    plants = ensure_fmus()
    lwr = {v.name: v for v in fmpy.read_model_description(str(plants["LWR4plus"])).modelVariables}
    organ = {v.name: v for v in fmpy.read_model_description(str(plants["OrganMotion"])).modelVariables}
    checked = 0
    for name, v in vs.items():
        for plant in (lwr, organ):
            p = plant.get(name)
            if p is None or v.causality not in ("input", "output"):
                continue
            if {v.causality, p.causality} == {"input", "output"}:
                assert v.unit == p.unit, f"{name}: controller [{v.unit}] vs plant [{p.unit}]"
                checked += 1
    expect = {"mpc-fuzzy": 7 + 3 + 3 + 3 + 12 + 14, "mpc": 7 + 3 + 3 + 3 + 12 + 14, "decoupled": 7 + 12 + 14}
    assert checked == expect[kind]
    assert vs["q_ref[1]"].unit == "rad" and vs["qd_ref[7]"].unit == "rad/s" and vs["dt"].unit == "s"
    with zipfile.ZipFile(path) as z:
        assert f"binaries/linux64/{MODEL_NAMES[kind]}.so" in z.namelist()
    # bounds from the scenario schema
    assert vs["mpc.M" if kind != "decoupled" else "decoupled.k_tip"].min in ("1", "0.0")


def test_unknown_kind_is_rejected(tmp_path):
    with pytest.raises(ExportError, match="unknown controller kind 'pid'"):
        export_controller_fmu("pid", tmp_path)


LOOP_CASES = [
    # kind, scenario overrides, controller FMU parameters that express the same overrides
    ("mpc-fuzzy", {}, {}),
    ("decoupled", {}, {}),
    ("mpc", {"controller.dt": 0.002, "controller.mpc.r": [2.0, 1.0, 1.0]}, {"dt": 0.002, "mpc.r[1]": 2.0}),
]


@pytest.mark.parametrize("kind, over, params", LOOP_CASES, ids=["mpc-fuzzy", "decoupled", "mpc-dt2ms-r1"])
def test_closed_loop_in_fmpy_matches_the_block_run(exported, kind, over, params):
    sc = scenario(kind, **{"run.stop_time": 0.2, **over})
    assert sc.controller.delay  # the packaged scenarios' one-sample delay: Jacobi and Gauss-Seidel coincide
    md = fmpy.read_model_description(str(exported[kind]))
    start = {v.name: v.start for v in md.modelVariables if v.causality == "parameter" and v.type != "String"}
    start = {k: (v == "true") if v in ("true", "false") else float(v) for k, v in start.items()}
    start.update(params)
    tips = _fmpy_loop(sc, exported[kind], start, 0.2)
    block = closedloop.simulate(sc, progress=False, check=False).recording.vector("lwr.p_tip", 3)
    assert tips.shape == block.shape
    moved = np.abs(block - block[0]).max()
    assert moved > 1e-6  # the loop does something over 0.2 s
    assert np.abs(tips - block).max() < 1e-9


def test_delay_parameter_timing(exported):
    """Output of the sample at t: visible after the step [t, t+h] without delay, after t + dt with it."""
    path = exported["mpc-fuzzy"]
    md = fmpy.read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    seen = {}
    for delay in (False, True):
        f = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ctrl")
        f.instantiate()
        f.setupExperiment(startTime=0.0)
        f.setReal([vr["dt"]], [0.002])
        f.setBoolean([vr["delay"]], [delay])
        f.enterInitializationMode()
        f.exitInitializationMode()
        f.setReal([vr["d_paper[1]"]], [0.001])  # shifts the commanded tip by 1 mm at the first sample
        p0 = f.getReal([vr["p_cmd[1]"]])[0]
        out = []
        for k in range(4):
            f.doStep(currentCommunicationPoint=k * 0.001, communicationStepSize=0.001)
            out.append(f.getReal([vr["p_cmd[1]"]])[0] - p0)
        f.terminate()
        f.freeInstance()
        seen[delay] = np.round(np.array(out) * 1e3, 6)
    assert seen[False][0] == pytest.approx(1.0, abs=1e-3)  # from t0 + h
    assert seen[True][0] == 0.0 and seen[True][1] == pytest.approx(1.0, abs=1e-3)  # from t0 + dt


FMI2_ERROR = 3  # fmi2Status: fmi2Discard is 2 (a clean early stop to an importer), fmi2Fatal 4


def _logging_slave(path, logs):
    """An FMPy FMU2Slave of the FMU at ``path`` with logging on, its messages appended to ``logs``."""
    from ctypes import byref

    from fmpy import calloc, free
    from fmpy.fmi2 import (fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, fmi2CallbackFunctions,
                           fmi2CallbackLoggerTYPE)
    from fmpy.logging import addLoggerProxy

    md = fmpy.read_model_description(str(path))
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, inst, status, cat, msg: logs.append((status, msg.decode())))
    cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    addLoggerProxy(byref(cb))  # formats the FMU's printf-style messages
    f = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(path)),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ctrl")
    f.instantiate(callbacks=cb, loggingOn=True)  # PythonFMU forwards messages only with logging on
    f._keep_callbacks = cb  # the C side holds pointers into cb while the instance lives
    f.setupExperiment(startTime=0.0)
    return f, {v.name: v.valueReference for v in md.modelVariables}


def test_bad_parameter_fails_the_first_step_with_fmi2error_and_a_message(exported):
    logs = []
    f, vr = _logging_slave(exported["mpc"], logs)
    f.setInteger([vr["mpc.M"]], [0])
    f.enterInitializationMode()
    f.exitInitializationMode()  # logs the failure (the slave never raises into PythonFMU)
    with pytest.raises(FMICallException, match="fmi2DoStep") as err:
        f.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.001)
    assert err.value.status == FMI2_ERROR
    text = "\n".join(m for _, m in logs)
    assert "cannot build the controller" in text and "'controller.mpc.M' must be >= 1, got 0" in text
    assert all(status == FMI2_ERROR for status, _ in logs)
    f.freeInstance()


def test_failed_controller_step_is_fmi2error_with_the_reason_logged(exported):
    """A measured tool axis pointing away from +x cannot be projected into the planes: the controller step
    fails at its first sample (t = 0) and the FMU says so with fmi2Error, not a clean stop."""
    logs = []
    f, vr = _logging_slave(exported["mpc-fuzzy"], logs)
    f.enterInitializationMode()
    f.exitInitializationMode()
    f.setReal([vr[f"u_tool[{i}]"] for i in (1, 2, 3)], [-1.0, 0.0, 0.0])
    with pytest.raises(FMICallException, match="fmi2DoStep") as err:
        f.doStep(currentCommunicationPoint=0.0, communicationStepSize=0.001)
    assert err.value.status == FMI2_ERROR
    text = "\n".join(m for _, m in logs)
    assert "the controller failed at t = 0.0 s: ControllerError" in text and "u_x = -1 < ux_min" in text
    f.freeInstance()


def test_fmu_carries_the_status_shim_in_front_of_pythonfmu(exported):
    with zipfile.ZipFile(exported["decoupled"]) as z:
        bins = sorted(n for n in z.namelist() if n.startswith("binaries/"))
    assert bins == ["binaries/linux64/DecoupledController.so", "binaries/linux64/DecoupledController_pythonfmu.so"]
