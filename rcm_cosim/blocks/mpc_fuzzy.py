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

Every sample runs in compiled C (rcm_cosim/native/sources/ctrl.c through rcm_cosim.native.controller): one
implementation, which the native controller FMU is to share. The gains are computed once, here, in Python
(rcm_cosim.laws.mpc.gains) and passed in. The numpy implementation of the same steps is kept only as the
tests' oracle (tests/mpc_fuzzy_oracle.py), on the laws and model functions it calls.
"""

from __future__ import annotations

import numpy as np

from rcm_cosim.model import geometry, ik
from rcm_cosim.laws import mpc
from rcm_cosim.cosim.block import DiscreteBlock, pack, vector
from rcm_cosim.laws.fuzzy import FuzzyParams
from rcm_cosim.blocks.reference import Reference
from rcm_cosim.native import controller as native

PLANES = ("xy", "xz")
COMMANDS = ("paper", "pivot")
RANGE_MARGIN = 0.25  # default widening of the fuzzy membership ranges beyond the path (fraction of the width)


class MPCFuzzyController(DiscreteBlock):
    """Per-plane MPC (+ adaptive fuzzy) of the virtual tool, as a discrete block.

    Parameters
    ----------
    name : str
        Instance name.
    robot : rcm_cosim.model.robot.Robot
        Arm model with the tool (same URDF as the plant FMU); its kinematics must be the parameter table's,
        which the compiled core uses.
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
        if command not in COMMANDS:
            raise ValueError(f"command must be one of {', '.join(COMMANDS)}, got {command!r}")
        self.robot = robot
        self.reference = reference
        self.gains = mpc.gains(mpc_params)
        self.bounded = mpc_params.v_max is not None or mpc_params.w_max is not None
        self.fuzzy_params = fuzzy_params
        self.ik_params = ik_params
        self.q_start = None if q_start is None else np.asarray(q_start, dtype=float)
        self.moving, self.disturbed, self.feedforward = moving, disturbed, feedforward
        self.servo = servo
        self.pose_from_q = pose_from_q
        self.command, self.pivot = command, command == "pivot"
        native.check_robot(robot)
        self.core = native.Core(native.make_params(
            robot, reference, self.gains, fuzzy_params, ik_params, self.q_start, moving, disturbed, feedforward,
            servo, self.pivot, pose_from_q), name)
        self.reset()

    def reset(self):
        super().reset()
        self.core.reset()

    @property
    def guard_count(self) -> dict:
        """Samples since reset where the fuzzy stability guard engaged, per plane."""
        return {plane: self.core.guard_count(k) for k, plane in enumerate(PLANES)}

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
            return (np.array([inputs[f"p_tip[{i}]"] for i in (1, 2, 3)]),
                    np.array([inputs[f"u_tool[{i}]"] for i in (1, 2, 3)]))
        return self.core.tool([inputs[f"q[{i}]"] for i in range(1, 8)])

    def compute_array(self, t, u):
        """One sample in the compiled core: inputs in ``input_names`` order -> outputs in ``output_names``
        order (a buffer the block reuses: copy what you keep)."""
        return self.core.step(t, u)

    def compute(self, t, inputs):
        """One sample (the steps of the module docstring), through :meth:`compute_array`."""
        u = np.array([inputs[n] for n in self.input_names], dtype=float)
        return dict(zip(self.output_names, self.compute_array(t, u).tolist()))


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
