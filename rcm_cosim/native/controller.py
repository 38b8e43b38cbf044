"""ctypes binding of the compiled MPC(-fuzzy) controller core (``sources/ctrl.h``).

:func:`make_params` turns the controller's Python descriptions (the arm, the reference path, the MPC gains
computed offline by :func:`rcm_cosim.laws.mpc.gains`, the fuzzy parameters, the IK settings, the servo
model, the options) into the C ``CtrlParams`` (:class:`CtrlParams` mirrors it field by field; the C
library's ``ctrl_params_size`` checks the mirror). :class:`Core` holds one model and one state and runs
``ctrl_step``: ``u`` in the block's input order to ``y`` in its output order, no dicts.

The C core uses the kinematics of the LWR4+ parameter table (the plants' ``dynamics.c``): a robot whose
kinematics differ (another URDF) is refused.
"""

from __future__ import annotations

import ctypes
from functools import lru_cache

import numpy as np

from rcm_cosim.errors import RcmCosimError
from rcm_cosim.model import geometry, ik
from rcm_cosim.model import robot as robot_mod
from rcm_cosim.model.trajectory import KINDS
from rcm_cosim.native import build

MAX_P, MAX_M, MAX_SETS, MAX_RULES, NY, MSG = 60, 12, 9, 6561, 32, 512
MAX_U = 3 * MAX_M
STATUS = {1: "bad input", 2: "geometry", 3: "inverse kinematics", 4: "bad parameter", 5: "time", 6: "bad output"}

_D = ctypes.c_double
_P = ctypes.POINTER(ctypes.c_double)


class ControllerError(RcmCosimError, ValueError):
    """The compiled controller refused its parameters or failed in a sample (the message says why)."""


class CtrlParams(ctypes.Structure):
    """Mirror of the C ``CtrlParams`` (same fields, same order)."""

    _fields_ = [(n, ctypes.c_int) for n in ("traj_kind", "p", "M", "fuzzy", "n_sets", "servo", "moving",
                                            "disturbed", "feedforward", "pivot", "pose_from_q", "has_q_start",
                                            "bounded", "law", "limit_speed")] + [
        ("origin", _D * 3), ("length", _D), ("amplitude", _D), ("cycles", _D), ("duration", _D), ("hold", _D),
        ("rcm", _D * 3), ("ux_min", _D), ("tool_length", _D), ("q_min", _D * 7), ("q_max", _D * 7),
        ("qd_max", _D * 7), ("dt", _D), ("K_w", _D * (9 * MAX_P)), ("K_x", _D * 9), ("K_v", _D * (9 * MAX_M)),
        ("H", _D * (MAX_U * MAX_U)), ("GtQ", _D * (MAX_U * 3 * MAX_P)), ("F", _D * (9 * MAX_P)),
        ("R_diag", _D * MAX_U), ("lb", _D * MAX_U), ("ub", _D * MAX_U),
        ("centres", _D * (12 * MAX_SETS)), ("inv_2s2", _D * 12), ("gamma_dt", _D * 3), ("M_theta", _D * 3),
        ("P", _D * 2), ("gain_cap", _D), ("loop_gain", _D),
        ("damping", _D), ("sigma_min", _D), ("k_null", _D), ("axis_scale", _D), ("grad_cap", _D),
        ("servo_K", _D * 7), ("viscous", _D * 7), ("q_start", _D * 7),
        ("k_tip", _D), ("k_rcm", _D), ("dec_k_null", _D), ("dec_damping", _D), ("dec_sigma_min", _D),
    ]


def _fill(field, values) -> None:
    """Copy ``values`` (flattened, row-major) into the start of a ctypes array field."""
    flat = np.ascontiguousarray(values, dtype=float).ravel()
    if flat.size > len(field):
        raise ControllerError(f"{flat.size} values do not fit the compiled core's {len(field)}")
    ctypes.memmove(field, flat.ctypes.data, flat.nbytes)


