"""SSP 1.0 archives: export a scenario's closed loop, check an archive, load it into a System, run it.

Archive layout written by :func:`export_ssp`::

    SystemStructure.ssd          the system (SSP 1.0 SystemStructureDescription)
    resources/LWR4plus.fmu       plant FMUs (and resources/OrganMotion.fmu, AbdominalWall.fmu when used)
    resources/<Controller>.fmu   the controller FMU (native: rcm_cosim.exchange.native_fmu; PythonFMU:
                                 rcm_cosim.exchange.controller_fmu)
    resources/scenario.json      the scenario table, for the reference path and the metrics

In ``SystemStructure.ssd``: one ``ssd:Component`` per FMU with a ``ssd:Connector`` for each of its
outputs and each connected input (type and unit from the FMU), its parameter values as an inline
``ssv:ParameterSet`` (names relative to the component), the connections element by element
(``lwr.q[1] -> ctrl.q[1]``...), the units used, and the ``ssd:DefaultExperiment`` (start and stop
time).

SSP 1.0 itself has no field for a master's communication step, so the archive carries it in the two
vendor annotations that the other SSP engines read, with the same value:

``com.opensimulationplatform`` on ``ssd:DefaultExperiment`` (libcosim)
    ``<osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="h"/></osp:Algorithm>``.
``org.openmodelica`` on the top-level ``ssd:System`` (OMSimulator)
    ``<oms:Annotations><oms:SimulationInformation><oms:FixedStepMaster description="oms-ma"
    stepSize="h" relativeTolerance="0.0001"/></oms:SimulationInformation></oms:Annotations>``.
    OMSimulator takes the kind of system from it (a ``FixedStepMaster`` makes a weakly coupled system,
    i.e. a co-simulation master, ``oms-ma`` its fixed-step algorithm) and refuses a system without
    one. Its reader matches qualified element names literally, without resolving namespaces, so the
    prefixes ``ssd``, ``ssc`` and ``oms`` are part of the format here; it looks only at the first
    ``ssc:Annotation`` of an ``ssd:Annotations`` element. ``relativeTolerance`` is required by
    OMSimulator's annotation schema but used only by its variable-step masters; the value written is
    the one OMSimulator itself writes by default. That schema types numbers as xs:decimal, so they
    are written without an exponent.

:func:`read_ssp` takes the step from either annotation (both, when present, must agree), so an SSP
written by OMSimulator or for libcosim runs in our master too.

The controller FMU is a PythonFMU. A host that is not a Python process (OMSimulator is a C++ program)
runs it unmodified given three things in its environment: libpython loaded with global symbols before
the FMU (``LD_PRELOAD``; the FMU's binary leaves the Python C API undefined), ``PYTHONHOME`` (the
interpreter's own library) and a ``PYTHONPATH`` that reaches rcm_cosim, pythonfmu and pinocchio (each
folder listed: PYTHONPATH entries are not site folders, so a venv's ``.pth`` files are not read).

Checks (:func:`check_ssp`, run by :func:`load_ssp` before anything is stepped): the file is a readable
zip archive (CRC of every member); ``SystemStructure.ssd`` is valid against the SSP 1.0 XSD schemas
(the normative ``SystemStructureDescription.xsd`` and, for the inline parameter sets,
``SystemStructureParameterValues.xsd``, both shipped by FMPy in ``fmpy/ssp/schema``); every component's
FMU is in the archive and is an FMI 2.0 Co-Simulation FMU with a binary for this platform (SSP 1.0
types its connectors with FMI 2.0's types, and the engines compared in
:mod:`rcm_cosim.exchange.engines` run FMI 2.0 Co-Simulation FMUs; FMI 3.0 and Model Exchange FMUs run
in our master through :meth:`rcm_cosim.cosim.system.System.add_fmu`); every connector names a variable
of its FMU with the same causality, type and unit; every connection joins declared connectors, output
to input, with equal units (unit conversions are not supported); every parameter names a settable FMU
variable with a value of the right type and unit; the default experiment has a positive span and a
step that divides it. All problems are reported together by one :class:`SSPError`, each naming the
file, the line and the element.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence
from xml.sax.saxutils import quoteattr

import fmpy
import numpy as np
from lxml import etree

from rcm_cosim import __version__
from rcm_cosim import scenario as scn
from rcm_cosim.app import closedloop
from rcm_cosim.cosim.errors import CosimError, close_matches
from rcm_cosim.cosim.fmu import ModelInfo, describe
from rcm_cosim.cosim.master import GRID_TOL, Master, time_grid
from rcm_cosim.cosim.system import System
from rcm_cosim.errors import RcmCosimError
from rcm_cosim.exchange.controller_fmu import ExportError, check_parameters, default_values, export_controller_fmu
from rcm_cosim.exchange import native_fmu
from rcm_cosim.exchange.native_fmu import export_native_controller_fmu
from rcm_cosim.exchange.trace import Trace, metrics_of
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.plants.build import ensure_fmus

__all__ = ["SSPError", "Experiment", "Connector", "Component", "Connection", "SSPDescription",
           "ComponentSpec", "component_from_fmu", "write_ssp", "export_ssp", "read_ssp", "check_ssp",
           "load_ssp", "experiment", "scenario_of", "extract", "run_ssp"]

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
OSP_ANNOTATION = "com.opensimulationplatform"
OMS_ANNOTATION = "org.openmodelica"
OMS_MASTER = "oms-ma"  # OMSimulator's fixed-step co-simulation master
OMS_RELATIVE_TOLERANCE = 1e-4  # required by OMSimulator's schema, unused by a fixed-step master: its default
SSD_NAME = "SystemStructure.ssd"
SCENARIO_RESOURCE = "resources/scenario.json"
FMU_MIME = "application/x-fmu-sharedlibrary"
_TYPES = ("Real", "Integer", "Boolean", "String")
_SI_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


class SSPError(RcmCosimError, ValueError):
    """An SSP archive is invalid; :attr:`problems` lists every problem, each naming file and element."""

    def __init__(self, path, problems: Sequence[str]):
        self.path = str(path)
        self.problems = tuple(problems)
        n = len(self.problems)
        super().__init__(f"SSP file {self.path} is invalid ({n} problem{'s' if n != 1 else ''}):\n  - "
                         + "\n  - ".join(self.problems))


@dataclass(frozen=True)
class Experiment:
    """Default experiment of an SSP: start and stop time and communication step (s)."""

    start_time: float
    stop_time: float
    step: float


@dataclass(frozen=True)
class Connector:
    """A component's connector: name, kind (input, output, parameter...), SSP type and unit, source line."""

    name: str
    kind: str
    type: str | None  # Real, Integer, Boolean, String, or None when not given
    unit: str | None
    line: int | None = None


