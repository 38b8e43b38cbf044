"""The paper's baseline (its reference [15]) as a discrete block with the same interface as the MPC.

Each sample: errors from the measured joint angles (tip tracking in the task space, the RCM constraint in
the tip task's null space, rcm_cosim.laws.decoupled), and the joint velocity command integrated into the
joint position reference: q_ref(k+1) = q_ref(k) + T qd(k), qd_ref = qd. The integration mirrors the MPC
block's virtual-tool command, so both controllers see the arm's servo the same way. With a servo model,
q_ref is offset by the servo feedforward of the desired path's joint motion (rcm_cosim.laws.feedforward), the
same function the MPC block uses.

Every sample runs in the compiled controller core (rcm_cosim/native/sources/ctrl.c, the same library as the
MPC block's); the numpy implementation is kept only as the tests' oracle (tests/decoupled_oracle.py).
"""

from __future__ import annotations

import numpy as np

from rcm_cosim.cosim.block import DiscreteBlock, pack, vector
from rcm_cosim.laws.decoupled import DecoupledGains
from rcm_cosim.blocks.reference import Reference
from rcm_cosim.native import controller as native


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
        self.robot = robot
        self.reference, self.gains, self.moving = reference, gains, moving
        self.q_start = None if q_start is None else np.asarray(q_start, dtype=float)
        self.servo = servo
        native.check_robot(robot)
        self.core = native.Core(native.make_decoupled_params(robot, reference, dt, gains, self.q_start, moving,
                                                             servo), name)
        self.reset()

    def reset(self):
        super().reset()
        self.core.reset()

    def initial_outputs(self, t, inputs):
        # the start configuration (the measured angles only without one: they may carry sensor noise)
        q = self.q_start if self.q_start is not None else np.array([inputs[f"q[{i}]"] for i in range(1, 8)])
        return {**pack("q_ref", q), **pack("qd_ref", np.zeros(7))}

    def compute_array(self, t, u):
        """One sample in the compiled core: inputs in ``input_names`` order -> q_ref, qd_ref (a buffer the
        block reuses: copy what you keep)."""
        return self.core.step(t, u)

    def compute(self, t, inputs):
        """One sample, through :meth:`compute_array`."""
        u = np.array([inputs[n] for n in self.input_names], dtype=float)
        return dict(zip(self.output_names, self.compute_array(t, u).tolist()))
