"""Kinematics of the LWR4+ holding a straight laparoscopic tool, on Pinocchio.

Conventions (fixed for the whole project)
-----------------------------------------
* Base frame: the URDF's ``base`` (z up). Frame ``flange`` is DH frame 7 of
  :mod:`rcm_cosim.model.lwr4plus`.
* The tool is a rigid straight rod of length ``l`` along the flange z axis; a frame
  ``tip`` is added to the Pinocchio model at ``l`` along flange z:
  ``p_tip = p_flange + l * z_flange``.
* Tool axis ``u``: unit vector from the tip towards the flange, ``u = -z_flange``.
* Jacobians are in ``LOCAL_WORLD_ALIGNED`` form: rows 0-2 the linear velocity of the
  frame's origin in base coordinates (m/s per rad/s), rows 3-5 the angular velocity in
  base coordinates (rad/s per rad/s).

Data handling
-------------
A :class:`Robot` is an immutable description (the Pinocchio model, loaded once from the
URDF, the tool length and frame ids). Pinocchio also needs a ``pin.Data`` work area: make
one per user with :meth:`Robot.new_data` and pass it in. The functions here overwrite that
work area and return fresh arrays; nothing is carried from one call to the next, so each
function's result depends on its arguments only. One :func:`kinematics` call runs the
forward kinematics and the Jacobians once and returns everything the IK and the
controllers need (about 13 us, mostly Python overhead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from rcm_cosim.model import lwr4plus

NQ = lwr4plus.NJ


@dataclass(frozen=True, eq=False)
class Robot:
    """The arm with its tool: Pinocchio model plus tool data and joint limits.

    Attributes
    ----------
    model : pinocchio.Model
        Model from the project URDF with an extra ``tip`` frame. Treat as read-only.
    tool_length : float
        Tool length ``l``, flange to tip (m).
    flange : int
        Pinocchio frame id of ``flange``.
    tip : int
        Pinocchio frame id of ``tip``.
    q_min, q_max : numpy.ndarray, shape (7,)
        Joint position limits (rad), from the parameter table.
    qd_max : numpy.ndarray, shape (7,)
        Joint speed limits (rad/s), from the parameter table.
    """

    model: pin.Model
    tool_length: float
    flange: int
    tip: int
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray

    def new_data(self) -> pin.Data:
        """A fresh Pinocchio work area for this model."""
        return self.model.createData()


def _readonly(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def load(tool_length: float = lwr4plus.LWR4PLUS.tool_length, urdf=None) -> Robot:
    """Load the arm from its URDF and attach the tool.

    Parameters
    ----------
    tool_length : float
        Tool length ``l`` (m), > 0.
    urdf : str or path-like, optional
        URDF file; default the package's ``data/lwr4plus.urdf``
        (:func:`rcm_cosim.model.lwr4plus.urdf_path`).

    Returns
    -------
    Robot

    Raises
    ------
    ValueError
        If the tool length is not positive and finite, or the URDF lacks a ``flange``
        frame or does not have 7 joints.
    """
    if not (isinstance(tool_length, (int, float)) and math.isfinite(tool_length) and tool_length > 0):
        raise ValueError(f"tool_length must be a positive finite number (m), got {tool_length!r}")
    return _load(float(tool_length), str(lwr4plus.urdf_path() if urdf is None else urdf))


@lru_cache(maxsize=16)
def _load(tool_length: float, urdf: str) -> Robot:
    return _with_tool(pin.buildModelFromUrdf(urdf), tool_length, lwr4plus.LWR4PLUS, urdf)


def load_arm(arm: lwr4plus.Arm | lwr4plus.ElasticArm, tool_length: float | None = None) -> Robot:
    """The Pinocchio model of any parameter set (e.g. the plant's links), with the tool attached.

    Built from :func:`rcm_cosim.model.lwr4plus.urdf_text` of the set, so the kinematics are the table's
    DH chain and the links' masses, centres of mass and inertias are the set's. This is the oracle for
    the plant's M(q) and g(q): ``pin.crba(robot.model, data, q)``,
    ``pin.computeGeneralizedGravity(robot.model, data, q)``.

    Parameters
    ----------
    arm : lwr4plus.Arm or lwr4plus.ElasticArm
        The set (an ElasticArm's links are used; its drives do not enter a rigid-body model).
    tool_length : float, optional
        Tool length (m), > 0; default the set's.

    Raises
    ------
    ValueError
        If the tool length is not positive and finite, or the set is not physically consistent.
    """
    links = arm.arm if isinstance(arm, lwr4plus.ElasticArm) else arm
    length = links.tool_length if tool_length is None else tool_length
    if not (isinstance(length, (int, float)) and math.isfinite(length) and length > 0):
        raise ValueError(f"tool_length must be a positive finite number (m), got {length!r}")
    return _load_arm(links, float(length))


@lru_cache(maxsize=16)
def _load_arm(arm: lwr4plus.Arm, tool_length: float) -> Robot:
    return _with_tool(pin.buildModelFromXML(lwr4plus.urdf_text(arm)), tool_length, arm, f"URDF of {arm.name}")


def _with_tool(model: pin.Model, tool_length: float, arm: lwr4plus.Arm, where: str) -> Robot:
    """Check the model, add the ``tip`` frame and wrap it with the table's joint limits."""
    if model.nq != NQ or model.nv != NQ:
        raise ValueError(f"{where}: expected {NQ} revolute joints, model has nq={model.nq}, nv={model.nv}")
    if not model.existFrame("flange"):
        raise ValueError(f"{where}: no frame named 'flange'")
    flange = model.getFrameId("flange")
    fr = model.frames[flange]
    offset = pin.SE3(np.eye(3), np.array([0.0, 0.0, tool_length]))
    tip = model.addFrame(pin.Frame("tip", fr.parentJoint, flange, fr.placement * offset, pin.FrameType.OP_FRAME))
    return Robot(model=model, tool_length=tool_length, flange=flange, tip=tip,
                 q_min=_readonly(arm.column("q_min")), q_max=_readonly(arm.column("q_max")),
                 qd_max=_readonly(arm.column("qd_max")))


def mass_matrix(robot: Robot, data: pin.Data, q) -> np.ndarray:
    """Joint-space inertia matrix M(q) of the robot's links (7x7, kg m^2; the tool is massless)."""
    M = pin.crba(robot.model, data, check_q(q))
    return np.triu(M) + np.triu(M, 1).T  # crba fills the upper triangle


def gravity_torque(robot: Robot, data: pin.Data, q) -> np.ndarray:
    """Joint torques g(q) that hold the links still against gravity (7, N m)."""
    return np.array(pin.computeGeneralizedGravity(robot.model, data, check_q(q)))


def check_q(q, name: str = "q") -> np.ndarray:
    """Return ``q`` as a float array of shape (7,), or raise ValueError naming what is wrong."""
    a = np.asarray(q, dtype=float)
    if a.shape != (NQ,):
        raise ValueError(f"{name} must have shape ({NQ},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def check_vec3(a, name: str) -> np.ndarray:
    """Return ``a`` as a float array of shape (3,), or raise ValueError naming what is wrong."""
    v = np.asarray(a, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be a finite 3-vector, got {a!r}")
    return v


def cross(a, b) -> np.ndarray:
    """Cross product of two 3-vectors (``numpy.cross`` costs ~10 us a call; this ~1 us)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def skew(v) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Forward kinematics and Jacobians of the arm and tool at one configuration.

    Attributes
    ----------
    q : numpy.ndarray, shape (7,)
        Joint angles (rad).
    p_flange : numpy.ndarray, shape (3,)
        Flange (wrist) position (m).
    R_flange : numpy.ndarray, shape (3, 3)
        Flange orientation, columns = flange axes in base coordinates.
    p_tip : numpy.ndarray, shape (3,)
        Tool tip position (m).
    u : numpy.ndarray, shape (3,)
        Unit tool axis, tip towards flange (``-z_flange``).
    J_flange : numpy.ndarray, shape (6, 7) or None
        Flange Jacobian, linear rows then angular rows (m/rad, -); None if not computed.
    J_tip : numpy.ndarray, shape (6, 7) or None
        Tip Jacobian, linear rows then angular rows; the angular rows equal the flange's.
    """

    q: np.ndarray
    p_flange: np.ndarray
    R_flange: np.ndarray
    p_tip: np.ndarray
    u: np.ndarray
    J_flange: np.ndarray | None = None
    J_tip: np.ndarray | None = None

    @property
    def J_axis(self) -> np.ndarray:
        """Jacobian of the unit axis ``u`` (3x7, 1/rad): ``du/dt = omega x u = -skew(u) J_w qd``."""
        if self.J_flange is None:
            raise ValueError("J_axis needs the Jacobians: call kinematics(..., jacobians=True)")
        return -skew(self.u) @ self.J_flange[3:]


def kinematics(robot: Robot, data: pin.Data, q, jacobians: bool = True) -> Kinematics:
    """Forward kinematics (and optionally Jacobians) at ``q``.

    Parameters
    ----------
    robot : Robot
    data : pinocchio.Data
        Work area from ``robot.new_data()``; overwritten.
    q : array_like, shape (7,)
        Joint angles (rad).
    jacobians : bool
        Also compute the flange and tip Jacobians.

    Returns
    -------
    Kinematics
    """
    q = check_q(q)
    m = robot.model
    if jacobians:
        pin.computeJointJacobians(m, data, q)  # also runs the forward kinematics
        pin.updateFramePlacements(m, data)
        J_f = pin.getFrameJacobian(m, data, robot.flange, pin.LOCAL_WORLD_ALIGNED)
        J_t = pin.getFrameJacobian(m, data, robot.tip, pin.LOCAL_WORLD_ALIGNED)
    else:
        pin.framesForwardKinematics(m, data, q)
        J_f = J_t = None
    of, ot = data.oMf[robot.flange], data.oMf[robot.tip]
    R = np.array(of.rotation)
    return Kinematics(q=q.copy(), p_flange=np.array(of.translation), R_flange=R,
                      p_tip=np.array(ot.translation), u=-R[:, 2].copy(),
                      J_flange=None if J_f is None else np.array(J_f),
                      J_tip=None if J_t is None else np.array(J_t))


def forward(robot: Robot, data: pin.Data, q):
    """Flange position, flange rotation, tip position and tool axis at ``q``.

    Returns
    -------
    p_flange : numpy.ndarray, shape (3,)   (m)
    R_flange : numpy.ndarray, shape (3, 3)
    p_tip : numpy.ndarray, shape (3,)      (m)
    u : numpy.ndarray, shape (3,)          unit axis, tip towards flange
    """
    k = kinematics(robot, data, q, jacobians=False)
    return k.p_flange, k.R_flange, k.p_tip, k.u


@dataclass(frozen=True)
class RcmState:
    """The tool line relative to an RCM (trocar) point.

    Attributes
    ----------
    p_line : numpy.ndarray, shape (3,)
        Point of the tool line closest to the RCM point (m).
    depth : float
        Signed distance from the tip to ``p_line`` along ``u`` (m); between 0 and ``l``
        when the trocar lies on the shaft.
    error : numpy.ndarray, shape (3,)
        ``p_rcm - p_line`` (m), perpendicular to ``u``; its norm is the RCM error
        ``e_rcm`` (distance from the RCM point to the tool line).
    """

    p_line: np.ndarray
    depth: float
    error: np.ndarray

    @property
    def distance(self) -> float:
        """RCM error: distance from the RCM point to the tool line (m)."""
        return float(np.linalg.norm(self.error))


def rcm_state(kin: Kinematics, p_rcm) -> RcmState:
    """Closest point of the tool line to the RCM point ``p_rcm`` (m)."""
    r = check_vec3(p_rcm, "p_rcm") - kin.p_tip
    depth = float(r @ kin.u)
    p_line = kin.p_tip + depth * kin.u
    return RcmState(p_line=p_line, depth=depth, error=r - depth * kin.u)


def rcm_jacobian(kin: Kinematics, p_rcm) -> np.ndarray:
    """Jacobian of the closest line point ``p_line(q)`` for a fixed RCM point (3x7, m/rad).

    Notes
    -----
    With ``r = p_rcm - p_tip``, ``d = r.u`` and ``p_line = p_tip + d u``:
    ``dp_line = (I - u u^T) dp_tip + d du + u (r.du)``. The last term is along the axis
    and equals ``u (e.du)`` with ``e`` the RCM error (it vanishes on the constraint). The
    component perpendicular to ``u``, ``(I - u u^T)(J_tip + d J_u)``, is the velocity of the
    tool's material point at depth ``d`` across the axis: the usual RCM Jacobian.
    """
    if kin.J_tip is None:
        raise ValueError("rcm_jacobian needs the Jacobians: call kinematics(..., jacobians=True)")
    u = kin.u
    r = check_vec3(p_rcm, "p_rcm") - kin.p_tip
    d = float(r @ u)
    Jt, Ju = kin.J_tip[:3], kin.J_axis
    P = np.eye(3) - np.outer(u, u)
    return P @ Jt + d * Ju + np.outer(u, r @ Ju)


def perp_basis(u) -> np.ndarray:
    """Two orthonormal rows spanning the plane perpendicular to unit ``u`` (2x3).

    Built from the base axis least aligned with ``u``, so it is smooth away from the
    switching cones; callers use it within one sample only.
    """
    u0, u1, u2 = float(u[0]), float(u[1]), float(u[2])
    ax = (abs(u0), abs(u1), abs(u2))
    i = ax.index(min(ax))
    # b1 = u x e_i / |u x e_i|, b2 = u x b1
    if i == 0:
        b1 = (0.0, u2, -u1)
    elif i == 1:
        b1 = (-u2, 0.0, u0)
    else:
        b1 = (u1, -u0, 0.0)
    n = math.sqrt(b1[0] ** 2 + b1[1] ** 2 + b1[2] ** 2)
    b1 = (b1[0] / n, b1[1] / n, b1[2] / n)
    b2 = (u1 * b1[2] - u2 * b1[1], u2 * b1[0] - u0 * b1[2], u0 * b1[1] - u1 * b1[0])
    return np.array([b1, b2])
