"""The numpy implementation of the decoupled block's sample: the oracle of the compiled core.

It is the block's former Python ``compute`` (before the core moved to C, rcm_cosim/native/sources/ctrl.c),
on rcm_cosim.laws.decoupled (Pinocchio kinematics, SVD pseudo-inverses) and rcm_cosim.laws.feedforward. It
runs only in the tests.
"""

from __future__ import annotations

import numpy as np

from rcm_cosim.blocks.decoupled import DecoupledController
from rcm_cosim.cosim.block import DiscreteBlock, pack, unpack
from rcm_cosim.laws import feedforward as ff
from rcm_cosim.laws.decoupled import decoupled_qd


class NumpyDecoupledController(DecoupledController):
    """The decoupled block with its sample computed by numpy (the oracle; same arguments)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.data = self.robot.new_data()

    def reset(self):
        DiscreteBlock.reset(self)
        self._q_ref = None

    def compute_array(self, t, u):
        y = self.compute(t, dict(zip(self.input_names, u)))
        return np.array([y[n] for n in self.output_names])

    def compute(self, t, inputs):
        q = np.array([inputs[f"q[{i}]"] for i in range(1, 8)])
        if self._q_ref is None:
            self._q_ref = q.copy() if self.q_start is None else self.q_start.copy()
        if self.moving:
            d_tissue, v_tissue = unpack(inputs, "d_tissue", 3), unpack(inputs, "v_tissue", 3)
            p_rcm, v_rcm = self.reference.rcm(unpack(inputs, "d_trocar", 3)), unpack(inputs, "v_trocar", 3)
        else:
            d_tissue = v_tissue = v_rcm = None
            p_rcm = self.reference.rcm()
        p_des, v_des = self.reference.tip(t, d_tissue, v_tissue)
        qd = decoupled_qd(self.robot, self.data, q, p_des, v_des, p_rcm, self.gains, v_rcm)
        self._q_ref = np.clip(self._q_ref + self.dt * qd, self.robot.q_min, self.robot.q_max)
        q_out = self._q_ref
        if self.servo is not None:
            tips, vels = self.reference.tip(t + self.dt * np.arange(2), d_tissue, v_tissue)
            q_out = q_out + ff.path_offset(self.robot, self.data, self._q_ref, tips, vels, p_rcm,
                                           np.zeros(3) if v_rcm is None else v_rcm, self.dt, self.servo)
        return {**pack("q_ref", q_out), **pack("qd_ref", qd)}


def oracle_of(block: DecoupledController) -> NumpyDecoupledController:
    """The numpy oracle with the same arguments as a compiled block."""
    return NumpyDecoupledController(block.name, block.robot, block.reference, block.dt, block.gains,
                                    q_start=block.q_start, delay=block.delay, moving=block.moving, servo=block.servo)
