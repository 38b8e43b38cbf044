"""Fixed-step co-simulation master over FMI 2.0 / 3.0 FMUs (Co-Simulation, or Model Exchange with an
integrator) and discrete blocks.

Time grid
---------
Communication points are ``t_k = t0 + k h`` for integer ``k = 0 .. N`` with
``N = (stop_time - t0) / h``, which must be an integer within
:data:`~rcm_cosim.cosim.tolerances.GRID_TOL` (relative); the time is computed from ``k`` at every
step, never accumulated. A block of sample time ``dt`` must have ``dt = m h`` for an integer
``m >= 1`` (within ``GRID_TOL``, relative) and runs at the steps ``k`` with ``k % m == 0``.

Order of updates at each communication point t_k
------------------------------------------------
1. Exchange between FMUs (:attr:`~rcm_cosim.cosim.system.Plan.exchange`): read the FMUs' outputs
   and set every FMU input driven by an FMU output, in the order of their direct feedthrough: an
   output that depends directly on an input (the model description's dependencies) is read after
   that input was set from its source's value at ``t_k`` (the organ's contact force is computed
   from the arm's tip at ``t_k``, not one step late). Outputs without direct feedthrough are read
   first. NaN or Inf read stops the run.
2. Blocks whose sample hits ``t_k``: first the blocks with a one-sample delay
   publish the output they apply from ``t_k`` on (computed at their previous hit);
   then every block hit at ``t_k`` runs, in dependency order (a block after the
   blocks without delay feeding it). Blocks see the FMU outputs at ``t_k`` and the
   outputs other blocks apply from ``t_k`` on (Gauss-Seidel from plants to
   controllers); blocks not hit hold their outputs (zero-order hold).
3. Record one row: ``t_k``, every FMU output read in 1 and every block output.
4. Set the FMU inputs driven by blocks (their outputs of step 2). An FMU output that depends
   directly on such an input was read in 1 with the block's previous output: blocks close their
   loops through the FMUs' state, one communication step apart. The inputs of step 1 that no later
   read of step 1 depends on are set here too, in the same call (their values are those of step 1:
   FMU outputs do not change in between), so that each FMU gets one set call per step.
5. ``doStep(t_k, h)`` on every FMU, in the order they were added. An FMU input driven by an FMU
   output without direct feedthrough behaves as a Jacobi exchange: it gets the output at ``t_k``,
   whatever the stepping order.

At ``t_N`` steps 1-3 run and the loop ends. At ``t_0`` the FMU outputs are the ones
computed at initialisation (with the inputs' start values).

Early end
---------
An FMU that asks to end the simulation (its wrapper raises :class:`~rcm_cosim.cosim.errors.Terminated`
from its step; a block may raise it too) ends the run cleanly: no error, the recording closed with
every row up to the last complete communication point, and ``meta["terminated"]`` saying who asked
and when. When the FMU asked at the end of its step from ``t_k`` (its time is ``t_k + h``), the
other FMUs complete that step and the point ``t_{k+1}`` is recorded, as FMPy records the FMU's
values at its last successful time; when it asked within the step, the last row is ``t_k``.

Failures
--------
Any failure (an FMI call's error or discard, a NaN/Inf output, an exception in a
block) stops the run. Non-finite block outputs that drive only FMU inputs are
passed on: the FMU's own input check reports them through its failing set call;
if the FMU accepts them the master stops right after the set. The rows recorded
so far (a failure while setting inputs or stepping at ``t_k`` keeps the row of
``t_k``; a non-finite FMU output at ``t_k`` stops before it) are written to ``signals.csv`` together
with ``run_error.json`` and ``run_error.txt`` (in ``out_dir``, or a new temporary folder), and a
:class:`~rcm_cosim.cosim.errors.CosimError` is raised whose message ends with where
those files are; its ``partial_dir`` attribute holds the folder.

An interruption (KeyboardInterrupt, which the command line also raises for SIGTERM) closes the FMUs
(removing their unzip folders) and is re-raised as is: with ``out_dir`` the partial results and
``run_error.json`` are written there first and the exception's ``partial_dir`` names the folder;
without, nothing is written.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import tempfile
import time as _time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from rcm_cosim.cosim.block import DiscreteBlock
from rcm_cosim.cosim.errors import CosimError, Terminated
from rcm_cosim.cosim.fmi import Instance, open_fmu, order_by_type
from rcm_cosim.cosim.recording import Recording
from rcm_cosim.cosim.system import Plan, System
from rcm_cosim.cosim.tolerances import GRID_TOL

__all__ = ["Master", "Layout", "layout", "run", "time_grid", "block_ratio", "GRID_TOL"]

_log = logging.getLogger(__name__)

def time_grid(t0: float, stop_time: float, h: float) -> int:
    """Number of communication steps ``N`` of the grid ``t_k = t0 + k h`` ending at ``stop_time``.

    Raises
    ------
    CosimError
        If ``h`` is not finite and > 0, ``stop_time <= t0``, or ``stop_time - t0`` is
        not an integer multiple of ``h`` within ``GRID_TOL`` relative.
    """
    for nm, v in (("t0", t0), ("stop_time", stop_time), ("h", h)):
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise CosimError(f"{nm} = {v!r} must be a finite number [s]")
    if not h > 0:
        raise CosimError(f"communication step h = {h!r} s must be > 0")
    span = stop_time - t0
    if not span > 0:
        raise CosimError(f"stop_time = {stop_time!r} s must be after t0 = {t0!r} s")
    n = round(span / h)
    if n < 1 or abs(n * h - span) > GRID_TOL * span:
        raise CosimError(f"stop_time - t0 = {span!r} s is not an integer multiple of h = {h!r} s")
    return n


#: A run of more steps than this gets a warning with the time it would take (memory is bounded, time is not).
LONG_RUN_STEPS = 100_000_000

#: Wall time of one master step without any FMU or block work, about [s] (a lower bound for the warning).
MIN_STEP_COST = 2e-6


def _warn_if_long(system: str, n: int, h: float) -> None:
    """Warn about a run of more than :data:`LONG_RUN_STEPS` steps: it is not refused (its memory is
    bounded), but it takes at least ``n x`` :data:`MIN_STEP_COST` and fills the disk."""
    if n <= LONG_RUN_STEPS:
        return
    _log.warning("system '%s': %s steps of h = %g s; at %g us per step (the master alone) this takes at "
                 "least %s, and signals.csv grows by about 20 bytes per value per step",
                 system, f"{n:,}", h, MIN_STEP_COST * 1e6, _duration(n * MIN_STEP_COST))


def _duration(seconds: float) -> str:
    """A wall time [s] for a person: minutes, hours or days."""
    if seconds < 3600.0:
        return f"{seconds / 60.0:.1f} minutes"
    if seconds < 2 * 86400.0:
        return f"{seconds / 3600.0:.1f} hours"
    return f"{seconds / 86400.0:,.0f} days"


def block_ratio(dt: float, h: float, name: str = "block") -> int:
    """``m`` with ``dt = m h`` (integer >= 1, within ``GRID_TOL`` relative), else a CosimError."""
    m = round(dt / h)
    if m < 1 or abs(m * h - dt) > GRID_TOL * dt:
        raise CosimError(f"block '{name}': sample time dt = {dt!r} s is not an integer multiple of the "
                         f"communication step h = {h!r} s", component=name)
    return m


# -- the layout: what is read, set and run at each communication point, computed once --------------


@dataclass(frozen=True)
class Get:
    """Read ``names`` of FMU number ``fmu`` into ``values[a:b]`` of the signal vector."""

    fmu: int
    names: tuple[str, ...]
    a: int
    b: int


@dataclass(frozen=True)
class Set:
    """Set the inputs ``names`` of FMU number ``fmu`` from ``values[sources]`` (column indices)."""

    fmu: int
    names: tuple[str, ...]
    sources: tuple[int, ...]


@dataclass(frozen=True)
class BlockSlot:
    """A block, run every ``m`` communication steps, its inputs from ``values[sources]`` and its
    outputs into ``values[a:b]``."""

    block: DiscreteBlock
    m: int
    inputs: tuple[str, ...]
    sources: tuple[int, ...]
    a: int
    b: int


@dataclass(frozen=True)
class Layout:
    """Where every value of a run lives and when it moves (no FMU is needed to compute it).

    Attributes
    ----------
    columns : tuple of str
        The signal vector (and the recording's columns): the FMU reads (per FMU, per :class:`Get`,
        Real, Integer, Boolean), then every block output.
    n_fmu : int
        Number of leading columns read from FMUs.
    exchange : tuple of Get and Set
        Step 1 of a communication point, in order.
    late : tuple of Set
        Step 4, one set per FMU: its inputs driven by blocks, and those driven by FMU outputs that no
        later read of the exchange depends on (deferred from step 1: the values are the same, and
        the FMU gets one set call per step).
    blocks : tuple of BlockSlot
        In evaluation order.
    unchecked : frozenset of str
        Block outputs that drive only FMU inputs: a non-finite value is left to the FMU's input check.
    """

    columns: tuple[str, ...]
    n_fmu: int
    exchange: tuple[Get | Set, ...]
    late: tuple[Set, ...]
    blocks: tuple[BlockSlot, ...]
    unchecked: frozenset[str]


def _typed(plan: Plan, fmu: str, names) -> tuple[str, ...]:
    """``names`` in the wrappers' reader/writer layout (Real, Integer, Boolean)."""
    info = plan.infos[fmu]
    return tuple(v.name for v in order_by_type([info.variables[x] for x in names]))