@dataclass(frozen=True)
class Component:
    """An ``ssd:Component`` as read: its FMU (``source``), connectors and inline parameter values."""

    name: str
    source: str
    type: str | None
    connectors: tuple[Connector, ...]
    parameters: Mapping[str, tuple[str, Any, str | None]]  # name -> (type, value, unit)
    line: int | None = None


@dataclass(frozen=True)
class Connection:
    """An ``ssd:Connection`` (an empty element names the system's own connector)."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    line: int | None = None
    transformed: bool = False

    @property
    def label(self) -> str:
        return f"{self.start_element}.{self.start_connector} -> {self.end_element}.{self.end_connector}"


@dataclass(frozen=True)
class SSPDescription:
    """What an SSP archive describes (as read, before the FMU checks)."""

    path: Path
    name: str
    system: str
    components: tuple[Component, ...]
    connections: tuple[Connection, ...]
    experiment: Experiment | None
    units: Mapping[str, Mapping[str, int]]
    members: tuple[str, ...] = field(repr=False, default=())

    def component(self, name: str) -> Component:
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ComponentSpec:
    """A component to write: the FMU file, its connectors and parameter values.

    Attributes
    ----------
    name : str
    fmu : pathlib.Path
        The FMU file, copied into the archive as ``resources/<file name>``.
    connectors : tuple of Connector
    parameters : Mapping[str, tuple[str, Any, str | None]]
        ``name -> (type, value, unit)``.
    """

    name: str
    fmu: Path
    connectors: tuple[Connector, ...]
    parameters: Mapping[str, tuple[str, Any, str | None]]


def component_from_fmu(name: str, fmu, start: Mapping[str, Any] | None = None,
                       inputs: Iterable[str] = ()) -> ComponentSpec:
    """A component of ``fmu`` with a connector per output and per listed input, typed from the FMU.

    Parameters
    ----------
    name : str
    fmu : path-like
    start : Mapping[str, Any], optional
        Parameter (or input start) values by variable name.
    inputs : iterable of str
        Input variables to declare (the connected ones).
    """
    info = describe(fmu)
    conns = []
    wanted = set(inputs)
    for v in info.variables.values():
        if v.causality == "output" or (v.causality == "input" and v.name in wanted):
            conns.append(Connector(v.name, v.causality, v.type, v.unit))
    missing = wanted - {c.name for c in conns}
    if missing:
        raise ValueError(f"FMU {info.path.name} has no input(s) {', '.join(sorted(missing))}")
    params = {}
    for k, val in (start or {}).items():
        v = info.variable(k, name)
        params[k] = (v.type, val, v.unit)
    return ComponentSpec(name, Path(fmu), tuple(conns), params)


def _fmt(type_: str, value: Any) -> str:
    if type_ == "Real":
        return repr(float(value))
    if type_ == "Integer":
        return str(int(value))
    if type_ == "Boolean":
        return "true" if value else "false"
    return str(value)


def _unit_xml(units: Mapping[str, Mapping[str, int]], ns: str, indent: str) -> list[str]:
    out = [f"{indent}<{ns}:Units>"]
    for u in sorted(units):
        base = " ".join(f'{k}="{e}"' for k, e in units[u].items())
        out.append(f"{indent}  <ssc:Unit name={quoteattr(u)}><ssc:BaseUnit{' ' + base if base else ''}/></ssc:Unit>")
    out.append(f"{indent}</{ns}:Units>")
    return out


def _fmu_units(paths: Iterable[Path]) -> dict[str, dict[str, int]]:
    """Unit definitions (SI base exponents) declared by the FMUs' model descriptions."""
    units: dict[str, dict[str, int]] = {}
    for p in paths:
        md = fmpy.read_model_description(str(p), validate=False)
        for u in md.unitDefinitions:
            base = {}
            if u.baseUnit is not None:
                for k in _SI_BASE:
                    e = getattr(u.baseUnit, k, 0)
                    if e:
                        base[k] = int(e)
            units.setdefault(u.name, base)
    return units


def _used_units(components: Sequence[ComponentSpec]) -> dict[str, dict[str, int]]:
    """The units the connectors and parameters use, with their definitions from the FMUs."""
    defined = _fmu_units(c.fmu for c in components)
    used = {k.unit for s in components for k in s.connectors if k.unit}
    used |= {u for s in components for _, _, u in s.parameters.values() if u}
    missing = sorted(u for u in used if u not in defined)
    if missing:
        raise ValueError(f"units {missing} are not defined by any FMU of the system")
    return {u: defined[u] for u in sorted(used)}


def _sources(components: Sequence[ComponentSpec]) -> dict[str, str]:
    """Archive member of each component's FMU (``resources/<file name>``), by component name."""
    sources, files = {}, {}
    for c in components:
        arc = f"resources/{c.fmu.name}"
        if files.setdefault(arc, Path(c.fmu).resolve()) != Path(c.fmu).resolve():
            raise ValueError(f"two different FMU files are named {c.fmu.name}")
        sources[c.name] = arc
    return sources


def _parameters_xml(c: ComponentSpec, units: Mapping[str, Mapping[str, int]]) -> list[str]:
    """The component's parameter values as an inline ``ssv:ParameterSet``."""
    if not c.parameters:
        return []
    L = ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
         "            <ssd:ParameterValues>",
         f'              <ssv:ParameterSet version="1.0" name={quoteattr(c.name)}>',
         "                <ssv:Parameters>"]
    for pname, (ptype, val, unit) in c.parameters.items():
        u = f" unit={quoteattr(unit)}" if unit and ptype == "Real" else ""
        L.append(f"                  <ssv:Parameter name={quoteattr(pname)}><ssv:{ptype} "
                 f"value={quoteattr(_fmt(ptype, val))}{u}/></ssv:Parameter>")
    L.append("                </ssv:Parameters>")
    used = {u for _, _, u in c.parameters.values() if u}
    if used:
        L += _unit_xml({u: units[u] for u in used}, "ssv", "                ")
    return L + ["              </ssv:ParameterSet>", "            </ssd:ParameterValues>",
                "          </ssd:ParameterBinding>", "        </ssd:ParameterBindings>"]


