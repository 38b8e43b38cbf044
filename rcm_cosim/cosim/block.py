"""Discrete-time blocks (controllers, signal sources) run by the co-simulation master.

A block has a fixed sample time ``dt`` [s], named scalar inputs and outputs with
units, and holds its outputs between samples (zero-order hold). Sample hits are
``t_origin + n dt`` with integer ``n``; ``t_origin`` is the time of the first
:meth:`DiscreteBlock.step` after construction or :meth:`DiscreteBlock.reset`.
With ``delay=True`` the output computed at sample ``n`` is applied from sample
``n + 1`` (one-sample computation delay); before that the block outputs
:meth:`DiscreteBlock.initial_outputs`.

Subclasses implement :meth:`DiscreteBlock.compute` and, if they hold state,
extend :meth:`DiscreteBlock.reset` (calling ``super().reset()``).

Two ways into the same logic: mappings by port name (:meth:`DiscreteBlock.step`,
:meth:`DiscreteBlock.output`, :meth:`DiscreteBlock.compute`), for people, and float64
arrays in port order (:meth:`DiscreteBlock.step_array`, :meth:`DiscreteBlock.output_array`,
:meth:`DiscreteBlock.compute_array`), which the master uses so that a step builds no
dictionaries. The default :meth:`DiscreteBlock.compute_array` calls ``compute`` on the
mapping of the array, so a block that implements only ``compute`` behaves the same on
both; a compiled block overrides ``compute_array`` (and gives ``compute`` through it).

Port names follow the FMUs' Modelica convention for arrays: ``q[1]`` ... ``q[7]``;
:func:`vector`, :func:`pack` and :func:`unpack` convert between those names and
numpy arrays.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from rcm_cosim.cosim.errors import CosimError, close_matches
from rcm_cosim.cosim.tolerances import HIT_TOL

__all__ = [
    "Port",
    "DiscreteBlock",
    "SignalBlock",
    "GainBlock",
    "FunctionBlock",
    "vector",
    "pack",
    "unpack",
]

_NAME = re.compile(r"^[^.\s]+$")


@dataclass(frozen=True)
class Port:
    """A named scalar input or output of a block.

    Attributes
    ----------
    name : str
        Port name, e.g. ``q_ref[3]``.
    unit : str or None
        Unit string (compared literally with the FMU's when connected), None if unitless/unknown.
    """

    name: str
    unit: str | None = None


PortSpec = Mapping[str, "str | None"] | Iterable["str | tuple[str, str | None] | Port"]


def _ports(spec: PortSpec, block: str, kind: str) -> tuple[Port, ...]:
    if isinstance(spec, Mapping):
        items = [Port(str(n), u) for n, u in spec.items()]
    else:
        items = []
        for p in spec:
            if isinstance(p, Port):
                items.append(p)
            elif isinstance(p, str):
                items.append(Port(p))
            else:
                n, u = p
                items.append(Port(str(n), u))
    seen = set()
    for p in items:
        if not p.name or any(c.isspace() for c in p.name):
            raise CosimError(f"block '{block}': invalid {kind} name {p.name!r}", component=block)
        if p.name in seen:
            raise CosimError(f"block '{block}': {kind} '{p.name}' declared twice", component=block)
        seen.add(p.name)
    return tuple(items)


def vector(base: str, n: int, unit: str | None = None) -> dict[str, str | None]:
    """Port declarations ``{base[1]: unit, ..., base[n]: unit}``."""
    return {f"{base}[{i}]": unit for i in range(1, n + 1)}


def pack(base: str, values: Sequence[float] | np.ndarray) -> dict[str, float]:
    """``{base[1]: values[0], ...}``: an array as port values."""
    return {f"{base}[{i}]": float(v) for i, v in enumerate(values, start=1)}


def unpack(values: Mapping[str, float], base: str, n: int) -> np.ndarray:
    """``[values[base[1]], ..., values[base[n]]]`` as a numpy array."""
    return np.array([values[f"{base}[{i}]"] for i in range(1, n + 1)], dtype=float)


class DiscreteBlock:
    """Base class of discrete-time blocks.

    Parameters
    ----------
    name : str
        Block name, used as the instance name in connections (``name.port``); no
        dots or whitespace.
    dt : float
        Sample time [s], > 0.
    inputs, outputs : Mapping[str, str | None] or iterable of names / (name, unit) / Port
        Declared ports and their units.
    delay : bool
        One-sample computation delay: the output computed at sample n is applied at n + 1.
    initial : Mapping[str, float], optional
        Outputs held before the first delayed result (default 0.0 for each output).
    """

    def __init__(self, name: str, dt: float, inputs: PortSpec = (), outputs: PortSpec = (), *,
                 delay: bool = False, initial: Mapping[str, float] | None = None):
        if not isinstance(name, str) or not _NAME.match(name):
            raise CosimError(f"invalid block name {name!r}: needs at least one character, no '.' "
                             "and no whitespace", component=str(name))
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0):
            raise CosimError(f"block '{name}': sample time dt = {dt!r} s must be finite and > 0",
                             component=name)
        self.name = name
        self.dt = dt
        self.delay = bool(delay)
        self.inputs = _ports(inputs, name, "input")
        self.outputs = _ports(outputs, name, "output")
        self.input_names = tuple(p.name for p in self.inputs)
        self.output_names = tuple(p.name for p in self.outputs)
        self._out_set = frozenset(self.output_names)
        init = {n: 0.0 for n in self.output_names}
        for n, v in (initial or {}).items():
            if n not in init:
                raise CosimError(f"block '{name}': initial value for unknown output '{n}'"
                                 f"{close_matches(n, init)}", component=name, variables=(n,))
            init[n] = float(v)
        self.initial = init
        DiscreteBlock.reset(self)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, dt={self.dt!r}, inputs={len(self.inputs)}, "
                f"outputs={len(self.outputs)}, delay={self.delay})")

    @property
    def units(self) -> dict[str, str | None]:
        """Unit of every port, inputs and outputs, by port name."""
        return {p.name: p.unit for p in self.inputs + self.outputs}

    # -- interface -------------------------------------------------------------

    def reset(self) -> None:
        """Forget the time origin, held and pending outputs. Subclasses with state extend this.

        ``__init__`` only resets the base class; the master calls :meth:`reset` before
        every run, so a subclass's own state is set up there.
        """
        self._origin: float | None = None
        self._n = 0  # index of the next sample hit
        self._last_t = -math.inf
        self._held: Any = None
        self._pending: Any = None
        self._emitted_n = -1
        self._emitted: Any = None
        self._mode: str | None = None  # "mapping" or "array": the calls used since the reset

    def _hit(self, t: float, advance: bool) -> int | None:
        """Sample index if ``t`` is a sample hit, None between hits."""
        if t < self._last_t:
            raise CosimError(f"block '{self.name}': time went backwards ({t!r} s after "
                             f"{self._last_t!r} s)", component=self.name, time=t, call="step")
        if self._origin is None:
            self._origin = t
        if advance:
            self._last_t = t
        dt = self.dt
        if t < self._origin + self._n * dt - HIT_TOL * dt:
            return None
        return math.floor((t - self._origin) / dt + HIT_TOL)

    def step(self, t: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
        """Advance to time ``t`` [s] and return the outputs applied from ``t`` on.

        At a sample hit the block samples ``inputs`` and computes; between hits it
        returns the held outputs (zero-order hold) without looking at ``inputs``.
        """
        return self._advance(t, inputs, _MAPPING)

    def output(self, t: float, inputs: Mapping[str, float] | None = None) -> Mapping[str, float]:
        """Outputs of a delayed block at ``t`` [s], before its inputs at ``t`` are sampled.

        The master publishes them first, so that blocks fed by a delayed block see,
        at the same hit, the value the delayed block applies there. A following
        :meth:`step` at the same ``t`` returns the same outputs. ``inputs`` is only
        used at the first hit, by :meth:`initial_outputs`.
        """
        return self._published(t, inputs, _MAPPING)

    def step_array(self, t: float, u: np.ndarray) -> np.ndarray:
        """:meth:`step` on arrays: ``u`` the inputs in :attr:`input_names` order, the outputs returned in
        :attr:`output_names` order (float64; the block's own copy, valid until its next hit).

        Same hits, hold, delay and :meth:`initial_outputs` as :meth:`step`; the block computes with
        :meth:`compute_array`. The master uses this path. One run uses either the mapping calls or the
        array calls: mixing them without a :meth:`reset` in between is an error.
        """
        return self._advance(t, u, _ARRAY)

    def output_array(self, t: float, u: np.ndarray | None = None) -> np.ndarray:
        """:meth:`output` on arrays (see :meth:`step_array`); ``u`` is only used at the first hit."""
        return self._published(t, u, _ARRAY)

    def _advance(self, t: float, inputs: Any, path: "_Path") -> Any:
        self._use(path, t)
        n = self._hit(t, True)
        if n is None:
            return self._held
        if self.delay:
            out = self._emit(n, t, inputs, path)
            self._pending = path.compute(self, t, inputs)
        else:
            out = path.compute(self, t, inputs)
        self._held = out
        self._n = n + 1
        return out

    def _published(self, t: float, inputs: Any, path: "_Path") -> Any:
        if not self.delay:
            raise CosimError(f"block '{self.name}' has no delay: its outputs at a hit need its inputs",
                             component=self.name, time=t, call="output")
        self._use(path, t)
        n = self._hit(t, False)
        if n is None:
            return self._held
        return self._emit(n, t, inputs, path)

    def _emit(self, n: int, t: float, inputs: Any, path: "_Path") -> Any:
        if self._emitted_n == n:
            return self._emitted
        out = self._pending
        if out is None:
            out = path.initial(self, t, inputs)
        self._emitted_n, self._emitted = n, out
        return out

    def _use(self, path: "_Path", t: float) -> None:
        """Refuse mixing mapping and array calls in one run: the held values are of one kind."""
        if self._mode is path.mode:
            return
        if self._mode is not None:
            raise CosimError(f"block '{self.name}': {path.mode} call at t = {t:.9g} s after {self._mode} "
                             "calls since the last reset; use one kind per run (reset() in between)",
                             component=self.name, time=t, call=path.mode)
        self._mode = path.mode

    def compute_array(self, t: float, u: np.ndarray) -> np.ndarray:
        """Outputs (``output_names`` order) from the inputs ``u`` (``input_names`` order) at the hit ``t`` [s].

        Default: :meth:`compute` on the mapping of ``u`` (Python floats), its result checked as on the
        mapping path, returned as a new float64 array. A block may override this to compute without
        mappings; it may return a buffer it owns and reuses (the caller copies what it keeps) and must
        not keep ``u`` (the master reuses it).
        """
        return _ordered(self, self.compute(t, _mapping_of(self, u)), t, "compute")

    def compute(self, t: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
        """Outputs from the inputs sampled at the hit ``t`` [s]: implement in subclasses."""
        raise NotImplementedError(f"{type(self).__name__} must implement compute(t, inputs)")

    def initial_outputs(self, t: float, inputs: Mapping[str, float] | None) -> Mapping[str, float]:
        """Outputs applied during the first sample of a delayed block (default: ``initial``).

        ``inputs`` are the inputs at the first hit as far as known then (FMU outputs
        are; outputs of blocks run later in the same step still hold their previous,
        i.e. initial, values).
        """
        return dict(self.initial)

    # -- helpers -----------------------------------------------------------------

    def _check(self, y: Any, t: float, what: str = "compute") -> None:
        if not isinstance(y, Mapping):
            raise CosimError(f"block '{self.name}': {what} returned {type(y).__name__} at t = {t:.9g} s; "
                             "expected a mapping of output names to values", component=self.name,
                             time=t, call=what)
        if len(y) == len(self._out_set) and self._out_set.issuperset(y):
            return
        missing = [n for n in self.output_names if n not in y]
        extra = [n for n in y if n not in self._out_set]
        parts = []
        if missing:
            parts.append(f"missing outputs {', '.join(missing)}")
        if extra:
            parts.append("undeclared outputs " + ", ".join(
                f"{n}{close_matches(str(n), self.output_names)}" for n in extra))
        raise CosimError(f"block '{self.name}': {what} at t = {t:.9g} s returned {'; '.join(parts)}",
                         component=self.name, time=t, call=what, variables=tuple(missing + extra))


def _as_outputs(blk: DiscreteBlock, y: Any, t: float, what: str) -> np.ndarray:
    """A block's array result as its own float64 copy of ``len(output_names)`` values, else a CosimError."""
    try:
        out = np.array(y, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise CosimError(f"block '{blk.name}': {what} returned {type(y).__name__} at t = {t:.9g} s, not an "
                         f"array of numbers ({exc})", component=blk.name, time=t, call=what) from exc
    if out.shape != (len(blk.output_names),):
        raise CosimError(f"block '{blk.name}': {what} returned shape {out.shape} at t = {t:.9g} s; expected "
                         f"({len(blk.output_names)},), the outputs in output_names order", component=blk.name,
                         time=t, call=what)
    return out


def _mapping_of(blk: DiscreteBlock, u: np.ndarray | None) -> dict[str, float] | None:
    return None if u is None else dict(zip(blk.input_names, u.tolist()))


@dataclass(frozen=True)
class _Path:
    """How one kind of call (mappings or arrays) computes and starts: the rest of the logic is shared."""

    mode: str
    compute: Callable[[DiscreteBlock, float, Any], Any]
    initial: Callable[[DiscreteBlock, float, Any], Any]


def _compute_mapping(blk: DiscreteBlock, t: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
    y = blk.compute(t, inputs)
    blk._check(y, t)
    return y


def _initial_mapping(blk: DiscreteBlock, t: float, inputs: Mapping[str, float] | None) -> Mapping[str, float]:
    y = blk.initial_outputs(t, inputs)
    blk._check(y, t, "initial_outputs")
    return y


def _initial_array(blk: DiscreteBlock, t: float, u: np.ndarray | None) -> np.ndarray:
    # initial_outputs stays a mapping (users write it so): converted once, at the first hit
    return _ordered(blk, blk.initial_outputs(t, _mapping_of(blk, u)), t, "initial_outputs")


def _ordered(blk: DiscreteBlock, y: Any, t: float, what: str) -> np.ndarray:
    """A mapping result checked as on the mapping path, as a new float64 array in output order."""
    blk._check(y, t, what)
    return np.array([y[n] for n in blk.output_names], dtype=np.float64)


_MAPPING = _Path("mapping", _compute_mapping, _initial_mapping)
_ARRAY = _Path("array", lambda blk, t, u: _as_outputs(blk, blk.compute_array(t, u), t, "compute_array"),
               _initial_array)


class SignalBlock(DiscreteBlock):
    """A source: outputs ``fn(t)`` sampled every ``dt``.

    Parameters
    ----------
    name, dt : see :class:`DiscreteBlock`
    outputs : port spec
    fn : callable
        ``fn(t)`` returning a mapping by output name, a sequence in output order, or a
        number when there is a single output.
    """

    def __init__(self, name: str, dt: float, outputs: PortSpec, fn: Callable[[float], Any], **kwargs):
        super().__init__(name, dt, (), outputs, **kwargs)
        self.fn = fn

    def compute(self, t: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
        v = self.fn(t)
        if isinstance(v, Mapping):
            return v
        return dict(zip(self.output_names, self._values(v, t).tolist()))

    def compute_array(self, t: float, u: np.ndarray) -> np.ndarray:
        v = self.fn(t)
        if isinstance(v, Mapping):
            return _ordered(self, v, t, "compute")
        return self._values(v, t)

    def _values(self, v: Any, t: float) -> np.ndarray:
        """``fn``'s number or sequence as a float64 array in output order."""
        if np.ndim(v) == 0:
            if len(self.output_names) != 1:
                raise CosimError(f"block '{self.name}': fn returned a scalar at t = {t:.9g} s but the "
                                 f"block has {len(self.output_names)} outputs", component=self.name,
                                 time=t)
            return np.array([float(v)])
        v = np.asarray(v, dtype=float).ravel()
        if v.size != len(self.output_names):
            raise CosimError(f"block '{self.name}': fn returned {v.size} values at t = {t:.9g} s for "
                             f"{len(self.output_names)} outputs", component=self.name, time=t)
        return v


class GainBlock(DiscreteBlock):
    """``y = K u + offset`` on sampled inputs.

    Parameters
    ----------
    name, dt : see :class:`DiscreteBlock`
    gain : float or array_like
        A scalar (needs as many outputs as inputs) or an ``(n_out, n_in)`` matrix.
    inputs, outputs : port specs
    offset : float or array_like
    """

    def __init__(self, name: str, dt: float, gain: float | np.ndarray, inputs: PortSpec,
                 outputs: PortSpec, offset: float | np.ndarray = 0.0, **kwargs):
        super().__init__(name, dt, inputs, outputs, **kwargs)
        n_in, n_out = len(self.inputs), len(self.outputs)
        k = np.asarray(gain, dtype=float)
        if k.ndim == 0:
            if n_in != n_out:
                raise CosimError(f"block '{name}': a scalar gain needs as many outputs as inputs "
                                 f"({n_out} outputs, {n_in} inputs)", component=name)
            k = float(k) * np.eye(n_in)
        if k.shape != (n_out, n_in):
            raise CosimError(f"block '{name}': gain has shape {k.shape}, expected ({n_out}, {n_in})",
                             component=name)
        off = np.broadcast_to(np.asarray(offset, dtype=float), (n_out,)).copy()
        if not (np.isfinite(k).all() and np.isfinite(off).all()):
            raise CosimError(f"block '{name}': gain and offset must be finite", component=name)
        self.gain, self.offset = k, off

    def compute(self, t: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
        u = np.array([inputs[n] for n in self.input_names])
        return dict(zip(self.output_names, self.compute_array(t, u).tolist()))

    def compute_array(self, t: float, u: np.ndarray) -> np.ndarray:
        return self.gain @ u + self.offset


class FunctionBlock(DiscreteBlock):
    """A stateless block ``fn(t, inputs) -> outputs`` (mapping by output name).

    For state, subclass :class:`DiscreteBlock` instead so that :meth:`reset` works.
    """

    def __init__(self, name: str, dt: float, inputs: PortSpec, outputs: PortSpec,
                 fn: Callable[[float, Mapping[str, float]], Mapping[str, float]], **kwargs):
        super().__init__(name, dt, inputs, outputs, **kwargs)
        self.fn = fn

    def compute(self, t: float, inputs: Mapping[str, float]) -> Mapping[str, float]:
        return self.fn(t, inputs)
