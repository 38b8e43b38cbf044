"""What every subcommand shares: the exit statuses and the one place that turns an error into a message.

Exit status
-----------
0
    Done (also when an FMU ended the run early by asking to terminate).
2
    A user, scenario or run error: a bad argument, scenario, FMU or system, a failed FMU call, a
    failed build or export. One line ``rcm-cosim <command>: error: <message>`` on stderr, no
    traceback. Every such error derives from :class:`rcm_cosim.errors.RcmCosimError`.
1
    The realistic arm's safety stop ended a run (a joint over its speed limit, ``plant.saturate`` false):
    one line naming the joint, its speed, the limit and the time, and where signals.csv up to the stop
    is (no summary.json, no complete.json; run_error.json holds the record). Anything else that is not
    one of the project's errors gets 1 too: a bug, reported with Python's traceback.
130, 143
    Interrupted by Ctrl-C (SIGINT) or SIGTERM (128 + the signal's number): one line on stderr naming
    where the partial results are, the error record ``run_error.json`` written there, temporary
    folders removed, no traceback (:mod:`rcm_cosim.app.interrupt`).
"""

from __future__ import annotations

import argparse
import sys

from rcm_cosim.app.closedloop import SafetyStop
from rcm_cosim.app.interrupt import exit_status, signal_name, stop_on_signals
from rcm_cosim.errors import RcmCosimError
from rcm_cosim.exchange.controller_fmu import ExportError
from rcm_cosim.exchange.engines import EngineError
from rcm_cosim.exchange.ssp import SSPError
from rcm_cosim.model.geometry import ProjectionError
from rcm_cosim.model.ik import IKError
from rcm_cosim.plants.build import FmuBuildError
from rcm_cosim.scenario import ScenarioError

__all__ = ["EXIT_OK", "EXIT_ERROR", "EXIT_BUG", "EXIT_SAFETY_STOP", "EPILOG", "UsageError", "USER_ERRORS", "run_command"]

EXIT_OK, EXIT_ERROR, EXIT_BUG = 0, 2, 1
EXIT_SAFETY_STOP = 1  # fixed by issue 11's interface: the arm's safety stop ends a run with status 1

EPILOG = ("exit status: 0 done (also when an FMU other than the arm ends the run early); 2 user, scenario or "
          "run error (one line on stderr); 1 the arm's safety stop (one line: joint, speed, limit, time; "
          "signals.csv up to the stop kept) or an unexpected failure (a bug: Python's traceback); 130 / 143 "
          "interrupted by Ctrl-C / SIGTERM (partial results kept, run_error.json)")


class UsageError(RcmCosimError):
    """A command-line argument that does not fit (beyond what argparse checks)."""


# Transitional: the project's errors that do not derive from RcmCosimError yet drop out of this tuple by
# themselves once they do; ValueError stays while the studies runner and parts of the app raise it for
# bad input (unknown study, unreachable start). OSError: a file or folder the user named.
_NOT_YET_BASED = tuple(c for c in (ScenarioError, SSPError, EngineError, ExportError, FmuBuildError, IKError,
                                   ProjectionError, ValueError) if not issubclass(c, RcmCosimError))
USER_ERRORS = (RcmCosimError, OSError) + _NOT_YET_BASED


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed subcommand ``args.func(args)``; a user error becomes one line and exit status 2,
    an interruption (SIGINT, SIGTERM) one line and 130 / 143."""
    try:
        with stop_on_signals():
            return args.func(args)
    except SafetyStop as exc:
        print(f"rcm-cosim {args.command}: {exc}", file=sys.stderr)
        return EXIT_SAFETY_STOP
    except USER_ERRORS as exc:
        print(f"rcm-cosim {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt as exc:
        print(f"rcm-cosim {args.command}: {interrupted_message(exc)}", file=sys.stderr)
        return exit_status(exc)


def interrupted_message(exc: KeyboardInterrupt) -> str:
    """``interrupted by SIGINT; partial results in DIR (...)`` from the exception's ``partial_dir``."""
    text = f"interrupted by {signal_name(exit_status(exc) - 128)}"
    where = getattr(exc, "partial_dir", None)
    done = getattr(exc, "finished", None)
    if done is not None:
        text += f"; {done} finished (kept, each with its summary.json)"
    return text + (f"; partial results in {where} (see run_error.json)" if where else "; nothing written")