def _component_xml(c: ComponentSpec, source: str, units: Mapping[str, Mapping[str, int]]) -> list[str]:
    L = [f'      <ssd:Component name={quoteattr(c.name)} type="{FMU_MIME}" source={quoteattr(source)}>',
         "        <ssd:Connectors>"]
    for k in c.connectors:
        unit = f" unit={quoteattr(k.unit)}" if k.unit and k.type == "Real" else ""
        L.append(f'          <ssd:Connector name={quoteattr(k.name)} kind="{k.kind}"><ssc:{k.type}{unit}/></ssd:Connector>')
    L.append("        </ssd:Connectors>")
    return L + _parameters_xml(c, units) + ["      </ssd:Component>"]


def _connections_xml(connections: Sequence[tuple[str, str]]) -> list[str]:
    if not connections:
        return []
    L = ["    <ssd:Connections>"]
    for a, b in connections:
        ea, ca = a.split(".", 1)
        eb, cb = b.split(".", 1)
        L.append(f"      <ssd:Connection startElement={quoteattr(ea)} startConnector={quoteattr(ca)} "
                 f"endElement={quoteattr(eb)} endConnector={quoteattr(cb)}/>")
    return L + ["    </ssd:Connections>"]


def _decimal(x: float) -> str:
    """``x`` as an xs:decimal literal (no exponent: ``1e-05`` -> ``0.00001``) that reads back as ``x``."""
    return format(Decimal(repr(float(x))), "f")


def _oms_annotation_xml(step: float) -> list[str]:
    """OMSimulator's annotation of the top-level system: a fixed-step co-simulation master, step ``step``
    (s). Its schema types the step and the tolerance as xs:decimal, which has no exponent notation."""
    return ["    <ssd:Annotations>",
            f'      <ssc:Annotation type="{OMS_ANNOTATION}">',
            "        <oms:Annotations><oms:SimulationInformation>",
            f'          <oms:FixedStepMaster description="{OMS_MASTER}" stepSize="{_decimal(step)}" '
            f'relativeTolerance="{_decimal(OMS_RELATIVE_TOLERANCE)}"/>',
            "        </oms:SimulationInformation></oms:Annotations>",
            "      </ssc:Annotation>",
            "    </ssd:Annotations>"]


def _experiment_xml(experiment: Experiment) -> list[str]:
    """``ssd:DefaultExperiment`` with the OSP annotation that gives libcosim the step."""
    return [f'  <ssd:DefaultExperiment startTime={quoteattr(repr(float(experiment.start_time)))} '
            f'stopTime={quoteattr(repr(float(experiment.stop_time)))}>',
            "    <ssd:Annotations>",
            f'      <ssc:Annotation type="{OSP_ANNOTATION}">',
            f'        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize={quoteattr(repr(float(experiment.step)))}/>'
            "</osp:Algorithm>",
            "      </ssc:Annotation>",
            "    </ssd:Annotations>",
            "  </ssd:DefaultExperiment>"]


def _ssd_xml(name: str, components: Sequence[ComponentSpec], sources: Mapping[str, str],
             connections: Sequence[tuple[str, str]], experiment: Experiment,
             units: Mapping[str, Mapping[str, int]], description: str) -> str:
    """The text of ``SystemStructure.ssd``."""
    xmlns = " ".join(f'xmlns:{p}="{uri}"' for p, uri in NS.items())
    desc = " description=" + quoteattr(description) if description else ""
    L = ['<?xml version="1.0" encoding="UTF-8"?>',
         f"<ssd:SystemStructureDescription {xmlns}",
         f'  version="1.0" name={quoteattr(name)} generationTool={quoteattr(f"rcm-cosim {__version__}")}>',
         f"  <ssd:System name={quoteattr(name)}{desc}>",
         "    <ssd:Elements>"]
    for c in components:
        L += _component_xml(c, sources[c.name], units)
    L.append("    </ssd:Elements>")
    L += _connections_xml(connections)
    L += _oms_annotation_xml(experiment.step)  # the schema puts ssd:Annotations last in ssd:System
    L.append("  </ssd:System>")
    if units:  # the schema wants at least one Unit in a Units element
        L += _unit_xml(units, "ssd", "  ")
    L += _experiment_xml(experiment)
    L.append("</ssd:SystemStructureDescription>")
    return "\n".join(L) + "\n"


def _ssp_path(out) -> Path:
    """``out`` as the Path of the .ssp file to write, or an ExportError if it names a folder."""
    if str(out).strip() == "" or str(out).endswith(("/", os.sep)) or Path(out).is_dir():
        raise ExportError(f"the .ssp file to write is {str(out)!r}, a folder: give a file name "
                       "(e.g. out/system.ssp)")
    return Path(out)


def _write_archive(out: Path, ssd: str, components: Sequence[ComponentSpec], sources: Mapping[str, str],
                   resources: Mapping[str, bytes]) -> None:
    """Write the zip next to ``out`` and move it into place (no half-written archive under that name, and
    no ``.part`` file left when writing or moving fails or is interrupted)."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExportError(f"cannot make the folder of {out}: {exc.strerror or exc}") from None
    part = out.with_name(out.name + ".part")
    try:
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(SSD_NAME, ssd)
            done = set()
            for c in components:
                if sources[c.name] not in done:
                    z.write(c.fmu, sources[c.name])
                    done.add(sources[c.name])
            for arc, data in resources.items():
                z.writestr(arc, data)
        part.replace(out)
    except BaseException:
        part.unlink(missing_ok=True)
        raise


def write_ssp(out, name: str, components: Sequence[ComponentSpec], connections: Sequence[tuple[str, str]],
              experiment: Experiment, resources: Mapping[str, bytes] | None = None,
              description: str = "") -> Path:
    """Write an SSP 1.0 archive.

    Parameters
    ----------
    out : path-like
        The ``.ssp`` file.
    name : str
        System name.
    components : sequence of ComponentSpec
    connections : sequence of (str, str)
        ``("comp.var", "comp.var")`` pairs, source first (scalar variables).
    experiment : Experiment
        Start and stop time and communication step (s); the step goes into the OSP and OMSimulator
        annotations (module docstring).
    resources : Mapping[str, bytes], optional
        Extra archive members by name (e.g. ``resources/scenario.json``).
    description : str

    Returns
    -------
    pathlib.Path
    """
    out = _ssp_path(out)
    units = _used_units(components)
    sources = _sources(components)
    ssd = _ssd_xml(name, components, sources, connections, experiment, units, description)
    _write_archive(out, ssd, components, sources, resources or {})
    return out


def _plant_components(plan, inputs: Mapping[str, list[str]], q_start, tip) -> list[ComponentSpec]:
    """The plant FMUs of the closed loop's plan, with the start values that make a consistent t = 0."""
    comps = []
    for spec in plan.fmus:
        start = dict(spec.start)
        if spec.name == "lwr":
            start.update({f"q_ref[{i}]": float(q_start[i - 1]) for i in range(1, 8)})
        if spec.name == "organ" and "p_tip[1]" in inputs.get("organ", ()):
            start.update({f"p_tip[{i}]": float(tip[i - 1]) for i in range(1, 4)})
        comps.append(component_from_fmu(spec.name, spec.path, start, inputs.get(spec.name, ())))
    return comps


