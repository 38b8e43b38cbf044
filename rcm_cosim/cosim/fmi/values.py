"""Reading and writing an FMU's variables, over the per-version call table; start values.

Speed matters (the master runs at 1 kHz), so :class:`Reader` and :class:`Writer` precompute, once,
one group per FMI call: the value-reference array, the C value buffer and the argument tuple of
:data:`~rcm_cosim.cosim.fmi.calls.VALUE_CALLS`. Values are exchanged through a float64 numpy array
laid out as :func:`~rcm_cosim.cosim.fmi.description.order_by_type` orders the variables; Float64 /
Real groups share memory with that array (no copy), the other types go through a typed buffer.

Conversions: an Integer-kind value must be integral and inside its C type's range (Int8 ... UInt64;
64-bit values beyond 2**53 are not exact in a float64 signal); a Boolean is true when non-zero; a
Float32 is rounded to single precision by the FMU's call. A failing call names the variables
concerned and, when some written values are not finite, those values.

:func:`check_start` and :func:`typed_value` are the one place where start values and values set by
name are checked against their variable.
"""

from __future__ import annotations

import itertools
import math
from ctypes import POINTER, c_char_p, c_double, c_uint
from typing import Any, Mapping, Sequence

import numpy as np

from rcm_cosim.cosim.errors import CosimError
from rcm_cosim.cosim.fmi.description import Variable, order_by_type

# ``fmu`` arguments below are rcm_cosim.cosim.fmi.instance.Instance objects (not imported: that
# module imports this one)
Instance = Any

__all__ = ["Reader", "Writer", "check_start", "typed_value", "set_strings"]

_FLOAT32_MAX = 3.4028234663852886e38


class _Group:
    """One FMI call's share of a Reader or Writer: same FMI type and discreteness, contiguous in the values."""

    __slots__ = ("get", "set", "args", "slice", "view", "names", "low", "high", "kind", "discrete", "fmi_type", "explain")

    def __init__(self, fmu: Instance, vs: Sequence[Variable], start: int, values: np.ndarray):
        vc = fmu._values.get(vs[0].fmi_type)
        if vc is None:
            raise CosimError(f"FMU '{fmu.name}': variable '{vs[0].name}' has type {vs[0].fmi_type}, which FMI "
                             f"{fmu.info.fmi_version} cannot exchange", component=fmu.name, path=fmu.path,
                             variables=(vs[0].name,))
        n = len(vs)
        self.get, self.set, self.low, self.high = vc.get, vc.set, vc.low, vc.high
        self.kind, self.fmi_type = vs[0].type, vs[0].fmi_type
        self.discrete = all(v.discrete for v in vs)
        self.slice = slice(start, start + n)
        self.names = tuple(v.name for v in vs)
        self.explain = None  # a Writer's explanation of a failing set call
        vr = (c_uint * n)(*[v.vr for v in vs])
        if vc.ctype is c_double:  # straight into / from the values array
            buf, self.view = values[self.slice].ctypes.data_as(POINTER(c_double)), None
        else:
            buf = (vc.ctype * n)()
            self.view = np.ctypeslib.as_array(buf)
        self.args = (vr, n, buf, n) if vc.n_values else (vr, n, buf)


def _layout(fmu: Instance, names: Sequence[str], values: np.ndarray | None, verb: str, split_discrete: bool):
    """Variables of ``names`` in Reader/Writer order, the values array and the call groups: one per FMI
    type and discreteness for a Writer (a Model Exchange FMU takes discrete inputs in event mode only),
    one per FMI type for a Reader (reading needs no mode: continuous and discrete in one call)."""
    vs = order_by_type([fmu._var(n) for n in names])
    for v in vs:
        if v.type == "String":
            raise CosimError(f"FMU '{fmu.name}': String variable '{v.name}' cannot be {verb} a numeric signal",
                             component=fmu.name, path=fmu.path, variables=(v.name,))
    n = len(vs)
    if values is None:
        values = np.zeros(n)
    if values.shape != (n,) or values.dtype != np.float64 or not values.flags.c_contiguous:
        raise ValueError(f"reader/writer values must be a contiguous float64 array of length {n}")
    groups, start = [], 0
    for _, grp in itertools.groupby(vs, key=lambda v: (v.fmi_type, split_discrete and v.discrete)):
        grp = list(grp)
        groups.append(_Group(fmu, grp, start, values))
        start += len(grp)
    return tuple(vs), values, tuple(groups)


