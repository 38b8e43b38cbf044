"""Scenario files: load, resolve inheritance, validate, and freeze into a `Scenario`.

A scenario is a TOML file. The packaged ones live in ``rcm_cosim/scenario/packaged/``; any user file works the
same way. A file may start from another with ``extends = "name-or-path"`` and override any field; its ``name``
is its own (absent: the file's stem), never the parent's.
Every field is checked when the file is loaded, against the one schema (`rcm_cosim.scenario.schema`,
which lists every field with its type, default, bounds and unit): an unknown field, a wrong type or an
out-of-range value raises `ScenarioError` naming the file and the dotted field (``controller.mpc.q``).
The loaded `Scenario` carries every default, so its readers index it directly.

One quantity has one place: a free-form FMU table may not set an FMU variable that a field owns
(`rcm_cosim.scenario.schema.FMU_OWNERS`, e.g. ``[robot.fmu] tool_length`` beside ``tool.length``), and
a tool pose along the path that cannot be (tool shorter than the tip-to-RCM distance, flange on the
patient's side of the trocar) is refused when the file is loaded (`check_geometry`).

Sections
--------
``[run]``         stop_time (s), step (communication step h, s)
``[trajectory]``  the tip path (see `rcm_cosim.model.trajectory.Trajectory`)
``[rcm]``         point: the trocar (RCM point) at rest, m, base frame
``[tool]``        length: flange to tip, m
``[robot]``       q_seed (rad): start guess for the start configuration, which is solved so that the
                  tool starts on the path through the RCM point (the paper's set-up); servo_k
                  (N m/rad), friction_scale: the joint servo and friction, which the FMU and the
                  servo feedforward share; ``[robot.fmu]``: parameter values passed to the LWR4plus FMU
                  by variable name
``[plant]``       profile: the arm plant, ``lwr4plus`` (the realistic arm, FMU LWR4plusElastic; the default) or
                  ``ideal`` (the rigid twin of the controller's model, FMU LWR4plus); for lwr4plus: seed and
                  noise (the sensors), command_latency and measurement_latency (FRI samples), mass_scale and
                  mismatch_seed (the seeded perturbation of the plant's link set; the controller's models keep
                  the nominal table), saturate (over-speed clipped instead of the safety stop). With
                  ``ideal`` these fields are refused (that arm has none of them)
``[controller]``  kind (decoupled, mpc, mpc-fuzzy), dt (sample time, s), delay (one-sample computation
                  delay), servo_feedforward (the path's joint torque through the position reference,
                  rcm_cosim.laws.feedforward; both controllers), ``[controller.mpc]`` (with command: paper or
                  pivot, rcm_cosim.blocks.mpc_fuzzy), ``[controller.fuzzy]``,
                  ``[controller.decoupled]``, ``[controller.ik]``
``[patient]``     wall (the AbdominalWall FMU: the abdominal wall pushes back when the tool line leaves the
                  trocar point, the trocar seal rubs along the tool), wall_stiffness (N/m), wall_damping
                  (N s/m), seal_friction (N), tissue_friction (the tip sliding on the tissue, OrganMotion's
                  mu_tissue); ``[patient.fmu]``: AbdominalWall FMU parameter values by variable name
``[disturbance]`` kind: none, paper (the paper's periodic sinusoid entering the virtual tool state,
                  eq. 11) or organ (the OrganMotion FMU moves the tissue and the trocar and pushes on the
                  tip); amplitude (m, per axis), frequency (Hz); ``[disturbance.fmu]``: OrganMotion FMU
                  parameter values by variable name
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path

import numpy as np

from rcm_cosim.model import geometry, lwr4plus
from rcm_cosim.model.trajectory import Trajectory, path
from rcm_cosim.scenario.schema import ARM_FMUS, CONTROLLERS, DISTURBANCES, PROFILES, SCHEMA, ScenarioError, validate

__all__ = ["ARM_FMUS", "CONTROLLERS", "DISTURBANCES", "PROFILES", "SCHEMA", "ControllerConfig", "Disturbance",
           "Patient", "Plant", "Scenario", "ScenarioError", "arm_parameters", "check_geometry", "from_table", "load",
           "lwr_parameters", "packaged", "plant_link_set", "replace", "wall_parameters"]

#: Most path samples of the geometry check (:func:`check_geometry`).
GEOMETRY_SAMPLES = 200_001


@dataclass(frozen=True)
class ControllerConfig:
    """``[controller]``: each sub-table a dict holding every field of its schema section
    (:data:`rcm_cosim.scenario.schema.SCHEMA`), defaults filled in; absent optional fields are None."""

    kind: str
    dt: float  # s
    delay: bool
    servo_feedforward: bool = False  # rcm_cosim.laws.feedforward
    mpc: dict = field(default_factory=dict)
    fuzzy: dict = field(default_factory=dict)
    decoupled: dict = field(default_factory=dict)
    ik: dict = field(default_factory=dict)

    # [controller.mpc] fields that switch the block's behaviour rather than parametrise the MPC law
    MPC_SWITCHES = ("feedforward", "command")

    def mpc_law(self) -> dict:
        """``[controller.mpc]`` without the block switches: the keyword arguments of ``MPCParams`` (but dt)."""
        return {k: v for k, v in self.mpc.items() if k not in self.MPC_SWITCHES}


@dataclass(frozen=True)
class Disturbance:
    """``[disturbance]``, defaults filled in."""

    kind: str
    amplitude: tuple[float, float, float]  # m
    frequency: float  # Hz
    fmu: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Plant:
    """``[plant]``, defaults filled in (rcm_cosim.scenario.schema documents every field)."""

    profile: str  # "lwr4plus" or "ideal"
    seed: int
    noise: bool
    command_latency: int  # FRI samples
    measurement_latency: int
    mass_scale: float
    mismatch_seed: int
    saturate: bool

    @property
    def arm_fmu(self) -> str:
        """Name of the arm FMU of this profile (``LWR4plus`` or ``LWR4plusElastic``)."""
        return ARM_FMUS[self.profile]


@dataclass(frozen=True)
class Patient:
    """``[patient]``, defaults filled in: the abdominal wall at the trocar and the tissue's friction."""

    wall: bool  # the AbdominalWall FMU is in the loop
    wall_stiffness: float  # N/m, lateral
    wall_damping: float  # N s/m, lateral
    seal_friction: float  # N, Coulomb friction of the trocar seal along the tool
    tissue_friction: float  # 1, friction coefficient of the tip on the tissue
    fmu: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Scenario:
    """A fully resolved, validated scenario (all defaults filled in)."""

    name: str
    description: str
    source: str
    stop_time: float
    step: float
    trajectory: Trajectory
    rcm_point: tuple[float, float, float]
    tool_length: float
    q_seed: tuple[float, ...] | None
    servo_k: tuple[float, ...] | None  # N m/rad, None: the LWR4+ parameter table's
    friction_scale: float
    robot_fmu: dict
    plant: Plant
    controller: ControllerConfig
    disturbance: Disturbance
    patient: Patient
    raw: dict  # the table as read (after `extends`), for `replace`
    config: dict  # every field with defaults filled in, for summaries


