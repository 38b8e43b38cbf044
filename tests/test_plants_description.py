"""Tests of rcm_cosim.plants.description: the declared dependencies of the plant FMUs.

The model descriptions (FMI 2.0 and 3.0) declare which inputs and states each output and derivative
depends on directly. Read back with FMPy, and checked against the FMU itself: perturbing a known (an
input or a state) in Model Exchange must leave unchanged every output and derivative that does not
declare it, while the declared feedthroughs (the organ's contact force on the tip position) are real.
"""

from __future__ import annotations

import json
import shutil
from ctypes import c_double
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model

from rcm_cosim.plants.build import FMU_NAMES, ensure_fmus, ensure_fmus3
from rcm_cosim.plants.description import model_description_xml, model_description_xml3
from rcm_cosim.plants.spec import FmuBuildError, load_spec_folder


@pytest.fixture(scope="module")
def fmus():
    return {"2.0": ensure_fmus(), "3.0": ensure_fmus3()}


def _deps(unknowns) -> dict[str, set[str] | None]:
    return {u.variable.name: None if u.dependencies is None else {d.name for d in u.dependencies}
            for u in unknowns}


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_arm_outputs_depend_on_states_only_except_the_torque(fmus, version):
    md = read_model_description(str(fmus[version]["LWR4plus"]))
    out = _deps(md.outputs)
    states = {f"{n}[{i}]" for n in ("q", "qd") for i in range(1, 8)}
    for name, deps in out.items():
        base = name.split("[")[0]
        if base == "tau":
            i = name[4:-1]
            assert deps == {f"q_ref[{i}]", f"qd_ref[{i}]", f"qd[{i}]"} | {f"q[{j}]" for j in range(1, 8)}
        else:
            assert deps is not None and deps <= states, name
    assert out["p_tip[1]"] == {f"q[{j}]" for j in range(1, 8)}
    assert out["q[3]"] == {"q[3]"} and out["qd[3]"] == {"qd[3]"}
    init = _deps(md.initialUnknowns)
    assert not any(d.startswith(("q_ref", "qd_ref", "f_tip")) for d in init["p_tip[2]"])


@pytest.mark.parametrize("version", ["2.0", "3.0"])
def test_organ_outputs_depend_on_time_or_the_tip(fmus, version):
    md = read_model_description(str(fmus[version]["OrganMotion"]))
    out = _deps(md.outputs)
    tip = {f"{n}[{i}]" for n in ("p_tip", "v_tip") for i in (1, 2, 3)}
    for name, deps in out.items():
        if name.startswith("f_contact"):
            assert deps == tip
        elif name == "penetration":
            assert deps == {"p_tip[1]", "p_tip[2]", "p_tip[3]"}
        else:
            assert deps == set(), name  # purely time-dependent


def _me_instance(path, tmp_path):
    md = read_model_description(str(path))
    unzipdir = extract(str(path), str(tmp_path / md.modelName))
    fmu = FMU2Model(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.modelExchange.modelIdentifier,
                    instanceName="deps")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    while fmu.newDiscreteStates()[0]:
        pass
    fmu.enterContinuousTimeMode()
    fmu.setTime(0.7)
    return md, fmu, unzipdir


def _snapshot(fmu, md, n_states):
    reals = [v for v in md.modelVariables if v.type == "Real"]
    values = dict(zip((v.name for v in reals), fmu.getReal([v.valueReference for v in reals])))
    dx = (c_double * max(n_states, 1))()
    if n_states:
        fmu.getDerivatives(dx, n_states)
    return values, list(dx)[:n_states]


@pytest.mark.parametrize("name", FMU_NAMES)
def test_undeclared_dependencies_do_not_exist(fmus, name, tmp_path):
    md, fmu, unzipdir = _me_instance(fmus["2.0"][name], tmp_path)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    if name == "OrganMotion":  # the tip 1 cm into the tissue, moving: the contact force is active
        fmu.setReal([vr["p_tip[1]"], vr["p_tip[2]"], vr["p_tip[3]"], vr["v_tip[3]"]], [-0.68, 0.0, -0.01, 0.02])
    if name == "AbdominalWall":  # the tool line 2 mm beside the trocar, moving: every force term is active
        fmu.setReal([vr["p_tip[1]"], vr["v_tip[2]"], vr["v_flange[3]"]], [0.002, 0.01, 0.03])
    n_states = len(md.derivatives)
    states = [d.variable.derivative.name for d in md.derivatives]
    outputs, derivs = _deps(md.outputs), _deps(md.derivatives)
    base_values, base_dx = _snapshot(fmu, md, n_states)
    x = (c_double * max(n_states, 1))()
    if n_states:
        fmu.getContinuousStates(x, n_states)
    knowns = [v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real"] + states
    changed_any = set()
    for known in knowns:
        if known in states:
            k = states.index(known)
            x_k = x[k]  # restored exactly below (x + 1e-3 - 1e-3 is not x for a tiny x)
            x[k] += 1e-3
            fmu.setContinuousStates(x, n_states)
        else:
            fmu.setReal([vr[known]], [base_values[known] + 1e-3])
        values, dx = _snapshot(fmu, md, n_states)
        for out, deps in outputs.items():
            if out in values and values[out] != base_values[out]:
                assert deps is None or known in deps, f"{out} changes with {known} but does not declare it"
                changed_any.add(out)
        for j, d_name in enumerate(d.variable.name for d in md.derivatives):
            if dx[j] != base_dx[j]:
                assert derivs[d_name] is None or known in derivs[d_name], f"{d_name} changes with {known}"
        if known in states:
            x[k] = x_k
            fmu.setContinuousStates(x, n_states)
        else:
            fmu.setReal([vr[known]], [base_values[known]])
    if name == "OrganMotion":
        assert {"f_contact[3]", "penetration"} <= changed_any  # the feedthrough is real
    elif name == "LWR4plusElastic":  # its motor torque is held between controller ticks (discrete)
        assert {"p_tip[1]", "tau_J[1]", "q[1]"} <= changed_any
    elif name == "AbdominalWall":
        assert {"f_wall[1]", "f_wall[3]", "s_wall", "wall_force", "e_wall[1]"} <= changed_any
    else:
        assert {"p_tip[1]", "tau[1]", "q[1]"} <= changed_any
    fmu.terminate()
    fmu.freeInstance()
    shutil.rmtree(unzipdir, ignore_errors=True)


def test_fmi2_refuses_a_dependency_on_a_variable_it_leaves_out(tmp_path):
    """A Real output that depends on an Int8 input cannot be declared in FMI 2.0 (no Int8 there)."""
    folder = tmp_path / "Feedthrough"
    shutil.copytree(Path(__file__).resolve().parent / "fmus" / "Feedthrough", folder)
    table = json.loads((folder / "variables.json").read_text())
    row = next(r for r in table["variables"] if r["name"] == "Float64_discrete_output")
    row["dependencies"] = ["Int8_input"]
    (folder / "variables.json").write_text(json.dumps(table))
    spec = load_spec_folder(folder)
    assert 'dependencies="' in model_description_xml3(spec)
    with pytest.raises(FmuBuildError, match=r"Float64_discrete_output: depends on \['Int8_input'\]"):
        model_description_xml(spec)