class Reader:
    """Reads a fixed set of variables of one FMU into a float64 array.

    Parameters
    ----------
    fmu : Instance
        An FMU wrapper (Co-Simulation or Model Exchange).
    names : sequence of str
        Variables to read; :attr:`names` holds them in the layout of :attr:`values`
        (Real, Integer, Boolean; one group per FMI type).
    out : numpy.ndarray, optional
        Contiguous float64 array of ``len(names)`` to read into (a slice of the master's signal
        vector); a new array if omitted.
    """

    __slots__ = ("fmu", "names", "variables", "values", "groups")

    def __init__(self, fmu: Instance, names: Sequence[str], out: np.ndarray | None = None):
        self.fmu = fmu
        self.variables, self.values, self.groups = _layout(fmu, names, out, "read into", False)
        self.names = tuple(v.name for v in self.variables)

    def read(self, t: float | None) -> np.ndarray:
        """Read the current values (time ``t`` [s] is only used in error messages)."""
        call = self.fmu.call
        for g in self.groups:
            call(g.get, *g.args, variables=g.names, t=t)
            if g.view is not None:
                self.values[g.slice] = g.view
        return self.values

    def check(self, t: float | None) -> None:
        """Raise a CosimError if a value read is NaN or infinite."""
        vals = self.values
        # a finite sum proves every entry finite; an overflowing sum falls back on the exact test
        if not math.isfinite(vals.sum()) and not np.isfinite(vals).all():
            bad = [(n, v) for n, v in zip(self.names, vals.tolist()) if not math.isfinite(v)]
            self.fmu._fail_value(bad, t)


class Writer:
    """Writes a fixed set of variables of one FMU from a float64 array.

    Fill :attr:`values` (laid out as :attr:`names`) and call :meth:`write`. A Model Exchange FMU
    sets its discrete inputs (:attr:`Variable.discrete`) in event mode when they changed
    (:meth:`rcm_cosim.cosim.fmi.me.MEModel._write`).

    Parameters
    ----------
    fmu : Instance
    names : sequence of str
    values : numpy.ndarray, optional
        Contiguous float64 array of ``len(names)`` to write from (e.g. a slice of a larger input
        vector); a new array if omitted.
    """

    __slots__ = ("fmu", "names", "variables", "values", "groups", "continuous", "discrete", "_sent")

    def __init__(self, fmu: Instance, names: Sequence[str], values: np.ndarray | None = None):
        self.fmu = fmu
        self.variables, self.values, self.groups = _layout(fmu, names, values, "written from", True)
        self.names = tuple(v.name for v in self.variables)
        self.continuous = tuple(g for g in self.groups if not g.discrete)
        self.discrete = tuple(g for g in self.groups if g.discrete)
        self._sent = {g.slice.start: None for g in self.discrete}
        for g in self.groups:
            g.explain = lambda g=g: self._suspects(g)

    def write(self, t: float | None) -> None:
        """Send :attr:`values` to the FMU (``t`` [s] is only used in error messages)."""
        self.fmu._write(self, t)

    def changed(self) -> bool:
        """True when a discrete value differs from what :meth:`send` last sent (or none was sent)."""
        for g in self.discrete:
            last = self._sent[g.slice.start]
            if last is None or not np.array_equal(last, self.values[g.slice]):
                return True
        return False

    def send(self, groups: Sequence[_Group], t: float | None) -> None:
        """Convert and set the values of ``groups`` (one FMI call each), whatever the FMU's mode."""
        call = self.fmu.call
        for g in groups:
            if g.view is not None:
                self._convert(g, t)
            call(g.set, *g.args, variables=g.names, t=t, explain=g.explain)
            if g.discrete:
                self._sent[g.slice.start] = self.values[g.slice].copy()

    def _convert(self, g: _Group, t: float | None) -> None:
        vals = self.values[g.slice]
        if g.kind == "Integer":
            r = np.rint(vals)
            if not (r == vals).all():
                self._refuse(g, t, ~(r == vals), "non-integer")
            if (r < g.low).any() or (r > g.high).any():
                self._refuse(g, t, (r < g.low) | (r > g.high), f"out-of-range ({g.fmi_type}: {g.low:.0f} .. {g.high:.0f})")
            g.view[:] = r
        elif g.kind == "Boolean":
            bad = ~np.isfinite(vals)
            if bad.any():
                self._refuse(g, t, bad, "non-finite")
            g.view[:] = vals != 0
        else:  # Float32
            bad = np.isfinite(vals) & (np.abs(vals) > _FLOAT32_MAX)
            if bad.any():
                self._refuse(g, t, bad, "out-of-range (Float32)")
            g.view[:] = vals

    def _refuse(self, g: _Group, t: float | None, bad: np.ndarray, what: str) -> None:
        f = self.fmu
        shown = [f"{n} = {v!r}" for n, v, b in zip(g.names, self.values[g.slice].tolist(), bad) if b]
        raise CosimError(f"FMU '{f.name}' ({f.path.name}): {what} value for {g.kind} input at t = {t!r} s: "
                         f"{', '.join(shown)}", component=f.name, path=f.path, call=g.set, variables=g.names,
                         time=t)

    def _suspects(self, g: _Group) -> tuple[tuple[str, ...], str]:
        """Variables to name in an error: the non-finite values if any, else all of the group."""
        pairs = list(zip(g.names, self.values[g.slice].tolist()))
        bad = [(n, v) for n, v in pairs if not math.isfinite(v)]
        if bad:
            return tuple(n for n, _ in bad), "non-finite values " + ", ".join(f"{n} = {v!r}" for n, v in bad)
        return g.names, ""