def packaged() -> dict[str, Path]:
    """Packaged scenario files by name."""
    root = files("rcm_cosim.scenario") / "packaged"
    return {Path(str(p)).stem: Path(str(p)) for p in root.iterdir() if str(p).endswith(".toml")}


def _locate(ref: str, relative_to: Path | None) -> Path:
    path = Path(ref)
    if path.suffix == ".toml":
        if not path.is_absolute() and relative_to is not None and (relative_to / path).exists():
            path = relative_to / path
        if not path.exists():
            raise ScenarioError(f"scenario file not found: {ref}")
        return path
    known = packaged()
    if ref in known:
        return known[ref]
    raise ScenarioError(f"unknown scenario {ref!r}: not a .toml file and not one of {', '.join(sorted(known))}")


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _read(path: Path, seen: tuple = ()) -> dict:
    if path.resolve() in seen:
        raise ScenarioError(f"{path}: 'extends' forms a cycle through {', '.join(map(str, seen))}")
    try:
        with open(path, "rb") as f:
            table = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:  # TOML is UTF-8 text; tomllib does not name the file
        raise ScenarioError(f"{path}: not a TOML text file (not UTF-8: {exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc}") from None
    # a file is its own scenario: without a name it takes its stem, never its parent's name
    table.setdefault("name", path.stem)
    base = table.get("extends")
    if base is None:
        return table
    if not isinstance(base, str):
        raise ScenarioError(f"{path}: field 'extends' must be a string, got {base!r}")
    parent = _read(_locate(base, path.parent), seen + (path.resolve(),))
    parent.pop("name", None)
    parent.pop("description", None)
    merged = _merge(parent, table)
    merged.pop("extends", None)
    return merged


