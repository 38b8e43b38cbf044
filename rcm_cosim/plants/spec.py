"""Read and validate a model folder's ``description.json`` and ``variables.json`` into a :class:`ModelSpec`.

A model folder (a plant in ``rcm_cosim/plants/sources/<Name>/`` or a test model in ``tests/fmus/<Name>/``)
holds its equations (C), its variable table ``variables.json`` and its ``description.json``. The
variable table is the one source of both model descriptions (FMI 2.0 and 3.0) and of the generated C
variable header; this module turns it into frozen scalar :class:`Variable` records, checking every
field and naming the file, variable and field that is wrong.

variables.json
--------------
``{"variables": [row, ...], "enumerations": {"Name": ["item1", ...]}}``; each row has ``name``,
``causality``, ``unit``, ``description`` and optionally ``size`` (an array, scalarised as ``x[1]``...),
``type`` (default Real; one of :data:`TYPES`), ``variability``, ``start``, ``min``, ``max``, ``state``,
``derivative_of``, ``declared_type`` (an Enumeration's type, whose items take the values 1..n),
``dependencies`` and ``initial_dependencies``.

``dependencies`` (outputs and derivatives) lists the knowns the variable depends on directly: names of
inputs and continuous states; a row name stands for all of its elements, ``x[{i}]`` for the element
with the same index. ``initial_dependencies`` (outputs, states and derivatives during initialisation)
lists inputs and parameters the same way (``"@parameters"``: every parameter). Leaving either out declares nothing, which FMI reads as
"depends on every known"; ``[]`` declares "depends on none".
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from rcm_cosim.errors import RcmCosimError

#: Variable types of a variables.json, in the order of the C storages (``Storage`` in model.h)
#: and of the FMI 3.0 value references. Real and Integer are FMI 3.0 Float64 and Int32.
TYPES = ("Real", "Integer", "Boolean", "Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Int64",
         "UInt64", "Enumeration")

#: Types of the FMI 2.0 build. A variable of another type (one that only FMI 3.0 has a get/set call of
#: its own for: Float32, the integers other than Int32, Enumeration) is left out of the FMI 2.0 build:
#: no value reference, not in its model description; the model still computes it.
FMI2_TYPES = ("Real", "Integer", "Boolean")

#: FMI 3.0 element name of each type.
FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "Float32": "Float32", "Int8": "Int8",
              "UInt8": "UInt8", "Int16": "Int16", "UInt16": "UInt16", "UInt32": "UInt32", "Int64": "Int64",
              "UInt64": "UInt64", "Enumeration": "Enumeration"}

FLOAT_TYPES = ("Real", "Float32")

#: Value ranges of the integer types (an Enumeration's are its items).
INT_RANGES = {"Integer": (-2**31, 2**31 - 1), "Int8": (-2**7, 2**7 - 1), "UInt8": (0, 2**8 - 1),
              "Int16": (-2**15, 2**15 - 1), "UInt16": (0, 2**16 - 1), "UInt32": (0, 2**32 - 1),
              "Int64": (-2**63, 2**63 - 1), "UInt64": (0, 2**64 - 1), "Enumeration": (-2**63, 2**63 - 1)}

#: model.h keeps starts and bounds as doubles: integers beyond 2^53 would not be exact there.
EXACT_DOUBLE = 2**53

#: Largest finite Float32.
FLOAT32_MAX = 3.4028234663852886e38

# SI base-unit exponents of every unit the variable tables may use (BaseUnit attributes).
UNITS: dict[str, dict[str, int]] = {
    "1": {},
    "s": {"s": 1},
    "Hz": {"s": -1},
    "m": {"m": 1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "rad": {"rad": 1},
    "1/s": {"s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "rad/s2": {"rad": 1, "s": -2},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
}
DISPLAY_UNITS: dict[str, tuple[tuple[str, float], ...]] = {
    "rad": (("deg", 180.0 / math.pi),),
    "rad/s": (("deg/s", 180.0 / math.pi),),
    "rad/s2": (("deg/s2", 180.0 / math.pi),),
    "m": (("mm", 1000.0),),
    "m/s": (("mm/s", 1000.0),),
}

CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local", "independent")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
AXES = ("x", "y", "z")

#: A dependency entry that stands for every parameter of the model.
ALL_PARAMETERS = "@parameters"

_ROW_FIELDS = {"name", "size", "type", "causality", "variability", "unit", "description", "start", "min", "max",
               "state", "derivative_of", "declared_type", "dependencies", "initial_dependencies"}


class FmuBuildError(RcmCosimError, RuntimeError):
    """An FMU cannot be generated or compiled (bad variable table, no compiler, compile error)."""


@dataclass(frozen=True)
class Variable:
    """One scalar FMI variable.

    Attributes
    ----------
    name : str
        FMI name, e.g. ``q_ref[3]`` (Modelica-style 1-based arrays).
    base : str
        Name of the array it belongs to (``q_ref``), or the name itself for a scalar.
    element : int or None
        1-based position in the array, None for a scalar.
    type, causality, variability, unit, description : str
        As in the model description (unit is informative only for non-float types).
    value_reference : int
        Index in the model's storage array of its type; the FMI 2.0 value reference.
    start, min, max : float, int, bool or None
    state : bool
        A continuous state (Model Exchange).
    derivative_of : str or None
        Name of the state this variable is the derivative of.
    declared_type : str or None
        An Enumeration's type (a key of :attr:`ModelSpec.enumerations`).
    dependencies, initial_dependencies : tuple of str or None
        Scalar names of the knowns it depends on (None: not declared, i.e. every known).
    """

    name: str
    base: str
    element: int | None
    type: str
    causality: str
    variability: str
    unit: str
    description: str
    value_reference: int
    start: Any = None
    min: Any = None
    max: Any = None
    state: bool = False
    derivative_of: str | None = None
    declared_type: str | None = None
    dependencies: tuple[str, ...] | None = None
    initial_dependencies: tuple[str, ...] | None = None


@dataclass(frozen=True)
class VariableGroup:
    """One row of a variable table (a scalar or an array), after resolving its start values."""

    name: str
    size: int | None
    type: str
    causality: str
    variability: str
    unit: str
    description: str
    start: Any
    min: Any
    max: Any


@dataclass(frozen=True)
class ModelSpec:
    """Everything the build knows about one model (from its description.json and variables.json)."""

    name: str
    description: str
    folder: Path
    default_experiment: dict
    event_indicators: int
    internal_step: str | None
    cs_step: str
    sources: tuple[str, ...]
    generated: tuple[str, ...]
    frames: str
    equations: tuple[str, ...]
    assumptions: tuple[str, ...]
    references: tuple[str, ...]
    groups: tuple[VariableGroup, ...]
    variables: tuple[Variable, ...] = field(repr=False)
    event_update: bool = False
    enumerations: dict = field(default_factory=dict)
    #: Co-Simulation only, without FMU state get/set (description.json "co_simulation_only": true): a model
    #: whose state lives outside the variables (a sampled controller's), meaningless in Model Exchange.
    co_simulation_only: bool = False

    def by_type(self, type_: str) -> list[Variable]:
        """Variables of one type, in storage order."""
        return [v for v in self.variables if v.type == type_]

    def variable(self, name: str) -> Variable:
        """The variable with this FMI name (KeyError naming it if absent)."""
        for v in self.variables:
            if v.name == name:
                return v
        raise KeyError(f"{self.name} has no variable {name!r}")

    def fmi2_variables(self) -> list[Variable]:
        """The variables of the FMI 2.0 build (those of :data:`FMI2_TYPES`), in order."""
        return [v for v in self.variables if v.type in FMI2_TYPES]


def read_json(path: Path) -> dict:
    """The JSON object in ``path`` (FmuBuildError naming the file when missing or invalid)."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise FmuBuildError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise FmuBuildError(f"{path}: invalid JSON: {exc}") from None


