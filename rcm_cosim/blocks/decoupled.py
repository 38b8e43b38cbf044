"""The paper's baseline (its reference [15]) as a discrete block with the same interface as the MPC.

Each sample: errors from the measured joint angles (tip tracking in the task space, the RCM constraint in
the tip task's null space, rcm_cosim.laws.decoupled), and the joint velocity command integrated into the
joint position reference: q_ref(k+1) = q_ref(k) + T qd(k), qd_ref = qd. The integration mirrors the MPC
block's virtual-tool command, so both controllers see the arm's servo the same way. With a servo model,
q_ref is offset by the servo feedforward of the desired path's joint motion (rcm_cosim.laws.feedforward), the
same function the MPC block uses.
"""

from __future__ import annotations

import numpy as np

from rcm_cosim.laws import feedforward as ff
from rcm_cosim.cosim.block import DiscreteBlock, pack, unpack, vector
from rcm_cosim.laws.decoupled import DecoupledGains, decoupled_qd
from rcm_cosim.blocks.reference import Reference


class DecoupledController(DiscreteBlock):
    """Decoupled tip / RCM control [15] as a discrete block.

    Parameters
    ----------
    name : str
    robot : rcm_cosim.model.robot.Robot
    reference : Reference
    dt : float
        Sample time, s.
    gains : DecoupledGains
    q_start : array_like, shape (7,), optional
        Initial joint reference (rad); default the first measured q.
    delay : bool
        One-sample computation delay.
    moving : bool
        Read the OrganMotion FMU's tissue and trocar motion.
    servo : rcm_cosim.laws.feedforward.ServoModel or None
        Add the joint-servo feedforward of the desired path to q_ref; None: no servo feedforward.
    """

    def __init__(self, name, robot, reference: Reference, dt: float, gains: DecoupledGains = DecoupledGains(),
                 q_start=None, delay=False, moving=False, servo=None):
        inputs = vector("q", 7, "rad")
        if moving:
            inputs.update({**vector("d_tissue", 3, "m"), **vector("v_tissue", 3, "m/s"),
                           **vector("d_trocar", 3, "m"), **vector("v_trocar", 3, "m/s")})
        outputs = {**vector("q_ref", 7, "rad"), **vector("qd_ref", 7, "rad/s")}
        super().__init__(name, dt, inputs, outputs, delay=delay)
        self.robot, self.data = robot, robot.new_data()
        self.reference, self.gains, self.moving = reference, gains, moving
        self.q_start = None if q_start is None else np.asarray(q_start, dtype=float)
        self.servo = servo
        self.reset()

    def reset(self):
        super().reset()
        self._q_ref = None

    def initial_outputs(self, t, inputs):
        # the start configuration (the measured angles only without one: they may carry sensor noise)
        q = self.q_start if self.q_start is not None else np.array([inputs[f"q[{i}]"] for i in range(1, 8)])
        return {**pack("q_ref", q), **pack("qd_ref", np.zeros(7))}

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