def from_table(table: dict, source: str = "<table>") -> Scenario:
    """Validate a scenario given as a dict (the parsed TOML, after inheritance)."""
    t = validate(table, source)
    run, ctl, dist = t["run"], t["controller"], t["disturbance"]
    try:
        traj = Trajectory(**t["trajectory"])
    except ValueError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    check_geometry(source, traj, t["rcm"]["point"], t["tool"]["length"], min(run["stop_time"], traj.end_time),
                   run["step"])
    return Scenario(
        name=t["name"], description=t["description"], source=source,
        stop_time=run["stop_time"], step=run["step"], trajectory=traj,
        rcm_point=t["rcm"]["point"], tool_length=t["tool"]["length"],
        q_seed=t["robot"]["q_seed"], servo_k=t["robot"]["servo_k"], friction_scale=t["robot"]["friction_scale"],
        robot_fmu=t["robot"]["fmu"], plant=Plant(**t["plant"]),
        controller=ControllerConfig(kind=ctl["kind"], dt=ctl["dt"], delay=ctl["delay"],
                                    servo_feedforward=ctl["servo_feedforward"], mpc=ctl["mpc"],
                                    fuzzy=ctl["fuzzy"], decoupled=ctl["decoupled"], ik=ctl["ik"]),
        disturbance=Disturbance(kind=dist["kind"], amplitude=dist["amplitude"], frequency=dist["frequency"],
                                fmu=dist["fmu"]),
        patient=Patient(**t["patient"]),
        raw=table,
        config=t,
    )


