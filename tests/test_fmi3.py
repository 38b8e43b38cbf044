"""Tests of the FMI 3.0 builds of the plant FMUs (rcm_cosim/plants/sources/common/fmi3.c), and of those FMUs
through the engine's FMI layer (rcm_cosim.cosim.fmi.FMU) and master.

Oracles: FMPy's validation; the FMI 2.0 builds of the same model sources (same inputs, same
communication points: Co-Simulation to 1e-12 relative, Model Exchange within the solver tolerance);
exact time arithmetic; the FMI 3.0 state machine.

Error cases run in one subprocess (this file is also a script: ``python test_fmi3.py ERRORS``) so that
a crash of the FMU fails the tests instead of killing pytest.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Model, FMU3Slave

from rcm_cosim.plants import build as fmu_build
from rcm_cosim.plants.build import FMU_NAMES, ensure_fmus, ensure_fmus3

from rcm_cosim.cosim.fmi import FMU, CosimError, open_fmu

from fmi2_slave import RawInstance  # noqa: E402  (tests/ is on sys.path)
from fmu_errors import check_error, run_case, run_script  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
NJ = 7
Q = [f"q[{i}]" for i in range(1, NJ + 1)]
QD = [f"qd[{i}]" for i in range(1, NJ + 1)]


class Instance3(RawInstance):
    """An FMPy FMU3Slave or FMU3Model of one FMI 3.0 FMU with its log messages captured."""

    SETTERS = {"Float64": ("setFloat64", float), "Int32": ("setInt32", int)}
    REAL_GETTER = "getFloat64"

    def __init__(self, path, kind="cs", unzipdir=None, logging_on=True, token=None, event_mode=False):
        self._open(path, unzipdir)
        self.messages: list[tuple[int, str, str]] = []
        args = dict(guid=token or self.md.guid, unzipDirectory=self.unzipdir, instanceName="test")
        if kind == "cs":
            self.fmu = FMU3Slave(modelIdentifier=self.md.coSimulation.modelIdentifier, **args)
            self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log, eventModeUsed=event_mode)
        else:
            self.fmu = FMU3Model(modelIdentifier=self.md.modelExchange.modelIdentifier, **args)
            self.fmu.instantiate(loggingOn=logging_on, logMessage=self._log)

    def _log(self, env, status, category, message):
        self.messages.append((status, category.decode(), message.decode()))

    def init(self, start=None, t0=0.0):
        self.set(start or {})
        self.fmu.enterInitializationMode(startTime=t0)
        self.fmu.exitInitializationMode()


@pytest.fixture(scope="module")
def fmus2():
    return ensure_fmus()


@pytest.fixture(scope="module")
def fmus3():
    return ensure_fmus3()


@pytest.fixture(scope="module")
def lwr_dir(fmus3, tmp_path_factory):
    return extract(str(fmus3["LWR4plus"]), unzipdir=str(tmp_path_factory.mktemp("lwr3")))


# ----------------------------------------------------------------------------- build and model description


def test_build_api_keeps_fmi2_and_puts_fmi3_in_a_sub_folder(fmus2, fmus3):
    assert list(fmus2) == list(fmus3) == list(FMU_NAMES)
    for name in FMU_NAMES:
        assert fmus2[name].parent == fmu_build.default_out_dir()
        assert fmus3[name] == fmu_build.default_out_dir() / "fmi3" / f"{name}.fmu"
        assert fmu_build.fmu_path(name, fmi_version="3.0") == fmus3[name]
        assert read_model_description(str(fmus2[name])).fmiVersion == "2.0"
        assert read_model_description(str(fmus3[name])).fmiVersion == "3.0"
    with pytest.raises(fmu_build.FmuBuildError, match="unknown FMI version '4.0'"):
        fmu_build.build_fmus(names=("OrganMotion",), fmi_version="4.0")


@pytest.mark.parametrize("name", FMU_NAMES)
def test_validate_fmu_reports_no_problem(fmus3, name):
    assert fmpy_validate(fmus3[name]) == []


def fmpy_validate(path):
    from fmpy.validation import validate_fmu

    return validate_fmu(str(path))


@pytest.mark.parametrize("name", FMU_NAMES)
def test_archive_layout_and_build_description(fmus3, name):
    platform, ext = fmu_build._platform("3.0")
    with zipfile.ZipFile(fmus3[name]) as zf:
        names = set(zf.namelist())
        build = zf.read("sources/buildDescription.xml").decode()
    assert f"binaries/{platform}/{name}{ext}" in names
    assert "sources/fmi3.c" in names and "sources/fmi2.c" not in names
    for f in ("model_common.c", "model.h", "model.c", "model_vars.c", "model_vars.h", "README.txt"):
        assert f"sources/{f}" in names
    assert not any(n.startswith("sources/fmi3Function") or n.startswith("sources/fmi3Platform") for n in names)
    md = read_model_description(str(fmus3[name]))  # also validates buildDescription.xml against its schema
    (config,) = md.buildConfigurations
    listed = set(config.sourceFileSets[0].sourceFiles)
    assert listed == {n[len("sources/"):] for n in names if n.startswith("sources/") and n.endswith(".c")}
    assert 'language="C99"' in build


def test_no_fmi3_headers_in_the_repository():
    assert not list((REPO / "rcm_cosim" / "plants" / "sources").rglob("fmi3*.h"))


@pytest.mark.parametrize("name", FMU_NAMES)
def test_same_variables_as_fmi2(fmus2, fmus3, name):
    """Names, causality, variability, units, starts and bounds as in FMI 2.0; Float64 keep the Real VRs."""
    md2, md3 = read_model_description(str(fmus2[name])), read_model_description(str(fmus3[name]))
    v2 = {v.name: v for v in md2.modelVariables}
    indicators = [v for v in md3.modelVariables if v.name.startswith("event_indicator[")]
    v3 = {v.name: v for v in md3.modelVariables if v not in indicators}
    assert list(v3) == list(v2)
    fmi3_type = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}
    for n, a in v2.items():
        b = v3[n]
        assert fmi3_type[a.type] == b.type, n
        assert (a.causality, a.variability, a.initial) == (b.causality, b.variability, b.initial), n
        assert (a.start, a.min, a.max, a.unit) == (b.start, b.min, b.max, b.unit), n
        if a.type == "Real":
            assert a.valueReference == b.valueReference, n
        if a.derivative is not None:
            assert b.derivative.name == a.derivative.name, n
    vrs = [v.valueReference for v in md3.modelVariables]
    assert len(set(vrs)) == len(vrs)  # FMI 3.0: one reference per variable
    assert {v.name: v.valueReference for v in md3.modelVariables} == fmu_build.value_references3(
        fmu_build.load_spec(name))
    assert md3.numberOfContinuousStates == md2.numberOfContinuousStates
    assert md3.numberOfEventIndicators == md2.numberOfEventIndicators == len(indicators)
    assert [u.variable.name for u in md3.outputs] == [u.variable.name for u in md2.outputs]
    assert [u.variable.name for u in md3.derivatives] == [u.variable.name for u in md2.derivatives]
    units = {u.name for u in md3.unitDefinitions}
    assert all(v.unit in units for v in v3.values() if v.type == "Float64")


def test_fmi3_build_is_cached_and_rebuilt_on_change(tmp_path, monkeypatch):
    out = fmu_build.build_fmus(tmp_path, names=("OrganMotion",), fmi_version="3.0")["OrganMotion"]
    assert out == tmp_path / "fmi3" / "OrganMotion.fmu"
    stamp, mtime = fmu_build._stamp_of(out), out.stat().st_mtime_ns
    assert fmu_build.build_fmus(tmp_path, names=("OrganMotion",), fmi_version="3.0")["OrganMotion"].stat().st_mtime_ns == mtime
    assert stamp != fmu_build._plan("OrganMotion", "2.0").digest  # FMI 2.0 and 3.0 builds never share a hash
    monkeypatch.setattr(fmu_build, "BUILD_FORMAT", fmu_build.BUILD_FORMAT + 1000)
    fmu_build.build_fmus(tmp_path, names=("OrganMotion",), fmi_version="3.0")
    assert fmu_build._stamp_of(out) != stamp
    assert not (tmp_path / "OrganMotion.fmu").exists()  # the FMI 2.0 folder is untouched


# ----------------------------------------------------------------------------- same outputs as FMI 2.0

H = 1e-3


def _inputs(name):
    """Time-varying inputs (table at 10 ms, linear in between) for the comparison runs."""
    t = np.arange(0.0, 1.0 + 1e-12, 0.01)
    if name == "LWR4plus":
        cols = {"q_ref[2]": 0.6 + 0.3 * np.sin(2 * np.pi * t), "q_ref[4]": -1.2 + 0.4 * t,
                "qd_ref[2]": 0.6 * np.pi * np.cos(2 * np.pi * t), "f_tip[3]": -5.0 * np.sin(3 * t)}
        start = {"tool_length": 0.3, "h_internal": 4e-4}
    elif name == "AbdominalWall":
        # the tool sways across the trocar point (0, 0, 0.1) and slides into it: lateral and seal forces
        cols = {"p_tip[1]": 0.003 * np.sin(2 * np.pi * t), "p_tip[3]": -0.02 * t,
                "v_tip[1]": 0.006 * np.pi * np.cos(2 * np.pi * t), "v_tip[3]": -0.02 + 0 * t}
        start = {"c_wall": 20.0}
    elif name == "LWR4plusElastic":  # slower: the stiff elastic arm would reach its velocity limit (a stop)
        cols = {"q_ref[2]": 0.6 + 0.1 * np.sin(2 * np.pi * t), "q_ref[4]": -1.4 + 0.2 * t,
                "f_tip[3]": -5.0 * np.sin(3 * t), "f_wall[1]": 2.0 * np.sin(5 * t), "s_wall": 0.1 + 0 * t}
        start = {"tool_length": 0.3}
    else:
        # the tip moves through the tissue surface (z = 0): contact force on and off
        cols = {"p_tip[1]": -0.68 + 0 * t, "p_tip[3]": 0.01 - 0.03 * t, "v_tip[3]": -0.03 + 0 * t}
        start = {"amp_variation": 0.2, "period_variation": 0.2, "seed": 3, "cardiac_on": True}
    sig = np.zeros(len(t), dtype=[("time", float)] + [(n, float) for n in cols])
    sig["time"] = t
    for n, c in cols.items():
        sig[n] = c
    return sig, start


def _compare_names(path):
    md = read_model_description(str(path))
    return [v.name for v in md.modelVariables if v.causality == "output"]


def _max_rel_diff(r2, r3, names):
    worst = 0.0
    for n in names:
        a, b = np.asarray(r2[n], float), np.asarray(r3[n], float)
        scale = max(1e-3, float(np.abs(a).max()))  # relative to the signal's size (1 mm, 1 mrad floor)
        worst = max(worst, float(np.abs(a - b).max()) / scale)
    return worst


@pytest.mark.parametrize("name", FMU_NAMES)
def test_co_simulation_equals_fmi2(fmus2, fmus3, name):
    """Same inputs, same 1 ms communication points: the same C code integrates, so 1e-12 relative."""
    sig, start = _inputs(name)
    names = _compare_names(fmus2[name])
    kw = dict(stop_time=1.0, output_interval=H, fmi_type="CoSimulation", start_values=start, input=sig,
              output=names)
    r2, r3 = simulate_fmu(str(fmus2[name]), **kw), simulate_fmu(str(fmus3[name]), **kw)
    assert len(r3) == len(r2) == 1001
    assert np.array_equal(r3["time"], r2["time"])
    moving = "q[2]" if name in ("LWR4plus", "LWR4plusElastic") else names[0]  # the arms move their joints
    assert np.ptp(r2[moving]) > 1e-3  # a real motion is compared
    assert _max_rel_diff(r2, r3, names) <= 1e-12  # measured: 0 (bit-identical)


@pytest.mark.parametrize("name", FMU_NAMES)
def test_model_exchange_equals_fmi2_within_solver_tolerance(fmus2, fmus3, name):
    sig, start = _inputs(name)
    names = _compare_names(fmus2[name])
    rtol = 1e-6
    # 0.3 s keeps CVode with interpolated inputs fast; the arm crosses its velocity limit (state events)
    kw = dict(stop_time=0.3, output_interval=H, fmi_type="ModelExchange", start_values=start, input=sig,
              output=names, relative_tolerance=rtol)
    r2, r3 = simulate_fmu(str(fmus2[name]), **kw), simulate_fmu(str(fmus3[name]), **kw)
    # the same solver on the same equations: the same steps and events (rows at events included)
    assert np.array_equal(r3["time"], r2["time"])
    if name == "LWR4plus":
        assert len(r2) > 301 and r2["limit[2]"].max() == 2  # events located and reported
    assert _max_rel_diff(r2, r3, names) <= 10 * rtol  # measured: 0 (bit-identical)


def test_model_exchange_calls_match_fmi2(fmus2, lwr_dir):
    """Derivatives and event indicators at the same (perturbed) state through both interfaces."""
    from fmpy.fmi2 import FMU2Model

    md2 = read_model_description(str(fmus2["LWR4plus"]))
    d2 = extract(str(fmus2["LWR4plus"]))
    m2 = FMU2Model(guid=md2.guid, unzipDirectory=d2, modelIdentifier="LWR4plus", instanceName="m2")
    m2.instantiate(loggingOn=False)
    m3 = Instance3(Path(lwr_dir), kind="me", unzipdir=lwr_dir)
    try:
        m2.setupExperiment(startTime=0.0)
        m2.enterInitializationMode()
        m2.exitInitializationMode()
        m2.newDiscreteStates()
        m2.enterContinuousTimeMode()
        m3.fmu.enterInitializationMode(startTime=0.0)
        m3.fmu.exitInitializationMode()
        m3.fmu.updateDiscreteStates()
        m3.fmu.enterContinuousTimeMode()
        assert m3.fmu.getNumberOfContinuousStates() == 14
        assert m3.fmu.getNumberOfEventIndicators() == 14
        x = np.zeros(14)
        m2.getContinuousStates(x.ctypes.data_as(_dptr()), 14)
        rng = np.random.default_rng(1)
        for _ in range(5):
            xs = x + rng.normal(scale=0.2, size=14)
            dx2, dx3, z2, z3 = (np.zeros(14) for _ in range(4))
            for m, dx, z in ((m2, dx2, z2), (m3.fmu, dx3, z3)):
                m.setTime(0.3)
                m.setContinuousStates(xs.ctypes.data_as(_dptr()), 14)
                m.getEventIndicators(z.ctypes.data_as(_dptr()), 14)
            m2.getDerivatives(dx2.ctypes.data_as(_dptr()), 14)
            m3.fmu.getContinuousStateDerivatives(dx3.ctypes.data_as(_dptr()), 14)
            assert np.array_equal(dx2, dx3) and np.array_equal(z2, z3)
            assert np.abs(dx3).max() > 1.0
            # event indicators are also Float64 variables event_indicator[k]
            z_var = m3.real([f"event_indicator[{k}]" for k in range(1, 15)])
            assert np.array_equal(z_var, z3)
    finally:
        m2.terminate()
        m2.freeInstance()
        shutil.rmtree(d2, ignore_errors=True)
        m3.close()


def _dptr():
    from ctypes import POINTER, c_double

    return POINTER(c_double)


# ----------------------------------------------------------------------------- time, state, logging


def test_100000_steps_end_exactly_at_100_s(lwr_dir):
    s = Instance3(Path(lwr_dir), unzipdir=lwr_dir)
    try:
        s.init({"h_internal": 1e-3})  # one RK4 sub-step per step keeps this fast
        last = None
        for k in range(100_000):
            last = s.fmu.doStep(k * H, H)[3]  # FMPy raises on any status other than OK/warning
        assert last == 100.0  # lastSuccessfulTime
        assert s.real(["time"])[0] == 100.0
        assert not [m for st, _, m in s.messages if st >= 2]
    finally:
        s.close()


def test_variable_step_lands_on_communication_points(lwr_dir):
    s = Instance3(Path(lwr_dir), unzipdir=lwr_dir)
    try:
        s.init({"h_internal": 4e-4})
        times = [0.0, 0.00125, 0.0031, 0.0031 + 1e-6, 0.01, 0.37]
        for a, b in zip(times, times[1:]):
            flags = s.fmu.doStep(a, b - a)
            assert flags[:3] == (False, False, False)  # no event handling, no termination, no early return
            assert s.real(["time"])[0] == a + (b - a) == flags[3]
    finally:
        s.close()


def test_fmu_state_get_set_and_serialize(lwr_dir):
    s = Instance3(Path(lwr_dir), unzipdir=lwr_dir)
    try:
        s.init({"q_ref[2]": 0.9})
        for k in range(100):
            s.fmu.doStep(k * H, H)
        state = s.fmu.getFMUState()
        blob = s.fmu.serializeFMUState(state)
        for k in range(100, 200):
            s.fmu.doStep(k * H, H)
        first = s.real(Q + QD + ["time"])
        s.fmu.setFMUState(state)
        for k in range(100, 200):
            s.fmu.doStep(k * H, H)
        assert np.array_equal(s.real(Q + QD + ["time"]), first)
        restored = s.fmu.deserializeFMUState(blob)
        s.fmu.setFMUState(restored)
        for k in range(100, 200):
            s.fmu.doStep(k * H, H)
        assert np.array_equal(s.real(Q + QD + ["time"]), first)
        s.fmu.freeFMUState(state)
        s.fmu.freeFMUState(restored)
    finally:
        s.close()


@pytest.mark.parametrize("logging_on", [False, True], ids=["logging-off", "logging-on"])
def test_logging_through_log_message(lwr_dir, logging_on):
    """Errors are always logged (fmi3Error, logStatusError); info only with loggingOn or fmi3SetDebugLogging."""
    s = Instance3(Path(lwr_dir), unzipdir=lwr_dir, logging_on=logging_on)
    try:
        s.init()
        info = [m for st, cat, m in s.messages if st == 0 and cat == "logInfo"]
        assert bool(info) == logging_on
        if logging_on:
            assert "fmi3ExitInitializationMode: initialised at t = 0 s" in info[0]
        s.fmu.setDebugLogging(False, ["logInfo"])
        with pytest.raises(FMICallException):
            s.fmu.doStep(0.0, -1.0)
        (err,) = [(st, cat, m) for st, cat, m in s.messages if st != 0]
        assert err[:2] == (3, "logStatusError") and "fmi3DoStep" in err[2]
    finally:
        s.close()


@pytest.mark.parametrize("token, event_mode, words", [
    ("{00000000-0000-0000-0000-000000000000}", False, ["fmi3InstantiateCoSimulation", "instantiationToken"]),
    (None, True, ["fmi3InstantiateCoSimulation", "eventModeUsed", "hasEventMode=false"]),
], ids=["wrong-token", "event-mode-requested"])
def test_instantiation_refused_with_message(fmus3, lwr_dir, token, event_mode, words):
    md = read_model_description(str(fmus3["LWR4plus"]))
    log = []
    fmu = FMU3Slave(guid=token or md.guid, unzipDirectory=lwr_dir, modelIdentifier="LWR4plus", instanceName="x")
    try:
        with pytest.raises(Exception, match="Failed to instantiate"):
            fmu.instantiate(eventModeUsed=event_mode,
                            logMessage=lambda env, st, cat, msg: log.append((st, msg.decode())))
    finally:
        fmu.freeLibrary()
    assert log and all(st == 3 for st, _ in log)
    text = " | ".join(m for _, m in log)
    for w in words:
        assert w in text, (w, text)


# ----------------------------------------------------------------------------- errors (one subprocess)


def _c_dostep_negative(s):
    s.init()
    s.fmu.doStep(0.0, -1e-3)


def _c_dostep_zero(s):
    s.init()
    s.fmu.doStep(0.0, 0.0)


def _c_dostep_wrong_point(s):
    s.init()
    s.fmu.doStep(0.5, 1e-3)


def _c_dostep_in_init_mode(s):
    s.fmu.enterInitializationMode(startTime=0.0)
    s.fmu.doStep(0.0, 1e-3)


def _c_dostep_before_init(s):
    s.fmu.doStep(0.0, 1e-3)


def _c_nan_input(s):
    s.init()
    s.set({"q_ref[3]": math.nan})


def _c_inf_input(s):
    s.init()
    s.set({"f_tip[2]": -math.inf})


def _c_negative_tool_length(s):
    s.set({"tool_length": -0.1})


def _c_zero_tool_length(s):
    s.set({"tool_length": 0.0})


def _c_fixed_parameter_after_init(s):
    s.init()
    s.set({"tool_length": 0.3})


def _c_set_output(s):
    s.init()
    s.set({"q[1]": 0.1})


def _c_set_event_indicator(s):
    s.init()
    s.fmu.setFloat64([s.vr["event_indicator[1]"]], [0.0])


def _c_bad_value_reference(s):
    s.init()
    s.fmu.getFloat64([100000])


def _c_wrong_type(s):
    s.init()
    s.fmu.getFloat64([s.vr["limit[1]"]])


def _c_nvalues_mismatch(s):
    from fmpy.fmi3 import fmi3Float64, fmi3ValueReference

    s.init()
    vr = (fmi3ValueReference * 2)(s.vr["q[1]"], s.vr["q[2]"])
    out = (fmi3Float64 * 3)()
    s.fmu.fmi3GetFloat64(s.fmu.component, vr, 2, out, 3)


def _c_get_before_init(s):
    s.fmu.getFloat64([s.vr["q[1]"]])


def _c_non_finite_dynamics(s):
    s.init()
    s.set({"f_tip[1]": 1e308})  # finite input, but J^T f overflows: the step must fail, not return NaN
    s.fmu.doStep(0.0, 1e-3)


def _c_event_mode_in_cs(s):
    s.init()
    s.fmu.enterEventMode()


def _c_me_nan_state(s):
    s.init()
    s.fmu.updateDiscreteStates()
    s.fmu.enterContinuousTimeMode()
    nx = len(s.md.derivatives)  # 14 (LWR4plus), 28 (LWR4plusElastic)
    x = np.zeros(nx)
    x[3] = math.nan
    s.fmu.setContinuousStates(x.ctypes.data_as(_dptr()), nx)


def _c_me_states_in_event_mode(s):
    s.init()
    nx = len(s.md.derivatives)
    s.fmu.setContinuousStates(np.zeros(nx).ctypes.data_as(_dptr()), nx)


def _c_me_wrong_nx(s):
    s.init()
    s.fmu.getContinuousStateDerivatives(np.zeros(14).ctypes.data_as(_dptr()), 13)


def _c_me_tunable_in_continuous(s):
    s.init()
    s.fmu.updateDiscreteStates()
    s.fmu.enterContinuousTimeMode()
    s.set({"K[1]": 100.0})


def _c_me_do_step(s):
    s.init()
    s.fmu.fmi3DoStep(s.fmu.component, 0.0, 1e-3, True, None, None, None, None)


def _c_organ_integer_range(s):
    s.set({"mode": 5})


def _c_organ_zero_normal(s):
    s.set({"surface_normal[3]": 0.0})
    s.init()


ERROR_CASES = {
    # id: (function, FMU, interface, words every error message together must contain)
    "doStep-negative-step": (_c_dostep_negative, "LWR4plus", "cs", ["fmi3DoStep", "communicationStepSize", "-0.001"]),
    "doStep-zero-step": (_c_dostep_zero, "LWR4plus", "cs", ["fmi3DoStep", "communicationStepSize"]),
    "doStep-wrong-point": (_c_dostep_wrong_point, "LWR4plus", "cs", ["fmi3DoStep", "currentCommunicationPoint"]),
    "doStep-in-init-mode": (_c_dostep_in_init_mode, "LWR4plus", "cs", ["fmi3DoStep", "InitializationMode"]),
    "doStep-before-init": (_c_dostep_before_init, "LWR4plus", "cs", ["fmi3DoStep", "Instantiated"]),
    "nan-input": (_c_nan_input, "LWR4plus", "cs", ["fmi3SetFloat64", "q_ref[3]", "NaN"]),
    "inf-input": (_c_inf_input, "LWR4plus", "cs", ["fmi3SetFloat64", "f_tip[2]", "-Inf"]),
    "negative-tool-length": (_c_negative_tool_length, "LWR4plus", "cs", ["fmi3SetFloat64", "tool_length", "minimum"]),
    "zero-tool-length": (_c_zero_tool_length, "LWR4plus", "cs", ["fmi3SetFloat64", "tool_length", "> 0"]),
    "fixed-parameter-after-init": (_c_fixed_parameter_after_init, "LWR4plus", "cs",
                                   ["fmi3SetFloat64", "tool_length", "fixed", "StepMode"]),
    "set-output": (_c_set_output, "LWR4plus", "cs", ["fmi3SetFloat64", "q[1]", "output"]),
    "set-event-indicator": (_c_set_event_indicator, "LWR4plus", "cs", ["fmi3SetFloat64", "event_indicator[1]"]),
    "bad-value-reference": (_c_bad_value_reference, "LWR4plus", "cs", ["fmi3GetFloat64", "value reference 100000"]),
    "wrong-type": (_c_wrong_type, "LWR4plus", "cs", ["fmi3GetFloat64", "Int32", "limit[1]"]),
    "nValues-mismatch": (_c_nvalues_mismatch, "LWR4plus", "cs", ["fmi3GetFloat64", "nValues = 3"]),
    "get-before-init": (_c_get_before_init, "LWR4plus", "cs", ["fmi3GetFloat64", "Instantiated"]),
    "non-finite-dynamics": (_c_non_finite_dynamics, "LWR4plus", "cs", ["fmi3DoStep", "der(qd[", "not finite"]),
    "event-mode-in-cs": (_c_event_mode_in_cs, "LWR4plus", "cs", ["fmi3EnterEventMode", "hasEventMode=false"]),
    "me-nan-state": (_c_me_nan_state, "LWR4plus", "me", ["fmi3SetContinuousStates", "q[4]", "NaN"]),
    "me-states-in-event-mode": (_c_me_states_in_event_mode, "LWR4plus", "me", ["fmi3SetContinuousStates", "EventMode"]),
    "me-wrong-nx": (_c_me_wrong_nx, "LWR4plus", "me", ["fmi3GetContinuousStateDerivatives", "nContinuousStates = 13"]),
    "me-tunable-in-continuous": (_c_me_tunable_in_continuous, "LWR4plus", "me",
                                 ["fmi3SetFloat64", "K[1]", "ContinuousTimeMode"]),
    "me-doStep": (_c_me_do_step, "LWR4plus", "me", ["fmi3DoStep", "only available in Co-Simulation"]),
    "organ-integer-range": (_c_organ_integer_range, "OrganMotion", "cs", ["fmi3SetInt32", "mode", "maximum"]),
    "organ-zero-normal": (_c_organ_zero_normal, "OrganMotion", "cs",
                          ["fmi3ExitInitializationMode", "surface_normal", "zero length"]),
}

# the realistic arm refuses the same calls with the same messages (issue 11: both arm FMUs)
ERROR_CASES.update({f"elastic-{case}": (func, "LWR4plusElastic", kind, words)
                    for case, (func, fmu, kind, words) in list(ERROR_CASES.items()) if fmu == "LWR4plus"})


def run_error_cases(paths: dict) -> dict:
    """Run every error case in this process; per case: the failing call, the messages, later refusal."""
    results = {}
    for case, (func, fmu, kind, _) in ERROR_CASES.items():
        print(f"running {case}", file=sys.stderr, flush=True)  # names the case if the process dies
        s = Instance3(paths[fmu], kind=kind)
        # in the error state the next call is refused; freeing is still fine
        results[case] = run_case(s, func, probe=lambda s: s.fmu.terminate())
        s.fmu.freeInstance()
        shutil.rmtree(s.unzipdir, ignore_errors=True)
    return results


@pytest.fixture(scope="module")
def error_results(fmus3):
    arg = json.dumps({k: str(v) for k, v in fmus3.items()})
    return run_script(str(Path(__file__).resolve()), "ERRORS", arg, timeout=300)


@pytest.mark.parametrize("case", list(ERROR_CASES), ids=list(ERROR_CASES))
def test_error_returns_fmi3error_with_message(case, error_results):
    check_error(error_results[case], ERROR_CASES[case][3], refused=True)


# ----------------------------------------------------------------------------- through the FMI layer


def test_adapter_steps_fmi3_lwr4plus_like_fmi2(fmus2, fmus3):
    """rcm_cosim.cosim.fmi.FMU steps FMI 2.0 and 3.0 alike: same Reader/Writer/do_step, same numbers."""

    outs = ["q[2]", "qd[2]", "p_tip[1]", "p_tip[3]", "tau[2]", "limit[2]", "limit[4]"]
    ins = ["q_ref[2]", "q_ref[4]", "f_tip[3]"]
    start = {"tool_length": 0.3, "servo_on": True, "h_internal": 5e-4}
    rows = {}
    for major, p in ((2, fmus2["LWR4plus"]), (3, fmus3["LWR4plus"])):
        with FMU(p, "arm") as f:
            assert f.major == major
            f.initialize(start, t0=0.0, stop_time=0.5)
            r, w = f.reader(outs), f.writer(ins)
            got = []
            for k in range(500):
                t = k * H
                w.values[:] = [0.6 + 0.3 * math.sin(2 * math.pi * t), -2.2, -3.0]  # joint 4 beyond its limit
                w.write(t)
                f.do_step(t, H)
                got.append(r.read(t + H).copy())
            rows[major] = np.array(got)
            assert f.get("time")["time"] == pytest.approx(0.5, abs=1e-15)
    assert np.ptp(rows[2][:, 0]) > 0.05 and rows[2][:, 5:].max() >= 1  # motion, and an Int32 limit flag
    np.testing.assert_allclose(rows[3], rows[2], rtol=1e-12, atol=1e-12)  # measured: 0
    with open_fmu(fmus3["OrganMotion"], "organ") as f:  # Int32 and Boolean parameters through set()
        assert isinstance(f, FMU) and f.major == 3
        f.initialize({"mode": 1, "cardiac_on": True, "paper_frequency": 1.0})
        f.do_step(0.0, 0.25)
        assert f.get("d_paper[1]")["d_paper[1]"] == pytest.approx(0.002, rel=1e-12)


def test_adapter_errors_name_the_fmi3_call(fmus3):
    with FMU(fmus3["LWR4plus"], "arm") as f:
        f.initialize()
        w = f.writer(["q_ref[3]"])
        w.values[0] = math.nan
        with pytest.raises(CosimError, match=r"(?s)fmi3SetFloat64 returned error.*q_ref\[3\].*NaN") as info:
            w.write(0.0)
        assert info.value.call == "fmi3SetFloat64" and info.value.component == "arm"
        with pytest.raises(CosimError, match="no FMI call allowed"):
            f.do_step(0.0, H)
    with FMU(fmus3["LWR4plus"], "arm") as f:
        f.initialize()
        with pytest.raises(CosimError, match=r"(?s)fmi3DoStep returned error at t = 0.0 s.*communicationStepSize"):
            f.do_step(0.0, -H)


def test_master_runs_fmi3_fmus_through_the_adapter(fmus2, fmus3):
    """The master's loop with FMI 3.0 FMUs (through rcm_cosim.cosim.fmi.FMU): arm and organ coupled through
    the contact force; the run must equal the FMI 2.0 one."""
    from rcm_cosim.cosim import Master, System

    recs = []
    for fm in (fmus2, fmus3):
        s = System()
        s.add_fmu("arm", fm["LWR4plus"], start={"tool_length": 0.3, "q_ref[2]": 0.9})
        s.add_fmu("organ", fm["OrganMotion"])
        s.connect("arm.p_tip", "organ.p_tip")
        s.connect("arm.v_tip", "organ.v_tip")
        s.connect("organ.f_contact", "arm.f_tip")
        recs.append(Master(progress=False).run(s, 0.3, H))
    a, b = recs
    for n in ("arm.p_tip[3]", "organ.f_contact[3]"):
        assert np.ptp(np.asarray(a[n])) > 1e-2, n  # the tip hits the tissue: a real coupled motion
        np.testing.assert_allclose(np.asarray(b[n]), np.asarray(a[n]), rtol=1e-12, atol=1e-12)


if __name__ == "__main__":  # error cases, in a process of their own
    if sys.argv[1] == "ERRORS":
        print(json.dumps(run_error_cases(json.loads(sys.argv[2]))))
