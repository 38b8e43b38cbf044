"""The decoupled baseline's loop, linearised: how much gain it has left, beside the MPC's margins.

The MPC is held to 6 dB / 45 deg with delay and arm (rcm_cosim.stability.tuning). To compare the two
controllers at a known robustness, the baseline's loop is analysed the same way, in joint space:

- the law (rcm_cosim.laws.decoupled) linearised at the start configuration, on the path's first point at rest:
  ``qd_cmd = -G dq`` with ``G = -d qd_cmd / d q`` (7x7, 1/s) from central differences of the law itself;
  at rest it is linear in the gains, ``G = k_tip G_tip + k_rcm G_rcm + G_null`` (``G_null``: the
  joint-limit term, which also keeps the two self-motion directions from being pure integrators);
- the block (rcm_cosim.blocks.decoupled): ``q_ref(k) = q_ref(k-1) + T qd_cmd(k)``, ``qd_ref = qd_cmd``,
  held over the sample, optionally one sample late;
- the arm: the LWR4plus FMU's Model Exchange linearisation (rcm_cosim.stability.servo.JointModel), sampled
  with a zero-order hold at ``T``.

:func:`critical_factor` scales one channel's gain (``"tip"``, ``"rcm"`` or ``"both"``) until the closed
loop's spectral radius reaches 1: that factor is the channel's gain margin (``20 log10`` of it in dB),
comparable to the MPC's per-axis gain margins.
"""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np

from rcm_cosim.errors import fmt
from rcm_cosim.laws.decoupled import DecoupledGains, decoupled_qd
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.model.robot import kinematics
from rcm_cosim.stability import models, tuning
from rcm_cosim.stability import servo as servo_mod

CHANNELS = ("tip", "rcm", "both")


def feedback_matrix(robot, q0, p_rcm, gains: DecoupledGains, eps: float = 1e-7) -> np.ndarray:
    """``G = -d qd_cmd / d q`` (7x7, 1/s) of the decoupled law at ``q0`` holding the tip where it is.

    Parameters
    ----------
    robot : rcm_cosim.model.robot.Robot
    q0 : array_like, shape (7,)
        Configuration (rad); the desired tip is its tip, at rest.
    p_rcm : array_like, shape (3,)
        RCM point (m).
    gains : DecoupledGains
        Used without the speed scaling (inactive at rest).
    eps : float
        Central-difference step (rad).
    """
    data = robot.new_data()
    q0 = np.asarray(q0, dtype=float)
    p_des = kinematics(robot, data, q0, jacobians=False).p_tip
    g = dataclasses.replace(gains, limit_speed=False)
    G = np.empty((7, 7))
    for j in range(7):
        e = np.zeros(7)
        e[j] = eps
        hi = decoupled_qd(robot, data, q0 + e, p_des, np.zeros(3), p_rcm, g)
        lo = decoupled_qd(robot, data, q0 - e, p_des, np.zeros(3), p_rcm, g)
        G[:, j] = -(hi - lo) / (2 * eps)
    return G


def loop_matrix(joint, G, dt: float, delay: bool) -> np.ndarray:
    """Transition matrix of the sampled closed loop (block + ZOH + arm).

    Parameters
    ----------
    joint : rcm_cosim.stability.servo.JointModel
        Continuous arm model, inputs ``(q_ref, qd_ref)``.
    G : array_like, shape (7, 7)
        Linearised law (1/s).
    dt : float
        Sample time (s).
    delay : bool
        One-sample computation delay.

    Returns
    -------
    numpy.ndarray
        State ``[dx, q_ref(k-1)]`` without delay, ``[dx, q_ref(k-1), qd_ref(k-1)]`` with it (``dx`` the arm's
        states, :attr:`rcm_cosim.stability.servo.JointModel.state_names`).
    """
    n = joint.A.shape[0]  # 14 for the rigid arm, more with motor-side states (q first)
    arm = control.ss(joint.A, joint.B, np.eye(n), np.zeros((n, 14))).sample(dt, method="zoh")
    Ad, Bd = np.asarray(arm.A), np.asarray(arm.B)
    Bq, Bv = Bd[:, :7], Bd[:, 7:]
    Cq = np.hstack([np.eye(7), np.zeros((7, n - 7))])
    KC = np.asarray(G) @ Cq  # qd_cmd(k) = -KC x(k)
    I7, Z7 = np.eye(7), np.zeros((7, 7))
    if not delay:  # u(k) = (q_ref(k-1) - T KC x, -KC x)
        return np.block([[Ad - dt * Bq @ KC - Bv @ KC, Bq],
                         [-dt * KC, I7]])
    # u(k) = block output of sample k-1
    return np.block([[Ad, Bq, Bv],
                     [-dt * KC, I7, Z7],
                     [-KC, Z7, Z7]])