def _vec(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def check_geometry(source: str, traj: Trajectory, p_rcm, l: float, until: float, step: float) -> None:
    """Refuse a tool pose along the path that cannot be: the tool through the RCM point must reach it
    and keep its flange outside the patient.

    At every sample of the desired path (every communication step ``step`` from 0 to ``until``, at most
    :data:`GEOMETRY_SAMPLES` evenly spaced samples; the path stands still after its end):

    - the RCM point must be within the tool's reach: ``tool.length`` > the distance from the tip to the
      RCM point (:func:`~rcm_cosim.model.geometry.insertion_depth`), else the flange is below the trocar;
    - the flange must be outside the patient: on the outer side of the abdominal wall, the plane through
      ``rcm.point`` normal to the start pose's insertion direction
      (:func:`~rcm_cosim.model.geometry.wall_normal`, :func:`~rcm_cosim.model.geometry.flange_outside`).

    The geometry is the one at rest: a moving tissue and trocar (``disturbance.kind = 'organ'``) move
    both by a few mm during the run, which this check does not include. Whether the arm reaches the
    flange poses is the IK's check (rcm_cosim.app.closedloop.check_reachable).

    Raises
    ------
    ScenarioError
        Naming ``source``, the fields, the numbers and the first time at which it fails.
    """
    times = _sample_times(until, step)
    tips, _ = path(traj, times)
    p_rcm = np.asarray(p_rcm, dtype=float)
    depth = geometry.insertion_depth(tips, p_rcm)

    def at(i):
        return (f"t = {times[i]:.2f} s (tip {_vec(tips[i])} m on the path of trajectory.*, rcm.point = "
                f"{_vec(p_rcm)} m)")

    bad = np.flatnonzero(depth < 1e-6)
    if bad.size:
        raise ScenarioError(f"{source}: the path passes through the RCM point at {at(bad[0])}: the tool axis is "
                            f"undefined there")
    bad = np.flatnonzero(depth >= l)
    if bad.size:
        i = bad[0]
        reach = "" if i == 0 else ", the RCM point is outside the tool's reach there"
        raise ScenarioError(f"{source}: tool.length = {l:.4g} m is shorter than the distance {depth[i]:.3f} m from "
                            f"the tip to the RCM point at {at(i)}{reach}: the flange would be below the trocar, "
                            f"inside the patient")
    flange, outside = geometry.flange_outside(tips, p_rcm, l, geometry.wall_normal(tips[0], p_rcm))
    bad = np.flatnonzero(outside <= 0.0)
    if bad.size:
        i = bad[0]
        raise ScenarioError(f"{source}: the flange {_vec(flange[i])} m is on the patient's side of the trocar, "
                            f"{-outside[i]:.3f} m inside the abdominal wall (taken as the plane through rcm.point "
                            f"normal to the start's insertion direction, from trajectory.origin to rcm.point), "
                            f"with tool.length = {l:.4g} m at {at(i)}")


def _sample_times(until: float, step: float) -> np.ndarray:
    """0, step, 2 step, ... up to and with ``until`` (s); evenly spaced if that is more than
    :data:`GEOMETRY_SAMPLES` (the tip then moves at most its peak speed times the spacing between samples)."""
    n = math.floor(until / step + 1e-9) + 1
    if n > GEOMETRY_SAMPLES:
        return np.linspace(0.0, until, GEOMETRY_SAMPLES)
    times = np.arange(n) * step
    return times if until - times[-1] <= 1e-9 * max(until, 1.0) else np.append(times, until)


def lwr_parameters(scenario: Scenario) -> dict:
    """The arm FMU start values a scenario's ``[robot]`` section sets, the same for either profile (every
    variable but the start configuration's ``q0`` and ``q_ref``): its fields'
    (:data:`~rcm_cosim.scenario.schema.FMU_OWNERS`) and its free-form ``[robot.fmu]``, which the loader has
    checked do not overlap. :func:`arm_parameters` adds the ``[plant]`` ones."""
    start = {"tool_length": scenario.tool_length, "friction_scale": scenario.friction_scale}
    if scenario.servo_k is not None:
        start.update({f"K[{i}]": k for i, k in enumerate(scenario.servo_k, start=1)})
    start.update(scenario.robot_fmu)
    return start


def plant_link_set(scenario: Scenario):
    """The plant's link set of a lwr4plus scenario: the published set ``lwr4plus.ELASTIC`` with the seeded
    relative perturbation of ``plant.mass_scale`` and ``plant.mismatch_seed`` (none when mass_scale = 0).
    Only the plant uses it; the controller's models (IK, feedforward, gravity) keep ``LWR4PLUS``."""
    p = scenario.plant
    return lwr4plus.perturbed(lwr4plus.ELASTIC, p.mass_scale, p.mismatch_seed)


def arm_parameters(scenario: Scenario) -> dict:
    """Every start value a scenario sets on the arm FMU of its profile (but the start configuration's
    ``q0`` and ``q_ref``): :func:`lwr_parameters`, and for ``lwr4plus`` the ``[plant]`` fields (sensor seed
    and noise, FRI latencies, saturation) and the plant's link set (:func:`plant_link_set`, as
    ``lwr4plus.fmu_link_parameters`` names it). summary.json records them (``plant.values``)."""
    start = lwr_parameters(scenario)
    p = scenario.plant
    if p.profile == "ideal":
        return start
    start.update({"seed": p.seed, "noise_on": p.noise, "saturate": p.saturate, "command_latency": p.command_latency,
                  "measurement_latency": p.measurement_latency})
    start.update(lwr4plus.fmu_link_parameters(plant_link_set(scenario)))
    return start


def wall_parameters(scenario: Scenario) -> dict:
    """The AbdominalWall FMU parameter start values a scenario sets: its fields'
    (:data:`~rcm_cosim.scenario.schema.FMU_OWNERS`: the trocar at rest is ``rcm.point``, the tool is
    ``tool.length`` long) and its free-form ``[patient.fmu]``, which the loader has checked do not overlap."""
    p = scenario.patient
    start = {"tool_length": scenario.tool_length, "k_wall": p.wall_stiffness, "c_wall": p.wall_damping,
             "f_seal": p.seal_friction, "wall_on": p.wall}
    start.update({f"trocar_point[{i}]": float(v) for i, v in enumerate(scenario.rcm_point, start=1)})
    start.update(p.fmu)
    return start


def load(ref: str | Path) -> Scenario:
    """Load a scenario by packaged name (``"breathing"``) or by path to a TOML file."""
    path = _locate(str(ref), None)
    return from_table(_read(path), source=_source_name(path))


def _source_name(path: Path) -> str:
    """How the scenario's file is named in summaries and messages: a packaged file by its place in the
    package (the same on every machine, so committed reports carry no local path), any other as given."""
    packaged_dir = Path(str(files("rcm_cosim.scenario") / "packaged")).resolve()
    if path.resolve().parent == packaged_dir:
        return f"rcm_cosim/scenario/packaged/{path.name}"
    return str(path)


def replace(scenario: Scenario, **overrides) -> Scenario:
    """A copy of `scenario` with dotted fields overridden, e.g. ``replace(s, **{"controller.kind": "mpc"})``.

    A validation error names the overrides beside the file (``FILE (with controller.dt)``); the copy's
    ``source`` stays the file: later errors name the field they are about, and naming every override
    there (``(with run.stop_time)`` on an error about the start pose) points at the wrong one.
    """
    table = copy.deepcopy(scenario.raw)
    for dotted, value in overrides.items():
        node = table
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    checked = from_table(table, source=f"{scenario.source} (with {', '.join(overrides)})")
    return dataclasses.replace(checked, source=scenario.source)
