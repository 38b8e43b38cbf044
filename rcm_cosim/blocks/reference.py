"""What the tip should do: the desired tip path (plus the tissue's motion) and the RCM point (plus the
trocar's motion), as seen by the controllers and by the metrics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rcm_cosim.cosim.block import DiscreteBlock, pack, vector
from rcm_cosim.model.trajectory import Trajectory, path
from rcm_cosim.native import controller as native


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
    FMU's tissue and trocar displacements (inputs `d_tissue[i]`, `d_trocar[i]`). The path is evaluated by
    the compiled core (:class:`rcm_cosim.native.controller.ReferencePath`), the one the controllers follow:
    at every communication step numpy's per-call overhead on 3-vectors cost more than the controller.
    """

    def __init__(self, name: str, dt: float, reference: Reference, moving: bool = False):
        inputs = {**vector("d_tissue", 3, "m"), **vector("d_trocar", 3, "m")} if moving else {}
        super().__init__(name, dt, inputs, {**vector("p_des", 3, "m"), **vector("p_rcm", 3, "m")})
        self.reference = reference
        self.moving = moving
        self._path = native.ReferencePath(reference)
        self._rcm = reference.rcm()
        self._y = np.zeros(6)

    def compute(self, t, inputs):
        u = np.array([inputs[n] for n in self.input_names], dtype=float)
        return dict(zip(self.output_names, self.compute_array(t, u).tolist()))

    def compute_array(self, t, u):
        """The outputs ``p_des``, ``p_rcm`` in order (a buffer reused by the next call) from ``u``
        (``d_tissue[1..3]``, ``d_trocar[1..3]`` when moving)."""
        p, _ = self._path.at(t)
        y = self._y
        if self.moving:
            np.add(p, u[:3], out=y[:3])
            np.add(self._rcm, u[3:], out=y[3:])
        else:
            y[:3] = p
            y[3:] = self._rcm
        return y
