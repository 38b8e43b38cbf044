"""The scenario schema: every field of a scenario file with its type, default, bounds, unit and meaning.

One definition serves every reader of a scenario:

- the loader (:mod:`rcm_cosim.scenario.loader`) validates a file with :func:`validate` when it is read
  (an unknown field, a wrong type or an out-of-range value raises :class:`ScenarioError` naming the file
  and the dotted field) and fills in every default, so that code indexes the loaded sections directly
  (``scenario.controller.mpc["p"]``) and never supplies a fallback of its own;
- the controller FMU (:mod:`rcm_cosim.exchange.controller_fmu`) takes its parameters, their types,
  units, bounds and descriptions from the fields marked ``fmu`` (:func:`fmu_fields`).

The defaults of the controller laws' settings are the defaults of the laws' own parameter classes
(:class:`~rcm_cosim.laws.mpc.MPCParams`, :class:`~rcm_cosim.laws.fuzzy.FuzzyParams`,
:class:`~rcm_cosim.laws.decoupled.DecoupledGains`, :class:`~rcm_cosim.model.ik.IKParams`,
:class:`~rcm_cosim.model.trajectory.Trajectory`), and those of the ``[patient]`` fields are the start
values of the plant FMUs' variable tables (``AbdominalWall``, ``OrganMotion``), read here, so that each
number has one home.

Field kinds: ``real`` (a finite number unless ``finite=False``, which admits ``inf``), ``int``,
``bool``, ``str``, ``vector`` (``size`` numbers), ``per_axis`` (one number for every axis or ``size``
numbers; read as ``size`` numbers) and ``table`` (a free-form table of FMU start values by variable
name, checked against the FMU's model description when the system is built). A field without a
default and not required reads as None (for example ``controller.mpc.v_max``: no bound).
"""

from __future__ import annotations

import functools
import math
from dataclasses import MISSING, dataclass, fields
from typing import Any, Iterator

from rcm_cosim.blocks.mpc_fuzzy import COMMANDS, RANGE_MARGIN
from rcm_cosim.errors import RcmCosimError
from rcm_cosim.laws.decoupled import DecoupledGains
from rcm_cosim.laws.fuzzy import FuzzyParams
from rcm_cosim.laws.mpc import MPCParams
from rcm_cosim.model.ik import IKParams
from rcm_cosim.model.lwr4plus import ELASTIC
from rcm_cosim.model.trajectory import KINDS as TRAJECTORY_KINDS
from rcm_cosim.model.trajectory import Trajectory
from rcm_cosim.plants.build import load_spec

CONTROLLERS = ("decoupled", "mpc", "mpc-fuzzy")
#: ``plant.profile``: the arm FMU of each (rcm_cosim.app.closedloop builds the system with it).
PROFILES = ("lwr4plus", "ideal")
ARM_FMUS = {"ideal": "LWR4plus", "lwr4plus": "LWR4plusElastic"}
DISTURBANCES = ("none", "paper", "organ")
MPC_KINDS = ("mpc", "mpc-fuzzy")


class ScenarioError(RcmCosimError, ValueError):
    """A scenario file is malformed or describes something that cannot run."""


@dataclass(frozen=True)
class Field:
    """One field of a scenario file.

    Attributes
    ----------
    name : str
        Key in its section.
    kind : {"real", "int", "bool", "str", "vector", "per_axis", "table"}
    default : object
        Value when the field is absent; None: none (the field reads as None unless required).
    doc : str
        Meaning (also the controller FMU parameter's description).
    unit : str, tuple of str or None
        Unit of the value (per element for vectors), as the FMU declares it.
    size : int
        Number of elements of a ``vector`` or ``per_axis`` field.
    gt, ge : float, tuple of float or None
        Bounds: value > gt, value >= ge (per element if a tuple).
    choices : tuple of str
        Allowed values of a ``str`` field.
    finite : bool
        False: a ``real`` field may be ``inf``.
    required : bool or tuple of str
        True: always required; a tuple: required when ``controller.kind`` is one of them.
    fmu : bool
        A parameter of the controller FMU.
    fmu_none : float or None
        The FMU parameter value that stands for None (an FMU parameter always has a value).
    """

    name: str
    kind: str
    default: Any = None
    doc: str = ""
    unit: str | tuple | None = None
    size: int = 1
    gt: float | tuple | None = None
    ge: float | tuple | None = None
    choices: tuple = ()
    finite: bool = True
    required: bool | tuple = False
    fmu: bool = False
    fmu_none: float | None = None


