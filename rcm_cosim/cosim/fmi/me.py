"""Model Exchange FMUs of FMI 2.0 and 3.0, stepped like Co-Simulation FMUs by an integrator.

:class:`MEModel` has the interface of :class:`~rcm_cosim.cosim.fmi.cs.FMU` (``initialize``,
``reader``, ``writer``, ``get``, ``set``, ``do_step``, ``close``), so the master steps it like a CS
FMU. Between communication points (``do_step(t, h)``) an
:class:`~rcm_cosim.cosim.fmi.integrators.Integrator` integrates it with the inputs held (zero-order
hold) and handles its events (:mod:`rcm_cosim.cosim.fmi.integrators`).

The FMI mode rules this module keeps:

- after the initialisation mode, the FMU is in event mode: the event iteration runs
  (``fmi2NewDiscreteStates`` / ``fmi3UpdateDiscreteStates`` until no update is needed) and the FMU
  enters continuous-time mode;
- an event (state, time, step, or a changed discrete input): ``EnterEventMode``, the event
  iteration, ``EnterContinuousTimeMode``, and the states and event indicators read again;
- discrete inputs (Integer, Boolean, Enumeration, FMI 3.0 integer types, Real variables that are not
  ``continuous``) are set only in event mode: a :class:`~rcm_cosim.cosim.fmi.values.Writer` whose
  discrete values changed triggers an event at the communication point and sets them inside it;
  continuous Real inputs are set directly in continuous-time mode;
- ``terminateSimulation`` (from ``CompletedIntegratorStep`` or the event iteration) raises
  :class:`~rcm_cosim.cosim.errors.Terminated` at that time; the instance is then ``stopped``;
- a run without progress (``Integrator.max_stalled_events`` consecutive events closer than
  ``ZENO_WINDOW`` in time, or an event iteration that does not converge) is stopped with a
  CosimError saying so.
"""

from __future__ import annotations

import math
from ctypes import POINTER, byref, c_bool, c_double, c_int

import numpy as np
from fmpy.fmi2 import fmi2EventInfo

from rcm_cosim.cosim.errors import CosimError, Terminated
from rcm_cosim.cosim.fmi.instance import Instance
from rcm_cosim.cosim.fmi.integrators import Integrator, advance
from rcm_cosim.cosim.tolerances import EVENT_TIME_TOL, MAX_EVENT_ITERATIONS, TIME_MATCH_TOL, ZENO_WINDOW, scale

__all__ = ["MEModel"]

# the Model Exchange calls that differ by name between FMI 2.0 and 3.0
_CALLS = {
    2: dict(derivatives="fmi2GetDerivatives", update="fmi2NewDiscreteStates"),
    3: dict(derivatives="fmi3GetContinuousStateDerivatives", update="fmi3UpdateDiscreteStates"),
}
# and those that differ by prefix only
for _major, _names in _CALLS.items():
    _names.update({n: f"fmi{_major}{n}" for n in (
        "SetTime", "SetContinuousStates", "GetEventIndicators", "CompletedIntegratorStep", "EnterEventMode",
        "EnterContinuousTimeMode", "GetContinuousStates")})


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(POINTER(c_double))


