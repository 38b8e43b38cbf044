"""The scenario schema: one definition of every field, checked against the laws that read the fields."""

import dataclasses
import json
import math
from pathlib import Path

import pytest

from rcm_cosim import plants, scenario
from rcm_cosim.laws.decoupled import DecoupledGains
from rcm_cosim.laws.fuzzy import FuzzyParams
from rcm_cosim.laws.mpc import MPCParams
from rcm_cosim.model import lwr4plus
from rcm_cosim.model.ik import IKParams
from rcm_cosim.model.trajectory import Trajectory
from rcm_cosim.scenario import ScenarioError, schema

BASE = """
name = "t"
[run]
stop_time = 1.0
[trajectory]
origin = [0.435, 0.0, 0.06]
[rcm]
point = [0.5, 0.0, 0.2]
[tool]
length = 0.35
[controller]
kind = "mpc"
[controller.mpc]
q = [1.0, 1.0, 1.0]
r = [1e-3, 1e-3, 1e-3]
"""


def load(tmp_path, extra=""):
    path = tmp_path / "s.toml"
    path.write_text(BASE + extra)
    return scenario.load(path), path


def _section_names(dotted):
    return {name.rpartition(".")[2] for name, _, _ in schema.walk() if name.rpartition(".")[0] == dotted}


@pytest.mark.parametrize("section, cls, extra", [
    ("controller.mpc", MPCParams, {"dt", "feedforward", "command"}),  # dt: controller.dt; switches of the block
    ("controller.fuzzy", FuzzyParams, {"dt", "ranges", "range_margin"}),  # dt, ranges (from the path) not fields
    ("controller.decoupled", DecoupledGains, set()),
    ("controller.ik", IKParams, set()),
    ("trajectory", Trajectory, set()),
], ids=["mpc", "fuzzy", "decoupled", "ik", "trajectory"])
def test_schema_sections_cover_the_law_parameters(section, cls, extra):
    """Every parameter the law takes is a field of its section (and nothing else is, but the listed extras)."""
    law = {f.name for f in dataclasses.fields(cls)}
    assert _section_names(section) ^ law == extra


@pytest.mark.parametrize("name", sorted(scenario.packaged()), ids=str)
def test_loaded_scenarios_carry_every_field(name):
    s = scenario.load(name)
    for dotted, f, _ in schema.walk():
        node = s.config
        for key in dotted.split("."):
            assert key in node, f"{name}: {dotted} missing"
            node = node[key]
    # the sections build the laws' parameters as they are, without fallbacks
    DecoupledGains(**s.controller.decoupled)
    IKParams(**s.controller.ik)
    MPCParams(dt=s.controller.dt, **s.controller.mpc_law())


def test_defaults_and_per_axis(tmp_path):
    s, _ = load(tmp_path, "[controller.fuzzy]\ngamma = 100.0\nM_theta = [0.02, 0.02, 0.2]\n")
    assert s.controller.fuzzy["gamma"] == (100.0, 100.0, 100.0)
    assert s.controller.fuzzy["n_sets"] == FuzzyParams.__dataclass_fields__["n_sets"].default
    assert s.controller.ik == dataclasses.asdict(IKParams())
    assert s.controller.decoupled == dataclasses.asdict(DecoupledGains())
    assert s.controller.mpc["v_max"] is None and s.controller.mpc["command"] == "paper"


