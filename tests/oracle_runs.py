"""Closed-loop runs of a compiled controller block, recorded sample by sample, and their replay through the
block's numpy oracle (tests/mpc_fuzzy_oracle.py, tests/decoupled_oracle.py)."""

from __future__ import annotations

import numpy as np

from rcm_cosim import scenario as scenario_mod
from rcm_cosim.app import closedloop


def recorded_run(monkeypatch, cls, name, stop, **over):
    """Run a packaged scenario's closed loop and record every sample of its controller block (of class
    ``cls``): (block, [(t, u, y)]) with the inputs and outputs of ``compute_array``."""
    s = scenario_mod.replace(scenario_mod.load(name), **{"run.stop_time": stop, **over})
    samples, blocks = [], set()
    compute_array = cls.compute_array

    def spy(self, t, u):
        y = compute_array(self, t, u)
        blocks.add(self)
        samples.append((t, np.array(u, dtype=float), y.copy()))
        return y

    monkeypatch.setattr(cls, "compute_array", spy)
    closedloop.simulate(s, progress=False)
    assert len(blocks) == 1 and len(samples) == round(stop / s.controller.dt) + 1
    return blocks.pop(), samples


def replay(oracle, samples) -> float:
    """Feed recorded samples ``[(t, u, y)]`` to a fresh oracle block; the largest difference of q_ref and
    qd_ref (the first 14 outputs; rad, rad/s) over every sample."""
    worst = 0.0
    for t, u, y in samples:
        worst = max(worst, float(np.max(np.abs(oracle.compute_array(t, u)[:14] - y[:14]))))
    return worst