class MEModel(Instance):
    """One instance of an FMI 2.0 or 3.0 Model Exchange FMU, stepped like a CS FMU.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file (with a Model Exchange interface).
    name : str, optional
        Instance name (default: the model name).
    integrator : Integrator
        How the FMU is integrated between communication points.
    debug_logging : bool
        ``loggingOn`` at instantiation.
    log_size : int
        FMU log lines kept for error messages.

    Attributes
    ----------
    x : numpy.ndarray
        Continuous states at :attr:`time`.
    time : float
        Time the model has reached [s].
    events : int
        Events handled so far (after the initial event iteration).
    next_event : float
        Time of the next time event [s] (inf: none).
    """

    interface = "me"

    def __init__(self, path, name=None, integrator: Integrator = Integrator(), *,
                 debug_logging: bool = False, log_size: int = 200):
        super().__init__(path, name, debug_logging=debug_logging, log_size=log_size)
        self.integrator = integrator
        self.nx, self.nz = self.info.n_states, self.info.n_event_indicators
        self._names = _CALLS[self.major]
        self.x = np.zeros(self.nx)
        self._xbuf, self._dx = np.zeros(self.nx), np.zeros(self.nx)
        self._z, self._z_prev = np.zeros(self.nz), np.zeros(self.nz)
        self._px, self._pdx, self._pz = _ptr(self._xbuf), _ptr(self._dx), _ptr(self._z)
        self.next_event = math.inf
        self.events = 0
        self._last_event, self._stalled = -math.inf, 0
        flag = c_int if self.major == 2 else c_bool
        self._enter, self._terminate = flag(), flag()
        self._info2 = fmi2EventInfo()
        self._flags3 = (c_bool(), c_bool(), c_bool(), c_bool(), c_bool(), c_double())

    def __repr__(self) -> str:
        return f"MEModel({self.name!r}, {str(self.path)!r}, {self.integrator}, state={self._state!r})"

    # -- what the integrator sees (Model protocol) ----------------------------------------------

    def _set_point(self, t: float, x: np.ndarray) -> None:
        self.call(self._names["SetTime"], t, t=t)
        if self.nx:
            self._xbuf[:] = x
            self.call(self._names["SetContinuousStates"], self._px, self.nx, t=t)

    def derivatives(self, t: float, x: np.ndarray) -> np.ndarray:
        """State derivatives at ``(t, x)`` (a new array)."""
        self._set_point(t, x)
        self.call(self._names["derivatives"], self._pdx, self.nx, t=t)
        return self._dx.copy()

    def _indicators(self, t: float) -> np.ndarray:
        self.call(self._names["GetEventIndicators"], self._pz, self.nz, t=t)
        return self._z

    def crossed(self, t: float, x: np.ndarray) -> bool:
        """True when an event indicator at ``(t, x)`` lies in another domain (z > 0 or z <= 0) than at
        the last accepted point."""
        if not self.nz:
            return False
        self._set_point(t, x)
        return bool(np.any((self._indicators(t) > 0) != (self._z_prev > 0)))

    def accept(self, t: float, x: np.ndarray) -> bool:
        """``(t, x)`` reached by the integrator: complete the step, handle any event there.

        Returns
        -------
        bool
            True if an event happened (the states may have been re-initialised).
        """
        t = float(t)
        self._set_point(t, x)
        self.x = np.array(x, dtype=float)
        self.time = t
        self.call(self._names["CompletedIntegratorStep"], True, byref(self._enter), byref(self._terminate), t=t)
        if self._terminate.value:
            self._stop(t, f"{self.prefix}CompletedIntegratorStep set terminateSimulation")
        state_event = False
        if self.nz:
            state_event = bool(np.any((self._indicators(t) > 0) != (self._z_prev > 0)))
            self._z_prev[:] = self._z
        time_event = t >= self.next_event - EVENT_TIME_TOL * scale(t)
        if self._enter.value or state_event or time_event:
            self._event(t)
            return True
        return False

    # -- events -----------------------------------------------------------------------------------

    def event(self, t: float) -> None:
        """An event at ``t`` (event mode, the event iteration, back to continuous-time mode): what a time
        event does, for callers that drive the model point by point (e.g. a linearisation)."""
        self._event(float(t))

    def _event(self, t: float, inside=None) -> None:
        """Event mode at ``t``: ``inside()`` (setting discrete inputs) if given, then the event iteration."""
        self._guard_progress(t)
        self.call(self._names["EnterEventMode"], t=t)
        if inside is not None:
            inside()
        self.events += 1
        self._event_iteration(t)

    def _guard_progress(self, t: float) -> None:
        self._stalled = self._stalled + 1 if t - self._last_event <= ZENO_WINDOW * scale(t) else 0
        self._last_event = t
        if self._stalled >= self.integrator.max_stalled_events:
            self._state = "error"
            raise CosimError(f"ME FMU '{self.name}' ({self.path.name}): no progress in time: "
                             f"{self._stalled + 1} events within {ZENO_WINDOW * scale(t):g} s of each other "
                             f"up to t = {t!r} s (Zeno behaviour or a chattering event indicator)",
                             component=self.name, path=self.path, time=t, call=self._names["EnterEventMode"],
                             log=tuple(self.log), status="no progress")

    def _event_iteration(self, t: float) -> None:
        """Update discrete states until stable, then continuous-time mode; read states and indicators."""
        for _ in range(MAX_EVENT_ITERATIONS):
            needed, terminate, next_defined, next_time = self._update(t)
            if terminate:
                self._stop(t, f"{self._names['update']} set terminateSimulation")
            if not needed:
                break
        else:
            raise CosimError(f"ME FMU '{self.name}' ({self.path.name}): the event iteration at t = {t!r} s "
                             f"did not converge in {MAX_EVENT_ITERATIONS} iterations", component=self.name,
                             path=self.path, time=t, call=self._names["update"], log=tuple(self.log))
        self.next_event = next_time if next_defined else math.inf
        self.call(self._names["EnterContinuousTimeMode"], t=t)
        if self.nx:
            self.call(self._names["GetContinuousStates"], self._px, self.nx, t=t)
            self.x = self._xbuf.copy()
        if self.nz:
            self._z_prev[:] = self._indicators(t)

    def _update(self, t: float) -> tuple[bool, bool, bool, float]:
        """One discrete-state update: (update needed again, terminate, next event defined, its time)."""
        if self.major == 2:
            e = self._info2
            self.call("fmi2NewDiscreteStates", byref(e), t=t)
            return (bool(e.newDiscreteStatesNeeded), bool(e.terminateSimulation),
                    bool(e.nextEventTimeDefined), float(e.nextEventTime))
        f = self._flags3
        self.call("fmi3UpdateDiscreteStates", *(byref(x) for x in f), t=t)
        return f[0].value, f[1].value, f[4].value, f[5].value

    def _stop(self, t: float, why: str) -> None:
        self._state = "stopped"
        self.time = t
        raise Terminated(f"FMU '{self.name}' ({self.path.name}) asked to terminate the simulation at "
                         f"t = {t!r} s ({why})", component=self.name, time=t,
                         log=tuple(self.log))

    def _initialized(self, t0: float) -> None:
        self._event_iteration(t0)  # the initialisation mode ends in event mode

    def _write(self, writer, t) -> None:
        """Continuous inputs directly; changed discrete inputs inside an event at the current time."""
        if self._state != "running":
            writer.send(writer.groups, t)  # before initialisation: every input may be set
            return
        writer.send(writer.continuous, t)
        if writer.discrete and writer.changed():
            self._event(self.time, lambda: writer.send(writer.discrete, t))

    # -- stepping ---------------------------------------------------------------------------------

    def do_step(self, t: float, h: float) -> None:
        """Advance from ``t`` to ``t + h`` [s] with the inputs as last written (zero-order hold).

        Raises
        ------
        Terminated
            The FMU asked to end the simulation (the model stays at that time).
        CosimError
            A call failed, the run made no progress, or ``t`` is not the model's time.
        """
        what = dict(component=self.name, path=self.path, call="do_step", time=t)
        if self._state != "running":
            raise CosimError(f"ME FMU '{self.name}': do_step in state '{self._state}'", **what)
        if not (math.isfinite(h) and h > 0):
            raise CosimError(f"ME FMU '{self.name}': step {h!r} s must be finite and > 0", **what)
        if abs(t - self.time) > TIME_MATCH_TOL * scale(t):
            raise CosimError(f"ME FMU '{self.name}': do_step from t = {t!r} s but the model is at "
                             f"{self.time!r} s", **what)
        try:
            advance(self, self.integrator, t, t + h)
        except CosimError as exc:
            if exc.component is None:  # from the integrator itself: say which FMU
                exc.component, exc.path = self.name, str(self.path)
            raise
        self.time = t + h
