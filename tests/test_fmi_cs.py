"""Tests of rcm_cosim.cosim.fmi.cs (the Co-Simulation wrapper) and of what it shares with every FMU
wrapper (rcm_cosim.cosim.fmi.instance, .values): status checks, values of every kind, failures, life
cycle, and an FMU that asks to terminate.

Most tests use the toy FMU of tests/toy_fmu.py (C compiled here, FMI 2.0).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rcm_cosim.cosim.fmi import FMU, CosimError, Terminated, describe, order_by_type

from toy_fmu import build_toy_fmu, model_exchange_only  # noqa: E402  (tests/ is on sys.path)


@pytest.fixture(scope="session")
def toy(tmp_path_factory) -> Path:
    return build_toy_fmu(tmp_path_factory.mktemp("toy"))


def test_unknown_variable_lists_close_matches(toy):
    with FMU(toy, "toy") as f:
        with pytest.raises(CosimError, match=r"FMU 'toy' \(Toy.fmu\) has no variable 'gian'; close matches: gain"):
            f.initialize({"gian": 2.0})
        with pytest.raises(CosimError, match=r"no variable 'y\[3\]'; close matches: y\[2\], y\[1\]"):
            f.reader(["y[3]"])


# -- values --------------------------------------------------------------------------


def test_start_values_inputs_outputs_all_types(toy):
    with FMU(toy, "toy") as f:
        f.initialize({"gain": 2.0, "x0": 0.5, "enabled": True, "fail_status": 3}, t0=1.0)
        w = f.writer(["flag", "n_in", "u"])
        assert w.names == ("u", "n_in", "flag")  # Real, Integer, Boolean
        w.values[:] = [0.25, 3, 1]
        w.write(1.0)
        r = f.reader(["flag_out", "steps", "x", "n_out", "time"])
        assert r.names == ("x", "time", "steps", "n_out", "flag_out")
        h = 0.1
        for k in range(10):
            f.do_step(1.0 + k * h, h)
        vals = dict(zip(r.names, r.read(2.0).tolist()))
        # exact integral of the held input: x = x0 + gain * u * (t - t0)
        assert vals["x"] == pytest.approx(0.5 + 2.0 * 0.25 * 1.0, abs=1e-14)
        assert vals["time"] == pytest.approx(2.0, abs=1e-12)
        assert (vals["steps"], vals["n_out"], vals["flag_out"]) == (10, 6, 1)
        assert f.get("y[2]") == {"y[2]": pytest.approx(2 * vals["x"], abs=1e-14)}
        f.set({"n_in": 4, "flag": False}, t=2.0)
        assert f.get(["n_out", "flag_out"]) == {"n_out": 8.0, "flag_out": 0.0}


def test_reader_writes_into_given_buffer(toy):
    buf = np.full(5, -1.0)
    with FMU(toy, "toy") as f:
        f.initialize({"x0": 3.0})
        r = f.reader(["x", "y[1]", "y[2]"], out=buf[1:4])
        r.read(0.0)
    assert buf.tolist() == [-1.0, 3.0, 3.0, 6.0, -1.0]


def test_reader_reads_continuous_and_discrete_of_a_type_in_one_call():
    from rcm_cosim.plants.build import ensure_fmus

    names = ["p_tip[1]", "q_msr[1]", "tau[2]", "limit[3]", "qd[1]"]  # q_msr, tau, limit: discrete
    with FMU(ensure_fmus()["LWR4plusElastic"], "lwr") as f:
        f.initialize()
        r = f.reader(names)
        assert [v.discrete for v in r.variables] == [False, False, True, True, True]
        assert [(g.fmi_type, g.names) for g in r.groups] == [
            ("Real", ("p_tip[1]", "qd[1]", "q_msr[1]", "tau[2]")), ("Integer", ("limit[3]",))]
        one = {n: f.get(n)[n] for n in names}  # each by itself
        r.read(0.0)
        assert dict(zip(r.names, r.values.tolist())) == one


def test_order_by_type_is_stable(toy):
    info = describe(toy)
    vs = order_by_type([info.variables[n] for n in ("flag", "w", "n_in", "u", "steps")])
    assert [v.name for v in vs] == ["w", "u", "n_in", "steps", "flag"]


# -- failures -----------------------------------------------------------------------------


def test_nan_input_names_fmu_call_variable_time_and_log(toy):
    with FMU(toy, "plant") as f:
        f.initialize()
        w = f.writer(["w", "u"])
        w.values[:] = [1.0, math.nan]
        with pytest.raises(CosimError) as ei:
            w.write(0.25)
    e = ei.value
    msg = str(e)
    assert "FMU 'plant'" in msg and "Toy.fmu" in msg and str(toy) in msg
    assert "fmi2SetReal returned error at t = 0.25 s" in msg
    assert "variables: u" in msg and "u = nan" in msg
    assert "fmi2SetReal: u = nan is not finite" in msg  # the FMU's own log line
    assert (e.component, e.call, e.variables, e.time, e.status) == ("plant", "fmi2SetReal", ("u",), 0.25, "error")
    assert any("u = nan is not finite" in line for line in e.log)


@pytest.mark.parametrize("status, label", [(3, "error"), (2, "discard")], ids=["error", "discard"])
def test_do_step_failure_status(toy, status, label):
    with FMU(toy, "toy") as f:
        f.initialize({"fail_at": 0.3, "fail_status": status})
        with pytest.raises(CosimError) as ei:
            for k in range(10):
                f.do_step(k * 0.1, 0.1)
    e = ei.value
    assert e.call == "fmi2DoStep" and e.status == label and e.time == pytest.approx(0.3)
    assert f"fmi2DoStep returned {label} at t = 0.30000000000000004 s" in str(e)
    assert "failing on purpose at t = 0.3" in str(e)


def test_wrong_communication_point_is_an_error(toy):
    with FMU(toy, "toy") as f:
        f.initialize()
        f.do_step(0.0, 0.1)
        with pytest.raises(CosimError, match=r"differs from the FMU time"):
            f.do_step(0.5, 0.1)


def test_non_finite_output_names_variable_and_time(toy):
    with FMU(toy, "toy") as f:
        f.initialize({"nan_at": 0.2})
        r = f.reader(["time", "x", "y[1]"])
        f.do_step(0.0, 0.1)
        r.read(0.1)
        r.check(0.1)
        f.do_step(0.1, 0.1)
        r.read(0.2)
        with pytest.raises(CosimError) as ei:
            r.check(0.2)
    e = ei.value
    assert e.variables == ("x",) and e.time == 0.2 and "x = nan" in str(e) and "t = 0.2 s" in str(e)


def test_start_value_on_output_is_refused(toy):
    with FMU(toy, "toy") as f:
        with pytest.raises(CosimError, match=r"variable 'x' \(causality output.*cannot be given a start value"):
            f.initialize({"x": 1.0})


def test_integer_input_must_be_integral(toy):
    with FMU(toy, "toy") as f:
        f.initialize()
        w = f.writer(["n_in"])
        w.values[:] = [1.5]
        with pytest.raises(CosimError, match=r"non-integer value for Integer input at t = 0.0 s: n_in = 1.5"):
            w.write(0.0)


def test_string_and_type_errors_in_set(toy):
    with FMU(toy, "toy") as f:
        with pytest.raises(CosimError, match="Real variable 'gain' needs a number"):
            f.set({"gain": "fast"})
        with pytest.raises(CosimError, match="Integer variable 'fail_status' got non-integer 2.5"):
            f.set({"fail_status": 2.5})


# -- life cycle ---------------------------------------------------------------------------


def test_close_removes_extracted_files_also_after_errors(toy):
    f = FMU(toy, "toy")
    folder = Path(f._unzip)
    assert (folder / "binaries" / "linux64" / "Toy.so").exists()
    f.initialize()
    f.close()
    f.close()  # idempotent
    assert not folder.exists()
    with pytest.raises(CosimError):
        with FMU(toy, "toy") as g:
            folder = Path(g._unzip)
            g.initialize({"fail_at": 0.0})
            g.do_step(0.0, 0.1)
    assert g._state == "closed" and not folder.exists()
    with pytest.raises(CosimError, match=r"FMU 'toy' \(Toy.fmu\): no FMI call allowed, the instance is closed"):
        g.do_step(0.0, 0.1)
    with pytest.raises(CosimError, match="no FMI call allowed, the instance is closed"):
        f.get("x")


def test_no_call_after_an_fmi_error(toy):
    with FMU(toy, "toy") as f:
        f.initialize({"fail_at": 0.0})
        with pytest.raises(CosimError, match="fmi2DoStep returned error"):
            f.do_step(0.0, 0.1)
        with pytest.raises(CosimError, match=r"no FMI call allowed, fmi2DoStep returned error at t = 0.0 s"):
            f.get("x")


def test_instances_are_independent_and_logs_routed(toy):
    with FMU(toy, "a") as a, FMU(toy, "b") as b:
        a.initialize({"gain": 1.0})
        b.initialize({"gain": -1.0})
        for f in (a, b):
            f.set({"u": 1.0})
            f.do_step(0.0, 0.5)
        assert a.get("x")["x"] == 0.5 and b.get("x")["x"] == -0.5
        with pytest.raises(CosimError):
            b.set({"u": math.inf})
        assert any("u = inf is not finite" in line for line in b.log)
        assert not a.log


def test_fmu_rejects_non_cs_or_other_versions(tmp_path, toy):
    # same archive, model description without the CoSimulation element
    me_only = model_exchange_only(toy, tmp_path / "MEonly.fmu")
    assert describe(me_only).cs_identifier is None
    with pytest.raises(CosimError, match=r"has no Co-Simulation interface"):
        FMU(me_only, "me")


# -- an FMU that asks to terminate -------------------------------------------------------------


def test_fmi2_terminate_request_is_not_an_error(toy):
    """fmi2Discard + fmi2Terminated: Terminated (not a CosimError) at fmi2LastSuccessfulTime; the values
    at that time stay readable, no further step is made, close() terminates and frees."""
    with FMU(toy, "toy") as f:
        f.initialize({"terminate_at": 0.25, "gain": 2.0})
        f.set({"u": 1.0})
        with pytest.raises(Terminated) as ei:
            for k in range(10):
                f.do_step(k * 0.1, 0.1)
        e = ei.value
        assert not isinstance(e, CosimError) and k == 2
        assert e.component == "toy" and e.time == 0.25 and "asked to terminate" in str(e)
        assert f.get("x")["x"] == pytest.approx(2.0 * 1.0 * 0.25, rel=1e-15)  # x' = gain u up to 0.25 s
        assert f.get("time")["time"] == 0.25
        with pytest.raises(CosimError, match="do_step called in state 'stopped'"):
            f.do_step(0.25, 0.1)
    assert f._state == "closed" and any("terminating at t = 0.25" in line for line in f.log)


def test_fmi2_discard_without_terminated_stays_an_error(toy):
    with FMU(toy, "toy") as f:
        f.initialize({"fail_at": 0.0, "fail_status": 2})
        with pytest.raises(CosimError, match=r"fmi2DoStep returned discard.*fmi2Terminated\) is not true") as ei:
            f.do_step(0.0, 0.1)
        assert ei.value.status == "discard"


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_stair_asks_to_terminate_at_t_stop(test_fmus, version):
    """The Stair's step that passes t_stop ends there and asks to terminate (FMI 2.0: fmi2Discard +
    fmi2Terminated, FMI 3.0: terminateSimulation): Terminated at 3.5 s, the counter readable."""
    with FMU(test_fmus[("Stair", version)], "stair") as f:
        f.initialize()
        with pytest.raises(Terminated) as ei:
            for k in range(50):
                f.do_step(k * 0.1, 0.1)
        assert k == 34 and ei.value.time == pytest.approx(3.5, abs=1e-12) and f.time == ei.value.time  # [3.4, 3.5]
        assert f.get("counter")["counter"] == 4  # 1 + ticks at 1, 2, 3 s
    assert f._state == "closed"


# -- every FMI 3.0 type through its own call ------------------------------------------------------

EXTREMES = {"Float64": -1.25e300, "Float32": 0.1, "Int8": -128, "UInt8": 255, "Int16": -32768, "UInt16": 65535,
            "Int32": -2 ** 31, "Integer": 2 ** 31 - 1, "UInt32": 2 ** 32 - 1, "Int64": -2 ** 53, "UInt64": 2 ** 53 + 2,
            "Boolean": 1, "Enumeration": 3, "Real": -1.25e300}
CALLS3 = {"Float64": "Float64", "Float32": "Float32", "Int8": "Int8", "UInt8": "UInt8", "Int16": "Int16",
          "UInt16": "UInt16", "Int32": "Int32", "UInt32": "UInt32", "Int64": "Int64", "UInt64": "UInt64",
          "Boolean": "Boolean", "Enumeration": "Int64"}


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_every_type_through_its_own_call(test_fmus, version):
    """The Feedthrough echoes every input: each type goes through its own get/set call (Enumeration
    through Int64) and its extreme values come back exactly (a call of the wrong width would garble them);
    Float32 rounds to single precision."""
    with FMU(test_fmus[("Feedthrough", version)], "ft") as f:
        ins = [v.name for v in f.info.variables.values() if v.causality == "input"]
        f.initialize()
        w = f.writer(ins)
        r = f.reader([n.replace("input", "output") for n in w.names])
        types = {g.fmi_type for g in w.groups}
        assert types == (set(CALLS3) if version == "3.0" else {"Real", "Integer", "Boolean"})
        for g in w.groups + r.groups:
            want = CALLS3[g.fmi_type] if version == "3.0" else g.fmi_type
            assert (g.get, g.set) == (f"fmi{version[0]}Get{want}", f"fmi{version[0]}Set{want}")
        w.values[:] = [EXTREMES[v.fmi_type] for v in w.variables]
        w.write(0.0)
        f.do_step(0.0, 0.1)
        got = dict(zip(r.names, r.read(0.1).tolist()))
    for v in w.variables:
        expect = float(np.float32(0.1)) if v.fmi_type == "Float32" else float(EXTREMES[v.fmi_type])
        assert got[v.name.replace("input", "output")] == expect, v.name


def test_out_of_range_integer_is_refused_before_the_call(test_fmus):
    with FMU(test_fmus[("Feedthrough", "3.0")], "ft") as f:
        f.initialize()
        w = f.writer(["Int8_input", "UInt16_input"])
        w.values[:] = [128, 7]
        with pytest.raises(CosimError, match=r"out-of-range \(Int8: -128 .. 127\) value for Integer input at "
                                             r"t = 0.0 s: Int8_input = 128.0") as ei:
            w.write(0.0)
        assert ei.value.call == "fmi3SetInt8"
        w.values[:] = [-5, -1]
        with pytest.raises(CosimError, match=r"UInt16: 0 .. 65535.*UInt16_input = -1.0"):
            w.write(0.0)
        assert f._state == "running"  # refused before any call: the instance stays usable
        f.set({"Int8_input": -5, "UInt16_input": 9})
        f.do_step(0.0, 0.1)
        assert f.get(["Int8_output", "UInt16_output"]) == {"Int8_output": -5.0, "UInt16_output": 9.0}
