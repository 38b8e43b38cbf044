"""The paper's controller as a discrete block: per-plane MPC of the virtual tool, optional adaptive fuzzy
compensation, projection back to 3D and inverse kinematics to joint references for the LWR4plus FMU.

One sample at t_k (sample time T):

1. Project the measured tool (tip `p_tip`, axis `u_tool`) into the x-y and x-z planes: X = (x, y|z, theta).
   With `pose_from_q` (the realistic arm, whose FRI interface reports joint positions only) the measured
   tool is the forward kinematics of the measured joint angles `q` in the controller's own (nominal)
   model, instead of the `p_tip`, `u_tool` inputs. No rate is measured: the fuzzy term's dX (step 3) is
   the backward difference of these plane states.
2. Desired plane states from the desired tip and the RCM point (eqs. 1-3 with atan2). The horizon W holds
   the desired states at t_{k+1} .. t_{k+p}: the path is known ahead; measured tissue and trocar motion
   is held at its current value (it is not known ahead).
3. Per plane u = K_w W - K_x X (+ K_v V) (closed form, gains computed once; or the bounded QP); V is the
   path's own plane-state rate over the M moves when `feedforward` is on (rcm_cosim.laws.mpc: the input
   reference removes the lag that the paper's cost on U itself causes), plus the fuzzy term
   u_fuzzy(X_d, dX_d, X, dX) when enabled: u_d = u + u_fuzzy (eq. 24). dX is the backward difference of
   the measured plane states.
4. Virtual tool command (eq. 5): Xc(k+1) = Xc(k) + T u_d(k), started at the measured state. x is driven
   by both planes: both planes' x are replaced by their mean after each update (the paper leaves the
   shared x open: docs/paper.md).
   In the paper's second experiment the periodic disturbance d(t) displaces the commanded tip position
   (eq. 11 with d(k) the increment of d over one sample, so its size does not depend on T).
5. Commanded tip and axis -> wrist (flange) = tip + l u (eq. 10, normalised) -> IK (one warm-started
   damped Newton step) -> q_ref; qd_ref from the commanded velocity through the velocity map and the
   IK's differential map. Held over the sample (zero-order hold), optionally one sample late.
6. With a servo model (`servo`), q_ref is offset by the servo feedforward of the desired path's joint
   motion (rcm_cosim.laws.feedforward; the IK's differential map of the RCM-consistent pose along the path).

The `pivot` command (ours; `controller.mpc.command = "pivot"`, default "paper"): with the paper's command
each plane's x, y|z and angle integrate on their own, so a tip move first translates the tool (and swings
the heavy proximal joints) until the angle loop catches up, and unequal axis gains leave the tip and
angle errors inconsistent with the RCM constraint. In pivot mode the virtual tool pivots about the RCM
point: its tip is the integrated x, y|z as before, its angles are the RCM-consistent angles of that tip
(eqs. 1-3) plus the integrated angle states, which become corrections; and the angle channels' target is
the RCM-consistent angle of the measured tip, with no rate of its own, so the MPC's angle loop acts on the
measured RCM error. The same MPC gains, prediction model and fuzzy term; rcm_cosim.stability.models.
full_loop(pivot=...) is its linearised loop.

Our departure from the paper: its simulation moved a kinematic robot exactly to the commanded pose, so
its MPC state was the virtual model's own state. Here the MPC state is the measured one (feedback) and
the commanded pose goes through the arm's joint servo and dynamics, so the integrator Xc gives the loop
integral action and the servo lag is inside the loop (see rcm_cosim.stability).
"""

from __future__ import annotations

import math

import numpy as np

from rcm_cosim.laws import feedforward as ff
from rcm_cosim.model import geometry, ik
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.laws import mpc
from rcm_cosim.cosim.block import DiscreteBlock, pack, vector
from rcm_cosim.laws.fuzzy import FuzzyCompensator, FuzzyParams
from rcm_cosim.blocks.reference import Reference

