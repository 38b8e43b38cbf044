"""Co-Simulation FMUs of FMI 2.0 and 3.0: :class:`FMU`, every call status-checked.

Life cycle (:class:`~rcm_cosim.cosim.fmi.instance.Instance`): construction extracts and
instantiates; :meth:`~Instance.initialize`; then :meth:`FMU.do_step`, readers and writers (or
``get`` / ``set``); :meth:`~Instance.close`. Use as a context manager.

FMI 3.0 FMUs are instantiated without event mode and without early return: the FMU handles its
events inside ``fmi3DoStep``; a step that returns early anyway is an error.

An FMU that asks to end the simulation raises :class:`~rcm_cosim.cosim.errors.Terminated` (not an
error) from :meth:`FMU.do_step`, with the time it reached:

- FMI 2.0: ``fmi2DoStep`` returned ``fmi2Discard`` and ``fmi2GetBooleanStatus(fmi2Terminated)`` is
  true; the time is ``fmi2GetRealStatus(fmi2LastSuccessfulTime)`` (the step's start if the FMU cannot
  tell). A Discard without ``fmi2Terminated`` stays an error.
- FMI 3.0: ``fmi3DoStep`` set ``terminateSimulation``; the time is its ``lastSuccessfulTime``.

After that the instance is ``stopped``: values can still be read, :meth:`~Instance.close` terminates
and frees it, and no further step is made.
"""

from __future__ import annotations

from ctypes import byref, c_bool, c_double, c_int

from rcm_cosim.cosim.errors import CosimError, Terminated
from rcm_cosim.cosim.fmi.calls import DISCARD, FMI2_LAST_SUCCESSFUL_TIME, FMI2_TERMINATED
from rcm_cosim.cosim.fmi.instance import Instance

__all__ = ["FMU"]


class FMU(Instance):
    """One instance of an FMI 2.0 or 3.0 Co-Simulation FMU, every call status-checked.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file.
    name : str, optional
        Instance name (default: the model name).
    debug_logging : bool
        ``loggingOn`` at instantiation (the FMU's log lines are collected in either case).
    log_size : int
        Number of log lines kept for error messages.
    """

    interface = "cs"

    def __init__(self, path, name=None, *, debug_logging: bool = False, log_size: int = 200):
        super().__init__(path, name, debug_logging=debug_logging, log_size=log_size)
        if self.major == 3:
            self._flags = (c_bool(), c_bool(), c_bool(), c_double())  # event, terminate, early, last time
            self._flag_refs = tuple(byref(f) for f in self._flags)

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` [s] by ``h`` [s].

        Raises
        ------
        Terminated
            The FMU asked to end the simulation (see the module docstring).
        CosimError
            The step failed, or the instance is not running (not initialised, or stopped).
        """
        if self._state in ("stopped", "instantiated"):  # failed or closed: every call is refused anyway
            self._require(("running",), "do_step")
        if self.major == 2:
            if self.call("fmi2DoStep", t, h, 1, t=t, discard=True) == DISCARD:
                self._discarded(t)
        else:
            status = self.call("fmi3DoStep", t, h, True, *self._flag_refs, t=t, discard=True)
            self._after_fmi3_step(t, status)
        self.time = t + h

    def _discarded(self, t: float) -> None:
        """fmi2DoStep returned fmi2Discard: the FMU asked to terminate, or the step failed."""
        done = c_int(0)
        if self.call("fmi2GetBooleanStatus", FMI2_TERMINATED, byref(done), t=t, discard=True) != DISCARD \
                and done.value:
            last = c_double(t)
            if self.call("fmi2GetRealStatus", FMI2_LAST_SUCCESSFUL_TIME, byref(last), t=t, discard=True) == DISCARD:
                last.value = t  # the FMU cannot tell: the last communication point is safe
            self._stop(last.value, "fmi2DoStep returned fmi2Discard and fmi2Terminated is true")
        self._fail("fmi2DoStep", DISCARD, (), t, "and fmi2GetBooleanStatus(fmi2Terminated) is not true")

    def _after_fmi3_step(self, t: float, status: int) -> None:
        _, terminate, early, last = self._flags
        if terminate.value:
            self._stop(last.value, "fmi3DoStep set terminateSimulation")
        if status == DISCARD:
            self._fail("fmi3DoStep", DISCARD, (), t, "without terminateSimulation")
        if early.value:
            self._fail_flag(t, f"returned early at t = {last.value!r} s although early return was not allowed",
                            "early return")

    def _stop(self, time: float, why: str) -> None:
        self._state = "stopped"
        self.time = time
        raise Terminated(f"FMU '{self.name}' ({self.path.name}) asked to terminate the simulation at "
                         f"t = {time!r} s ({why})", component=self.name, time=time,
                         log=tuple(self.log))

    def _fail_flag(self, t: float, what: str, status: str):
        self._state = "error"
        self._refuse(f"fmi3DoStep {what}")
        raise CosimError(self._message("fmi3DoStep", what, (), t), component=self.name, path=self.path,
                         call="fmi3DoStep", time=t, log=tuple(self.log), status=status)