@dataclass(frozen=True)
class Section:
    """A table of a scenario file.

    Attributes
    ----------
    name : str
        Key in the parent table ("" for the file itself).
    items : tuple of Field or Section
    kinds : tuple of str
        Controller kinds whose FMU has this section's ``fmu`` fields as parameters.
    fmu_prefix : str
        Prefix of those parameters' names (``mpc`` -> ``mpc.q[1]``).
    """

    name: str
    items: tuple
    kinds: tuple = CONTROLLERS
    fmu_prefix: str = ""


def _default(cls, name: str):
    """The default of a parameter class's field (the one home of that number)."""
    for f in fields(cls):
        if f.name == name:
            if f.default is MISSING:
                raise LookupError(f"{cls.__name__}.{name} has no default")
            return f.default
    raise LookupError(f"{cls.__name__} has no field {name!r}")


@functools.lru_cache(maxsize=None)
def _fmu_starts(model: str) -> dict:
    """Start values of a plant FMU's variables by name (its variables.json)."""
    return {v.name: v.start for v in load_spec(model).variables}


def _fmu_default(model: str, variable: str):
    """The start value of a plant FMU variable (the one home of that number)."""
    return _fmu_starts(model)[variable]


_PLANE_UNITS = ("m/s", "m/s", "rad/s")

_MPC = Section("mpc", (
    Field("p", "int", _default(MPCParams, "p"), "Prediction horizon (samples)", ge=1, fmu=True),
    Field("M", "int", _default(MPCParams, "M"), "Control horizon (moves)", ge=1, fmu=True),
    Field("q", "vector", size=3, doc="MPC output weight (x, y|z, theta)", gt=0, required=True, fmu=True),
    Field("r", "vector", size=3, doc="MPC input weight (v, v, w)", gt=0, required=True, fmu=True),
    Field("v_max", "real", _default(MPCParams, "v_max"), "Bound on the virtual linear velocities", "m/s", gt=0,
          fmu=True, fmu_none=0.0),
    Field("w_max", "real", _default(MPCParams, "w_max"), "Bound on the virtual angular rate", "rad/s", gt=0,
          fmu=True, fmu_none=0.0),
    Field("feedforward", "bool", True, "Path rates as the MPC input reference", fmu=True),
    Field("command", "str", COMMANDS[0], "How the virtual tool's states make the commanded pose "
          "(rcm_cosim.blocks.mpc_fuzzy)", choices=COMMANDS),
), kinds=MPC_KINDS, fmu_prefix="mpc")

_FUZZY = Section("fuzzy", (
    Field("n_sets", "int", _default(FuzzyParams, "n_sets"), "Gaussian sets per fuzzy input", ge=2, fmu=True),
    Field("gamma", "per_axis", size=3, doc="Adaptation gain per axis", gt=0, required=("mpc-fuzzy",), fmu=True),
    Field("M_theta", "per_axis", size=3, doc="Projection bound per axis", unit=_PLANE_UNITS, gt=0,
          required=("mpc-fuzzy",), fmu=True),
    Field("P", "vector", _default(FuzzyParams, "P"), "Error / error-rate weight", ("1", "s"), size=2,
          gt=(0.0, None), ge=(None, 0.0), fmu=True),
    Field("overlap", "real", _default(FuzzyParams, "overlap"), "Gaussian width / centre spacing", "1", gt=0,
          fmu=True),
    Field("gain_cap", "real", _default(FuzzyParams, "gain_cap"), "Cap on the per-step adaptation loop gain",
          "1", gt=0, finite=False, fmu=True),
    Field("range_margin", "real", RANGE_MARGIN, "Widening of the membership ranges beyond the path", "1",
          ge=0, fmu=True),
), kinds=("mpc-fuzzy",), fmu_prefix="fuzzy")