PLANES = ("xy", "xz")
COMMANDS = ("paper", "pivot")
RANGE_MARGIN = 0.25  # default widening of the fuzzy membership ranges beyond the path (fraction of the width)


def _unpack3(inputs, name):
    return np.array([inputs[f"{name}[1]"], inputs[f"{name}[2]"], inputs[f"{name}[3]"]])


class MPCFuzzyController(DiscreteBlock):
    """Per-plane MPC (+ adaptive fuzzy) of the virtual tool, as a discrete block.

    Parameters
    ----------
    name : str
        Instance name.
    robot : rcm_cosim.model.robot.Robot
        Arm model with the tool (same URDF as the plant FMU).
    reference : Reference
        Desired path and RCM point at rest.
    mpc_params : rcm_cosim.laws.mpc.MPCParams
        Gains are computed once from it; its dt is the block's sample time.
    fuzzy_params : rcm_cosim.laws.fuzzy.FuzzyParams or None
        None: MPC without fuzzy compensation.
    ik_params : rcm_cosim.model.ik.IKParams
    q_start : array_like, shape (7,)
        Joint angles at the start (rad): the first IK warm start and the delayed block's first output.
    delay : bool
        One-sample computation delay.
    moving : bool
        Read the OrganMotion FMU's tissue and trocar motion (inputs d_tissue, v_tissue, d_trocar, v_trocar).
    disturbed : bool
        Read the paper's disturbance d_paper (m) and add it to the commanded tip (experiment two).
    feedforward : bool
        Use the path's rates as the MPC's input reference V (our addition; False is the paper's cost).
    servo : rcm_cosim.laws.feedforward.ServoModel or None
        Add the joint-servo feedforward of the desired path to q_ref; None: no servo feedforward.
    command : {"paper", "pivot"}
        How the virtual tool's states make the commanded pose (see the module docstring).
    pose_from_q : bool
        Measure the tool by the forward kinematics of the input ``q`` (rad) in ``robot``; the block then has
        no ``p_tip`` and ``u_tool`` inputs. False: read them (the ideal arm FMU's exact tool pose).
    """

    def __init__(self, name, robot, reference: Reference, mpc_params: mpc.MPCParams, fuzzy_params=None,
                 ik_params=ik.DEFAULT, q_start=None, delay=False, moving=False, disturbed=False,
                 feedforward=True, servo=None, command="paper", pose_from_q=False):
        inputs = vector("q", 7, "rad")
        if not pose_from_q:
            inputs.update({**vector("p_tip", 3, "m"), **vector("u_tool", 3, "1")})
        if moving:
            inputs.update({**vector("d_tissue", 3, "m"), **vector("v_tissue", 3, "m/s"),
                           **vector("d_trocar", 3, "m"), **vector("v_trocar", 3, "m/s")})
        if disturbed:
            inputs.update(vector("d_paper", 3, "m"))
        # u_cmd: the commanded tool axis (unit vector); u_* and uf_*: the MPC input and the fuzzy term per
        # plane, rates of the plane states (x, y or z, angle)
        outputs = {**vector("q_ref", 7, "rad"), **vector("qd_ref", 7, "rad/s"), **vector("p_cmd", 3, "m"),
                   **vector("u_cmd", 3, "1"),
                   **_plane_rates("u_xy"), **_plane_rates("u_xz"), **_plane_rates("uf_xy"), **_plane_rates("uf_xz")}
        super().__init__(name, mpc_params.dt, inputs, outputs, delay=delay)
        self.robot = robot
        self.data = robot.new_data()
        self.reference = reference
        self.gains = mpc.gains(mpc_params)
        self.bounded = mpc_params.v_max is not None or mpc_params.w_max is not None
        self.fuzzy_params = fuzzy_params
        self.fuzzy = {p: FuzzyCompensator(fuzzy_params) for p in PLANES} if fuzzy_params else None
        self.ik_params = ik_params
        self.q_start = None if q_start is None else np.asarray(q_start, dtype=float)
        self.moving, self.disturbed, self.feedforward = moving, disturbed, feedforward
        self.servo = servo
        self.pose_from_q = pose_from_q
        if command not in COMMANDS:
            raise ValueError(f"command must be one of {', '.join(COMMANDS)}, got {command!r}")
        self.command, self.pivot = command, command == "pivot"
        self.reset()

    def reset(self):
        super().reset()
        self._xc = None  # commanded plane states {plane: (3,)}
        self._x_prev = None
        self._q_ref = None
        if self.fuzzy:
            for comp in self.fuzzy.values():
                comp.reset()

    def initial_outputs(self, t, inputs):
        # a delayed block holds the arm where it is during its first sample: at the start configuration
        # (the measured angles only without one: with the realistic arm they carry the sensors' noise)
        q = self.q_start if self.q_start is not None else np.array([inputs[f"q[{i}]"] for i in range(1, 8)])
        zero3 = np.zeros(3)
        p_tip, u_tool = self._measured_tool(inputs)
        return {**pack("q_ref", q), **pack("qd_ref", np.zeros(7)), **pack("p_cmd", p_tip),
                **pack("u_cmd", u_tool),
                **pack("u_xy", zero3), **pack("u_xz", zero3), **pack("uf_xy", zero3), **pack("uf_xz", zero3)}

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