def _fmu_connections(plan) -> tuple[list[tuple[str, str]], dict[str, list[str]]]:
    """The plan's FMU-to-FMU connections (the reference block is left out) and the connected inputs."""
    inputs: dict[str, list[str]] = {}
    pairs = []
    for a, b in plan.connections:
        if "ref" in (a.component, b.component):
            continue
        pairs.append((a.key, b.key))
        inputs.setdefault(b.component, []).append(b.variable)
    return pairs, inputs


def export_ssp(scenario, out, *, fmus: Mapping[str, Any] | None = None, controller_fmu=None,
               stop_time: float | None = None, python_controller: bool = False) -> Path:
    """Write a scenario's closed loop (plant FMUs, controller FMU, connections, parameters) as SSP 1.0.

    Parameters
    ----------
    scenario : Scenario or str
        A Scenario, a packaged scenario name or a TOML path.
    out : path-like
        The ``.ssp`` file.
    fmus : Mapping[str, path], optional
        Plant FMUs by model name (default: :func:`rcm_cosim.plants.build.ensure_fmus`).
    controller_fmu : path-like, optional
        A controller FMU exported for this scenario (default: exported now).
    python_controller : bool
        Export the PythonFMU controller (:mod:`rcm_cosim.exchange.controller_fmu`, needs a host Python)
        instead of the native one (:mod:`rcm_cosim.exchange.native_fmu`, the default).
    stop_time : float, optional
        Overrides the scenario's run.stop_time in the default experiment (s).

    The connections, start values and parameters are those of :func:`rcm_cosim.app.closedloop.build_system`
    with the controller block replaced by the controller FMU; the reference block (metrics only) is
    left out: :func:`scenario_of` gives back the scenario, from which the reference follows. Two start
    values are added so that every engine starts from the same consistent point: the LWR4plus inputs
    ``q_ref`` at the start configuration and, with the OrganMotion FMU, its inputs ``p_tip`` at the start
    tip position (they only affect outputs at t = 0 before the first exchange).
    """
    _ssp_path(out)  # before the work
    if not isinstance(scenario, scn.Scenario):
        scenario = scn.load(scenario)
    fmus = ensure_fmus() if fmus is None else fmus
    robot = robot_mod.load(scenario.tool_length)
    q_start = closedloop.start_configuration(scenario, robot)
    system, _ = closedloop.build_system(scenario, fmus, robot, q_start)
    kind = scenario.controller.kind
    plan = system.validate()
    pairs, inputs = _fmu_connections(plan)
    _, _, tip, _ = robot_mod.forward(robot, robot.new_data(), q_start)
    comps = _plant_components(plan, inputs, q_start, tip)
    ctrl_start = {k: v for k, v in default_values(kind, scenario, q_start).items()
                  if not k.startswith(("q[", "p_tip[", "u_tool[", "d_", "v_")) and k != "scenario"}
    stop = scenario.stop_time if stop_time is None else float(stop_time)
    meta = {"name": scenario.name, "source": scenario.source, "table": scenario.raw,
            "q_start": [float(v) for v in q_start], "stop_time": stop}
    with tempfile.TemporaryDirectory(prefix="rcm_cosim_ssp_") as tmp:
        if controller_fmu is None and python_controller:
            controller_fmu = export_controller_fmu(kind, tmp, scenario, q_start)
        elif controller_fmu is None:
            controller_fmu = export_native_controller_fmu(kind, tmp, scenario, q_start, fmi_versions=("2.0",))["2.0"]
        comps.append(component_from_fmu("ctrl", controller_fmu, ctrl_start, inputs.get("ctrl", ())))
        return write_ssp(out, scenario.name, comps, pairs, Experiment(0.0, stop, scenario.step),
                         {SCENARIO_RESOURCE: json.dumps(meta, indent=1, default=list).encode()},
                         description=f"rcm-cosim closed loop of scenario {scenario.name} "
                                     f"({kind}, disturbance {scenario.disturbance.kind})")


# ----------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------

_schemas: dict[str, Any] = {}


def _validator(name: str):
    """One of the SSP 1.0 XSD schemas shipped by FMPy (``fmpy/ssp/schema``), parsed once."""
    if name not in _schemas:
        path = Path(fmpy.__file__).parent / "ssp" / "schema" / name
        _schemas[name] = etree.XMLSchema(file=str(path))
    return _schemas[name]


def _q(tag: str) -> str:
    """``"ssd:System"`` -> ``"{namespace}System"`` (lxml's qualified name)."""
    p, t = tag.split(":")
    return f"{{{NS[p]}}}{t}"


def _open_zip(path: Path, problems: list[str]) -> zipfile.ZipFile | None:
    if not path.exists():
        problems.append(f"{path}: file not found")
        return None
    if not zipfile.is_zipfile(path):
        problems.append(f"{path}: not a zip archive (corrupt or not an SSP file)")
        return None
    try:
        z = zipfile.ZipFile(path)
        bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        problems.append(f"{path}: corrupt zip archive: {exc}")
        return None
    except Exception as exc:  # zlib.error and friends from a damaged member
        problems.append(f"{path}: corrupt zip archive: {type(exc).__name__}: {exc}")
        return None
    if bad is not None:
        problems.append(f"{path}: corrupt zip archive: member '{bad}' fails its CRC check")
        z.close()
        return None
    return z


