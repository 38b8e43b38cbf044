"""What the tip should do: the desired tip path (plus the tissue's motion) and the RCM point (plus the
trocar's motion), as seen by the controllers and by the metrics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcm_cosim.cosim.block import DiscreteBlock, pack, vector
from rcm_cosim.model.trajectory import Trajectory, path


@dataclass(frozen=True)
class Reference:
    """The desired tip path and the RCM point at rest (m, base frame)."""

    trajectory: Trajectory
    rcm_point: tuple[float, float, float]

    def tip(self, t, d_tissue=None, v_tissue=None):
        """Desired tip position and velocity at time(s) `t` (s), moved with the tissue if given (m, m/s)."""
        p, v = path(self.trajectory, t)
        if d_tissue is not None:
            p = p + d_tissue
        if v_tissue is not None:
            v = v + v_tissue
        return p, v

    def rcm(self, d_trocar=None):
        """RCM point, moved with the trocar if given (m)."""
        p = np.asarray(self.rcm_point, dtype=float)
        return p if d_trocar is None else p + d_trocar


class ReferenceBlock(DiscreteBlock):
    """Outputs the desired tip `p_des` and the RCM point `p_rcm` at every communication step.

    Its outputs are what the metrics compare the plant with; with `moving=True` it reads the OrganMotion
    FMU's tissue and trocar displacements (inputs `d_tissue[i]`, `d_trocar[i]`).
    """

    def __init__(self, name: str, dt: float, reference: Reference, moving: bool = False):
        inputs = {**vector("d_tissue", 3, "m"), **vector("d_trocar", 3, "m")} if moving else {}
        super().__init__(name, dt, inputs, {**vector("p_des", 3, "m"), **vector("p_rcm", 3, "m")})
        self.reference = reference
        self.moving = moving

    def compute(self, t, inputs):
        if self.moving:
            d_tissue = np.array([inputs[f"d_tissue[{i}]"] for i in (1, 2, 3)])
            d_trocar = np.array([inputs[f"d_trocar[{i}]"] for i in (1, 2, 3)])
        else:
            d_tissue = d_trocar = None
        p, _ = self.reference.tip(t, d_tissue)
        return {**pack("p_des", p), **pack("p_rcm", self.reference.rcm(d_trocar))}

    def compute_array(self, t, u):
        """:meth:`compute` without mappings (the master's path): the same numpy operations on ``u``
        (``d_tissue[1..3]``, ``d_trocar[1..3]`` when moving), the outputs ``p_des``, ``p_rcm`` in order."""
        d_tissue, d_trocar = (u[:3], u[3:]) if self.moving else (None, None)  # results are new arrays
        p, _ = self.reference.tip(t, d_tissue)
        return np.concatenate((p, self.reference.rcm(d_trocar)))
