"""An FMU's model description, read once into frozen, version-neutral records.

:func:`describe` reads any model description (FMI 1.0, 2.0, 3.0; Co-Simulation and/or Model
Exchange) through FMPy into a :class:`ModelInfo`: identification, the default experiment, every
exchangeable :class:`Variable` by name, and each output's direct dependencies on inputs.

Every variable has two type names: :attr:`Variable.type`, the kind the engine reasons with
(``Real``, ``Integer``, ``Boolean``, ``String``), and :attr:`Variable.fmi_type`, the type of the
model description (FMI 2.0: ``Real``, ``Integer``, ``Enumeration``...; FMI 3.0: ``Float32``,
``Float64``, ``Int8`` ... ``UInt64``, ``Enumeration``...), which selects the FMI call
(:mod:`rcm_cosim.cosim.fmi.calls`).
"""

from __future__ import annotations

import itertools
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, Sequence

from fmpy import read_model_description

from rcm_cosim.cosim.errors import CosimError, close_matches

__all__ = ["Variable", "ModelInfo", "describe", "expand", "order_by_type", "KIND", "KIND_ORDER"]

# model-description type -> the engine's kind (the value every signal carries is a float64)
KIND = {
    "Real": "Real", "Float64": "Real", "Float32": "Real",
    "Integer": "Integer", "Enumeration": "Integer",
    "Int8": "Integer", "UInt8": "Integer", "Int16": "Integer", "UInt16": "Integer",
    "Int32": "Integer", "UInt32": "Integer", "Int64": "Integer", "UInt64": "Integer",
    "Boolean": "Boolean", "String": "String",
}
KIND_ORDER = {"Real": 0, "Integer": 1, "Boolean": 2, "String": 3}
# within a kind, one contiguous group per FMI type, in this order
_FMI_TYPE_ORDER = {t: i for i, t in enumerate(KIND)}


@dataclass(frozen=True)
class Variable:
    """One scalar variable of an FMU, as declared in its model description.

    Attributes
    ----------
    name : str
        Variable name (``q[1]``...).
    vr : int
        Value reference (unique per type in FMI 2.0, unique in FMI 3.0).
    type : str
        Kind: ``Real``, ``Integer``, ``Boolean`` or ``String`` (Enumeration and every FMI 3.0
        integer width are ``Integer``; Float32 and Float64 are ``Real``).
    causality, variability, initial : str or None
        As in the model description (FMPy fills the default ``initial``).
    unit : str or None
        Unit of a Real variable, from the variable or its declared type.
    start : str or None
        Start value as written in the model description.
    description : str or None
    min, max : float or None
        Declared bounds of a numeric variable.
    fmi_type : str
        Type of the model description (``Float32``, ``Int8``, ``Enumeration``...): selects the
        FMI get/set call. Defaults to :attr:`type`.
    """

    name: str
    vr: int
    type: str
    causality: str | None
    variability: str | None
    initial: str | None
    unit: str | None
    start: str | None
    description: str | None = None
    min: float | None = None
    max: float | None = None
    fmi_type: str = ""

    def __post_init__(self):
        if not self.fmi_type:
            object.__setattr__(self, "fmi_type", self.type)

    @property
    def settable_before_init(self) -> bool:
        """True when a start value may be set between instantiation and initialisation."""
        if self.variability == "constant":
            return False
        return self.causality == "input" or self.initial in ("exact", "approx")

    @property
    def discrete(self) -> bool:
        """True for a discrete-time variable: set only in event mode of a Model Exchange FMU.

        Every non-Real kind is discrete; a Real is discrete unless its variability is ``continuous``.
        """
        return self.type != "Real" or self.variability != "continuous"