def _parse_value(type_: str, text: str | None):
    if text is None:
        raise ValueError("no value")
    if type_ == "Real":
        v = float(text)
        if not math.isfinite(v):
            raise ValueError(f"{text!r} is not finite")
        return v
    if type_ == "Integer":
        return int(text)
    if type_ == "Boolean":
        if text in ("true", "1"):
            return True
        if text in ("false", "0"):
            return False
        raise ValueError(f"{text!r} is not true/false")
    return text


def _ssd_root(path: Path):
    """The archive's ``SystemStructure.ssd``, parsed and valid against the SSP 1.0 schemas, and its members."""
    problems: list[str] = []
    z = _open_zip(path, problems)
    if z is None:
        raise SSPError(path, problems)
    with z:
        members = tuple(z.namelist())
        if SSD_NAME not in members:
            raise SSPError(path, [f"{path.name}: no {SSD_NAME} at the archive root (members: "
                                  f"{', '.join(members[:8])}{'...' if len(members) > 8 else ''})"])
        data = z.read(SSD_NAME)
    where = f"{path.name}:{SSD_NAME}"
    try:
        root = etree.fromstring(data)
    except etree.XMLSyntaxError as exc:
        raise SSPError(path, [f"{where}: not well-formed XML: {exc}"]) from None
    schema = _validator("SystemStructureDescription.xsd")
    if not schema.validate(root):
        raise SSPError(path, [f"{where} line {e.line}: SSP 1.0 schema (SystemStructureDescription.xsd): "
                              f"{e.message}" for e in schema.error_log])
    ssv_schema = _validator("SystemStructureParameterValues.xsd")
    for ps in root.iter(_q("ssv:ParameterSet")):
        if not ssv_schema.validate(etree.fromstring(etree.tostring(ps))):
            problems += [f"{where} line {ps.sourceline}: ssv:ParameterSet '{ps.get('name')}': SSP 1.0 schema "
                         f"(SystemStructureParameterValues.xsd): {e.message}" for e in ssv_schema.error_log]
    if problems:
        raise SSPError(path, problems)
    return root, members


def _read_connectors(c, where: str, problems: list[str]) -> tuple[Connector, ...]:
    conns = []
    for k in c.iterfind(f"{_q('ssd:Connectors')}/{_q('ssd:Connector')}"):
        typ, unit = None, None
        for t in _TYPES:
            e = k.find(_q(f"ssc:{t}"))
            if e is not None:
                typ, unit = t, e.get("unit")
        if typ is None and len(k) and k[0].tag in (_q("ssc:Enumeration"), _q("ssc:Binary")):
            problems.append(f"{where} line {k.sourceline}: component '{c.get('name')}' connector '{k.get('name')}': "
                            f"type {etree.QName(k[0]).localname} is not supported")
        conns.append(Connector(k.get("name"), k.get("kind"), typ, unit, k.sourceline))
    return tuple(conns)


def _read_parameters(c, where: str, problems: list[str]) -> dict[str, tuple[str, Any, str | None]]:
    """Inline parameter values of a component (bindings from files or with a prefix are reported)."""
    cname = c.get("name")
    params: dict[str, tuple[str, Any, str | None]] = {}
    for b in c.iterfind(f"{_q('ssd:ParameterBindings')}/{_q('ssd:ParameterBinding')}"):
        if b.get("source"):
            problems.append(f"{where} line {b.sourceline}: component '{cname}': parameter binding from "
                            f"file '{b.get('source')}' is not supported (inline ssd:ParameterValues only)")
            continue
        if b.get("prefix"):
            problems.append(f"{where} line {b.sourceline}: component '{cname}': parameter binding prefix "
                            f"'{b.get('prefix')}' is not supported")
        for p in b.iterfind(f"{_q('ssd:ParameterValues')}/{_q('ssv:ParameterSet')}/{_q('ssv:Parameters')}/"
                            f"{_q('ssv:Parameter')}"):
            pname = p.get("name")
            val = p[0] if len(p) else None
            t = etree.QName(val).localname if val is not None else None
            at = f"{where} line {p.sourceline}: component '{cname}' parameter '{pname}'"
            if t not in _TYPES:
                problems.append(f"{at}: type {t} is not supported")
                continue
            try:
                params[pname] = (t, _parse_value(t, val.get("value")), val.get("unit"))
            except ValueError as exc:
                problems.append(f"{at}: bad {t} value: {exc}")
    return params


def _read_connections(system) -> tuple[Connection, ...]:
    conns = []
    for k in system.iterfind(f"{_q('ssd:Connections')}/{_q('ssd:Connection')}"):
        transformed = any(etree.QName(ch).localname.endswith("Transformation") for ch in k)
        conns.append(Connection(k.get("startElement") or "", k.get("startConnector"), k.get("endElement") or "",
                                k.get("endConnector"), k.sourceline, transformed))
    return tuple(conns)


def _read_units(root) -> dict[str, dict[str, int]]:
    units = {}
    for u in root.iterfind(f"{_q('ssd:Units')}/{_q('ssc:Unit')}"):
        bu = u.find(_q("ssc:BaseUnit"))
        units[u.get("name")] = {k: int(v) for k, v in (bu.attrib.items() if bu is not None else ())
                                if k not in ("factor", "offset")}
    return units


def _annotated_steps(root, system) -> dict[str, str]:
    """The communication step as written in each vendor annotation present (text, by annotation type)."""
    steps = {}
    de = root.find(_q("ssd:DefaultExperiment"))
    for a in (de.iterfind(f"{_q('ssd:Annotations')}/{_q('ssc:Annotation')}") if de is not None else ()):
        if a.get("type") == OSP_ANNOTATION:
            for fsa in a.iter(_q("osp:FixedStepAlgorithm")):
                steps[OSP_ANNOTATION] = fsa.get("baseStepSize")
    for a in system.iterfind(f"{_q('ssd:Annotations')}/{_q('ssc:Annotation')}"):
        if a.get("type") == OMS_ANNOTATION:
            for fsm in a.iter(_q("oms:FixedStepMaster")):
                steps[OMS_ANNOTATION] = fsm.get("stepSize")
    return steps


