"""The examples/ scripts the README points to run and do what they say."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_own_controller_block_runs_in_closed_loop_with_the_realistic_arm():
    """A user's block with only ``compute`` (mappings) runs through the master's array path unchanged:
    the arm follows its joint-7 sine, to the joint servo's lag, and holds the other joints."""
    example = _load("own_controller")
    block, rec = example.run(stop_time=1.0)
    assert "compute_array" not in vars(type(block))  # the base class's mapping adapter is what runs
    q = rec.vector("lwr.q", 7)
    q_d = np.array([block.desired(t)[0] for t in rec.time])
    assert len(rec.time) == 1001
    assert np.ptp(q[:, 6]) > 0.9 * block.amplitude  # it moved (half a period: 0 -> amplitude -> 0)
    assert np.abs(q[rec.time > 0.5, 6] - q_d[rec.time > 0.5, 6]).max() < 0.1 * block.amplitude
    assert np.abs(q[:, :6] - q_d[:, :6]).max() < 1e-4
    assert block.correction != 0.0  # the measured angles reached compute