def _read_after(exchange, i: int) -> bool:
    """Whether an output of the FMU set by ``exchange[i]`` is read later in the exchange (feedthrough)."""
    return any(x.kind == "get" and x.fmu == exchange[i].fmu for x in exchange[i + 1:])


def layout(plan: Plan, h: float) -> Layout:
    """The :class:`Layout` of a validated plan on the communication step ``h`` [s]."""
    index = {s.name: i for i, s in enumerate(plan.fmus)}
    gets = [(x, _typed(plan, x.fmu, x.variables)) for x in plan.exchange if x.kind == "get"]
    columns: list[str] = []
    slices = {}
    for spec in plan.fmus:  # columns grouped by FMU, whatever the exchange order
        for x, names in gets:
            if x.fmu == spec.name:
                slices[id(x)] = (len(columns), len(columns) + len(names))
                columns += [f"{spec.name}.{v}" for v in names]
    n_fmu = len(columns)
    outs = {}
    for blk in plan.blocks:
        outs[blk.name] = (len(columns), len(columns) + len(blk.output_names))
        columns += [f"{blk.name}.{p}" for p in blk.output_names]
    col = {c: i for i, c in enumerate(columns)}
    drivers = {f: dict(plan.writes[f]) for f in index}
    exchange, early = [], set()
    for i, x in enumerate(plan.exchange):
        names = _typed(plan, x.fmu, x.variables)
        if x.kind == "get":
            exchange.append(Get(index[x.fmu], names, *slices[id(x)]))
        elif _read_after(plan.exchange, i):  # else deferred to step 4: one set call per FMU there
            exchange.append(Set(index[x.fmu], names, tuple(col[drivers[x.fmu][v]] for v in names)))
            early.update(f"{x.fmu}.{v}" for v in names)
    late = []
    for f, i in index.items():
        names = _typed(plan, f, [v for v in drivers[f] if f"{f}.{v}" not in early])
        if names:
            late.append(Set(i, names, tuple(col[drivers[f][v]] for v in names)))
    slots = tuple(BlockSlot(b, block_ratio(b.dt, h, b.name), tuple(p for p, _ in plan.block_inputs[b.name]),
                            tuple(col[s] for _, s in plan.block_inputs[b.name]), *outs[b.name])
                  for b in plan.blocks)
    to_fmu = {src for inp in plan.writes.values() for _, src in inp}
    to_block = {src for inp in plan.block_inputs.values() for _, src in inp}
    unchecked = frozenset(c for c in columns[n_fmu:] if c in to_fmu and c not in to_block)
    return Layout(tuple(columns), n_fmu, tuple(exchange), tuple(late), slots, unchecked)


