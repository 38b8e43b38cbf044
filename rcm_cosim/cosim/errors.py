"""Errors of the co-simulation engine, and the signal of an FMU that asks to end the simulation."""

from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

from rcm_cosim.errors import RcmCosimError


class CosimError(RcmCosimError, RuntimeError):
    """A co-simulation failure, with the context needed to find its cause.

    Attributes
    ----------
    component : str or None
        Instance name of the FMU or block that failed.
    path : str or None
        FMU file, when an FMU failed.
    call : str or None
        FMI function (``fmi2DoStep``...) or block method that failed.
    variables : tuple of str
        Variables involved in the failing call.
    time : float or None
        Simulation time of the failure [s].
    log : tuple of str
        Lines the FMU logged before the failure (most recent last).
    partial_dir : pathlib.Path or None
        Set by the master: folder holding the results recorded before the failure.
    """

    def __init__(
        self,
        message: str,
        *,
        component: str | None = None,
        path: str | os.PathLike | None = None,
        call: str | None = None,
        variables: Sequence[str] = (),
        time: float | None = None,
        log: Sequence[str] = (),
        status: str | None = None,
    ):
        super().__init__(message)
        self.component = component
        self.path = None if path is None else str(path)
        self.call = call
        self.variables = tuple(variables)
        self.time = time
        self.log = tuple(log)
        self.status = status
        self.partial_dir: Path | None = None

    def context(self) -> dict[str, Any]:
        """Fields of the error as a JSON-serialisable dict."""
        return {
            "message": str(self),
            "component": self.component,
            "path": self.path,
            "call": self.call,
            "status": self.status,
            "variables": list(self.variables),
            "time": self.time,
            "log": list(self.log),
        }


class Terminated(Exception):
    """Raised by an FMU wrapper's step when the FMU asked to end the simulation (not an error).

    FMI 2.0: ``fmi2DoStep`` returned ``fmi2Discard`` and ``fmi2GetBooleanStatus(fmi2Terminated)`` is true;
    FMI 3.0: ``fmi3DoStep`` set ``terminateSimulation``; Model Exchange: ``terminateSimulation`` in the
    event update. The master ends the run cleanly at :attr:`time` with every row up to it recorded.

    Attributes
    ----------
    component : str or None
        Instance name of the FMU that asked.
    time : float
        Simulation time at which it asked [s].
    log : tuple of str
        Lines the FMU logged before it asked (most recent last): why it ended the run, when it says.
    """

    def __init__(self, message: str, *, component: str | None = None, time: float | None = None,
                 log: Sequence[str] = ()):
        super().__init__(message)
        self.component = component
        self.time = time
        self.log = tuple(log)


def close_matches(name: str, candidates: Iterable[str], n: int = 5) -> str:
    """Phrase listing the candidates closest to ``name`` (for error messages)."""
    cands = list(candidates)
    # array names (q[1]...) also offer their stem (q), which connections may use
    pool = list(dict.fromkeys(cands + [c.split("[")[0] for c in cands if "[" in c]))
    hits = difflib.get_close_matches(name, pool, n=n, cutoff=0.6)
    if not hits:
        # fall back on prefix matches, useful for array elements such as q[1]
        stem = name.split("[")[0]
        hits = [c for c in cands if c.split("[")[0] == stem][:n]
    return f"; close matches: {', '.join(hits)}" if hits else ""