@lru_cache(maxsize=1)
def library() -> ctypes.CDLL:
    """The compiled core (built on first use, :func:`rcm_cosim.native.build.library_path`), signatures set."""
    lib = ctypes.CDLL(str(build.library_path()))
    vp, ip, cp = ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p
    sigs = {
        "ctrl_model_size": ([], ip), "ctrl_data_size": ([], ip), "ctrl_params_size": ([], ip),
        "ctrl_model_init": ([vp, vp, cp], ip), "ctrl_n_inputs": ([vp], ip), "ctrl_n_outputs": ([vp], ip), "ctrl_reset": ([vp, vp], None),
        "ctrl_step": ([vp, vp, _D, _P, _P], ip), "ctrl_message": ([vp], cp),
        "ctrl_guard_count": ([vp, ip], ctypes.c_long), "ctrl_theta": ([vp, ip, _P], None),
        "ctrl_path": ([vp, _D, _P, _P], None), "ctrl_path_of": ([vp, _D, _P, _P], None),
        "ctrl_plane_states": ([_P, _P, _D, _P, cp], ip),
        "ctrl_desired_plane_states": ([_P, _P, _D, _P, cp], ip),
        "ctrl_desired_plane_rates": ([_P, _P, _P, _P, _D, _P, cp], ip),
        "ctrl_from_plane_states": ([_P, _D, _P, _P, cp], ip), "ctrl_velocity_map": ([_P, _P, _D, _P, cp], ip),
        "ctrl_mpc_move": ([vp, _P, _P, _P, _P], None), "ctrl_mpc_move_qp": ([vp, _P, _P, _P, _P, cp], ip),
        "ctrl_fuzzy_basis": ([vp, ip, _P, _P], None), "ctrl_tool": ([vp, _P, _P, _P], None),
        "ctrl_ik_track": ([vp, _P, _P, _P, _P, cp], ip), "ctrl_differential_qd": ([vp, _P, _P, _P, _P, cp], ip),
        "ctrl_path_offset": ([vp, _P, _P, _P, _P, _P, _P, cp], ip),
        "ctrl_decoupled_qd": ([vp, _P, _P, _P, _P, _P, _P, cp], ip),
    }
    for name, (args, res) in sigs.items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    if lib.ctrl_params_size() != ctypes.sizeof(CtrlParams):
        raise ControllerError(f"the compiled core's CtrlParams has {lib.ctrl_params_size()} bytes, the binding's "
                              f"mirror {ctypes.sizeof(CtrlParams)}: rcm_cosim/native/controller.py is out of date")
    return lib


def ptr(a: np.ndarray):
    """A float64 C-contiguous array's data as ``double *``."""
    return a.ctypes.data_as(_P)


def make_params(robot, reference, gains, fuzzy_params=None, ik_params=ik.DEFAULT, q_start=None, moving=False,
                disturbed=False, feedforward=True, servo=None, pivot=False, pose_from_q=False) -> CtrlParams:
    """The C parameters of one controller (arguments as :class:`rcm_cosim.blocks.mpc_fuzzy.MPCFuzzyController`'s,
    with ``gains`` from :func:`rcm_cosim.laws.mpc.gains` and ``pivot`` for ``command == "pivot"``)."""
    mp = gains.params
    if mp.p > MAX_P or mp.M > MAX_M:
        raise ControllerError(f"MPC horizons p = {mp.p}, M = {mp.M}: the compiled core takes p <= {MAX_P}, "
                              f"M <= {MAX_M}")
    c = _common(robot, reference, mp.dt, ik_params, q_start, servo)
    c.p, c.M = mp.p, mp.M
    c.moving, c.disturbed, c.feedforward = int(moving), int(disturbed), int(feedforward)
    c.pivot, c.pose_from_q = int(pivot), int(pose_from_q)
    c.bounded = int(mp.v_max is not None or mp.w_max is not None)
    _fill(c.K_w, gains.K_w)
    _fill(c.K_x, gains.K_x)
    _fill(c.K_v, gains.K_v)
    for name, value in (("H", gains.H), ("GtQ", gains.GtQ), ("F", gains.F), ("R_diag", np.diag(gains.Rbar)),
                        ("lb", gains.lb), ("ub", gains.ub)):
        _fill(getattr(c, name), value)
    if fuzzy_params is not None:
        _fuzzy(c, fuzzy_params)
    return c