def _read_experiment(root, system, where: str, problems: list[str]) -> Experiment | None:
    """Start and stop time of ``ssd:DefaultExperiment`` and the step of its vendor annotations."""
    de = root.find(_q("ssd:DefaultExperiment"))
    if de is None:
        return None
    try:
        start = float(de.get("startTime", "0"))
        stop = float(de.get("stopTime")) if de.get("stopTime") is not None else math.nan
        steps = {k: float(v) for k, v in _annotated_steps(root, system).items() if v is not None}
    except ValueError as exc:
        problems.append(f"{where} line {de.sourceline}: ssd:DefaultExperiment: {exc}")
        return None
    h = steps.get(OSP_ANNOTATION, steps.get(OMS_ANNOTATION, math.nan))
    if len(steps) == 2 and not abs(steps[OSP_ANNOTATION] - steps[OMS_ANNOTATION]) <= GRID_TOL * abs(h):
        problems.append(f"{where}: the communication steps of the annotations differ: {OSP_ANNOTATION} "
                        f"baseStepSize {steps[OSP_ANNOTATION]!r} s, {OMS_ANNOTATION} stepSize "
                        f"{steps[OMS_ANNOTATION]!r} s")
    return Experiment(start, stop, h)


def read_ssp(path) -> SSPDescription:
    """Read an SSP archive's system description, validated against the SSP 1.0 XSD schemas.

    Raises
    ------
    SSPError
        Corrupt archive, missing or invalid ``SystemStructure.ssd`` (schema errors with line numbers),
        or an element this reader does not support (nested systems, parameter files...).
    """
    path = Path(path).expanduser().resolve()
    root, members = _ssd_root(path)
    where = f"{path.name}:{SSD_NAME}"
    problems: list[str] = []
    system = root.find(_q("ssd:System"))
    if system.find(f"{_q('ssd:Elements')}/{_q('ssd:System')}") is not None:
        problems.append(f"{where} line {system.sourceline}: nested ssd:System elements are not supported")
    comps = tuple(Component(c.get("name"), c.get("source"), c.get("type"), _read_connectors(c, where, problems),
                            _read_parameters(c, where, problems), c.sourceline)
                  for c in system.iterfind(f"{_q('ssd:Elements')}/{_q('ssd:Component')}"))
    exp = _read_experiment(root, system, where, problems)
    if problems:
        raise SSPError(path, problems)
    return SSPDescription(path, root.get("name"), system.get("name"), comps, _read_connections(system), exp,
                          _read_units(root), members)


# ----------------------------------------------------------------------------------------------
# checking
# ----------------------------------------------------------------------------------------------


class _Unusable(Exception):
    """A component's FMU cannot be checked further; the message is the problem to report."""


def _platform_binary(fmu_zip: zipfile.ZipFile, identifier: str) -> tuple[str, list[str]]:
    """(expected member, binary folders present) for this platform."""
    want = f"binaries/{fmpy.platform}/{identifier}{fmpy.sharedLibraryExtension}"
    present = sorted({n.split("/")[1] for n in fmu_zip.namelist() if n.startswith("binaries/") and n.count("/") >= 2})
    return want, present


def _check_kind(info: ModelInfo, fz: zipfile.ZipFile, at: str, source: str) -> None:
    """An FMI 2.0 Co-Simulation FMU with a binary for this platform, else :class:`_Unusable`."""
    if not info.fmi_version.startswith("2."):
        raise _Unusable(f"{at}: source '{source}' is FMI {info.fmi_version}; SSP 1.0 components must be FMI 2.0 "
                        "Co-Simulation FMUs here (an FMI 3.0 FMU runs in a System: System.add_fmu)")
    if info.cs_identifier is None:
        raise _Unusable(f"{at}: source '{source}' has no Co-Simulation interface; Model Exchange components of an "
                        "SSP are not supported (a Model Exchange FMU runs in a System: System.add_fmu with an "
                        "integrator)")
    want, present = _platform_binary(fz, info.cs_identifier)
    if want not in fz.namelist():
        raise _Unusable(f"{at}: source '{source}' has no binary for this platform ({want}); "
                        f"it has binaries for: {', '.join(present) or 'none'}")


def _component_fmu(z: zipfile.ZipFile, c: Component, at: str, members: set[str], tmp: str) -> tuple[ModelInfo, Path]:
    """The component's FMU, copied to ``tmp``, and its model description; :class:`_Unusable` if it has none."""
    if c.type not in (None, FMU_MIME):
        raise _Unusable(f"{at}: type '{c.type}' is not supported (FMUs only, {FMU_MIME})")
    src = (c.source or "").lstrip("./")
    if src not in members:
        raise _Unusable(f"{at}: source '{c.source}' is not in the archive")
    data = z.read(src)
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise _Unusable(f"{at}: source '{c.source}' is not a zip archive (corrupt FMU)")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as fz:
            bad = fz.testzip()
            if bad is not None:
                raise _Unusable(f"{at}: source '{c.source}' is a corrupt FMU: member '{bad}' fails its CRC check")
            fmu_file = Path(tmp) / f"{c.name}.fmu"
            fmu_file.write_bytes(data)
            try:
                info = describe(fmu_file)
            except CosimError as exc:
                raise _Unusable(f"{at}: source '{c.source}': {exc}") from None
            _check_kind(info, fz, at, c.source)
    except zipfile.BadZipFile as exc:
        raise _Unusable(f"{at}: source '{c.source}' is a corrupt FMU: {exc}") from None
    return info, fmu_file


def _check_connectors(c: Component, info: ModelInfo, where: str, units: Mapping[str, Any]) -> list[str]:
    """Each connector names a variable of the FMU with the same causality, type and unit."""
    problems = []
    for k in c.connectors:
        kat = f"{where} line {k.line}: component '{c.name}' connector '{k.name}'"
        v = info.variables.get(k.name)
        if v is None:
            problems.append(f"{kat}: FMU {c.source} has no variable '{k.name}'{close_matches(k.name, info.variables)}")
            continue
        if k.kind != v.causality and not (k.kind == "parameter" and v.causality == "parameter"):
            problems.append(f"{kat}: kind '{k.kind}' but the FMU variable has causality '{v.causality}'")
        if k.type is not None and k.type != v.type:
            problems.append(f"{kat}: type {k.type} but the FMU variable is {v.type}")
        if k.unit and v.unit and k.unit != v.unit:
            problems.append(f"{kat}: unit mismatch, connector [{k.unit}] but the FMU variable is [{v.unit}]")
        if k.unit and k.unit not in units:
            problems.append(f"{kat}: unit '{k.unit}' is not defined in ssd:Units")
    return problems


