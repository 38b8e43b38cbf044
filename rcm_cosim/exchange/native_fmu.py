"""The controller as a native FMU: C only, no Python in the host (FMI 2.0 and 3.0 Co-Simulation).

``export_native_controller_fmu("mpc-fuzzy", "out/")`` writes ``out/MPCFuzzyController.fmu`` (FMI 2.0) and
``out/fmi3/MPCFuzzyController.fmu`` (FMI 3.0); ``mpc``: ``MPCController``, ``decoupled``:
``DecoupledController``. The FMU is built like the plants (:func:`rcm_cosim.plants.build.build_fmu` on a
generated model folder: the plumbing of ``rcm_cosim/plants/sources/common``, its sources inside, a content
hash) from

- ``sources/controller_fmu.c``: a thin wrapper (sampling, hold, delay, parameter checks) around
- the one compiled controller core ``rcm_cosim/native/sources/ctrl.c`` with the plants' ``dynamics.c``
  (the same code the Python blocks call through :mod:`rcm_cosim.native.controller`), and
- ``ctrl_config.c``, generated here: the core's ``CtrlParams`` as the Python block builds them from the
  scenario (:func:`rcm_cosim.exchange.controller_fmu.build_block`), the map of the core's inputs onto
  the FMU's variables, the list of parameters fixed at export and the schema's bounds of the tunable ones.

Why a generated C file and not FMU parameters for the frozen values: they are thousands of numbers (the
MPC gain rows and, for the bounded MPC, the QP matrices ``H``, ``G^T Qbar``, ``F``; the fuzzy centres), most
of them derived from a few weights by an offline computation (:func:`rcm_cosim.laws.mpc.gains`) that
needs Python; as FMU variables they would be thousands of parameters a host could set to inconsistent
values. Compiled in, they are exact (round-trip literals), readable in ``sources/ctrl_config.c``, and
covered by the content hash.

Interface: the PythonFMU controller's (:mod:`rcm_cosim.exchange.controller_fmu`: same names, units,
value order, timing, delay and initial outputs) so that SSPs and tests can swap one for the other, except
that the ``scenario`` String parameter is absent (the scenario is compiled in) and the MPC kinds have
three more parameters ``ik.damping`` (m), ``ik.sigma_min`` and ``ik.k_null``. Parameters:

- tunable at initialisation (checked at ``fmi2ExitInitializationMode`` / ``fmi3ExitInitializationMode``,
  which returns an error naming the parameter and the value): ``delay``, ``q_start[1..7]`` (within the
  joint limits), ``mpc.feedforward``, ``fuzzy.gamma``, ``fuzzy.M_theta``, ``fuzzy.P``, ``fuzzy.gain_cap``,
  ``ik.*``, every ``decoupled.*``; their lower bounds are the scenario schema's;
- fixed at export (:data:`FIXED`): ``dt``, ``mpc.p``, ``mpc.M``, ``mpc.q``, ``mpc.r``, ``mpc.v_max``,
  ``mpc.w_max`` (the offline MPC gains), ``fuzzy.n_sets``, ``fuzzy.overlap``, ``fuzzy.range_margin`` (the
  fuzzy sets): they are FMU parameters whose start is the exported value, kept so that an SSP written
  for the PythonFMU sets them; a different value is refused at the end of initialisation.

Errors: a failed sample (a non-finite input, an IK failure, ...) makes ``fmi2DoStep`` return
``fmi2Error`` after logging the core's message (which names the input and the time).

The FMU declares Co-Simulation only, without FMU state get/set (description.json ``co_simulation_only``):
a sampled controller has no Model Exchange meaning, and the plumbing's FMU state holds the variables, not
the controller's internal state (virtual tool, fuzzy weights). The binary still has those FMI functions
(the plumbing's), which a host must not call for a capability the model description denies.
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
import shutil
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import fmpy
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

from rcm_cosim.exchange import controller_fmu as cfmu
from rcm_cosim.native import build as native_build
from rcm_cosim.native import controller as native
from rcm_cosim.plants import build as plants_build
from rcm_cosim.plants.cgen import c_num
from rcm_cosim.plants.compiler import stamp_of
from rcm_cosim.scenario import schema

__all__ = ["FIXED", "MARKER", "check_parameters", "export_native_controller_fmu", "model_folder_files"]

#: FMU parameters fixed at export (their change needs the offline computation in Python).
FIXED = ("dt", "mpc.p", "mpc.M", "mpc.q", "mpc.r", "mpc.v_max", "mpc.w_max", "fuzzy.n_sets", "fuzzy.overlap",
         "fuzzy.range_margin")

#: The IK settings the MPC kinds' FMU exposes, FMU name -> CtrlParams field; unit, text and bound are the
#: scenario schema's (``controller.ik.*``).
IK_PARAMETERS = {"ik.damping": "damping", "ik.sigma_min": "sigma_min", "ik.k_null": "k_null"}

_WRAPPER = Path(__file__).resolve().parent / "sources" / "controller_fmu.c"


def _base(name: str) -> tuple[str, int | None]:
    """``"q[3]"`` -> ``("q", 3)``; ``"dt"`` -> ``("dt", None)``."""
    if name.endswith("]"):
        base, _, idx = name[:-1].partition("[")
        return base, int(idx)
    return name, None


def _bounds(kind: str) -> dict[str, tuple[float, bool]]:
    """Scalar FMU parameter -> (lower bound, strict) from the scenario schema (the fields marked ``fmu``
    and, for the MPC kinds, ``controller.ik.*`` of :data:`IK_PARAMETERS`)."""
    out = {}
    fields = [(p.name, p.spec) for p in schema.fmu_fields(kind)]
    if kind in schema.MPC_KINDS:
        fields += [(name, schema.lookup(f"controller.{name}")) for name in IK_PARAMETERS]
    for pname, f in fields:
        n = f.size if f.kind in ("vector", "per_axis") else None
        for k in range(n or 1):
            name = pname if n is None else f"{pname}[{k + 1}]"
            gt = f.gt[k] if isinstance(f.gt, tuple) else f.gt
            ge = f.ge[k] if isinstance(f.ge, tuple) else f.ge
            if gt is not None:
                out[name] = (float(gt), True)
            elif ge is not None:
                out[name] = (float(ge), False)
    return out


def _rows(kind: str, start: dict, params: native.CtrlParams) -> list[dict]:
    """The rows of variables.json: the PythonFMU controller's variables (without ``scenario``) and ``ik.*``.

    An array is one row, unless its elements have different units (the plane rates: m/s, m/s, rad/s):
    then one row per element."""
    rows: list[dict] = [{"name": "time", "causality": "independent", "unit": "s", "description": "Simulation time"}]
    groups: dict[str, list] = {}
    for s in cfmu.interface(kind):
        if s.name != "scenario":
            groups.setdefault(_base(s.name)[0], []).append(s)
    for base, items in groups.items():
        if _base(items[0].name)[1] is not None and len({s.unit for s in items}) == 1:
            rows.append(_row(base, items, start))
        else:
            rows += [_row(s.name, [s], start) for s in items]
    if kind in schema.MPC_KINDS:
        for name, fld in IK_PARAMETERS.items():
            f = schema.lookup(f"controller.{name}")
            rows.append({"name": name, "causality": "parameter", "variability": "fixed", "unit": f.unit,
                         "description": f"{f.doc} (tunable at initialisation)", "start": getattr(params, fld)})
    return rows


def _row(name: str, items: list, start: dict) -> dict:
    """One row of variables.json for the scalars ``items`` (several: an array ``name[1..n]``)."""
    s0 = items[0]
    base = _base(s0.name)[0]
    text = s0.description.rsplit(" (", 1)[0] if len(items) > 1 else s0.description
    row = {"name": name, "type": s0.type, "causality": s0.causality, "unit": s0.unit or "1"}
    if len(items) > 1:
        row["size"] = len(items)
    if s0.causality == "output":
        row.update(variability="discrete", dependencies=[], initial_dependencies=["q_start"])
    else:
        vals = [start[s.name] for s in items]
        row["start"] = vals if len(items) > 1 else vals[0]
    if s0.causality == "parameter":
        row["variability"] = "fixed"
        text += " (fixed at export)" if base in FIXED else " (tunable at initialisation)"
    row["description"] = text
    return row


# ----------------------------------------------------------------------------------------------
# the generated C configuration
# ----------------------------------------------------------------------------------------------


def _c_double(x: float) -> str:
    """A C99 literal of ``x`` that round-trips (infinities through math.h's INFINITY)."""
    x = float(x)
    if math.isnan(x):
        raise cfmu.ExportError("the controller's frozen parameters hold a NaN")
    if math.isinf(x):
        return "INFINITY" if x > 0 else "-INFINITY"
    return c_num(x)


def _params_c(params: native.CtrlParams) -> list[str]:
    """Body of ``ctrl_config_params``: every field of the core's CtrlParams (trailing zeros left out)."""
    lines = ["    memset(c, 0, sizeof *c);"]
    for name, ctype in params._fields_:
        value = getattr(params, name)
        if ctype is ctypes.c_int:
            lines.append(f"    c->{name} = {int(value)};")
        elif ctype is ctypes.c_double:
            lines.append(f"    c->{name} = {_c_double(value)};")
        else:
            vals = list(value)
            while vals and vals[-1] == 0.0:
                vals.pop()
            if vals:
                body = ",".join(_c_double(v) for v in vals)
                lines += [f"    {{ static const double v[{len(vals)}] = {{{body}}};",
                          f"      memcpy(c->{name}, v, sizeof v); }}"]
    return lines


def _index_list(name: str, values: list[int], ctype: str = "int") -> list[str]:
    body = ", ".join(map(str, values)) or "0"
    return [f"const {ctype} {name}[{max(len(values), 1)}] = {{{body}}};"]


def config_sources(kind: str, block, spec) -> dict[str, str]:
    """``ctrl_config.h`` and ``ctrl_config.c`` of one export: the frozen CtrlParams of ``block`` (the Python
    block built from the scenario), its inputs as FMU Real indices, the parameters fixed at export and the
    bounds of the tunable ones.

    ``spec`` is the model's :class:`rcm_cosim.plants.spec.ModelSpec` (the value references)."""
    vr = {v.name: v for v in spec.variables}
    fixed = [v for v in spec.variables if v.causality == "parameter" and _base(v.name)[0] in FIXED]
    fixed_real = [v.value_reference for v in fixed if v.type == "Real"]
    fixed_int = [v.value_reference for v in fixed if v.type == "Integer"]
    bound_rows = [f"    {{{vr[n].value_reference}, {_c_double(b)}, {int(strict)}}}, /* {n} */"
                  for n, (b, strict) in _bounds(kind).items() if n in vr and _base(n)[0] not in FIXED
                  and vr[n].type == "Real"]
    counts = {"INPUTS": len(block.input_names), "OUTPUTS": len(block.output_names), "FIXED_REAL": len(fixed_real),
              "FIXED_INTEGER": len(fixed_int), "BOUNDS": len(bound_rows)}
    c = [_GENERATED, "#include <math.h>", "#include <string.h>", "", '#include "ctrl_config.h"', "",
         "void ctrl_config_params(CtrlParams *c)", "{"]
    c += _params_c(block.core.model.params) + ["}", ""]
    c += _index_list("CTRL_CFG_INPUTS", [vr[n].value_reference for n in block.input_names]) + [""]
    c += _index_list("CTRL_CFG_FIXED_REAL", fixed_real)
    c += _index_list("CTRL_CFG_FIXED_INTEGER", fixed_int) + [""]
    c += [f"const CtrlBound CTRL_CFG_BOUNDS[{max(len(bound_rows), 1)}] = {{"]
    c += (bound_rows or ["    {0, 0.0, 0}"]) + ["};", ""]
    return {"ctrl_config.h": _config_header(counts), "ctrl_config.c": "\n".join(c)}


_GENERATED = "/* Generated by rcm_cosim.exchange.native_fmu at export; do not edit. */"


def _config_header(counts: dict[str, int]) -> str:
    """``ctrl_config.h``: the counts (``CTRL_CFG_N_<NAME>``) and the declarations."""
    h = [_GENERATED, "#ifndef CTRL_CONFIG_H", "#define CTRL_CONFIG_H", "", '#include "ctrl.h"', ""]
    h += [f"#define CTRL_CFG_N_{name} {n}" for name, n in counts.items()]
    h += ["", "/* A lower bound of a tunable Real parameter: value > bound (strict) or >= bound. */",
          "typedef struct {", "    int index;", "    double bound;", "    int strict;", "} CtrlBound;", "",
          "/* The controller's parameters frozen at export (the Python block's, from the scenario). */",
          "void ctrl_config_params(CtrlParams *c);", "",
          "extern const int CTRL_CFG_INPUTS[];        /* Real index of each core input */",
          "extern const int CTRL_CFG_FIXED_REAL[];    /* Real parameters fixed at export */",
          "extern const int CTRL_CFG_FIXED_INTEGER[]; /* Integer parameters fixed at export */",
          "extern const CtrlBound CTRL_CFG_BOUNDS[];", "", "#endif", ""]
    return "\n".join(h)


# ----------------------------------------------------------------------------------------------
# the model folder and the build
# ----------------------------------------------------------------------------------------------


def _core_sources() -> dict[str, Path]:
    """The C files of the wrapper and the core (the plants' dynamics) by file name."""
    own = Path(native_build.__file__).resolve().parent / "sources"
    plant = plants_build.source_dir() / "LWR4plus"
    files = {"controller_fmu.c": _WRAPPER}
    files.update({n: own / n for n in native_build.OWN_FILES})
    files.update({n: plant / n for n in native_build.PLANT_FILES})
    return files


def _description(kind: str, scenario) -> dict:
    model = cfmu.MODEL_NAMES[kind]
    return {
        "name": model,
        "description": (f"rcm-cosim {kind} controller, native (C, no Python needed by the host): the compiled "
                        f"controller core with the frozen values of scenario {scenario.name} (path, RCM point, "
                        "MPC gains computed offline, fuzzy sets, IK and servo settings). Tunable at "
                        "initialisation: delay, q_start, mpc.feedforward, fuzzy.gamma/M_theta/P/gain_cap, ik.*, "
                        "decoupled.*. Fixed at export (their change needs the offline gain computation): "
                        f"{', '.join(FIXED)}. Use as Co-Simulation."),
        "default_experiment": {"start": 0.0, "stop": float(scenario.stop_time), "step": float(scenario.step)},
        "event_indicators": 0, "internal_step": None, "cs_step": "model", "co_simulation_only": True,
        "sources": sorted(_core_sources()) + ["ctrl_config.c", "ctrl_config.h"],
        "generated": ["lwr4plus"],
        "frames": "All vectors are in the robot base frame.",
        "equations": ["Per sample: one call of ctrl_step of the compiled controller core "
                      "(rcm_cosim/native/sources/ctrl.c), the same code the Python blocks run."],
        "assumptions": ["The MPC gains, fuzzy sets, path and RCM point are those of the scenario at export."],
        "references": [],
    }


def model_folder_files(kind: str, scenario=None, q_start=None) -> dict[str, str]:
    """The files of the generated model folder of one export (name -> text): description.json, variables.json,
    the wrapper, the core and ``ctrl_config.{c,h}``."""
    scenario = cfmu._export_scenario(kind, scenario)
    q_start = cfmu._export_q_start(scenario, q_start)
    table, source = cfmu.scenario_table(kind, scenario.raw, {}, "native controller FMU")
    block, _ = cfmu.build_block(kind, table, source, q_start)
    params = block.core.model.params
    start = cfmu.default_values(kind, scenario, q_start)
    files = {"description.json": json.dumps(_description(kind, scenario), indent=1),
             "variables.json": json.dumps({"variables": _rows(kind, start, params)}, indent=1)}
    files.update({n: p.read_text(encoding="utf-8") for n, p in _core_sources().items()})
    with tempfile.TemporaryDirectory(prefix="rcm_cosim_ctrl_spec_") as tmp:
        folder = _write_folder(Path(tmp), cfmu.MODEL_NAMES[kind], files, placeholder=True)
        spec = plants_build.load_spec(folder)
    files.update(config_sources(kind, block, spec))
    return files


def _write_folder(root: Path, model: str, files: dict[str, str], placeholder: bool = False) -> Path:
    folder = root / model
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        (folder / name).write_text(text, encoding="utf-8")
    if placeholder:  # the spec check wants every named source present; the config is made from the spec
        for name in ("ctrl_config.c", "ctrl_config.h"):
            (folder / name).touch()
    return folder


def cache_dir() -> Path:
    """Where the native controller FMUs are built and cached: ``controllers/`` in the plants' FMU folder."""
    return plants_build.default_out_dir() / "controllers"


def export_native_controller_fmu(kind: str, out_dir, scenario=None, q_start=None, *,
                                 fmi_versions=plants_build.FMI_VERSIONS, validate: bool = True) -> dict[str, Path]:
    """Write the native controller FMU of ``kind``: ``<out_dir>/<Model>.fmu`` (FMI 2.0) and
    ``<out_dir>/fmi3/<Model>.fmu`` (FMI 3.0).

    Parameters
    ----------
    kind : {"mpc-fuzzy", "mpc", "decoupled"}
    out_dir : path-like
        Output folder (created if needed).
    scenario : Scenario, str or None
        The scenario whose controller is frozen in (default as
        :func:`rcm_cosim.exchange.controller_fmu.export_controller_fmu`).
    q_start : array_like, shape (7,), optional
        Start joint angles (rad), the start of ``q_start``; default the scenario's start configuration.
    fmi_versions : tuple of str
        Which of "2.0", "3.0".
    validate : bool
        Run ``fmpy.validation.validate_fmu`` on every FMU written and raise ExportError on any problem.

    Returns
    -------
    dict
        FMI version -> path of the FMU.

    The build is cached by the content hash of every input (in :func:`cache_dir`); a build's time is
    printed on standard error.
    """
    cfmu._check_kind(kind)
    files = model_folder_files(kind, scenario, q_start)
    model = cfmu.MODEL_NAMES[kind]
    out = Path(out_dir)
    result = {}
    with tempfile.TemporaryDirectory(prefix="rcm_cosim_ctrl_fmu_") as tmp:
        folder = _write_folder(Path(tmp), model, files)
        for version in fmi_versions:
            built = _cached_build(folder, version)
            dest_dir = plants_build.fmu_dir(out, version)
            dest_dir.mkdir(parents=True, exist_ok=True)
            dest = dest_dir / f"{model}.fmu"
            if dest.resolve() != built.resolve():
                shutil.copyfile(built, dest)
            result[version] = dest
    if validate:
        for path in result.values():
            cfmu._validate(path)
    return result


def _cached_build(folder: Path, version: str) -> Path:
    """Build (or reuse, by content hash) one FMI version's FMU in the cache; print a build's time."""
    cache = plants_build.fmu_dir(cache_dir() / _folder_key(folder), version)
    target = cache / f"{folder.name}.fmu"
    before = stamp_of(target)
    t0 = time.perf_counter()
    path = plants_build.build_fmu(folder, cache, version)
    if stamp_of(path) != before or before is None:
        print(f"rcm-cosim: built the native controller FMU {folder.name} (FMI {version}) in "
              f"{time.perf_counter() - t0:.2f} s (cached in {cache})", file=sys.stderr)
    return path


def _folder_key(folder: Path) -> str:
    """A short hash of the model folder's files: one cache entry per exported configuration."""
    h = hashlib.sha256()
    for p in sorted(folder.iterdir()):
        h.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()[:16]


# ----------------------------------------------------------------------------------------------
# checking parameter values (an SSP's) before any stepping
# ----------------------------------------------------------------------------------------------

#: A file only the native controller FMU carries (how :func:`check_parameters` recognises one).
MARKER = "sources/ctrl_config.c"


def check_parameters(fmu, values) -> list[str]:
    """Problems of these parameter values for a native controller FMU: the FMU's own checks, run by
    initialising one instance (FMPy) with them; the error messages it logs.

    Returns an empty list when the FMU is not a native controller FMU (no :data:`MARKER`), names a variable
    it lacks (the caller reports those), cannot be loaded on this platform, or initialises.
    """
    with zipfile.ZipFile(fmu) as z:
        if MARKER not in z.namelist():
            return []
    md = fmpy.read_model_description(str(fmu))
    refs = {v.name: (v.valueReference, v.type) for v in md.modelVariables}
    if any(k not in refs for k in values):
        return []
    errors: list[str] = []
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: errors.append(msg.decode())
                                       if status >= 3 else None)
    cb.allocateMemory, cb.freeMemory = defaultCallbacks.allocateMemory, defaultCallbacks.freeMemory
    with tempfile.TemporaryDirectory(prefix="rcm_cosim_ctrl_check_") as tmp:
        try:
            f = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(str(fmu), tmp),
                          modelIdentifier=md.coSimulation.modelIdentifier, instanceName="check")
            f.instantiate(callbacks=cb, loggingOn=True)
        except Exception:  # another platform's binary: the FMU checks its values when run there
            return []
        try:
            for name, value in values.items():
                vr, typ = refs[name]
                setter, cast = {"Real": (f.setReal, float), "Integer": (f.setInteger, int)}.get(
                    typ, (f.setBoolean, bool))
                setter([vr], [cast(value)])
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
        except FMICallException:
            errors = errors or ["the FMU refused its parameter values (no message logged)"]
        finally:
            f.freeInstance()
            del f
    return errors
