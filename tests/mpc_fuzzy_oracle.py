"""The numpy implementation of the MPC(-fuzzy) controller's sample: the oracle of the compiled core.

It is the block's former Python ``compute`` (before the core moved to C, rcm_cosim/native/sources/ctrl.c),
on the laws and model functions it calls (rcm_cosim.model.geometry, .ik, .robot on Pinocchio,
rcm_cosim.laws.mpc with DAQP for the bounded QP, .fuzzy, .feedforward). It runs only in the tests:
:class:`NumpyMPCFuzzyController` has the compiled block's constructor, ports and delay and replaces its
sample by the numpy one.
"""

from __future__ import annotations

import math

import numpy as np

from rcm_cosim.blocks.mpc_fuzzy import PLANES, MPCFuzzyController
from rcm_cosim.cosim.block import DiscreteBlock, pack
from rcm_cosim.laws import feedforward as ff
from rcm_cosim.laws import mpc
from rcm_cosim.laws.fuzzy import FuzzyCompensator
from rcm_cosim.model import geometry, ik
from rcm_cosim.model import robot as robot_mod


def _unpack3(inputs, name):
    return np.array([inputs[f"{name}[1]"], inputs[f"{name}[2]"], inputs[f"{name}[3]"]])


class NumpyMPCFuzzyController(MPCFuzzyController):
    """The MPC(-fuzzy) block with its sample computed by numpy (the oracle; same arguments)."""

    def __init__(self, *args, **kwargs):
        self.fuzzy = None
        super().__init__(*args, **kwargs)
        self.data = self.robot.new_data()
        self.fuzzy = {p: FuzzyCompensator(self.fuzzy_params) for p in PLANES} if self.fuzzy_params else None
        self.reset()

    def reset(self):
        DiscreteBlock.reset(self)
        self._xc = None  # commanded plane states {plane: (3,)}
        self._x_prev = None
        self._q_ref = None
        if self.fuzzy:
            for comp in self.fuzzy.values():
                comp.reset()

    def compute_array(self, t, u):
        y = self.compute(t, dict(zip(self.input_names, u)))
        return np.array([y[n] for n in self.output_names])

    def _measured_tool(self, inputs):
        """The measured tip (m) and tool axis (not normalised): the inputs, or with ``pose_from_q`` the
        forward kinematics of the measured joint angles in the controller's model."""
        if not self.pose_from_q:
            return _unpack3(inputs, "p_tip"), _unpack3(inputs, "u_tool")
        q = np.array([inputs[f"q[{i}]"] for i in range(1, 8)])
        _, _, p_tip, u_tool = robot_mod.forward(self.robot, self.data, q)
        return p_tip, u_tool

    def _desired(self, t, inputs):
        """Desired plane states now and over the horizon W, their rates now and over the moves V, and the
        path at t and t + T: (tips (2, 3), velocities (2, 3), RCM point, its velocity)."""
        if self.moving:
            d_tissue, v_tissue = _unpack3(inputs, "d_tissue"), _unpack3(inputs, "v_tissue")
            d_trocar, v_trocar = _unpack3(inputs, "d_trocar"), _unpack3(inputs, "v_trocar")
        else:
            d_tissue = v_tissue = d_trocar = v_trocar = None
        p_rcm = self.reference.rcm(d_trocar)
        p, M = self.gains.params.p, self.gains.params.M
        tips, vels = self.reference.tip(t + self.dt * np.arange(0, p + 1), d_tissue, v_tissue)
        states = geometry.desired_plane_states_batch(tips, p_rcm)
        X_d = {plane: x[0] for plane, x in zip(PLANES, states)}
        W = {plane: x[1:] for plane, x in zip(PLANES, states)}
        V = {plane: np.empty((M, 3)) for plane in PLANES}
        for j in range(M if self.feedforward else 1):
            V["xy"][j], V["xz"][j] = geometry.desired_plane_rates(tips[j], vels[j], p_rcm, v_trocar)
        dX_d = {plane: V[plane][0].copy() for plane in PLANES}
        V = {k: v.ravel() for k, v in V.items()} if self.feedforward else {k: None for k in PLANES}
        v_rcm = np.zeros(3) if v_trocar is None else v_trocar
        return X_d, dX_d, {k: v.ravel() for k, v in W.items()}, V, (tips[:2], vels[:2], p_rcm, v_rcm)

    def compute(self, t, inputs):
        """One sample (the steps of the module docstring)."""
        p_tip, u_tool = self._measured_tool(inputs)
        u_tool = u_tool / math.sqrt(u_tool @ u_tool)
        X = dict(zip(PLANES, geometry.plane_states(p_tip, u_tool)))  # step 1
        X_d, dX_d, W, V, path = self._desired(t, inputs)  # step 2
        tips, vels, p_rcm, v_rcm = path
        target = self._pivot_targets(p_tip, p_rcm, X_d, W, V) if self.pivot else None
        if self._xc is None:
            self._start(X, target, inputs)
        u, uf = self._plane_inputs(t, X, X_d, dX_d, W, V)  # step 3
        ud = {plane: u[plane] + uf[plane] for plane in PLANES}
        cmd, cmd_rate = self._integrate(ud, p_rcm, v_rcm)  # step 4
        p_cmd, u_cmd, qd, dmap = self._joint_references(inputs, cmd, cmd_rate)  # step 5
        q_out = self._q_ref
        if self.servo is not None:  # step 6
            q_out = q_out + ff.path_offset(self.robot, self.data, self._q_ref, tips, vels, p_rcm, v_rcm, self.dt,
                                           self.servo, self.ik_params, dmap)
        return {**pack("q_ref", q_out), **pack("qd_ref", qd), **pack("p_cmd", p_cmd), **pack("u_cmd", u_cmd),
                **pack("u_xy", u["xy"]), **pack("u_xz", u["xz"]), **pack("uf_xy", uf["xy"]),
                **pack("uf_xz", uf["xz"])}

    def _pivot_targets(self, p_tip, p_rcm, X_d, W, V) -> dict:
        """Pivot command: the angle channels keep the measured tool through the RCM point. Their target is
        the RCM-consistent angle of the measured tip, with no motion of its own (the pivot turns the axis);
        ``X_d``, ``W`` and ``V`` are updated in place (with copies of their arrays). Returns the
        RCM-consistent plane states of the measured tip."""
        target = dict(zip(PLANES, geometry.desired_plane_states(p_tip, p_rcm)))
        for plane in PLANES:
            W[plane] = W[plane].copy()
            W[plane][2::3] = target[plane][2]
            if V[plane] is not None:
                V[plane] = V[plane].copy()
                V[plane][2::3] = 0.0
            X_d[plane] = X_d[plane].copy()
            X_d[plane][2] = target[plane][2]
        return target

    def _start(self, X, target, inputs) -> None:
        """First sample: the virtual tool starts where the real one is (with the pivot command its angle
        states are the corrections to the RCM-consistent angles)."""
        self._xc = {k: v.copy() for k, v in X.items()}
        if self.pivot:
            for plane in PLANES:
                self._xc[plane][2] = X[plane][2] - target[plane][2]
        self._x_prev = {k: v.copy() for k, v in X.items()}
        q = np.array([inputs[f"q[{i}]"] for i in range(1, 8)])
        self._q_ref = q if self.q_start is None else self.q_start.copy()

    def _plane_inputs(self, t, X, X_d, dX_d, W, V) -> tuple[dict, dict]:
        """Per plane: the MPC input u and the fuzzy term u_fuzzy (zero without fuzzy compensation)."""
        law = mpc.control_qp if self.bounded else mpc.control
        u, uf = {}, {}
        for plane in PLANES:
            u[plane] = law(self.gains, X[plane], W[plane], V[plane])
            if self.fuzzy:
                dX = (X[plane] - self._x_prev[plane]) / self.dt
                uf[plane] = self.fuzzy[plane].step(t, {"X_d": X_d[plane], "dX_d": dX_d[plane],
                                                       "X": X[plane], "dX": dX})
            else:
                uf[plane] = np.zeros(3)
        self._x_prev = X
        return u, uf

    def _integrate(self, ud, p_rcm, v_rcm) -> tuple[dict, dict]:
        """Integrate the virtual tool (x shared by both planes: the mean of the two updates) and return the
        commanded plane states and rates before the paper's disturbance."""
        for plane in PLANES:
            self._xc[plane] = self._xc[plane] + self.dt * ud[plane]
        x_mean = 0.5 * (self._xc["xy"][0] + self._xc["xz"][0])
        self._xc["xy"][0] = self._xc["xz"][0] = x_mean
        if not self.pivot:
            return self._xc, ud
        tip = np.array([x_mean, self._xc["xy"][1], self._xc["xz"][1]])
        v_tip = np.array([0.5 * (ud["xy"][0] + ud["xz"][0]), ud["xy"][1], ud["xz"][1]])
        angles = dict(zip(PLANES, geometry.desired_plane_states(tip, p_rcm)))
        rates = dict(zip(PLANES, geometry.desired_plane_rates(tip, v_tip, p_rcm, v_rcm)))
        cmd, cmd_rate = {}, {}
        for plane, k in (("xy", 1), ("xz", 2)):
            cmd[plane] = np.array([tip[0], tip[k], angles[plane][2] + self._xc[plane][2]])
            cmd_rate[plane] = np.array([v_tip[0], v_tip[k], rates[plane][2] + ud[plane][2]])
        return cmd, cmd_rate

    def _joint_references(self, inputs, cmd, cmd_rate):
        """Commanded pose (with the paper's disturbance on the tip) -> wrist -> IK step -> q_ref (kept in
        the block); qd_ref from the commanded rates. Returns p_cmd, u_cmd, qd_ref and the IK's
        differential map at q_ref."""
        applied = {k: v.copy() for k, v in cmd.items()}
        if self.disturbed:
            d = _unpack3(inputs, "d_paper")
            applied["xy"][:2] += d[:2]
            applied["xz"][:2] += d[[0, 2]]
            applied["xz"][0] = applied["xy"][0]
        p_cmd, u_cmd = geometry.from_plane_states(applied["xy"], applied["xz"])
        l = self.robot.tool_length
        p_w = geometry.wrist_position(p_cmd, u_cmd, l)
        self._q_ref = ik.track(self.robot, self.data, self._q_ref, p_w, u_cmd, self.dt, self.ik_params)
        _, _, v_w, omega = geometry.velocity_map(cmd["xy"], cmd["xz"], cmd_rate["xy"], cmd_rate["xz"], l)
        dmap = ik.differential_map(self.robot, self.data, self._q_ref, self.ik_params)
        qd = ik.scale_to_speed_limits(self.robot, dmap.qd(v_w, omega))
        return p_cmd, u_cmd, qd, dmap


def oracle_of(block: MPCFuzzyController) -> NumpyMPCFuzzyController:
    """The numpy oracle with the same arguments as a compiled block."""
    return NumpyMPCFuzzyController(
        block.name, block.robot, block.reference, block.gains.params, block.fuzzy_params, block.ik_params,
        q_start=block.q_start, delay=block.delay, moving=block.moving, disturbed=block.disturbed,
        feedforward=block.feedforward, servo=block.servo, command=block.command, pose_from_q=block.pose_from_q)