_DECOUPLED = Section("decoupled", (
    Field("k_tip", "real", _default(DecoupledGains, "k_tip"), "Tip position gain", "1/s", ge=0, fmu=True),
    Field("k_rcm", "real", _default(DecoupledGains, "k_rcm"), "RCM gain", "1/s", ge=0, fmu=True),
    Field("k_null", "real", _default(DecoupledGains, "k_null"), "Joint-limit avoidance gain", "1/s", ge=0,
          fmu=True),
    Field("damping", "real", _default(DecoupledGains, "damping"), "Largest pseudo-inverse damping", "m", ge=0,
          fmu=True),
    Field("sigma_min", "real", _default(DecoupledGains, "sigma_min"), "Singular value below which damping "
          "starts", "m", ge=0, fmu=True),
    Field("limit_speed", "bool", _default(DecoupledGains, "limit_speed"), "Scale qd to the joint speed limits",
          fmu=True),
), kinds=("decoupled",), fmu_prefix="decoupled")


def _ik(name, kind, doc, unit=None, **bounds):
    return Field(name, kind, _default(IKParams, name), doc, unit, **bounds)


_IK = Section("ik", (
    _ik("damping", "real", "Largest damping of the damped least squares", "m", ge=0),
    _ik("sigma_min", "real", "Singular value below which damping starts", "m", ge=0),
    _ik("k_null", "real", "Null-space joint-limit avoidance gain", "1/s", ge=0),
    _ik("axis_scale", "real", "Weight of the axis rows (absent: the tool length)", "m", gt=0),
    _ik("grad_cap", "real", "Cap on the limit-avoidance gradient", "1", ge=1),
    _ik("tol_p", "real", "Flange position tolerance of the start solve", "m", ge=0),
    _ik("tol_a", "real", "Axis angle tolerance of the start solve", "rad", ge=0),
    _ik("max_iter", "int", "Iterations per start of the start solve", ge=1),
    _ik("max_step", "real", "Largest joint step per iteration of the start solve", "rad", ge=0),
    _ik("k_posture", "real", "Null-space step gain of the start solve", ge=0),
    _ik("restarts", "int", "Extra starts before a target is declared unreachable", ge=0),
))


def _traj(name, kind, doc, unit, **kw):
    return Field(name, kind, _default(Trajectory, name), doc, unit, **kw)