@pytest.mark.parametrize("extra, field, what", [
    ("[controller.fuzzy]\nn_sets = 1\n", "controller.fuzzy.n_sets", ">= 2"),
    ("[controller.fuzzy]\ngama = 1.0\n", "controller.fuzzy.gama", "unknown field"),
    ("[controller.fuzzy]\nP = [0.0, 0.0]\n", "controller.fuzzy.P[0]", "> 0"),
    ("[controller.fuzzy]\nP = [1.0, -1.0]\n", "controller.fuzzy.P[1]", ">= 0"),
    ("[controller.fuzzy]\ngain_cap = nan\n", "controller.fuzzy.gain_cap", "finite"),
    ("[controller.decoupled]\nk_tip = -1.0\n", "controller.decoupled.k_tip", ">= 0"),
    ("[controller.decoupled]\nlimit_speed = 1\n", "controller.decoupled.limit_speed", "true or false"),
    ("[controller.ik]\nmax_iter = 0\n", "controller.ik.max_iter", ">= 1"),
    ("[controller.ik]\nmax_iter = 20.5\n", "controller.ik.max_iter", "integer"),
    ("[controller.ik]\nsolver = \"lm\"\n", "controller.ik.solver", "unknown field"),
    ("[trajectory]\ncycles = 0.0\n", "trajectory.cycles", "> 0"),
    ("[disturbance]\nfrequency = -1.0\n", "disturbance.frequency", ">= 0"),
], ids=["n_sets", "unknown-fuzzy", "P_e", "P_de", "gain_cap-nan", "k_tip", "bool", "max_iter", "int",
        "unknown-ik", "cycles", "frequency"])
def test_bad_fields_are_refused_at_load_naming_the_field(tmp_path, extra, field, what):
    text = BASE.replace("[trajectory]\n", extra) if extra.startswith("[trajectory]\n") else BASE + extra
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        scenario.load(path)
    assert f"'{field}" in str(err.value) and what in str(err.value) and str(path) in str(err.value)


def test_inf_gain_cap_disables_the_guard(tmp_path):
    s, _ = load(tmp_path, "[controller.fuzzy]\ngain_cap = inf\n")
    assert s.controller.fuzzy["gain_cap"] == math.inf


def test_cross_field_and_kind_requirements(tmp_path):
    with pytest.raises(ScenarioError, match=r"'controller.mpc.p' = 3 must be >= controller.mpc.M = 4"):
        load(tmp_path, "p = 3\n")
    s, _ = load(tmp_path)
    with pytest.raises(ScenarioError, match=r"missing required field 'controller.fuzzy.gamma' "
                                            r"\(controller.kind = 'mpc-fuzzy'\)"):
        scenario.replace(s, **{"controller.kind": "mpc-fuzzy"})


@pytest.mark.parametrize("cls, section", [(DecoupledGains, "controller.decoupled"), (IKParams, "controller.ik"),
                                          (FuzzyParams, "controller.fuzzy")], ids=["decoupled", "ik", "fuzzy"])
def test_schema_bounds_are_the_laws_bounds(cls, section):
    """A value just past a field's bound is refused by the law's own check too, and the bound itself is
    accepted by both (so the schema neither lets through what the law refuses nor refuses what it takes)."""
    base = {"dt": 0.001, "ranges": [[[0.0, 1.0]] * 4] * 3, "gamma": 1.0, "M_theta": 1.0} if cls is FuzzyParams else {}
    checked = 0
    for dotted, f, _ in schema.walk():
        if not dotted.startswith(section + ".") or f.name not in cls.__dataclass_fields__ or f.kind not in ("real", "int"):
            continue
        bound = f.ge if f.ge is not None else f.gt
        if bound is None:
            continue
        past = bound - (1 if f.kind == "int" else 1e-9)
        with pytest.raises(ValueError):
            cls(**{**base, f.name: past})
        if f.ge is not None:
            cls(**{**base, f.name: f.ge})
        checked += 1
    assert checked >= 3


def test_fmu_fields_name_schema_fields():
    names = {p.name for p in schema.fmu_fields("mpc-fuzzy")}
    assert {"dt", "delay", "mpc.q", "mpc.v_max", "fuzzy.gamma", "fuzzy.range_margin"} <= names
    assert "mpc.command" not in names and not any(n.startswith(("decoupled.", "ik.")) for n in names)
    assert {p.name for p in schema.fmu_fields("decoupled")} == {"dt", "delay"} | {
        f"decoupled.{k}" for k in _section_names("controller.decoupled")}
    for p in schema.fmu_fields("mpc-fuzzy"):
        assert schema.lookup(p.field) is p.spec


# -- one quantity, one place: FMU start values a field owns ------------------------------------------