def make_decoupled_params(robot, reference, dt, gains, q_start=None, moving=False, servo=None) -> CtrlParams:
    """The C parameters of the decoupled baseline (arguments as
    :class:`rcm_cosim.blocks.decoupled.DecoupledController`'s; its servo feedforward uses ``ik.DEFAULT``)."""
    c = _common(robot, reference, dt, ik.DEFAULT, q_start, servo)
    c.law, c.p, c.M, c.moving, c.pose_from_q = 1, 1, 1, int(moving), 1
    c.k_tip, c.k_rcm, c.dec_k_null = gains.k_tip, gains.k_rcm, gains.k_null
    c.dec_damping, c.dec_sigma_min, c.limit_speed = gains.damping, gains.sigma_min, int(gains.limit_speed)
    return c


def _common(robot, reference, dt, ik_params, q_start, servo) -> CtrlParams:
    """The parameters both laws share: path, RCM point, arm, IK settings, servo model, start."""
    c = _path_params(reference)
    c.ux_min, c.tool_length, c.dt = geometry.UX_MIN, robot.tool_length, dt
    _fill(c.q_min, robot.q_min)
    _fill(c.q_max, robot.q_max)
    _fill(c.qd_max, robot.qd_max)
    c.damping, c.sigma_min, c.k_null, c.grad_cap = (ik_params.damping, ik_params.sigma_min, ik_params.k_null,
                                                    ik_params.grad_cap)
    c.axis_scale = robot.tool_length if ik_params.axis_scale is None else ik_params.axis_scale
    if servo is not None:
        c.servo = 1
        _fill(c.servo_K, servo.K)
        _fill(c.viscous, servo.viscous)
    if q_start is not None:
        c.has_q_start = 1
        _fill(c.q_start, q_start)
    return c


def _path_params(reference) -> CtrlParams:
    """Parameters holding the reference path and the RCM point at rest (the other fields zero)."""
    c = CtrlParams()
    traj = reference.trajectory
    c.traj_kind = KINDS.index(traj.kind)
    _fill(c.origin, traj.origin)
    c.length, c.amplitude, c.cycles, c.duration, c.hold = (traj.length, traj.amplitude, traj.cycles,
                                                           traj.duration, traj.hold)
    _fill(c.rcm, reference.rcm())
    return c


class ReferencePath:
    """The desired tip path of a :class:`rcm_cosim.blocks.reference.Reference` evaluated by the core's
    ``ctrl_path_of``: the same path the compiled controllers follow, one C call per time."""

    def __init__(self, reference):
        self.lib = library()
        self._params = _path_params(reference)
        self.p, self.v = np.zeros(3), np.zeros(3)
        self._ptrs = (ctypes.byref(self._params), ptr(self.p), ptr(self.v))
        self._call = self.lib.ctrl_path_of

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (m) and velocity (m/s) at ``t`` (s), in buffers reused by the next call."""
        par, p, v = self._ptrs
        self._call(par, t, p, v)
        return self.p, self.v


def _fuzzy(c: CtrlParams, fp) -> None:
    """The fuzzy compensator's frozen parameters, as FuzzyCompensator derives them."""
    if fp.n_sets > MAX_SETS:
        raise ControllerError(f"fuzzy n_sets = {fp.n_sets}: the compiled core takes at most {MAX_SETS}")
    c.fuzzy, c.n_sets = 1, fp.n_sets
    centres = np.zeros((3, 4, MAX_SETS))
    centres[..., :fp.n_sets] = fp.centres
    _fill(c.centres, centres)
    _fill(c.inv_2s2, fp._inv_2s2)
    _fill(c.gamma_dt, fp.dt * np.asarray(fp.gamma))
    _fill(c.M_theta, fp.M_theta)
    _fill(c.P, fp.P)
    c.gain_cap, c.loop_gain = fp.gain_cap, fp.dt * fp.P[0] + 2.0 * fp.P[1]


def check_robot(robot) -> None:
    """Refuse a robot whose kinematics are not the parameter table's (the ones compiled into the core)."""
    lib = library()
    model = Model(make_params_for_tool(robot))
    data = robot.new_data()
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = rng.uniform(robot.q_min, robot.q_max)
        _, _, tip, u = robot_mod.forward(robot, data, q)
        c_tip, c_u = np.empty(3), np.empty(3)
        lib.ctrl_tool(model.ptr, ptr(q), ptr(c_tip), ptr(c_u))
        if not (np.allclose(tip, c_tip, rtol=0, atol=1e-9) and np.allclose(u, c_u, rtol=0, atol=1e-9)):
            raise ControllerError("the compiled controller uses the LWR4+ parameter table's kinematics; this robot "
                                  f"differs (tip {tip.tolist()} m against {c_tip.tolist()} m at q = {q.tolist()})")