def _check_parameters(c: Component, info: ModelInfo, fmu_file: Path, at: str, where: str) -> list[str]:
    """Each parameter value names a settable FMU variable and has its type and unit; the controller FMU's
    own checks of its parameter values (PythonFMU: :func:`rcm_cosim.exchange.controller_fmu.check_parameters`;
    native: :func:`rcm_cosim.exchange.native_fmu.check_parameters`, which initialises one instance)."""
    values = {k: v for k, (_, v, _) in c.parameters.items()}
    problems = [f"{at}: source '{c.source}': {p}"
                for p in check_parameters(fmu_file, values) + native_fmu.check_parameters(fmu_file, values)]
    for pname, (ptype, _, unit) in c.parameters.items():
        pat = f"{where}: component '{c.name}' parameter '{pname}'"
        v = info.variables.get(pname)
        if v is None:
            problems.append(f"{pat}: FMU {c.source} has no variable '{pname}'{close_matches(pname, info.variables)}")
            continue
        if not v.settable_before_init:
            problems.append(f"{pat}: the FMU variable (causality {v.causality}, variability {v.variability}) "
                            "cannot be given a value")
        if ptype != v.type:
            problems.append(f"{pat}: {ptype} value for the FMU's {v.type} variable")
        if unit and v.unit and unit != v.unit:
            problems.append(f"{pat}: unit mismatch, value in [{unit}] but the FMU variable is [{v.unit}]")
    return problems


def _check_components(desc: SSPDescription, where: str) -> tuple[dict[str, ModelInfo], list[str]]:
    """Model descriptions of the usable components, and the problems of all of them."""
    names = [c.name for c in desc.components]
    problems = [f"{where}: component name '{n}' is used more than once"
                for n in sorted({n for n in names if names.count(n) > 1})]
    infos: dict[str, ModelInfo] = {}
    members = set(desc.members)
    with zipfile.ZipFile(desc.path) as z, tempfile.TemporaryDirectory(prefix="rcm_cosim_sspcheck_") as tmp:
        for c in desc.components:
            at = f"{where} line {c.line}: component '{c.name}'"
            try:
                info, fmu_file = _component_fmu(z, c, at, members, tmp)
            except _Unusable as exc:
                problems.append(str(exc))
                continue
            infos[c.name] = info
            problems += _check_connectors(c, info, where, desc.units)
            problems += _check_parameters(c, info, fmu_file, at, where)
    return infos, problems


def _connection_end(elem: str, conn: str, comps: Mapping[str, Component], infos: Mapping[str, ModelInfo],
                    at: str, problems: list[str]) -> tuple[Component, Connector] | None:
    """The component and connector at one end of a connection, or None (problem reported)."""
    if not elem:
        problems.append(f"{at}: connections to the system's own connectors are not supported")
        return None
    comp = comps.get(elem)
    if comp is None:
        problems.append(f"{at}: no component '{elem}'{close_matches(elem, comps)}")
        return None
    decl = {x.name: x for x in comp.connectors}
    if conn not in decl:
        info = infos.get(elem)
        hint = "" if info is None or conn in info.variables else \
            f" and its FMU has no variable '{conn}'{close_matches(conn, info.variables)}"
        problems.append(f"{at}: component '{elem}' has no connector '{conn}'{hint}")
        return None
    return comp, decl[conn]


def _check_link(a_end, b_end, infos: Mapping[str, ModelInfo], at: str) -> list[str] | None:
    """Output to input, equal units, compatible types (Integer and Boolean are exchanged as integers);
    None when an end's FMU or variable is missing (a problem already reported)."""
    (ca, a), (cb, b) = a_end, b_end
    ia, ib = infos.get(ca.name), infos.get(cb.name)
    if ia is None or ib is None:
        return None
    va, vb = ia.variables.get(a.name), ib.variables.get(b.name)
    if va is None or vb is None:
        return None
    problems = []
    if va.causality != "output":
        problems.append(f"{at}: start '{ca.name}.{a.name}' has causality '{va.causality}', not output")
    if vb.causality != "input":
        problems.append(f"{at}: end '{cb.name}.{b.name}' has causality '{vb.causality}', not input")
    ua, ub = a.unit or va.unit, b.unit or vb.unit
    if ua and ub and ua != ub:
        problems.append(f"{at}: unit mismatch, '{ca.name}.{a.name}' is [{ua}] but '{cb.name}.{b.name}' is [{ub}]")
    if va.type != vb.type and not {va.type, vb.type} <= {"Integer", "Boolean"}:
        problems.append(f"{at}: type mismatch, {va.type} -> {vb.type}")
    return problems


def _check_connections(desc: SSPDescription, infos: Mapping[str, ModelInfo], where: str) -> list[str]:
    comps = {c.name: c for c in desc.components}
    driven: dict[str, str] = {}
    problems: list[str] = []
    for k in desc.connections:
        at = f"{where} line {k.line}: connection {k.label}"
        if k.transformed:
            problems.append(f"{at}: transformations on connections are not supported")
        a_end = _connection_end(k.start_element, k.start_connector, comps, infos, at, problems)
        b_end = _connection_end(k.end_element, k.end_connector, comps, infos, at, problems)
        if a_end is None or b_end is None:
            continue
        link = _check_link(a_end, b_end, infos, at)
        if link is None:
            continue
        problems += link
        src, key = f"{a_end[0].name}.{a_end[1].name}", f"{b_end[0].name}.{b_end[1].name}"
        if key in driven:
            problems.append(f"{at}: input '{key}' is already driven by '{driven[key]}'")
        driven[key] = src
    return problems


def _check_experiment(e: Experiment | None, where: str) -> list[str]:
    """A default experiment with a positive span and a communication step that divides it."""
    if e is None:
        return [f"{where}: no ssd:DefaultExperiment (start, stop time and step are needed)"]
    problems = []
    if not math.isfinite(e.stop_time) or not e.stop_time > e.start_time:
        problems.append(f"{where}: ssd:DefaultExperiment: stopTime {e.stop_time!r} s must be after startTime "
                        f"{e.start_time!r} s")
    if not (math.isfinite(e.step) and e.step > 0):
        problems.append(f"{where}: ssd:DefaultExperiment: no communication step (annotation {OSP_ANNOTATION}, "
                        f"osp:FixedStepAlgorithm baseStepSize, or {OMS_ANNOTATION}, oms:FixedStepMaster stepSize)")
    if not problems:
        try:
            time_grid(e.start_time, e.stop_time, e.step)
        except CosimError:
            problems.append(f"{where}: ssd:DefaultExperiment: the span {e.stop_time - e.start_time!r} s is not a "
                            f"multiple of the step {e.step!r} s")
    return problems