def _default_variability(causality: str, type_: str) -> str:
    if causality == "parameter":
        return "fixed"
    if causality in ("output", "local", "input") and type_ not in FLOAT_TYPES:
        return "discrete"
    return "continuous"


def check_number(where: str, type_: str, value: Any) -> Any:
    """A start/min/max value of ``type_``, checked (finite, in the type's range, exact in C)."""
    if type_ == "Boolean":
        if not isinstance(value, bool):
            raise FmuBuildError(f"{where}: Boolean start must be true or false, got {value!r}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FmuBuildError(f"{where}: start/min/max must be a number, got {value!r}")
    if not math.isfinite(value):
        raise FmuBuildError(f"{where}: value {value!r} is not finite")
    if type_ in FLOAT_TYPES:
        if type_ == "Float32" and abs(value) > FLOAT32_MAX:
            raise FmuBuildError(f"{where}: value {value!r} is beyond the Float32 range")
        return float(value)
    lo, hi = INT_RANGES[type_]
    if int(value) != value or not lo <= value <= hi:
        raise FmuBuildError(f"{where}: {type_} value {value!r} is not in [{lo}, {hi}]")
    if abs(value) > EXACT_DOUBLE:
        raise FmuBuildError(f"{where}: {type_} value {value!r} is beyond 2^53, which model.h cannot hold exactly")
    return int(value)


def _resolve_named(where: str, key: str, value: Any, named: Callable[[], dict]) -> Any:
    """A start/min/max given as a name of the LWR4+ parameter table, replaced by its value."""
    if not isinstance(value, str):
        return value
    table = named()
    if value not in table:
        raise FmuBuildError(f"{where}: {key} {value!r} is not a known named value ({sorted(table)})")
    return table[value]


def _per_element(where: str, key: str, value: Any, n: int) -> list:
    values = value if isinstance(value, list) else [value] * n
    if len(values) != n:
        raise FmuBuildError(f"{where}: {key} has {len(values)} values, size is {n}")
    return values


def _check_row_kind(where: str, row: dict) -> tuple[str, str, str]:
    """Type, causality and variability of a row, checked."""
    unknown = set(row) - _ROW_FIELDS
    if unknown:
        raise FmuBuildError(f"{where}: unknown fields {sorted(unknown)}")
    if not isinstance(row.get("name"), str) or not row["name"]:
        raise FmuBuildError(f"{where}: 'name' is required")
    type_, causality = row.get("type", "Real"), row.get("causality")
    if type_ not in TYPES:
        raise FmuBuildError(f"{where}: type {type_!r} not in {TYPES}")
    if causality not in CAUSALITIES:
        raise FmuBuildError(f"{where}: causality {causality!r} not in {CAUSALITIES}")
    variability = row.get("variability", _default_variability(causality, type_))
    if variability not in VARIABILITIES:
        raise FmuBuildError(f"{where}: variability {variability!r} not in {VARIABILITIES}")
    if variability == "continuous" and type_ not in FLOAT_TYPES:
        raise FmuBuildError(f"{where}: a {type_} cannot be continuous")
    if causality == "independent" and (type_ != "Real" or "size" in row):
        raise FmuBuildError(f"{where}: the independent variable must be a Real scalar")
    return type_, causality, variability


def _check_row_text(where: str, row: dict) -> tuple[str, str, int | None]:
    """Unit, description and size of a row, checked."""
    unit, description, size = row.get("unit"), row.get("description"), row.get("size")
    if unit not in UNITS:
        raise FmuBuildError(f"{where}: unit {unit!r} is not one of the known units {sorted(UNITS)}")
    if not isinstance(description, str) or not description:
        raise FmuBuildError(f"{where}: a description is required")
    if size is not None and (isinstance(size, bool) or not isinstance(size, int) or size < 1):
        raise FmuBuildError(f"{where}: size must be a positive integer")
    return unit, description, size


def _row_starts(where: str, row: dict, type_: str, causality: str, variability: str, n: int,
                named: Callable[[], dict]) -> tuple[Any, list]:
    """The start as written (after named values) and one checked start per element."""
    start = _resolve_named(where, "start", row.get("start"), named)
    needs_start = causality in ("parameter", "input") or variability == "constant"
    if needs_start and start is None:
        raise FmuBuildError(f"{where}: a {causality} needs a start value")
    if not needs_start and start is not None:
        raise FmuBuildError(f"{where}: a {causality} is calculated and must not have a start value")
    starts = _per_element(where, "start", start, n)
    return start, [None if s is None else check_number(where, type_, s) for s in starts]


def _row_bounds(where: str, row: dict, type_: str, n: int, named: Callable[[], dict],
                enum_items: tuple[str, ...] | None) -> tuple[list, list]:
    """Per-element min and max (an Enumeration's default to its first and last item)."""
    bounds = {}
    for key in ("min", "max"):
        value = _resolve_named(where, key, row.get(key), named)
        if type_ == "Boolean" and value is not None:
            raise FmuBuildError(f"{where}: a Boolean has no min/max")
        if enum_items is not None and value is None:
            value = 1 if key == "min" else len(enum_items)
        bounds[key] = [None if x is None else check_number(where, type_, x)
                       for x in _per_element(where, key, value, n)]
    return bounds["min"], bounds["max"]


def _check_starts_in_bounds(where: str, starts: list, los: list, his: list) -> None:
    for k, s in enumerate(starts):
        lo, hi = los[k], his[k]
        if s is not None and ((lo is not None and s < lo) or (hi is not None and s > hi)):
            raise FmuBuildError(f"{where}: start {s!r} of element {k + 1} outside [{lo}, {hi}]")


def _enum_items(where: str, row: dict, type_: str, enumerations: dict) -> tuple[str, ...] | None:
    declared = row.get("declared_type")
    if type_ != "Enumeration":
        if declared is not None:
            raise FmuBuildError(f"{where}: only an Enumeration has a declared_type")
        return None
    if declared not in enumerations:
        raise FmuBuildError(f"{where}: declared_type {declared!r} is not one of the enumerations "
                            f"{sorted(enumerations)}")
    return enumerations[declared]


def _element_name(base: str, size: int | None, k: int) -> str:
    if size is None:
        return base
    if base.startswith("der(") and base.endswith(")"):  # der(q) -> der(q[1]), ...
        return f"der({base[4:-1]}[{k + 1}])"
    return f"{base}[{k + 1}]"


def _element_text(where: str, description: str, size: int | None, k: int) -> str:
    text = description.replace("{i}", str(k + 1))
    if "{axis}" in text:
        if size != 3:
            raise FmuBuildError(f"{where}: '{{axis}}' in a description needs size 3")
        return text.replace("{axis}", AXES[k])
    if size is not None and "{i}" not in description:
        return f"{text} [{k + 1}]"
    return text


def _dependency_list(where: str, row: dict, key: str) -> tuple[str, ...] | None:
    deps = row.get(key)
    if deps is None:
        return None
    if not isinstance(deps, list) or not all(isinstance(d, str) and d for d in deps):
        raise FmuBuildError(f"{where}: {key} must be a list of variable names")
    return tuple(deps)


@dataclass
class _RowContext:
    """What reading the rows accumulates: storage counters, names seen, the named values."""

    named: Callable[[], dict]
    enumerations: dict
    counters: dict = field(default_factory=lambda: {t: 0 for t in TYPES})
    seen: set = field(default_factory=set)


def _read_row(where: str, row: dict, ctx: _RowContext) -> tuple[VariableGroup, list[Variable]]:
    """One row of variables.json: its group and its scalar variables."""
    type_, causality, variability = _check_row_kind(where, row)
    unit, description, size = _check_row_text(where, row)
    n = 1 if size is None else size
    start, starts = _row_starts(where, row, type_, causality, variability, n, ctx.named)
    items = _enum_items(where, row, type_, ctx.enumerations)
    los, his = _row_bounds(where, row, type_, n, ctx.named, items)
    _check_starts_in_bounds(where, starts, los, his)
    base, derivative_of = row["name"], row.get("derivative_of")
    deps = {key: _dependency_list(where, row, key) for key in ("dependencies", "initial_dependencies")}
    group = VariableGroup(base, size, type_, causality, variability, unit, description,
                          start if isinstance(start, list) or size is None else starts,
                          los if len(set(map(repr, los))) > 1 else los[0],
                          his if len(set(map(repr, his))) > 1 else his[0])
    variables = []
    for k in range(n):
        vname = _element_name(base, size, k)
        if vname in ctx.seen:
            raise FmuBuildError(f"{where}: duplicate variable name {vname!r}")
        ctx.seen.add(vname)
        der = None if derivative_of is None else _element_name(derivative_of, size, k)
        variables.append(Variable(
            vname, base, None if size is None else k + 1, type_, causality, variability, unit,
            _element_text(where, description, size, k), ctx.counters[type_], starts[k], los[k], his[k],
            bool(row.get("state", False)), der, row.get("declared_type"),
            deps["dependencies"], deps["initial_dependencies"]))
        ctx.counters[type_] += 1
    return group, variables


def _check_enumerations(path: Path, table: dict) -> dict:
    enums = table.get("enumerations", {})
    if not isinstance(enums, dict):
        raise FmuBuildError(f"{path}: 'enumerations' must map a type name to its list of items")
    for name, items in enums.items():
        if (not isinstance(items, list) or not items or len(set(items)) != len(items)
                or not all(isinstance(i, str) and re.fullmatch(r"[A-Za-z_]\w*", i) for i in items)):
            raise FmuBuildError(f"{path}: enumeration {name!r} needs a list of distinct item names")
    return {name: tuple(items) for name, items in enums.items()}


def _check_states(vars_path: Path, variables: list[Variable]) -> None:
    states = {v.name: v for v in variables if v.state}
    for v in states.values():
        if v.type != "Real" or v.variability != "continuous":
            raise FmuBuildError(f"{vars_path}: state {v.name!r} must be a continuous Real")
    derivs = {v.derivative_of: v for v in variables if v.derivative_of}
    for d_of, v in derivs.items():
        if d_of not in states:
            raise FmuBuildError(f"{vars_path}: {v.name!r} is the derivative of {d_of!r}, which is not a state")
    for name in states:
        if name not in derivs:
            raise FmuBuildError(f"{vars_path}: state {name!r} has no derivative variable")


def _expand(where: str, ref: str, v: Variable, by_base: dict, names: set) -> list[str]:
    """Scalar names a dependency entry of variable v stands for."""
    if ref == ALL_PARAMETERS:
        return by_base[ALL_PARAMETERS]
    if "{i}" in ref:
        if v.element is None:
            raise FmuBuildError(f"{where}: '{{i}}' in {ref!r} needs an array variable")
        ref = ref.replace("{i}", str(v.element))
    if ref in names:
        return [ref]
    if ref in by_base:
        return by_base[ref]
    raise FmuBuildError(f"{where}: dependency {ref!r} is not a variable")


def _resolve_dependencies(vars_path: Path, variables: list[Variable]) -> list[Variable]:
    """Variables with their dependency entries expanded to scalar names, checked for their kind."""
    names = {v.name for v in variables}
    by_base: dict[str, list[str]] = {ALL_PARAMETERS: [v.name for v in variables if v.causality == "parameter"]}
    for v in variables:
        by_base.setdefault(v.base, []).append(v.name)
    kinds = {v.name: v for v in variables}
    result = []
    for v in variables:
        where = f"{vars_path}: variable {v.name!r}"
        resolved = {}
        for key, allowed in (("dependencies", ("input", "state")), ("initial_dependencies", ("input", "parameter"))):
            refs = getattr(v, key)
            if refs is None:
                resolved[key] = None
                continue
            scalars = [n for ref in refs for n in _expand(where, ref, v, by_base, names)]
            for n in scalars:
                kind = "state" if kinds[n].state else kinds[n].causality
                if kind not in allowed:
                    raise FmuBuildError(f"{where}: {key} may name {' and '.join(a + 's' for a in allowed)} "
                                        f"only, not the {kind} {n!r}")
            resolved[key] = tuple(dict.fromkeys(scalars))
        result.append(replace(v, **resolved))
    return result


def _check_description(desc_path: Path, desc: dict, folder: Path, names: set, has_states: bool,
                       generators: dict) -> None:
    internal_step, cs_step = desc.get("internal_step"), desc.get("cs_step", "rk4")
    if cs_step not in ("rk4", "model"):
        raise FmuBuildError(f"{desc_path}: cs_step must be 'rk4' or 'model'")
    if has_states and internal_step is None and cs_step == "rk4":
        raise FmuBuildError(f"{desc_path}: a model with states integrated by RK4 needs 'internal_step'")
    if internal_step is not None and internal_step not in names:
        raise FmuBuildError(f"{desc_path}: internal_step {internal_step!r} is not a variable")
    for key in ("event_update", "co_simulation_only"):
        if not isinstance(desc.get(key, False), bool):
            raise FmuBuildError(f"{desc_path}: {key} must be true or false")
    exp = desc.get("default_experiment", {})
    for key in ("start", "stop", "step"):
        if not isinstance(exp.get(key), (int, float)):
            raise FmuBuildError(f"{desc_path}: default_experiment.{key} must be a number")
    for src in desc.get("sources", []):
        if not (folder / src).is_file():
            raise FmuBuildError(f"{desc_path}: source {src!r} not found in {folder}")
    for g in desc.get("generated", []):
        if g not in generators:
            raise FmuBuildError(f"{desc_path}: unknown generator {g!r} (known: {sorted(generators)})")


def load_spec_folder(folder: str | Path, named: Callable[[], dict] = dict,
                     generators: dict | None = None) -> ModelSpec:
    """Read and validate the description.json and variables.json of one model folder.

    Parameters
    ----------
    folder : path
        The model folder; its name must be the model name of its description.json.
    named : callable
        Returns the named start values a variable table may refer to by string.
    generators : dict, optional
        Generators of extra C files a model may ask for ("generated" in description.json).

    Raises
    ------
    FmuBuildError
        Naming the file, variable and field that is wrong.
    """
    folder = Path(folder)
    desc_path, vars_path = folder / "description.json", folder / "variables.json"
    desc, table = read_json(desc_path), read_json(vars_path)
    if desc.get("name") != folder.name:
        raise FmuBuildError(f"{desc_path}: name {desc.get('name')!r} must be the folder name {folder.name!r}")
    ctx = _RowContext(named=named, enumerations=_check_enumerations(vars_path, table))
    groups, variables = [], []
    for row_no, row in enumerate(table.get("variables", []), start=1):
        group, scalars = _read_row(f"{vars_path}: variable #{row_no} ({row.get('name', '?')})", row, ctx)
        groups.append(group)
        variables += scalars
    _check_states(vars_path, variables)
    variables = _resolve_dependencies(vars_path, variables)
    _check_description(desc_path, desc, folder, ctx.seen, any(v.state for v in variables), generators or {})
    return ModelSpec(
        name=folder.name, description=desc.get("description", ""), folder=folder,
        default_experiment=desc.get("default_experiment", {}),
        event_indicators=int(desc.get("event_indicators", 0)), internal_step=desc.get("internal_step"),
        cs_step=desc.get("cs_step", "rk4"), sources=tuple(desc.get("sources", [])),
        generated=tuple(desc.get("generated", [])), frames=desc.get("frames", ""),
        equations=tuple(desc.get("equations", [])), assumptions=tuple(desc.get("assumptions", [])),
        references=tuple(desc.get("references", [])), groups=tuple(groups), variables=tuple(variables),
        event_update=bool(desc.get("event_update", False)), enumerations=ctx.enumerations,
        co_simulation_only=bool(desc.get("co_simulation_only", False)),
    )