def make_params_for_tool(robot) -> CtrlParams:
    """Minimal parameters for the kinematics alone (tool length, limits)."""
    c = CtrlParams()
    c.p, c.M, c.traj_kind, c.dt, c.duration, c.cycles = 1, 1, KINDS.index("hold"), 1.0, 1.0, 1.0
    c.tool_length, c.axis_scale, c.grad_cap = robot.tool_length, robot.tool_length, 1.0
    _fill(c.q_min, robot.q_min)
    _fill(c.q_max, robot.q_max)
    _fill(c.qd_max, robot.qd_max)
    return c


class Model:
    """A checked C ``CtrlModel`` (frozen) built from :class:`CtrlParams`."""

    def __init__(self, params: CtrlParams):
        lib = library()
        self._buf = ctypes.create_string_buffer(lib.ctrl_model_size())
        msg = ctypes.create_string_buffer(MSG)
        if lib.ctrl_model_init(self._buf, ctypes.byref(params), msg) != 0:
            raise ControllerError(f"controller parameters: {msg.value.decode()}")
        self.params = params
        self.n_inputs = lib.ctrl_n_inputs(self._buf)
        self.n_outputs = lib.ctrl_n_outputs(self._buf)

    @property
    def ptr(self):
        return self._buf


class Core:
    """One controller: its model and its state; :meth:`step` runs one sample in C.

    Parameters
    ----------
    params : CtrlParams
        From :func:`make_params`.
    name : str
        Named in the error messages (the block's name).
    """

    def __init__(self, params: CtrlParams, name: str = "ctrl"):
        self.lib = library()
        self.model = Model(params)
        self.name = name
        self._data = ctypes.create_string_buffer(self.lib.ctrl_data_size())
        self.y = np.zeros(self.model.n_outputs)
        # the call's buffers and their pointers, made once: a sample costs one copy in and one C call
        self._u = np.zeros(self.model.n_inputs)
        self._ptrs = (self.model.ptr, self._data, ptr(self._u), ptr(self.y))
        self._step = self.lib.ctrl_step
        self.reset()

    def reset(self) -> None:
        """Back to the state before the first sample (the next sample restarts the virtual tool)."""
        self.lib.ctrl_reset(self.model.ptr, self._data)

    def step(self, t: float, u: np.ndarray) -> np.ndarray:
        """One sample at ``t`` (s): ``u`` (the inputs, float64) -> the outputs (a buffer reused by the next call).

        Raises
        ------
        ControllerError
            Naming what failed (a non-finite input and the time, an IK failure, ...).
        """
        if np.shape(u) != self._u.shape:
            raise ControllerError(f"block '{self.name}': {np.size(u)} inputs, expected {self.model.n_inputs}")
        self._u[:] = u
        m, d, up, yp = self._ptrs
        status = self._step(m, d, t, up, yp)
        if status != 0:
            msg = self.lib.ctrl_message(self._data).decode()
            raise ControllerError(f"block '{self.name}' ({STATUS.get(status, 'error')}): {msg}")
        return self.y

    def guard_count(self, plane: int) -> int:
        """Samples since reset where the fuzzy stability guard engaged in plane 0 (x-y) or 1 (x-z)."""
        return int(self.lib.ctrl_guard_count(self._data, plane))

    def theta(self, plane: int) -> np.ndarray:
        """The fuzzy weights of a plane, shape (3, n_sets**4) (m/s or rad/s)."""
        out = np.empty((3, MAX_RULES))
        self.lib.ctrl_theta(self._data, plane, ptr(out))
        n = self.model.params.n_sets
        return out[:, :n ** 4].copy()

    def tool(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Tip position (m) and tool axis at ``q`` (rad), the core's forward kinematics."""
        q = np.ascontiguousarray(q, dtype=float)
        tip, u = np.empty(3), np.empty(3)
        self.lib.ctrl_tool(self.model.ptr, ptr(q), ptr(tip), ptr(u))
        return tip, u

