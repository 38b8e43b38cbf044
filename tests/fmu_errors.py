"""The FMU error-case runner shared by the FMU test modules.

An error case is a function that drives a fresh FMU instance into a failing call. Each case runs in a
process of its own (a crash or an abort inside the FMU then fails the test instead of the test session):
the test module runs itself as a script (:func:`run_script`), the script calls :func:`run_case` on the
instance and prints the JSON of the result, and the test checks it with :func:`check_error`.
"""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Callable

from fmpy.fmi1 import FMICallException

from fmi2_slave import Slave  # noqa: E402  (tests/ is on sys.path)

ERROR_STATUS = 3  # fmi2Error and fmi3Error


def run_case(instance, case: Callable, probe: Callable | None = None) -> dict:
    """Run one error case on an instance (its ``messages`` list holds the logged (status, ..., message)).

    Parameters
    ----------
    instance : object
        A fresh FMU instance with ``fmu`` and ``messages``.
    case : callable
        ``case(instance)``: the calls that must end in an error status.
    probe : callable, optional
        ``probe(instance)``: a call the instance must refuse after the error (in the error state).

    Returns
    -------
    dict
        ``raised``: ``"function:status"`` of the call that failed ("" if none did); ``messages``: the messages
        logged with the error status; with ``probe``, ``refused_after``: whether the probe was refused.
        The caller frees the instance.
    """
    raised = ""
    try:
        case(instance)
    except FMICallException as exc:
        raised = f"{exc.function}:{exc.status}"
    result = {"raised": raised, "messages": [m[-1] for m in instance.messages if m[0] == ERROR_STATUS]}
    if probe is not None:
        try:
            probe(instance)
            result["refused_after"] = False
        except FMICallException:
            result["refused_after"] = True
    return result


def run_fmi2_case(path: str, case: Callable, probe: Callable | None = None) -> dict:
    """:func:`run_case` on a fresh FMI 2.0 Co-Simulation instance of the FMU at ``path``, freed afterwards."""
    s = Slave(path)
    try:
        return run_case(s, case, probe)
    finally:
        s.close()


def run_script(script: str, *args: str, timeout: float = 120.0):
    """Run a test module as a script in its own process; the JSON its last output line holds."""
    proc = subprocess.run([sys.executable, script, *args], capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"host process died or failed: {proc.returncode}\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def check_error(result: dict, words, refused: bool = False) -> None:
    """Assert that a case's failing call returned the error status, logged a message with every one of
    ``words``, and (``refused``) that the instance refused the next call."""
    assert result["raised"].endswith(f":{ERROR_STATUS}"), result
    assert result["messages"], "no error message logged"
    text = " | ".join(result["messages"])
    for word in words:
        assert word in text, (word, text)
    if refused:
        assert result["refused_after"]