SCHEMA = Section("", (
    Field("name", "str", doc="Scenario name (absent in a file: the file's stem, also under 'extends')",
          required=True),
    Field("description", "str", "", "One line on what it shows"),
    Field("extends", "str", doc="The scenario this file starts from (packaged name or path)"),
    Section("run", (
        Field("stop_time", "real", doc="End of the run", unit="s", gt=0, required=True),
        Field("step", "real", 0.001, "Communication step h", "s", gt=0),
    )),
    Section("trajectory", (
        _traj("kind", "str", "Path shape", None, choices=TRAJECTORY_KINDS),
        Field("origin", "vector", size=3, doc="Start point of the tip", unit="m", required=True),
        _traj("length", "real", "Advance along x over the path", "m", ge=0),
        _traj("amplitude", "real", "Half-width of the swing", "m", ge=0),
        _traj("cycles", "real", "Number of full swings", "1", gt=0),
        _traj("duration", "real", "Time to run the path", "s", gt=0),
        _traj("hold", "real", "Time at the start point before moving", "s", ge=0),
    )),
    Section("rcm", (Field("point", "vector", size=3, doc="Trocar (RCM point) at rest, base frame", unit="m",
                          required=True),)),
    Section("tool", (Field("length", "real", doc="Flange to tip", unit="m", gt=0, required=True),)),
    Section("robot", (
        Field("q_seed", "vector", size=7, doc="Start guess for the start configuration", unit="rad"),
        Field("servo_k", "vector", size=7, doc="Joint servo stiffness per joint (absent: the arm FMU's default, "
              "the LWR4+ parameter table's for the ideal profile, the commanded stiffness of the joint impedance "
              "mode for lwr4plus); the FMU's K and the servo feedforward's model", unit="N.m/rad", gt=0),
        Field("friction_scale", "real", 1.0, "Multiplier of the joint viscous friction (0: none); the FMU's "
              "friction_scale and the servo feedforward's model", "1", ge=0),
        Field("fmu", "table", doc="Arm FMU start values by variable name, for the FMU of plant.profile (LWR4plus "
              "or LWR4plusElastic; e.g. the commanded damping_ratio of LWR4plusElastic), not those a field owns "
              "(FMU_OWNERS)"),
    )),
    Section("plant", (
        Field("profile", "str", "lwr4plus", "Arm plant: 'lwr4plus' (the realistic arm, FMU LWR4plusElastic: elastic "
              "joints, KUKA-style joint impedance controller, Coulomb and viscous friction, sensor noise and "
              "quantisation, FRI latency, velocity safety stop, the plant's own link set) or 'ideal' (the rigid "
              "twin of the controller's model, FMU LWR4plus, kept for comparison and regression)", choices=PROFILES),
        Field("seed", "int", 1, "Seed of the sensor noise generator (FMU seed; same seed, same run)", ge=0),
        Field("noise", "bool", True, "Sensor noise and quantisation of the measured joint positions and torques "
              "(FMU noise_on)"),
        Field("command_latency", "int", ELASTIC.command_latency, "FRI samples from the command to the joint "
              "controller (FMU command_latency; docs/realistic-plant.md sec. 6: an assumption, 1-3 ms)", ge=0),
        Field("measurement_latency", "int", ELASTIC.measurement_latency, "FRI samples from the joint sensors "
              "to the controller (FMU measurement_latency; an assumption, 0-2 ms)", ge=0),
        Field("mass_scale", "real", 0.0, "Relative standard deviation (at most 1) of the seeded perturbation of "
              "the plant's link masses (with their first moments and inertias) and friction (0: the plant's "
              "set as published); the controller's models keep the nominal table", "1", ge=0),
        Field("mismatch_seed", "int", 1, "Seed of that perturbation", ge=0),
        Field("saturate", "bool", False, "Over-speed clips the command's rate to the joint's limit instead of "
              "the safety stop that ends the run (for studies; the real arm stops)"),
    )),
    Section("controller", (
        Field("kind", "str", "mpc-fuzzy", "Controller", choices=CONTROLLERS),
        Field("dt", "real", 0.001, "Sample time T", "s", gt=0, fmu=True),
        Field("delay", "bool", False, "One-sample computation delay: the result of the sample at t is applied "
              "from t + dt (else from the end of the step)", fmu=True),
        Field("servo_feedforward", "bool", False, "The path's joint torque through the position reference "
              "(rcm_cosim.laws.feedforward)"),
        _MPC, _FUZZY, _DECOUPLED, _IK,
    )),
    Section("patient", (
        Field("wall", "bool", True, "The abdominal wall at the trocar (AbdominalWall FMU, component 'wall'): "
              "pushes the tool back when the tool line leaves the trocar point, the seal rubs along the tool"),
        Field("wall_stiffness", "real", _fmu_default("AbdominalWall", "k_wall"), "Lateral stiffness of the "
              "wall at the trocar (AbdominalWall k_wall; assumption from Song06's moduli, range 200-3000 N/m)",
              "N/m", ge=0),
        Field("wall_damping", "real", _fmu_default("AbdominalWall", "c_wall"), "Lateral damping of the wall "
              "(AbdominalWall c_wall; assumption, range 2-50 N s/m)", "N.s/m", ge=0),
        Field("seal_friction", "real", _fmu_default("AbdominalWall", "f_seal"), "Coulomb friction of the "
              "trocar seal along the tool (AbdominalWall f_seal; Dob07 measured 0.25-3 N)", "N", ge=0),
        Field("tissue_friction", "real", _fmu_default("OrganMotion", "mu_tissue"), "Friction coefficient of the "
              "tip sliding on the tissue (OrganMotion mu_tissue; assumption, range 0.01-0.3)", "1", ge=0),
        Field("fmu", "table", doc="AbdominalWall FMU start values by variable name (not those a field owns: "
              "FMU_OWNERS)"),
    )),
    Section("disturbance", (
        Field("kind", "str", "none", "Disturbance", choices=DISTURBANCES),
        Field("amplitude", "vector", (0.0, 0.0, 0.0), "Paper disturbance amplitude per axis", "m", size=3),
        Field("frequency", "real", 0.25, "Paper disturbance frequency", "Hz", ge=0),
        Field("fmu", "table", doc="OrganMotion FMU start values by variable name (not those a field above "
              "owns: FMU_OWNERS)"),
    )),
))