def _table_for(owner):
    """A value for one element of the owner's FMU variable, and the disturbance kind it applies under."""
    return f'"{owner.variable}[1]"' if owner.variable in _ARRAYS else owner.variable, owner.kinds[0]


def _plant_rows(model):
    """The rows of a plant's variable table (the FMU's own definition of its variables), by name."""
    rows = json.loads((Path(plants.__file__).parent / "sources" / model / "variables.json").read_text())
    return {row["name"]: row for row in rows["variables"]}


# the arm's table holds the variables of both arm FMUs (plant.profile picks one)
_PLANTS = {"robot.fmu": _plant_rows("LWR4plusElastic") | _plant_rows("LWR4plus"),
           "disturbance.fmu": _plant_rows("OrganMotion"), "patient.fmu": _plant_rows("AbdominalWall")}
_ARRAYS = {name for rows in _PLANTS.values() for name, row in rows.items() if row.get("size")}


@pytest.mark.parametrize("owner", schema.FMU_OWNERS, ids=lambda o: f"{o.table}.{o.variable}")
def test_every_owned_variable_is_a_settable_variable_of_its_fmu(owner):
    row = _PLANTS[owner.table][owner.variable]
    assert row["causality"] in ("parameter", "input")
    assert owner.field is None or schema.lookup(owner.field)


@pytest.mark.parametrize("owner", schema.FMU_OWNERS, ids=lambda o: f"{o.table}.{o.variable}")
def test_an_fmu_start_value_a_field_owns_is_refused_naming_both(tmp_path, owner):
    key, kind = _table_for(owner)
    section = f"[{owner.table}]"
    text = f'[disturbance]\nkind = "{kind}"\n' if kind != "none" else ""
    with pytest.raises(ScenarioError) as err:
        load(tmp_path, f"{text}{section}\n{key} = 0.5\n")
    msg = str(err.value)
    assert f"'{owner.table}.{key.strip(chr(34))}' = 0.5" in msg and owner.owner in msg and "s.toml" in msg


def test_the_issue_example_tool_length_twice(tmp_path):
    with pytest.raises(ScenarioError, match=r"field 'robot.fmu.tool_length' = 0.5 duplicates tool.length "
                                            r"\(= 0.35 m\)"):
        load(tmp_path, "[robot.fmu]\ntool_length = 0.5\n")


def test_fmu_variables_without_an_owner_stay_in_the_table(tmp_path):
    s, _ = load(tmp_path, '[robot.fmu]\n"D[1]" = 3.0\nservo_on = true\n'
                          '[disturbance]\nkind = "organ"\n[disturbance.fmu]\nk_tissue = 100.0\n"b_resp[1]" = 0.01\n')
    assert s.robot_fmu == {"D[1]": 3.0, "servo_on": True} and s.disturbance.fmu["k_tissue"] == 100.0
    # paper_amplitude is owned only under the paper disturbance; the organ mode leaves it to the table
    assert schema.fmu_owner("disturbance.fmu", "paper_amplitude[2]", "organ") is None
    assert schema.fmu_owner("disturbance.fmu", "paper_amplitude[2]", "paper").field == "disturbance.amplitude"


def test_an_organ_table_without_the_organ_fmu_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match=r"'disturbance.fmu' sets period_resp but disturbance.kind = 'none' "
                                            r"has no OrganMotion FMU"):
        load(tmp_path, "[disturbance.fmu]\nperiod_resp = 3.0\n")


def test_a_wall_table_without_the_wall_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match=r"'patient.fmu' sets c_seal but patient.wall = false has no "
                                            r"AbdominalWall FMU"):
        load(tmp_path, "[patient]\nwall = false\n[patient.fmu]\nc_seal = 3.0\n")