def _plane_rates(base: str) -> dict:
    """Port declarations of a plane state's rate: ``base[1]``, ``base[2]`` in m/s, ``base[3]`` in rad/s."""
    return {f"{base}[1]": "m/s", f"{base}[2]": "m/s", f"{base}[3]": "rad/s"}


def fuzzy_ranges(reference: Reference, margin: float = RANGE_MARGIN, t_end: float | None = None):
    """Ranges of the fuzzy inputs (X_d, dX_d, X, dX) per plane axis, from the desired path.

    Each range spans the desired values over the run widened by `margin` of its width on both sides, and
    at least by 2 mm / 0.02 rad (positions, angles) or 5 mm/s / 0.05 rad/s (rates), so that the
    memberships also cover the disturbed motion.

    Returns
    -------
    ndarray, shape (3, 4, 2)
        The same ranges serve both planes: (x, y|z, theta) axes are taken as the union over the planes.
    """
    traj = reference.trajectory
    t_end = traj.end_time + 0.5 if t_end is None else t_end
    times = np.linspace(0.0, t_end, 400)
    tips, vels = reference.tip(times)
    states, rates = [], []
    p_rcm = reference.rcm()
    for p, v in zip(tips, vels):
        xy, xz = geometry.desired_plane_states(p, p_rcm)
        dxy, dxz = geometry.desired_plane_rates(p, v, p_rcm)
        states += [xy, xz]
        rates += [dxy, dxz]
    states, rates = np.array(states), np.array(rates)
    floors_x = np.array([0.002, 0.002, 0.02])
    floors_dx = np.array([0.005, 0.005, 0.05])
    out = np.empty((3, 4, 2))
    for axis in range(3):
        for cols, data, floor in (((0, 2), states[:, axis], floors_x[axis]), ((1, 3), rates[:, axis], floors_dx[axis])):
            lo, hi = data.min(), data.max()
            pad = max(margin * (hi - lo), floor)
            for c in cols:
                out[axis, c] = (lo - pad, hi + pad)
    return out


def make_fuzzy_params(reference: Reference, dt: float, settings: dict) -> FuzzyParams:
    """FuzzyParams from a loaded scenario's ``[controller.fuzzy]`` table (every field present, as
    rcm_cosim.scenario fills them in): ``range_margin`` widens the ranges derived from the path, the other
    fields are FuzzyParams' own."""
    settings = dict(settings)
    ranges = fuzzy_ranges(reference, settings.pop("range_margin"))
    return FuzzyParams(dt=dt, ranges=ranges, **settings)