# -- the master -------------------------------------------------------------------------------------


class Master:
    """Runs a :class:`~rcm_cosim.cosim.system.System` on a fixed communication step.

    Parameters
    ----------
    progress : {"auto", True, False}
        Progress bar (tqdm, on stderr): ``"auto"`` shows one when the run is expected
        to take longer than ``progress_after`` seconds (estimated after a few steps).
    progress_after : float
        Threshold of the ``"auto"`` mode [s].
    chunk_rows : int, optional
        Rows buffered before they are appended to ``signals.csv`` and flushed
        (default: about 128 kB of data).
    writer : {"auto", "process", "inline"}
        Who formats ``signals.csv`` (see :mod:`rcm_cosim.cosim.recording`).
    debug_logging : bool
        ``loggingOn`` for the FMUs.
    profile : bool
        Time every part of each step (each FMU's get/set calls and ``doStep``, each block, the
        recording) into the recording's ``meta["profile"]`` [s] (``master`` there is the loop's rest),
        the number of timed calls of each into ``meta["profile_calls"]``.
        The timers are only put in place when asked (off, they cost nothing); on, they add a few
        tenths of a microsecond per timed call, counted in ``master``.
    """

    def __init__(self, *, progress: Any = "auto", progress_after: float = 3.0, chunk_rows: int | None = None,
                 writer: str = "auto", debug_logging: bool = False, profile: bool = False):
        self.profile = bool(profile)
        self.progress = progress
        self.progress_after = float(progress_after)
        self.chunk_rows = chunk_rows
        self.writer = writer
        self.debug_logging = bool(debug_logging)

    def run(self, system: System | Plan, stop_time: float, h: float, t0: float = 0.0,
            out_dir: str | os.PathLike | None = None, progress: Any = None,
            labels: Mapping[str, str] | None = None, observers: Sequence[Callable] = ()) -> Recording:
        """Simulate from ``t0`` to ``stop_time`` with communication step ``h`` [s].

        Parameters
        ----------
        system : System or Plan
            Validated here if a System.
        stop_time, h, t0 : float
            [s]; ``stop_time - t0`` must be a multiple of ``h``.
        out_dir : path-like, optional
            Folder for ``signals.csv`` (streamed while running; the recording then keeps a bounded
            copy in memory, see :mod:`rcm_cosim.cosim.recording`); None records every row in memory.
        progress : {"auto", True, False}, optional
            Overrides the master's setting.
        labels : Mapping[str, str], optional
            Column names to record instead of ``instance.variable`` (e.g. the bare variable names
            of a single FMU).
        observers : sequence of callables, optional
            ``observer(recording, rows)`` gets every chunk of recorded rows (see
            :class:`~rcm_cosim.cosim.recording.Recording`): how quantities over all rows (e.g. a
            run's metrics) are computed while only a bounded part of a long run is in memory.

        Returns
        -------
        Recording
            ``meta`` holds the grid, wall time, FMU identification, the system and, after an early
            end, ``terminated``: ``{"component", "time", "message", "last_row_time", "log"}`` (``log``: the
            FMU's last log lines before it asked).

        Raises
        ------
        CosimError
            Before any step for an invalid system or grid; during the run with partial
            results written (see the module docstring).
        """
        plan = system.validate() if isinstance(system, System) else system
        for note in plan.notes:
            _log.warning("system '%s': %s", plan.name, note)
        n = time_grid(t0, stop_time, h)
        lay = layout(plan, h)
        out = Path(out_dir) if out_dir is not None else None
        _warn_if_long(plan.name, n, h)
        rec = self._recording(plan, lay, n, (t0, stop_time, h), out, labels or {}, observers)
        state = _Run(self, plan, lay, rec)
        try:
            state.open(t0, stop_time)
            state.loop(n, t0, h, self.progress if progress is None else progress)
        except BaseException as exc:
            state.abort()
            new = _fail(exc, rec, out, state.k, state.t, plan)
            if new is exc:  # KeyboardInterrupt: partial results written, re-raise as is
                raise
            raise new from exc
        return state.finish(n)

    def _recording(self, plan: Plan, lay: Layout, n: int, grid, out: Path | None,
                   labels: Mapping[str, str], observers: Sequence[Callable] = ()) -> Recording:
        t0, stop_time, h = grid
        meta = {
            "system": plan.name,
            "t0": t0, "stop_time": stop_time, "h": h, "steps": n,
            "fmus": {s.name: plan.infos[s.name].metadata() | {"start": dict(s.start)} for s in plan.fmus},
            "blocks": [{"name": b.name, "type": type(b).__name__, "dt": b.dt, "delay": b.delay}
                       for b in plan.blocks],
            "connections": [[a.key, b.key] for a, b in plan.connections],
            "notes": list(plan.notes),
        }
        name = {c: labels.get(c, c) for c in lay.columns}
        aliases = {labels.get(k, k): name[v] for k, v in plan.aliases.items() if v in name}
        return Recording([name[c] for c in lay.columns], {name[c]: plan.units.get(c) for c in lay.columns},
                         path=None if out is None else out / "signals.csv", capacity=n + 1,
                         chunk_rows=self.chunk_rows, writer=self.writer, aliases=aliases, meta=meta,
                         observers=observers)

    def _progress(self, bar, mode, k, n, t_start):
        """Create or update the progress bar; returns (bar, next step to look again)."""
        if bar is None:
            elapsed = _time.perf_counter() - t_start
            expected = elapsed / max(k, 1) * n
            if n > LONG_RUN_STEPS and k < 2 * 100:  # once, at the first look: the measured estimate
                _log.warning("%s steps: at the first %d steps' speed this run takes about %s", f"{n:,}", k,
                             _duration(expected))
            if mode is True or (mode == "auto" and expected > self.progress_after):
                from tqdm import tqdm  # optional: only when a bar is shown

                bar = tqdm(total=n, initial=k, unit="step", desc="co-simulation", file=sys.stderr,
                           dynamic_ncols=True, leave=False)
            else:
                return None, (2 * k if mode == "auto" else n + 1)
        bar.update(k - bar.n)
        return bar, k + max(1, n // 200)


class _Run:
    """One run's live state: the FMU instances, their readers and writers over the signal vector, the
    current step ``k`` and time ``t`` (for failure reports), the progress bar."""

    def __init__(self, master: Master, plan: Plan, lay: Layout, rec: Recording):
        self.master, self.plan, self.lay, self.rec = master, plan, lay, rec
        self.values = np.zeros(len(lay.columns))
        self.fmus: list[Instance] = []
        self.k, self.t = -1, 0.0
        self.bar = None
        self.terminated: Terminated | None = None
        self.wall0 = _time.perf_counter()

    def open(self, t0: float, stop_time: float) -> None:
        """Instantiate and initialise every FMU, then wire readers and writers to the signal vector."""
        self.t = t0
        for spec in self.plan.fmus:
            f = open_fmu(spec.path, spec.name, debug_logging=self.master.debug_logging, integrator=spec.integrator)
            self.fmus.append(f)
            f.initialize(spec.start, t0=t0, stop_time=stop_time)
        self.exchange = [self._get(x) if isinstance(x, Get) else self._set(x) for x in self.lay.exchange]
        self.late = [self._set(x) for x in self.lay.late]
        for s in self.lay.blocks:
            s.block.reset()
        self.publish = [(s.m, self._block(s, "output")) for s in self.lay.blocks if s.block.delay]
        self.run_blocks = [(s.m, self._block(s, "step")) for s in self.lay.blocks]
        self.steps = [f.do_step for f in self.fmus]
        self.append = self.rec.append
        self.profile = _Profile(self) if self.master.profile else None

    def _get(self, x: Get) -> Callable[[float], None]:
        values = self.values
        reader = self.fmus[x.fmu].reader(x.names, values[x.a:x.b])
        if reader.names != x.names:  # the layout follows order_by_type, as the readers do
            raise CosimError(f"FMU '{self.fmus[x.fmu].name}': reader layout {reader.names} differs from the "
                             f"master's {x.names}", component=self.fmus[x.fmu].name)
        read, check, zeros = reader.read, reader.check, np.zeros(x.b - x.a)
        vals = values[x.a:x.b]

        def get(t: float) -> None:
            read(t)
            if vals.dot(zeros) != 0.0:  # NaN iff a value read is NaN or infinite
                check(t)

        return get

    def _set(self, x: Set) -> Callable[[float], None]:
        writer = self.fmus[x.fmu].writer(x.names)
        src, buf, take = np.array(x.sources, dtype=np.intp), writer.values, self.values.take
        # the writer may order the names by type: gather in its order
        order = [x.names.index(nm) for nm in writer.names]
        src = src[order]
        write = writer.write

        def set_(t: float) -> None:
            take(src, out=buf)
            write(t)

        return set_

    def _block(self, s: BlockSlot, call: str) -> Callable[[int, float, Any], Any]:
        """``op(k, t, pending)``: the block's ``step_array`` (or ``output_array``) at ``t_k`` on its
        inputs gathered into a buffer, its outputs copied into the signal vector; returns ``pending``
        with its non-finite outputs left to the FMUs' input checks."""
        blk, unchecked = s.block, self.lay.unchecked
        fn = blk.step_array if call == "step" else blk.output_array
        src, take = np.array(s.sources, dtype=np.intp), self.values.take
        u, out, isfinite = np.empty(len(s.sources)), self.values[s.a:s.b], math.isfinite
        always = call == "step"  # output_array needs the inputs only at the first hit (k = 0)

        def op(k: int, t: float, pending):
            if always or k == 0:
                take(src, out=u)
                ins = u
            else:
                ins = None
            try:
                out[:] = fn(t, ins)
            except (CosimError, Terminated):
                raise
            except Exception as exc:
                raise CosimError(f"block '{blk.name}' ({type(blk).__name__}) failed at t = {t:.9g} s: "
                                 f"{type(exc).__name__}: {exc}", component=blk.name, call=call,
                                 time=t) from exc
            if not isfinite(sum(out.tolist())):  # (no numpy reduction: it would warn on inf - inf)
                pending = _check_block_outputs(blk, out, unchecked, t, pending)
            return pending

        return op

    def loop(self, n: int, t0: float, h: float, mode: Any) -> None:
        """Steps 1-5 of the module docstring at every communication point (see there)."""
        values, append = self.values, self.append
        exchange, late, steps = self.exchange, self.late, self.steps
        next_check = min(n, 100) if mode else n + 1
        self.t_start = _time.perf_counter()
        k, last = 0, n
        while True:
            self.k, self.t = k, t = k, t0 + k * h
            try:
                for op in exchange:
                    op(t)
                pending = self._blocks(k, t)
            except Terminated as exc:  # asked at t_k, before its row: the last row is t_{k-1}
                return self._terminated(exc, t)
            append(t, values)
            if k == last:
                break
            for op in late:
                op(t)
            if pending:
                _accepted_non_finite(pending, self.plan, t)
            for i, step in enumerate(steps):
                try:
                    step(t, h)
                except Terminated as exc:
                    if not self._complete_step(exc, steps[i + 1:], t, h):
                        return self._terminated(exc, t)
                    last, self.terminated = k + 1, exc
                    break
            if k >= next_check:
                self.bar, next_check = self.master._progress(self.bar, mode, k, n, self.t_start)
            k += 1
        if self.terminated is not None:
            self._terminated(self.terminated, t)

    def _blocks(self, k: int, t: float):
        """Step 2: delayed blocks publish, then every block hit at ``t_k`` runs; returns the non-finite
        block outputs left to the FMUs' input checks."""
        pending = None
        for m, op in self.publish:
            if not k % m:  # publish what delayed blocks apply from t_k on
                pending = op(k, t, pending)
        for m, op in self.run_blocks:
            if not k % m:
                pending = op(k, t, pending)
        return pending

    @staticmethod
    def _complete_step(exc: Terminated, rest, t: float, h: float) -> bool:
        """An FMU asked to end the run in its step from ``t``. If it got to ``t + h`` (the step is
        complete), the FMUs after it (``rest``) complete the step too and True is returned."""
        def reached(e: Terminated) -> bool:
            return e.time is not None and abs(e.time - (t + h)) <= GRID_TOL * max(abs(t + h), h)

        if not reached(exc):
            return False
        for step in rest:
            try:
                step(t, h)
            except Terminated as other:
                if not reached(other):
                    return False
        return True

    def _terminated(self, exc: Terminated, t: float) -> None:
        """Record in the metadata who ended the run and when (the run itself ends without error)."""
        rows = len(self.rec)
        self.rec.meta["terminated"] = {
            "component": exc.component,
            "time": exc.time if exc.time is not None else t,
            "message": str(exc),
            "last_row_time": self.rec.last_time if rows else None,
            "log": list(getattr(exc, "log", ()))[-20:],  # the FMU's last lines: why it asked
        }

    def abort(self) -> None:
        """Close the progress bar and every FMU quietly (while another error is handled)."""
        if self.bar is not None:
            self.bar.close()
        for f in reversed(self.fmus):
            try:
                f.close(quiet=True)
            except Exception:  # pragma: no cover - close(quiet) does not raise
                pass

    def finish(self, n: int) -> Recording:
        """Close the bar, the recording and the FMUs (a failing terminate is raised); timing into meta."""
        t_end = _time.perf_counter()
        if self.bar is not None:
            self.bar.update(max(self.k, 0) - self.bar.n)
            self.bar.close()
        self.rec.close()
        first_error = None
        for f in reversed(self.fmus):
            try:
                f.close()
            except CosimError as exc:
                first_error = first_error or exc
        loop = t_end - getattr(self, "t_start", t_end)
        self.rec.meta["wall_time_s"] = t_end - self.wall0  # instantiation, initialisation and the loop
        self.rec.meta["loop_time_s"] = loop
        self.rec.meta["loop_per_step_us"] = 1e6 * loop / max(len(self.rec), 1)
        if self.profile is not None:
            self.rec.meta["profile"] = self.profile.parts(loop)
            self.rec.meta["profile_calls"] = dict(self.profile.calls)
        if first_error is not None:
            raise first_error
        return self.rec


class _Profile:
    """Timers around the parts of a run's step (``Master(profile=True)``): wraps the run's operations
    in place, so a run without profiling has none."""

    def __init__(self, run: _Run):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        lay, names = run.lay, [f.name for f in run.fmus]
        run.exchange = [self.wrap(f"{names[x.fmu]} get/set", op) for x, op in zip(lay.exchange, run.exchange)]
        run.late = [self.wrap(f"{names[x.fmu]} get/set", op) for x, op in zip(lay.late, run.late)]
        run.steps = [self.wrap(f"{n} doStep", op) for n, op in zip(names, run.steps)]
        delayed = [s for s in lay.blocks if s.block.delay]
        run.publish = [(m, self.wrap(f"block {s.block.name}", op)) for s, (m, op) in zip(delayed, run.publish)]
        run.run_blocks = [(m, self.wrap(f"block {s.block.name}", op))
                          for s, (m, op) in zip(lay.blocks, run.run_blocks)]
        run.append = self.wrap("recording", run.append)

    def wrap(self, part: str, fn: Callable) -> Callable:
        """``fn`` with its time added to ``seconds[part]`` and its calls counted in ``calls[part]``."""
        seconds, calls, clock = self.seconds, self.calls, _time.perf_counter
        seconds.setdefault(part, 0.0)
        calls.setdefault(part, 0)

        def timed(*args):
            t0 = clock()
            try:
                return fn(*args)
            finally:
                seconds[part] += clock() - t0
                calls[part] += 1

        return timed

    def parts(self, loop: float) -> dict[str, float]:
        """Seconds per part, and ``master``: the loop's time [s] not in any part."""
        return self.seconds | {"master": loop - sum(self.seconds.values())}


# -- failures ---------------------------------------------------------------------------------------


def _fail(exc: BaseException, rec: Recording, out: Path | None, k: int, t: float, plan: Plan) -> BaseException:
    """Write the partial results and the error record; return the exception to raise."""
    if isinstance(exc, CosimError):
        err = exc
    elif isinstance(exc, KeyboardInterrupt):
        err = CosimError(f"{exc or 'interrupted'} at t = {t:.9g} s", time=t)
    else:
        err = CosimError(f"{type(exc).__name__} at t = {t:.9g} s: {exc}", time=t)
    if isinstance(exc, KeyboardInterrupt) and out is None:  # stopped on purpose: no temporary folder
        return exc
    folder = out if out is not None else Path(tempfile.mkdtemp(prefix="rcm_cosim_failed_"))
    folder.mkdir(parents=True, exist_ok=True)
    csv = folder / "signals.csv"
    if rec.path is not None:
        rec.close()
    else:
        rec.to_csv(csv)
    rows = len(rec)
    last = rec.last_time if rows else None
    info = err.context() | {
        "step": k,
        "rows": rows,
        "last_row_time": last,
        "signals_csv": str(csv),
        "system": plan.name,
        "exception": type(exc).__name__,
        "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__)),
    }
    (folder / "run_error.json").write_text(json.dumps(info, indent=2, default=str), encoding="utf-8")
    (folder / "run_error.txt").write_text(f"{err}\n\nstep {k}, t = {t:.9g} s; {rows} rows written to "
                                          f"{csv}\n\n{info['traceback']}", encoding="utf-8")
    if isinstance(exc, KeyboardInterrupt):  # re-raised as is; the caller says where the results are
        exc.partial_dir = folder
        return exc
    upto = f"{rows} rows, up to t = {last!r} s" if rows else "no rows"
    where = f"at step {k} (t = {t:.9g} s)" if k >= 0 else "during initialisation"
    new = CosimError(f"{err}\nRun stopped {where}. Partial results ({upto}) in {csv}; "
                     f"error details in {folder / 'run_error.json'}",
                     component=err.component, path=err.path, call=err.call, variables=err.variables,
                     time=err.time if err.time is not None else t, log=err.log, status=err.status)
    new.partial_dir = folder
    return new


def _check_block_outputs(blk, vals: np.ndarray, unchecked, t: float, pending):
    bad = [(nm, v) for nm, v in zip(blk.output_names, vals.tolist()) if not math.isfinite(v)]
    if not bad:
        return pending
    stop = [(nm, v) for nm, v in bad if f"{blk.name}.{nm}" not in unchecked]
    if stop:
        raise CosimError(f"block '{blk.name}' ({type(blk).__name__}) gave non-finite output(s) at t = {t:.9g} s: "
                         + ", ".join(f"{nm} = {v!r}" for nm, v in stop), component=blk.name, call="step",
                         variables=tuple(nm for nm, _ in stop), time=t)
    return (pending or []) + [(f"{blk.name}.{nm}", v) for nm, v in bad]


def _accepted_non_finite(pending, plan: Plan, t: float) -> None:
    srcs = {s for s, _ in pending}
    dsts = [f"{d} <- {s}" for d, s in plan.aliases.items() if s in srcs]
    raise CosimError(f"non-finite block output(s) at t = {t:.9g} s reached FMU input(s) without an FMU error: "
                     + ", ".join(f"{s} = {v!r}" for s, v in pending) + f" (driving {', '.join(dsts)})",
                     variables=tuple(srcs), time=t, call="fmi2SetReal")


def run(system: System | Plan, stop_time: float, h: float, t0: float = 0.0,
        out_dir: str | os.PathLike | None = None, progress: Any = "auto") -> Recording:
    """``Master(progress=progress).run(system, stop_time, h, t0, out_dir)``."""
    return Master(progress=progress).run(system, stop_time, h, t0=t0, out_dir=out_dir)