def spectral_radius(M) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def _scaled(gains: DecoupledGains, channel: str, c: float) -> DecoupledGains:
    if channel not in CHANNELS:
        raise ValueError(f"channel must be one of {', '.join(CHANNELS)}, got {channel!r}")
    k_tip = gains.k_tip * (c if channel in ("tip", "both") else 1.0)
    k_rcm = gains.k_rcm * (c if channel in ("rcm", "both") else 1.0)
    return dataclasses.replace(gains, k_tip=k_tip, k_rcm=k_rcm)


def critical_factor(joint, robot, q0, p_rcm, gains: DecoupledGains, dt: float, delay: bool, channel: str = "both",
                    c_max: float = 1e3, rel_tol: float = 1e-4) -> float:
    """Factor on one channel's gain at which the linearised loop turns unstable (-).

    ``G`` is linear in the gains, so it is built once from unit gains. Returns ``inf`` if the loop stays
    stable up to ``c_max``; raises ValueError if it is unstable already at factor 1.
    """
    G_null = feedback_matrix(robot, q0, p_rcm, dataclasses.replace(gains, k_tip=0.0, k_rcm=0.0))
    G_tip = feedback_matrix(robot, q0, p_rcm, dataclasses.replace(gains, k_tip=1.0, k_rcm=0.0)) - G_null
    G_rcm = feedback_matrix(robot, q0, p_rcm, dataclasses.replace(gains, k_tip=0.0, k_rcm=1.0)) - G_null

    def rho(c):
        g = _scaled(gains, channel, c)
        return spectral_radius(loop_matrix(joint, g.k_tip * G_tip + g.k_rcm * G_rcm + G_null, dt, delay))

    if rho(1.0) >= 1.0:
        raise ValueError(f"the decoupled loop (k_tip = {fmt(gains.k_tip)}, k_rcm = {fmt(gains.k_rcm)}) is unstable at its "
                         f"own gains (spectral radius {rho(1.0):.6f})")
    lo, hi = 1.0, 2.0
    while rho(hi) < 1.0:
        lo, hi = hi, 2.0 * hi
        if hi > c_max:
            return math.inf
    while hi / lo > 1.0 + rel_tol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if rho(mid) < 1.0 else (lo, mid)
    return math.sqrt(lo * hi)


def gain_margins(scenario, servo=None) -> dict:
    """Gain margins of the scenario's decoupled baseline, per channel, and the MPC's margins beside them.

    Parameters
    ----------
    scenario : rcm_cosim.scenario.Scenario
        Its ``[controller.decoupled]`` gains, sample time and delay, and its ``[controller.mpc]`` weights.
    servo : rcm_cosim.stability.servo.ServoModel or None
        Default: linearised from the LWR4plus FMU at the scenario's start configuration.

    Returns
    -------
    dict
        ``decoupled``: per channel the critical factor and the gain margin (dB); ``mpc``: the smallest
        gain margin (dB) and phase margin (deg) over its axis loops (rcm_cosim.stability.tuning.check).
    """
    srv = servo_mod.from_scenario(scenario) if servo is None else servo
    robot = robot_mod.load(scenario.tool_length)
    gains = DecoupledGains(**scenario.controller.decoupled)
    dt, delay = scenario.controller.dt, bool(scenario.controller.delay)
    out = {"decoupled": {"k_tip": gains.k_tip, "k_rcm": gains.k_rcm}, "dt": dt, "delay": delay}
    for ch in CHANNELS:
        c = critical_factor(srv.joint, robot, srv.joint.q0, scenario.rcm_point, gains, dt, delay, ch)
        out["decoupled"][ch] = {"critical_factor": c, "gain_margin_db": 20 * math.log10(c)}
    check = tuning.check(models.mpc_params(scenario), srv, delay=delay)
    out["mpc"] = {"q": list(scenario.controller.mpc["q"]), "r": list(scenario.controller.mpc["r"]),
                  "gain_margin_db": min(m.gain_margin_db for m in check.margins.values()),
                  "phase_margin_deg": min(m.phase_margin_deg for m in check.margins.values()),
                  "worst_loop": f"{check.worst[0]}[{check.worst[1]}]"}
    return out