def test_patient_defaults_are_the_fmus_and_reach_them(tmp_path):
    """[patient] defaults: the AbdominalWall / OrganMotion variable tables' starts (one home, the cited values
    of docs/realistic-plant.md sec. 9-10); set fields reach the wall's start values."""
    wall, organ = _plant_rows("AbdominalWall"), _plant_rows("OrganMotion")
    s, _ = load(tmp_path, "")
    p = s.patient
    assert p.wall is True and p.fmu == {}
    assert (p.wall_stiffness, p.wall_damping, p.seal_friction) == (1000.0, 10.0, 1.0)
    assert (p.wall_stiffness, p.wall_damping, p.seal_friction) == tuple(
        wall[n]["start"] for n in ("k_wall", "c_wall", "f_seal"))
    assert p.tissue_friction == organ["mu_tissue"]["start"] == 0.05
    s, _ = load(tmp_path, "[patient]\nwall_stiffness = 700.0\nseal_friction = 0.25\n[patient.fmu]\nc_seal = 2.0\n")
    start = scenario.wall_parameters(s)
    assert start["k_wall"] == 700.0 and start["f_seal"] == 0.25 and start["c_seal"] == 2.0 and start["wall_on"]
    assert [start[f"trocar_point[{i}]"] for i in (1, 2, 3)] == [0.5, 0.0, 0.2] and start["tool_length"] == 0.35


@pytest.mark.parametrize("text, words", [
    ("wall = 1", r"'patient.wall': expected true or false, got 1"),
    ("wall_stiffness = -5.0", r"'patient.wall_stiffness' must be >= 0, got -5.0"),
    ("wall_damping = \"high\"", r"'patient.wall_damping': expected a number"),
    ("seal_friction = nan", r"'patient.seal_friction': must be finite"),
    ("tissue_friction = -0.1", r"'patient.tissue_friction' must be >= 0"),
    ("wall_force = 3.0", r"unknown field 'patient.wall_force'"),
], ids=["wall-not-bool", "negative-stiffness", "damping-not-number", "friction-nan", "negative-mu", "unknown"])
def test_bad_patient_fields_are_refused_naming_the_field(tmp_path, text, words):
    with pytest.raises(ScenarioError, match=words) as err:
        load(tmp_path, f"[patient]\n{text}\n")
    assert "s.toml" in str(err.value)


def test_servo_and_friction_fields_reach_the_fmu_and_the_feedforward(tmp_path):
    s, _ = load(tmp_path, "[robot]\nfriction_scale = 0.5\nservo_k = [900, 900, 400, 400, 30, 30, 30]\n")
    start = scenario.lwr_parameters(s)
    assert start["friction_scale"] == 0.5 and start["K[1]"] == 900 and start["K[7]"] == 30
    with pytest.raises(ScenarioError, match=r"'robot.servo_k\[2\]' must be > 0"):
        load(tmp_path, "[robot]\nservo_k = [900, 900, 0, 400, 30, 30, 30]\n")


# -- [plant]: the arm plant's profile and its realistic-arm settings ---------------------------------

def test_plant_defaults_are_the_realistic_arm(tmp_path):
    s, _ = load(tmp_path)
    p = s.plant
    assert (p.profile, p.seed, p.noise, p.mass_scale, p.mismatch_seed, p.saturate) == ("lwr4plus", 1, True, 0.0, 1,
                                                                                        False)
    assert p.command_latency == lwr4plus.ELASTIC.command_latency == 1  # docs/realistic-plant.md sec. 6
    assert p.measurement_latency == lwr4plus.ELASTIC.measurement_latency == 1
    assert p.arm_fmu == "LWR4plusElastic" and scenario.replace(s, **{"plant.profile": "ideal"}).plant.arm_fmu == \
        "LWR4plus"


@pytest.mark.parametrize("name", sorted(scenario.packaged()), ids=str)
def test_every_packaged_scenario_runs_the_realistic_arm(name):
    assert scenario.load(name).plant.profile == "lwr4plus"