@dataclass(frozen=True)
class ModelInfo:
    """What the engine needs from a model description, independent of FMI version.

    Attributes
    ----------
    path : pathlib.Path
        The FMU file.
    fmi_version : str
        ``1.0``, ``2.0``, ``3.0``...
    model_name, guid : str
        Model name and GUID (FMI 3.0: instantiation token).
    cs_identifier, me_identifier : str or None
        Model identifiers of the Co-Simulation / Model Exchange interfaces (None
        when the FMU lacks that interface).
    version, generation_tool, description : str or None
    default_step : float or None
        Step size of the default experiment [s].
    once_per_process : bool
        ``canBeInstantiatedOnlyOncePerProcess`` of the Co-Simulation interface.
    variables : Mapping[str, Variable]
    dependencies : Mapping[str, tuple of str or None]
        For every output (by name): the inputs it depends on directly, as declared in the model
        description's ``ModelStructure`` (FMI 2.0 ``Outputs/Unknown@dependencies``, indices into
        ``ModelVariables``; FMI 3.0 ``Output@dependencies``, value references), restricted to
        variables of causality ``input`` (states and time are not inputs). An empty tuple: the
        output depends on no input (no direct feedthrough). ``None``: the FMU declares no
        dependencies for it, which FMI reads as "depends on all knowns"; use
        :meth:`direct_inputs`, which then returns every input.
    n_states, n_event_indicators : int
        Continuous states and event indicators (Model Exchange).
    states : tuple of str
        Names of the continuous states, in the FMU's state-vector order (that of
        ``ModelStructure/Derivatives``).
    default_start, default_stop, default_tolerance : float or None
        The default experiment's start and stop time [s] and relative tolerance.
    """

    path: Path
    fmi_version: str
    model_name: str
    guid: str
    cs_identifier: str | None
    me_identifier: str | None
    version: str | None
    generation_tool: str | None
    description: str | None
    default_step: float | None
    once_per_process: bool = False
    variables: Mapping[str, Variable] = field(repr=False, default_factory=dict)
    dependencies: Mapping[str, tuple[str, ...] | None] = field(repr=False, default_factory=dict)
    n_states: int = 0
    n_event_indicators: int = 0
    states: tuple[str, ...] = ()
    default_start: float | None = None
    default_stop: float | None = None
    default_tolerance: float | None = None

    def direct_inputs(self, output: str) -> tuple[str, ...]:
        """The inputs that ``output`` depends on directly (all inputs when it declares none).

        Parameters
        ----------
        output : str
            Name of an output variable.

        Returns
        -------
        tuple of str
            Input names, in model-description order.

        Raises
        ------
        CosimError
            If ``output`` is not a variable of causality ``output``.
        """
        v = self.variable(output)
        if v.name not in self.dependencies:
            raise CosimError(f"FMU {self.path.name}: '{output}' is not an output (causality {v.causality})",
                             path=self.path, variables=(output,))
        deps = self.dependencies[v.name]
        if deps is None:
            return tuple(v.name for v in self.variables.values() if v.causality == "input")
        return deps

    def variable(self, name: str, component: str | None = None) -> Variable:
        """The variable called ``name``; a CosimError with close matches if absent."""
        try:
            return self.variables[name]
        except KeyError:
            who = f"FMU '{component}' ({self.path.name})" if component else f"FMU {self.path.name}"
            raise CosimError(
                f"{who} has no variable '{name}'{close_matches(name, self.variables)}",
                component=component,
                path=self.path,
                variables=(name,),
            ) from None

    def expand(self, name: str) -> tuple[str, ...]:
        """``name`` itself if it is a variable, else its array elements ``name[1]..name[n]``."""
        return expand(name, self.variables)

    @property
    def major(self) -> int:
        """Major FMI version (1, 2 or 3)."""
        return int(self.fmi_version.split(".")[0])

    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable identification of the FMU (for run summaries)."""
        return {
            "path": str(self.path),
            "model_name": self.model_name,
            "fmi_version": self.fmi_version,
            "guid": self.guid,
            "version": self.version,
            "generation_tool": self.generation_tool,
        }


def expand(name: str, variables: Mapping[str, Any]) -> tuple[str, ...]:
    """``name`` if it is a key of ``variables``, else the elements ``name[1]``, ``name[2]``... present."""
    if name in variables:
        return (name,)
    out = []
    for i in itertools.count(1):
        elem = f"{name}[{i}]"
        if elem not in variables:
            break
        out.append(elem)
    return tuple(out)


def order_by_type(variables: Sequence[Variable]) -> list[Variable]:
    """Variables sorted by kind (Real, Integer, Boolean, String), then FMI type, continuous before
    discrete (stable).

    This is the layout of :class:`~rcm_cosim.cosim.fmi.values.Reader` and
    :class:`~rcm_cosim.cosim.fmi.values.Writer`: one contiguous group per FMI call (a Writer sets
    continuous and discrete variables of one type in separate calls, since a Model Exchange FMU takes
    the discrete ones in event mode only; a Reader reads both in one call).
    """
    return sorted(variables, key=lambda v: (KIND_ORDER[v.type], _FMI_TYPE_ORDER.get(v.fmi_type, 99), v.discrete))


def _bound(x: Any) -> float | None:
    try:
        return None if x is None else float(x)
    except (TypeError, ValueError):
        return None


def _variable(v) -> Variable | None:
    """One FMPy ModelVariable as a Variable (None for types the engine does not exchange)."""
    kind = KIND.get(v.type)
    if kind is None or getattr(v, "dimensions", None):
        return None  # Binary, Clock, FMI 3.0 arrays: not exchanged by this engine
    unit = v.unit
    if unit is None and v.declaredType is not None:
        unit = getattr(v.declaredType, "unit", None)
    return Variable(name=v.name, vr=int(v.valueReference), type=kind, causality=v.causality,
                    variability=v.variability, initial=v.initial, unit=unit or None, start=v.start,
                    description=v.description, min=_bound(getattr(v, "min", None)),
                    max=_bound(getattr(v, "max", None)), fmi_type=v.type)


def _output_dependencies(md, variables: Mapping[str, Variable]) -> dict[str, tuple[str, ...] | None]:
    """Output name -> inputs it depends on directly (None: not declared), from FMPy's ModelStructure.

    FMPy has already resolved FMI 2.0 indices and FMI 3.0 value references to variables; an output
    missing from ModelStructure is treated as undeclared.
    """
    declared = {}
    for unknown in md.outputs:
        deps = unknown.dependencies
        declared[unknown.variable.name] = None if deps is None else tuple(
            v.name for v in deps if v.causality == "input" and v.name in variables)
    return {v.name: declared.get(v.name) for v in variables.values() if v.causality == "output"}


def _float(x: Any) -> float | None:
    return None if x is None else float(x)


def _info(p: Path, md) -> ModelInfo:
    variables = {}
    for v in md.modelVariables:
        var = _variable(v)
        if var is not None:
            variables[var.name] = var
    de = md.defaultExperiment
    cs, me = md.coSimulation, md.modelExchange
    return ModelInfo(
        path=p, fmi_version=str(md.fmiVersion), model_name=md.modelName, guid=md.guid,
        cs_identifier=cs.modelIdentifier if cs else None, me_identifier=me.modelIdentifier if me else None,
        version=md.version, generation_tool=md.generationTool, description=md.description,
        default_step=_float(de.stepSize) if de else None,
        once_per_process=bool(cs and cs.canBeInstantiatedOnlyOncePerProcess),
        variables=MappingProxyType(variables),
        dependencies=MappingProxyType(_output_dependencies(md, variables)),
        n_states=len(md.derivatives), n_event_indicators=int(md.numberOfEventIndicators or 0),
        states=tuple(d.variable.derivative.name for d in md.derivatives if d.variable.derivative is not None),
        default_start=_float(de.startTime) if de else None, default_stop=_float(de.stopTime) if de else None,
        default_tolerance=_float(de.tolerance) if de else None,
    )


_describe_cache: dict[tuple[str, int, int], ModelInfo] = {}


def describe(path: str | os.PathLike) -> ModelInfo:
    """Read an FMU's model description (cached per file and modification time).

    Parameters
    ----------
    path : path-like
        The ``.fmu`` archive (or an extracted folder).

    Returns
    -------
    ModelInfo

    Raises
    ------
    CosimError
        If the file is missing, is not a zip archive or its model description is invalid.
    """
    p = Path(path).expanduser().resolve()
    if not p.exists():
        raise CosimError(f"FMU file not found: {p}", path=p)
    st = p.stat()
    key = (str(p), st.st_mtime_ns, st.st_size)
    info = _describe_cache.get(key)
    if info is not None:
        return info
    if p.is_file() and not zipfile.is_zipfile(p):
        raise CosimError(f"FMU file {p} is not a zip archive (corrupt or not an FMU)", path=p)
    try:
        md = read_model_description(str(p), validate=True)
    except Exception as exc:  # FMPy raises plain Exceptions with the schema problem
        raise CosimError(f"cannot read the model description of {p}: {exc}", path=p) from exc
    info = _describe_cache[key] = _info(p, md)
    return info