def walk(section: Section = SCHEMA, prefix: str = "") -> Iterator[tuple[str, Field, Section]]:
    """Every field as (dotted name, field, its section), in file order."""
    for item in section.items:
        if isinstance(item, Section):
            yield from walk(item, f"{prefix}{item.name}.")
        else:
            yield f"{prefix}{item.name}", item, section


def lookup(dotted: str) -> Field:
    """The field of a dotted name (``controller.mpc.q``)."""
    for name, f, _ in walk():
        if name == dotted:
            return f
    raise KeyError(f"no scenario field {dotted!r}")


@dataclass(frozen=True)
class FmuParameter:
    """A scenario field as controller FMU parameter(s): ``name`` (``mpc.q``; elements ``mpc.q[1]``...)."""

    name: str
    field: str  # dotted scenario field
    spec: Field


def fmu_fields(kind: str) -> list[FmuParameter]:
    """The scenario fields that are parameters of the controller FMU of ``kind``, in file order."""
    out = []
    for dotted, f, sec in walk():
        if f.fmu and kind in sec.kinds:
            out.append(FmuParameter(f"{sec.fmu_prefix}.{f.name}" if sec.fmu_prefix else f.name, dotted, f))
    return out


# -- FMU start values the scenario owns -----------------------------------------------------------


@dataclass(frozen=True)
class FmuOwner:
    """A plant FMU variable whose start value the scenario sets from its own fields (or the system's
    connections), so that its free-form FMU table (``robot.fmu``, ``disturbance.fmu``) may not set it.

    Attributes
    ----------
    table : str
        The free-form table of that FMU (dotted scenario field: ``robot.fmu`` LWR4plus, ``disturbance.fmu``
        OrganMotion, ``patient.fmu`` AbdominalWall).
    variable : str
        FMU variable name; an array's name stands for every element (``q0``: ``q0[1]``...).
    owner : str
        What sets it, as the user reads it: the dotted scenario field(s), or the start configuration, or
        the connection that drives an input.
    field : str or None
        The one scenario field that sets it, whose value an error message shows (None: derived).
    kinds : tuple of str
        ``disturbance.kind`` values under which the scenario sets it (other kinds leave it to the table).
    """

    table: str
    variable: str
    owner: str
    field: str | None = None
    kinds: tuple = DISTURBANCES


_ORGAN_FMU = ("paper", "organ")  # the disturbance kinds with an OrganMotion FMU
#: The LWR4plusElastic variables that hold the plant's link set (rcm_cosim.model.lwr4plus.fmu_link_parameters).
PLANT_SET_VARIABLES = ("link_mass", "link_com", "link_inertia", "friction_coulomb", "friction_viscous")
_PLANT_SET = ("the plant's link set: the published LWR4+ set perturbed by plant.mass_scale and plant.mismatch_seed "
              "(rcm_cosim.model.lwr4plus.perturbed)")
_START = "the start configuration (solved from trajectory.origin, rcm.point and robot.q_seed)"
_TOOL = "the tool ({}; the start configuration's at t = 0)"
_TROCAR = "the trocar's breathing motion ({} with the OrganMotion FMU; 0 with disturbance.kind = 'none')"