def typed_value(var: Variable, value: Any, fmu: Instance | None = None) -> Any:
    """``value`` checked against ``var``'s kind: a str for a String, else a number (int for Integer).

    Raises
    ------
    CosimError
        Naming the variable, its type and the value.
    """
    who = f"FMU '{fmu.name}': " if fmu is not None else ""
    ctx = dict(component=getattr(fmu, "name", None), path=getattr(fmu, "path", None), variables=(var.name,))
    if var.type == "String":
        if not isinstance(value, str):
            raise CosimError(f"{who}String variable '{var.name}' needs a str, got {value!r}", **ctx)
        return value
    if isinstance(value, str) or not isinstance(value, (int, float, bool, np.number)):
        raise CosimError(f"{who}{var.type} variable '{var.name}' needs a number, got {value!r}", **ctx)
    if var.type == "Integer" and (not math.isfinite(float(value)) or float(value) != int(value)):
        raise CosimError(f"{who}Integer variable '{var.name}' got non-integer {value!r}", **ctx)
    return int(value) if var.type == "Integer" else value


def check_start(fmu: Instance, start: Mapping[str, Any]) -> dict[str, Any]:
    """Start values checked before any is set: each variable exists, may take a start value, and the
    value fits its type (:func:`typed_value`).

    Returns
    -------
    dict
        The start values by name, typed.
    """
    out = {}
    for name, value in start.items():
        v = fmu._var(name)
        if not v.settable_before_init:
            raise CosimError(f"FMU '{fmu.name}' ({fmu.path.name}): variable '{name}' (causality {v.causality}, "
                             f"variability {v.variability}, initial {v.initial}) cannot be given a start value",
                             component=fmu.name, path=fmu.path, variables=(name,))
        out[name] = typed_value(v, value, fmu)
    return out


def set_strings(fmu: Instance, values: Mapping[str, str], t: float | None) -> None:
    """Set String variables by name (one call)."""
    names = list(values)
    vs = [fmu._var(n) for n in names]
    vc = fmu._values["String"]
    n = len(vs)
    vr = (c_uint * n)(*[v.vr for v in vs])
    buf = (c_char_p * n)(*[values[nm].encode("utf-8") for nm in names])
    args = (vr, n, buf, n) if vc.n_values else (vr, n, buf)
    fmu.call(vc.set, *args, variables=tuple(names), t=t)