def check_ssp(path, extract_dir=None) -> SSPDescription:
    """Validate an SSP archive completely (schemas, FMUs, connectors, connections, parameters, experiment).

    Parameters
    ----------
    path : path-like
    extract_dir : path-like, optional
        Unused here; accepted for symmetry with :func:`load_ssp`.

    Returns
    -------
    SSPDescription

    Raises
    ------
    SSPError
        Listing every problem, each naming the file, line and element.
    """
    desc = read_ssp(path)
    where = f"{desc.path.name}:{SSD_NAME}"
    infos, problems = _check_components(desc, where)
    problems += _check_connections(desc, infos, where)
    problems += _check_experiment(desc.experiment, where)
    if problems:
        raise SSPError(desc.path, problems)
    return desc


# ----------------------------------------------------------------------------------------------
# loading and running in our master
# ----------------------------------------------------------------------------------------------


def extract(path, extract_dir=None) -> Path:
    """Extract an SSP archive (by default into a per-content folder under the temp directory)."""
    path = Path(path).expanduser().resolve()
    if extract_dir is None:
        h = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
        extract_dir = Path(tempfile.gettempdir()) / "rcm_cosim_ssp" / h
        if (extract_dir / SSD_NAME).is_file():
            return extract_dir
    extract_dir = Path(extract_dir)
    extract_dir.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path) as z:
        for m in z.namelist():
            target = (extract_dir / m).resolve()
            if not str(target).startswith(str(extract_dir.resolve())):
                raise SSPError(path, [f"{path.name}: member '{m}' would be extracted outside the folder"])
        z.extractall(extract_dir)
    return extract_dir


def load_ssp(path, extract_dir=None, record_outputs: bool = True) -> System:
    """An SSP archive as a :class:`~rcm_cosim.cosim.system.System` (checked first, see :func:`check_ssp`).

    Parameters
    ----------
    path : path-like
    extract_dir : path-like, optional
        Where the FMUs are extracted (default: a folder per archive content under the temp directory).
    record_outputs : bool
        Record every output connector (else only the connected ones are read).

    Returns
    -------
    System
        FMU instances named as the components, their parameter values as start values, the
        connections; run it with ``Master().run(system, e.stop_time, e.step, t0=e.start_time)`` where
        ``e = experiment(path)``.
    """
    desc = check_ssp(path)
    root = extract(desc.path, extract_dir)
    s = System(desc.system or desc.name or desc.path.stem)
    for c in desc.components:
        s.add_fmu(c.name, root / c.source.lstrip("./"), {k: v for k, (_, v, _) in c.parameters.items()})
    for k in desc.connections:
        s.connect(f"{k.start_element}.{k.start_connector}", f"{k.end_element}.{k.end_connector}")
    if record_outputs:
        for c in desc.components:
            s.record(*(f"{c.name}.{k.name}" for k in c.connectors if k.kind == "output"))
    return s


def experiment(path) -> Experiment:
    """The SSP's default experiment (start, stop time and communication step, s)."""
    e = read_ssp(path).experiment
    if e is None or not math.isfinite(e.step) or not math.isfinite(e.stop_time):
        raise SSPError(path, [f"{Path(path).name}:{SSD_NAME}: no complete ssd:DefaultExperiment (stopTime and a "
                              f"step: the {OSP_ANNOTATION} baseStepSize or {OMS_ANNOTATION} stepSize annotation)"])
    return e


def scenario_of(path):
    """The scenario an SSP was exported from (``resources/scenario.json``), or None if it has none.

    Returns
    -------
    tuple (Scenario, dict) or None
        The scenario and the stored metadata (``q_start``...).
    """
    path = Path(path)
    problems: list[str] = []
    z = _open_zip(path, problems)
    if z is None:
        raise SSPError(path, problems)
    with z:
        if SCENARIO_RESOURCE not in z.namelist():
            return None
        try:
            meta = json.loads(z.read(SCENARIO_RESOURCE))
        except ValueError as exc:
            raise SSPError(path, [f"{path.name}:{SCENARIO_RESOURCE}: not valid JSON: {exc}"]) from None
    return scn.from_table(meta["table"], source=f"{meta['source']} (from {path.name})"), meta


_METRIC_SIGNALS = ("lwr.p_tip", "lwr.u_tool", "organ.d_tissue", "organ.d_trocar")


def run_ssp(path, out_dir=None, stop_time: float | None = None, progress: Any = False):
    """Run an SSP archive with our master (what ``rcm-cosim run system.ssp`` does).

    Parameters
    ----------
    path : path-like
    out_dir : path-like, optional
        Folder for signals.csv (streamed by the master) and summary.json.
    stop_time : float, optional
        Overrides the SSP's default stop time (s).
    progress : {"auto", True, False}

    Returns
    -------
    recording : rcm_cosim.cosim.recording.Recording
    metrics : rcm_cosim.app.metrics.Metrics or None
        The paper's metrics when the SSP carries its scenario (``resources/scenario.json``).
    """
    system = load_ssp(path)
    e = experiment(path)
    stop = e.stop_time if stop_time is None else float(stop_time)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    rec = Master(progress=progress).run(system, stop, e.step, t0=e.start_time, out_dir=out_dir)
    metrics = None
    found = scenario_of(path)
    if found is not None:
        names = [n for n in rec.names if n.startswith(_METRIC_SIGNALS)]
        full = rec.all_rows(names)  # a long run keeps a decimated copy in memory: read these columns
        metrics = metrics_of(Trace("master", np.asarray(full.time), {n: np.asarray(full[n]) for n in names}),
                             found[0])
    if out_dir is not None:
        summary = {"ssp": str(Path(path).resolve()), "start_time": e.start_time, "stop_time": stop, "step": e.step,
                   "samples": len(rec), **(metrics.as_dict() if metrics is not None else {})}
        (Path(out_dir) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return rec, metrics