#: Every plant FMU variable a scenario sets from its own fields or from a connection. One quantity has
#: one place: these are set by their owner only (rcm_cosim.app.closedloop builds the start values from
#: this table's owners; tests/test_closedloop.py checks that the two agree).
FMU_OWNERS = (
    FmuOwner("robot.fmu", "tool_length", "tool.length", "tool.length"),
    FmuOwner("robot.fmu", "K", "robot.servo_k (absent: the LWR4+ parameter table's)", "robot.servo_k"),
    FmuOwner("robot.fmu", "friction_scale", "robot.friction_scale", "robot.friction_scale"),
    FmuOwner("robot.fmu", "q0", _START),
    FmuOwner("robot.fmu", "q_ref", f"{_START} at the start, then the controller (ctrl.q_ref)"),
    FmuOwner("robot.fmu", "qd_ref", "the controller (ctrl.qd_ref)"),
    FmuOwner("robot.fmu", "f_tip", "the tissue contact force (organ.f_contact, disturbance.kind = 'organ')",
             kinds=("organ",)),
    FmuOwner("robot.fmu", "seed", "plant.seed", "plant.seed"),
    FmuOwner("robot.fmu", "noise_on", "plant.noise", "plant.noise"),
    FmuOwner("robot.fmu", "command_latency", "plant.command_latency", "plant.command_latency"),
    FmuOwner("robot.fmu", "measurement_latency", "plant.measurement_latency", "plant.measurement_latency"),
    FmuOwner("robot.fmu", "saturate", "plant.saturate", "plant.saturate"),
    *(FmuOwner("robot.fmu", v, _PLANT_SET) for v in PLANT_SET_VARIABLES),
    FmuOwner("disturbance.fmu", "mode", "disturbance.kind", "disturbance.kind", kinds=_ORGAN_FMU),
    FmuOwner("disturbance.fmu", "paper_amplitude", "disturbance.amplitude", "disturbance.amplitude",
             kinds=("paper",)),
    FmuOwner("disturbance.fmu", "paper_frequency", "disturbance.frequency", "disturbance.frequency",
             kinds=("paper",)),
    FmuOwner("disturbance.fmu", "k_tissue", "disturbance.kind ('paper': no tissue contact)", kinds=("paper",)),
    FmuOwner("disturbance.fmu", "c_tissue", "disturbance.kind ('paper': no tissue contact)", kinds=("paper",)),
    FmuOwner("disturbance.fmu", "surface_point", "trajectory.origin (the tissue surface passes through the "
             "path's start point)", "trajectory.origin", kinds=("organ",)),
    FmuOwner("disturbance.fmu", "surface_normal", "the trajectory (the path lies in the horizontal plane "
             "through trajectory.origin: the tissue normal is +z)", kinds=("organ",)),
    FmuOwner("disturbance.fmu", "p_tip", "the tool tip (trajectory.origin at the start, then lwr.p_tip)",
             kinds=_ORGAN_FMU),
    FmuOwner("disturbance.fmu", "v_tip", "the tool tip's velocity (lwr.v_tip)", kinds=_ORGAN_FMU),
    FmuOwner("disturbance.fmu", "mu_tissue", "patient.tissue_friction", "patient.tissue_friction", kinds=_ORGAN_FMU),
    FmuOwner("robot.fmu", "f_wall", "the abdominal wall (wall.f_wall with patient.wall, else 0)"),
    FmuOwner("robot.fmu", "s_wall", "the abdominal wall (wall.s_wall with patient.wall, else 0)"),
    FmuOwner("patient.fmu", "trocar_point", "rcm.point", "rcm.point"),
    FmuOwner("patient.fmu", "tool_length", "tool.length", "tool.length"),
    FmuOwner("patient.fmu", "k_wall", "patient.wall_stiffness", "patient.wall_stiffness"),
    FmuOwner("patient.fmu", "c_wall", "patient.wall_damping", "patient.wall_damping"),
    FmuOwner("patient.fmu", "f_seal", "patient.seal_friction", "patient.seal_friction"),
    FmuOwner("patient.fmu", "wall_on", "patient.wall", "patient.wall"),
    FmuOwner("patient.fmu", "p_tip", _TOOL.format("lwr.p_tip")),
    FmuOwner("patient.fmu", "u_tool", _TOOL.format("lwr.u_tool")),
    FmuOwner("patient.fmu", "v_tip", _TOOL.format("lwr.v_tip")),
    FmuOwner("patient.fmu", "v_flange", _TOOL.format("lwr.v_flange")),
    FmuOwner("patient.fmu", "d_trocar", _TROCAR.format("organ.d_trocar")),
    FmuOwner("patient.fmu", "v_trocar", _TROCAR.format("organ.v_trocar")),
)


def fmu_owner(table: str, variable: str, disturbance: str) -> FmuOwner | None:
    """The owner of FMU variable ``variable`` (``q0[3]`` or ``q0``) of ``table`` under that disturbance
    kind, or None when only the free-form table sets it."""
    base = variable.split("[", 1)[0].strip()
    for o in FMU_OWNERS:
        if o.table == table and o.variable == base and disturbance in o.kinds:
            return o
    return None


