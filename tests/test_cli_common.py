"""Tests of rcm_cosim.cli.common: one place turns the project's errors into one line and exit status 2
(the arm's safety stop: 1)."""

import argparse

import pytest

from rcm_cosim.app.closedloop import SafetyStop
from rcm_cosim.cli.common import EPILOG, EXIT_ERROR, EXIT_SAFETY_STOP, UsageError, run_command
from rcm_cosim.cosim import CosimError
from rcm_cosim.errors import RcmCosimError


def _args(fn):
    return argparse.Namespace(command="demo", func=fn)


@pytest.mark.parametrize("exc", [UsageError("bad --flag"), CosimError("FMU 'a': fmi2DoStep returned error"),
                                 RcmCosimError("scenario x: field y"), FileNotFoundError("no such file: z")],
                         ids=["usage", "cosim", "base", "os"])
def test_user_errors_become_one_line_and_status_2(capsys, exc):
    def fail(args):
        raise exc

    assert run_command(_args(fail)) == EXIT_ERROR == 2
    err = capsys.readouterr().err
    assert err == f"rcm-cosim demo: error: {exc}\n"


def test_a_bug_keeps_its_traceback():
    def bug(args):
        raise KeyError("oops")

    with pytest.raises(KeyError):  # the console script then exits with status 1 and the traceback
        run_command(_args(bug))


def test_success_passes_the_status_through():
    assert run_command(_args(lambda args: 0)) == 0
    assert "0 done" in EPILOG and "2 user, scenario or run error" in EPILOG and "1 the arm's safety stop" in EPILOG
    assert "unexpected failure" in EPILOG


def test_the_arms_safety_stop_is_one_line_and_status_1(capsys):
    msg = "the arm's safety stop ended the run: joint 4 at 2.31 rad/s exceeds its limit 2.23 rad/s at t = 1.2 s"

    def stop(args):
        raise SafetyStop(msg, component="lwr", time=1.2)

    assert run_command(_args(stop)) == EXIT_SAFETY_STOP == 1
    assert capsys.readouterr().err == f"rcm-cosim demo: {msg}\n"