@pytest.mark.parametrize("extra, field, what", [
    ('profile = "kuka"', "plant.profile", "'kuka' is not one of lwr4plus, ideal"),
    ("command_latency = -1", "plant.command_latency", ">= 0, got -1"),
    ("measurement_latency = 1.5", "plant.measurement_latency", "expected an integer, got 1.5"),
    ("seed = -3", "plant.seed", ">= 0, got -3"),
    ("noise = 1", "plant.noise", "expected true or false, got 1"),
    ("mass_scale = -0.1", "plant.mass_scale", ">= 0, got -0.1"),
    ("mass_scale = nan", "plant.mass_scale", "must be finite"),
    ("mismatch_seed = \"a\"", "plant.mismatch_seed", "expected an integer"),
    ("saturate = \"no\"", "plant.saturate", "expected true or false"),
    ("latency = 1", "plant.latency", "unknown field"),
    ("mass_scale = 1.5", "plant.mass_scale", "must be <= 1"),
], ids=["profile", "command_latency", "measurement_latency", "seed", "noise", "mass_scale", "nan", "mismatch_seed",
        "saturate", "unknown", "mass_scale-over-1"])
def test_bad_plant_fields_are_refused_naming_file_field_and_value(tmp_path, extra, field, what):
    path = tmp_path / "bad.toml"
    path.write_text(BASE + f"[plant]\n{extra}\n")
    with pytest.raises(ScenarioError) as err:
        scenario.load(path)
    assert f"'{field}'" in str(err.value) and what in str(err.value) and str(path) in str(err.value)


def test_realistic_arm_fields_are_refused_with_the_ideal_profile(tmp_path):
    with pytest.raises(ScenarioError, match=r"s.toml: field\(s\) plant.mass_scale = 0.1, plant.noise = false "
                                            r"describe the realistic arm, but plant.profile = 'ideal'"):
        load(tmp_path, '[plant]\nprofile = "ideal"\nnoise = false\nmass_scale = 0.1\n')
    s, _ = load(tmp_path, '[plant]\nprofile = "ideal"\n')
    assert s.plant.profile == "ideal"


def test_plant_fields_own_their_fmu_variables(tmp_path):
    """The FMU variables a [plant] field sets may not be set again in [robot.fmu] (one quantity, one place)."""
    owned = {o.variable: o for o in schema.FMU_OWNERS if o.table == "robot.fmu"}
    for var, field in [("seed", "plant.seed"), ("noise_on", "plant.noise"), ("command_latency", "plant.command_latency"),
                       ("measurement_latency", "plant.measurement_latency"), ("saturate", "plant.saturate")]:
        assert owned[var].field == field
    for var in ("link_mass", "link_com", "link_inertia", "friction_coulomb", "friction_viscous"):
        assert "plant.mass_scale" in owned[var].owner and "plant.mismatch_seed" in owned[var].owner
    with pytest.raises(ScenarioError, match=r"'robot.fmu.noise_on' = false duplicates plant.noise \(= true\)"):
        load(tmp_path, "[robot.fmu]\nnoise_on = false\n")


def test_the_ideal_arm_gets_only_the_robot_fields(tmp_path):
    s, _ = load(tmp_path, '[plant]\nprofile = "ideal"\n[robot]\nfriction_scale = 0.5\n')
    assert scenario.arm_parameters(s) == scenario.lwr_parameters(s) == {"tool_length": 0.35, "friction_scale": 0.5}


def test_commanded_stiffness_is_checked_against_the_kuka_range_with_the_realistic_arm(tmp_path):
    lo, hi = lwr4plus.ELASTIC.stiffness_range
    with pytest.raises(ScenarioError, match=r"s.toml: field 'robot.servo_k\[3\]' = 6000 N.m/rad \(joint 4\) is "
                                            r"outside the commanded stiffness .* \[0.01, 5000\]"):
        load(tmp_path, "[robot]\nservo_k = [900, 900, 400, 6000, 30, 30, 30]\n")
    # the ideal arm's servo is not the KUKA interface: its range does not apply
    s, _ = load(tmp_path, '[plant]\nprofile = "ideal"\n[robot]\nservo_k = [9000, 900, 400, 400, 30, 30, 30]\n')
    assert s.servo_k[0] == 9000 and (lo, hi) == (0.01, 5000)