def _check_fmu_tables(source: str, t: dict) -> None:
    """Refuse an FMU start value that a scenario field (or a connection) already sets, naming both."""
    kind = t["disturbance"]["kind"]
    if kind == "none" and t["disturbance"]["fmu"]:
        names = ", ".join(map(str, t["disturbance"]["fmu"]))
        raise ScenarioError(f"{source}: field 'disturbance.fmu' sets {names} but disturbance.kind = 'none' has no "
                            f"OrganMotion FMU (set disturbance.kind or remove the table)")
    if not t["patient"]["wall"] and t["patient"]["fmu"]:
        names = ", ".join(map(str, t["patient"]["fmu"]))
        raise ScenarioError(f"{source}: field 'patient.fmu' sets {names} but patient.wall = false has no "
                            f"AbdominalWall FMU (set patient.wall = true or remove the table)")
    for table in ("robot.fmu", "disturbance.fmu", "patient.fmu"):
        for name, value in _get(t, table).items():
            owner = fmu_owner(table, name, kind)
            if owner is None:
                continue
            shown = "" if owner.field is None else f" (= {_show(_get(t, owner.field), lookup(owner.field).unit)})"
            raise ScenarioError(f"{source}: field '{table}.{name}' = {_show(value)} duplicates {owner.owner}"
                                f"{shown}: one quantity, one place; set it there and remove '{name}' from "
                                f"[{table}]")


def _show(value, unit=None) -> str:
    """A value as a person reads it: numbers with 4 significant digits, lists of them, with a unit."""
    if isinstance(value, bool) or value is None:
        text = str(value).lower() if isinstance(value, bool) else "absent"
    elif isinstance(value, (int, float)):
        text = f"{value:.4g}"
    elif isinstance(value, (list, tuple)):
        text = "[" + ", ".join(_show(v) for v in value) + "]"
    else:
        text = repr(value)
    return f"{text} {unit}" if isinstance(unit, str) and unit != "1" and value is not None else text


# -- validation ---------------------------------------------------------------------------------


def validate(table: dict, source: str) -> dict:
    """Check a scenario table (after ``extends``) against :data:`SCHEMA`; every default filled in.

    Raises
    ------
    ScenarioError
        Naming ``source`` and the dotted field: an unknown field, a wrong type, a value out of its
        bounds or choices, a missing required field, ``controller.dt`` not a multiple of ``run.step``, or
        a free-form FMU table setting a variable that a field owns (:data:`FMU_OWNERS`).
    """
    out = _section(source, SCHEMA, table, "")
    _check_plant(source, table, out)
    _check_required_by_kind(source, out)
    _check_across_fields(source, out)
    _check_fmu_tables(source, out)
    return out


def _section(source: str, section: Section, table: dict, prefix: str) -> dict:
    names = {item.name for item in section.items}
    for key in table:
        if key not in names:
            raise ScenarioError(f"{source}: unknown field '{prefix}{key}' (known in this section: "
                                f"{', '.join(sorted(names))})")
    out = {}
    for item in section.items:
        where = f"{source}: field '{prefix}{item.name}'"
        if isinstance(item, Section) or item.kind == "table":
            value = table.get(item.name, {})
            if not isinstance(value, dict):
                raise ScenarioError(f"{where}: expected a table, got {value!r}")
            out[item.name] = (_section(source, item, value, f"{prefix}{item.name}.") if isinstance(item, Section)
                              else dict(value))
        elif item.name in table:
            out[item.name] = _value(source, f"{prefix}{item.name}", item, table[item.name])
        elif item.required is True:
            raise ScenarioError(f"{source}: missing required field '{prefix}{item.name}'")
        else:
            out[item.name] = item.default
    return out


def _number(where: str, value, finite: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: expected a number, got {value!r}")
    if math.isnan(value) or (finite and not math.isfinite(value)):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _value(source: str, dotted: str, f: Field, value):
    """The checked value of field ``f`` (vectors as tuples); errors name ``source`` and ``dotted``."""
    where = f"{source}: field '{dotted}'"
    if f.kind == "bool":
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: expected true or false, got {value!r}")
        return value
    if f.kind == "str":
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: expected a string, got {value!r}")
        if f.choices and value not in f.choices:
            raise ScenarioError(f"{where}: {value!r} is not one of {', '.join(f.choices)}")
        return value
    if f.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where}: expected an integer, got {value!r}")
        _bounds(where, f, value, 0)
        return value
    if f.kind == "real":
        value = _number(where, value, f.finite)
        _bounds(where, f, value, 0)
        return value
    if f.kind == "per_axis" and not isinstance(value, list):
        value = [_number(where, value)] * f.size
    if not isinstance(value, list) or len(value) != f.size:
        what = f"a number or a list of {f.size} numbers" if f.kind == "per_axis" else f"a list of {f.size} numbers"
        raise ScenarioError(f"{where}: expected {what}, got {value!r}")
    vals = tuple(_number(f"{source}: field '{dotted}[{i}]'", v) for i, v in enumerate(value))
    for i, v in enumerate(vals):
        _bounds(f"{source}: field '{dotted}[{i}]'", f, v, i)
    return vals


def _bounds(where: str, f: Field, value, i: int) -> None:
    gt = f.gt[i] if isinstance(f.gt, tuple) else f.gt
    ge = f.ge[i] if isinstance(f.ge, tuple) else f.ge
    if gt is not None and not value > gt:
        raise ScenarioError(f"{where} must be > {gt:g}, got {value}")
    if ge is not None and not value >= ge:
        raise ScenarioError(f"{where} must be >= {ge:g}, got {value}")


def _check_plant(source: str, raw: dict, t: dict) -> None:
    """The ideal arm has no sensors, FRI link, link set of its own nor safety stop: a ``[plant]`` field
    that describes them is refused with ``profile = 'ideal'`` rather than ignored."""
    if t["plant"]["profile"] != "ideal":
        _check_realistic(source, t)
        return
    given = sorted(k for k in raw.get("plant", {}) if k != "profile")
    if given:
        names = ", ".join(f"plant.{k} = {_show(raw['plant'][k])}" for k in given)
        raise ScenarioError(f"{source}: field(s) {names} describe the realistic arm, but plant.profile = 'ideal' "
                            f"(the rigid twin of the controller's model) has none of them: remove them or set "
                            f"plant.profile = 'lwr4plus'")


def _check_realistic(source: str, t: dict) -> None:
    """What the realistic arm accepts: a perturbation of at most 100 % and a commanded stiffness in the
    range of the KUKA interface (ELASTIC.stiffness_range, docs/realistic-plant.md sec. 5)."""
    scale = t["plant"]["mass_scale"]
    if scale > 1.0:
        raise ScenarioError(f"{source}: field 'plant.mass_scale' must be <= 1 (a relative standard deviation), "
                            f"got {scale}")
    lo, hi = ELASTIC.stiffness_range
    for j, k in enumerate(t["robot"]["servo_k"] or (), start=1):
        if not lo <= k <= hi:
            raise ScenarioError(f"{source}: field 'robot.servo_k[{j - 1}]' = {k:g} N.m/rad (joint {j}) is outside "
                                f"the commanded stiffness the LWR4+ joint impedance mode accepts, [{lo:g}, {hi:g}] "
                                f"N.m/rad (plant.profile = 'lwr4plus')")


def _check_required_by_kind(source: str, t: dict) -> None:
    kind = t["controller"]["kind"]
    for dotted, f, _ in walk():
        if isinstance(f.required, tuple) and kind in f.required and _get(t, dotted) is None:
            raise ScenarioError(f"{source}: missing required field '{dotted}' (controller.kind = {kind!r})")


def _check_across_fields(source: str, t: dict) -> None:
    run, ctl = t["run"], t["controller"]
    ratio = ctl["dt"] / run["step"]
    if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ScenarioError(f"{source}: field 'controller.dt' = {ctl['dt']} s must be an integer multiple of "
                            f"run.step = {run['step']} s")
    mpc = ctl["mpc"]
    if mpc["p"] < mpc["M"]:
        raise ScenarioError(f"{source}: field 'controller.mpc.p' = {mpc['p']} must be >= controller.mpc.M = "
                            f"{mpc['M']} (the prediction horizon covers the control horizon)")


def _get(t: dict, dotted: str):
    node = t
    for key in dotted.split("."):
        node = node[key]
    return node
