"""Stability margins of a discrete SISO loop, including the crossover at z = -1.

The loop transfer ``L`` is that of :attr:`rcm_cosim.stability.models.Loop.loop` (broken
at the controller output, negative feedback). Frequencies ``omega`` are in rad/s and
``L(omega)`` means ``L(exp(j omega dt))``, python-control's convention.

Why our own crossing search. ``control.stability_margins`` finds the phase crossovers of
a discrete system as roots on the unit circle and drops the one exactly at
``z = -1`` (``omega = pi/dt``): for ``k/(z-1)`` it reports an infinite gain margin, while
``L(-1) = -k/2`` gives ``GM = 2/k``. :func:`margins` therefore evaluates ``L`` on a dense
grid up to and including ``pi/dt``, refines each crossing with Brent's method on the
exact response, and adds ``z = -1`` when ``L(-1)`` is negative real. python-control's own
answer is kept next to ours (``Margins.python_control``) so the difference shows.

Conventions. Gain margin: over all phase crossovers (``L`` real and negative) the
factor ``1/|L|`` closest to 1 in the log sense (python-control's choice); below 1
(negative dB) it is the reduction needed. Phase margin: over all gain
crossovers (``|L| = 1``), the one closest to -1 on the unit circle (smallest ``|pm|``,
python-control's choice), signed, in (-180, 180] deg. Delay margin: the smallest extra
continuous-time delay (s) that brings some gain crossover to -180 deg,
``min_i pm_i / omega_i`` with ``pm_i`` in [0, 360) deg; 0 if the closed loop is unstable.
Disk margins (balanced, skew 0): ``alpha = 1 / max |S - 1/2|`` over the grid, the peak refined on
the exact response, disk gain margin ``(1 + alpha/2)/(1 - alpha/2)`` and disk phase margin
``2 atan(alpha/2)`` (the closed forms of the balanced disk); ``control.disk_margins`` on the same grid
is kept beside them (``Margins.python_control``).

Simultaneous margins of a multi-loop system (:func:`simultaneous_margins`): the same factor ``c``
(or phase lag ``phi``) on every loop at once, ``c L`` closed with unit negative feedback. They are
found on the closed loop's poles (the factor at which the largest pole modulus reaches 1, by bisection),
not from one loop at a time; the characteristic loci (:func:`characteristic_loci_response`, the
eigenvalues of ``L(exp(j omega dt))``) give the same numbers where a locus crosses the negative real
axis (``c = -1/lambda``) or the unit circle.

Requirement (:class:`Requirement`, 6 dB / 45 deg): on the worst of the per-loop gain and phase
margins, the per-loop disk margins and the simultaneous margins.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import control as ct
import numpy as np
from scipy.optimize import brentq, linear_sum_assignment, minimize_scalar

from rcm_cosim.stability import models


@dataclass(frozen=True)
class Requirement:
    """Required margins of every axis loop (the design target of the tuning).

    Attributes
    ----------
    gm_db : float
        Minimum gain margin (dB).
    pm_deg : float
        Minimum phase margin (deg).
    """

    gm_db: float = 6.0
    pm_deg: float = 45.0

    def slack(self, gain_margins_db, phase_margins_deg):
        """Smallest excess over the requirement (dB or deg) of the given margins; -inf if one is NaN.

        Parameters
        ----------
        gain_margins_db : iterable of float
            Every gain margin that must meet ``gm_db`` (per-loop, disk, simultaneous) (dB).
        phase_margins_deg : iterable of float
            Every phase margin that must meet ``pm_deg`` (deg).
        """
        s = [g - self.gm_db for g in gain_margins_db] + [p - self.pm_deg for p in phase_margins_deg]
        return -math.inf if not s or any(math.isnan(x) for x in s) else min(s)


def _check_siso(L):
    if not isinstance(L, (ct.StateSpace, ct.TransferFunction)):
        raise TypeError(f"loop transfer must be a control.StateSpace or TransferFunction, "
                        f"got {type(L).__name__}")
    if L.ninputs != 1 or L.noutputs != 1:
        raise ValueError(f"loop transfer must be SISO, got {L.noutputs}x{L.ninputs}")
    if L.isctime() or L.dt is True or not L.dt:
        raise ValueError(f"loop transfer must be discrete with a numeric dt, got dt = {L.dt!r}")
    return L


def frequency_grid(dt, n=3000, omega_min=None):
    """Log-spaced grid from ``omega_min`` to the Nyquist frequency ``pi/dt``, included.

    Parameters
    ----------
    dt : float
        Sample time (s).
    n : int
        Number of points.
    omega_min : float or None
        Lowest frequency (rad/s); default ``1e-4 pi/dt``.

    Returns
    -------
    numpy.ndarray
        Frequencies (rad/s), increasing, last one exactly ``pi/dt``.
    """
    w_n = math.pi / dt
    w0 = 1e-4 * w_n if omega_min is None else float(omega_min)
    if not 0 < w0 < w_n:
        raise ValueError(f"omega_min must be in (0, pi/dt = {w_n}) rad/s, got {omega_min!r}")
    w = np.geomspace(w0, w_n, n)
    w[-1] = w_n
    return w


def evaluate(L, omega):
    """Loop response ``L(exp(j omega dt))`` at the frequencies ``omega`` (rad/s) (complex).

    Evaluated from the state-space form, ``C (zI - A)^-1 B + D``, with one batched linear
    solve (exact; no polynomial form, which is ill-conditioned for poles clustered near
    ``z = 1``).
    """
    L = _check_siso(L)
    S = ct.ss(L) if not isinstance(L, ct.StateSpace) else L
    A, B, C, D = (np.asarray(m, dtype=float) for m in (S.A, S.B, S.C, S.D))
    z = np.exp(1j * np.atleast_1d(np.asarray(omega, dtype=float)) * L.dt)
    if A.size == 0:
        return np.full(z.shape, complex(D[0, 0]))
    n = A.shape[0]
    M = z[:, None, None] * np.eye(n) - A
    with np.errstate(all="ignore"):
        try:
            x = np.linalg.solve(M, np.broadcast_to(B[:, :1], (z.size, n, 1)))
            val = (C[:1] @ x)[:, 0, 0] + D[0, 0]
        except np.linalg.LinAlgError:  # a pole exactly on a grid point
            val = np.array([complex(S(zi, warn_infinite=False)) for zi in z])
    return val


def _refine(f, a, b):
    try:
        return brentq(f, a, b, xtol=1e-12 * max(b, 1.0), rtol=1e-12, maxiter=200)
    except ValueError:
        return 0.5 * (a + b)


@dataclass(frozen=True)
class Margins:
    """Margins of one SISO loop.

    Attributes
    ----------
    gain_margin : float
        Gain margin (-), ``inf`` when there is no phase crossover.
    gain_margin_db : float
        The same in dB.
    phase_margin_deg : float
        Phase margin (deg); ``inf`` when there is no gain crossover (NaN if, in addition,
        the closed loop is known to be unstable).
    delay_margin_s : float
        Delay margin (s); 0 when the closed loop is unstable, ``inf`` without crossover.
    omega_gain_crossover : float
        Frequency of the phase margin (rad/s), NaN if none.
    omega_phase_crossover : float
        Frequency of the gain margin (rad/s), NaN if none.
    L_nyquist : complex
        ``L(z = -1)``.
    gm_at_nyquist : bool
        True when the reported gain margin is the crossover at ``z = -1``.
    disk_margin : float
        Balanced disk margin alpha (-) (closed form on the grid, peak refined; module docstring).
    disk_gain_margin_db : float
        Disk-based gain margin (dB).
    disk_phase_margin_deg : float
        Disk-based phase margin (deg).
    omega_disk : float
        Frequency of the disk margin (rad/s).
    peak_sensitivity : float
        ``max |S|`` on the grid (-), ``S = 1/(1+L)``.
    peak_complementary : float
        ``max |T|`` on the grid (-), ``T = L/(1+L)``.
    stable : bool or None
        Closed-loop stability if the caller passed the closed-loop poles, else None.
    phase_crossovers : tuple of (float, float)
        All phase crossovers as (omega rad/s, gain margin -).
    gain_crossovers : tuple of (float, float)
        All gain crossovers as (omega rad/s, phase margin deg).
    python_control : dict
        ``control.stability_margins`` on the same loop: gm (-), pm (deg), wpc, wgc (rad/s); and
        ``control.disk_margins`` (balanced): disk_margin (-), disk_gm_db (dB), disk_pm_deg (deg).
    """

    gain_margin: float
    gain_margin_db: float
    phase_margin_deg: float
    delay_margin_s: float
    omega_gain_crossover: float
    omega_phase_crossover: float
    L_nyquist: complex
    gm_at_nyquist: bool
    disk_margin: float
    disk_gain_margin_db: float
    disk_phase_margin_deg: float
    peak_sensitivity: float
    peak_complementary: float
    stable: bool | None
    phase_crossovers: tuple = ()
    gain_crossovers: tuple = ()
    python_control: dict = field(default_factory=dict)
    omega_disk: float = math.nan

    def slack(self, requirement):
        """Smallest excess (dB or deg) of the gain, phase and disk margins over ``requirement``;
        -inf if the loop is known to be unstable or a margin is undefined."""
        if self.stable is False:
            return -math.inf
        return requirement.slack((self.gain_margin_db, self.disk_gain_margin_db),
                                 (self.phase_margin_deg, self.disk_phase_margin_deg))

    def passes(self, gm_db=6.0, pm_deg=45.0):
        """True if the loop is stable (when known) and its gain, phase and disk margins all meet
        ``gm_db`` (dB) and ``pm_deg`` (deg)."""
        return self.slack(Requirement(gm_db, pm_deg)) >= 0


def _db(x):
    with np.errstate(divide="ignore"):
        return float(20.0 * np.log10(x)) if np.isfinite(x) else math.inf


def margins(L, omega=None, closed_loop_poles=None, full=True):
    """Gain, phase, delay and disk margins of a discrete SISO loop, z = -1 included.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Discrete SISO loop transfer (negative feedback convention).
    omega : array_like or None
        Grid (rad/s) up to ``pi/dt``; default :func:`frequency_grid`. The Nyquist
        frequency is always added.
    closed_loop_poles : array_like or None
        Poles of the closed loop, for the stability verdict and the delay margin.
    full : bool
        Also run python-control's ``stability_margins`` and ``disk_margins`` (slower; kept in
        ``Margins.python_control`` for comparison); without, that dict is empty.

    Returns
    -------
    Margins
    """
    L = _check_siso(L)
    w = _grid_to_nyquist(L, omega)
    Lw = evaluate(L, w)
    if not np.all(np.isfinite(Lw[:-1])):
        bad = w[:-1][~np.isfinite(Lw[:-1])][0]
        raise ValueError(f"loop transfer {L.name!r} has a pole on the unit circle at omega = {bad} rad/s")
    gcs = _gain_crossovers(L, w, Lw)
    pcs, L_ny, at_ny = _phase_crossovers(L, w, Lw)
    if pcs:
        j = int(np.argmin([abs(math.log(g)) for _, g in pcs]))
        wpc, gm = pcs[j]
        gm_ny = at_ny and j == len(pcs) - 1
    else:
        wpc, gm, gm_ny = math.nan, math.inf, False
    stable = None
    if closed_loop_poles is not None:
        cp = np.asarray(closed_loop_poles)
        stable = bool(cp.size == 0 or np.max(np.abs(cp)) < 1.0 - 1e-9)
    wgc, pm, dm = _phase_and_delay_margins(gcs, stable)
    with np.errstate(all="ignore"):
        S = 1.0 / (1.0 + Lw)
        Tc = Lw / (1.0 + Lw)
    dmarg, dgm, dpm, w_disk = disk_margin(L, w, Lw)
    pc_dict = _python_control_margins(L, w) if full else {}
    return Margins(
        gain_margin=float(gm), gain_margin_db=_db(gm), phase_margin_deg=float(pm),
        delay_margin_s=float(dm), omega_gain_crossover=float(wgc), omega_phase_crossover=float(wpc),
        L_nyquist=L_ny, gm_at_nyquist=bool(gm_ny), disk_margin=float(dmarg),
        disk_gain_margin_db=float(dgm), disk_phase_margin_deg=float(dpm),
        peak_sensitivity=float(np.max(np.abs(S))), peak_complementary=float(np.max(np.abs(Tc))),
        stable=stable, phase_crossovers=tuple(pcs), gain_crossovers=tuple(gcs),
        python_control=pc_dict, omega_disk=float(w_disk),
    )


def _grid_to_nyquist(L, omega):
    """The frequency grid (rad/s) checked and closed by the Nyquist frequency ``pi/dt``."""
    dt = float(L.dt)
    w_n = math.pi / dt
    w = frequency_grid(dt) if omega is None else np.asarray(omega, dtype=float)
    if np.any(w <= 0) or np.any(np.diff(w) <= 0) or w[-1] > w_n * (1 + 1e-12):
        raise ValueError(f"omega must be increasing, positive and at most pi/dt = {w_n} rad/s")
    if w[-1] < w_n:
        w = np.append(w, w_n)
    w[-1] = w_n
    return w


def _gain_crossovers(L, w, Lw):
    """Gain crossovers ``|L| = 1`` as (omega rad/s, phase margin deg), refined on the exact response."""
    def f_mag(x):
        return math.log(abs(evaluate(L, [x])[0]))

    lm = np.log(np.abs(Lw))
    gcs = []
    for i in np.flatnonzero(np.sign(lm[:-1]) * np.sign(lm[1:]) < 0):
        x = _refine(f_mag, w[i], w[i + 1])
        ph = math.degrees(np.angle(evaluate(L, [x])[0]))
        gcs.append((x, float((ph % 360.0) - 180.0)))
    return gcs


def _phase_crossovers(L, w, Lw):
    """Phase crossovers (``L`` real negative) as (omega rad/s, gain margin -), z = -1 included.

    Returns
    -------
    pcs : list of (float, float)
    L_ny : complex
        ``L(z = -1)``.
    at_ny : bool
        Whether ``z = -1`` is a phase crossover (it is then the last entry of ``pcs``).
    """
    def f_im(x):
        return float(evaluate(L, [x])[0].imag)

    pcs = []
    im = Lw.imag
    for i in np.flatnonzero(np.sign(im[:-2]) * np.sign(im[1:-1]) < 0):
        x = _refine(f_im, w[i], w[i + 1])
        val = evaluate(L, [x])[0]
        if val.real < 0:
            pcs.append((x, float(1.0 / abs(val))))
    L_ny = complex(Lw[-1])
    at_ny = L_ny.real < 0 and abs(L_ny.imag) <= 1e-9 * max(abs(L_ny), 1e-300)
    if at_ny:
        pcs.append((w[-1], float(1.0 / abs(L_ny.real))))
    return pcs, L_ny, at_ny


def _phase_and_delay_margins(gcs, stable):
    """(omega of the phase margin rad/s, phase margin deg, delay margin s) from the gain crossovers."""
    if gcs:
        j = int(np.argmin([abs(pm) for _, pm in gcs]))
        wgc, pm = gcs[j]
    else:  # no crossover: infinite margin if stable, undefined if not
        wgc, pm = math.nan, (math.nan if stable is False else math.inf)
    if stable is False:
        dm = 0.0
    elif gcs:
        dm = min(math.radians(p % 360.0) / x for x, p in gcs)
    else:
        dm = math.inf
    return wgc, pm, dm


def disk_margin(L, omega=None, Lw=None):
    """Balanced disk margin of a discrete SISO loop (module docstring), peak refined on the exact response.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Discrete SISO loop transfer.
    omega : array_like or None
        Grid (rad/s) up to ``pi/dt``; default :func:`frequency_grid`.
    Lw : array_like or None
        ``L`` on ``omega``, if the caller has it.

    Returns
    -------
    alpha : float
        Disk margin (-), ``1 / max |S - 1/2|``.
    gain_margin_db : float
        Disk gain margin ``20 log10((1 + alpha/2)/(1 - alpha/2))`` (dB); inf for ``alpha >= 2``.
    phase_margin_deg : float
        Disk phase margin ``2 atan(alpha/2)`` (deg), 90 for ``alpha >= 2``.
    omega : float
        Frequency of the peak (rad/s).
    """
    L = _check_siso(L)
    w = _grid_to_nyquist(L, omega)
    Lw = evaluate(L, w) if Lw is None else np.asarray(Lw)

    def dist(x):  # |S - 1/2| = |1 - L| / (2 |1 + L|)
        v = evaluate(L, [x])[0]
        return abs(1.0 - v) / (2.0 * abs(1.0 + v))

    with np.errstate(all="ignore"):
        d = np.abs(1.0 - Lw) / (2.0 * np.abs(1.0 + Lw))
    i = int(np.nanargmax(d))
    w_pk, d_pk = w[i], d[i]
    if 0 < i < len(w) - 1:
        r = minimize_scalar(lambda x: -dist(x), bounds=(w[i - 1], w[i + 1]), method="bounded",
                            options={"xatol": 1e-10 * w[i]})
        if -r.fun > d_pk:
            w_pk, d_pk = float(r.x), -float(r.fun)
    alpha = 1.0 / d_pk
    if alpha >= 2.0:
        return alpha, math.inf, 90.0, w_pk
    return alpha, _db((1 + alpha / 2) / (1 - alpha / 2)), math.degrees(2 * math.atan(alpha / 2)), w_pk


def _python_control_margins(L, w):
    """python-control's ``stability_margins`` and balanced ``disk_margins`` of ``L`` (dict, for comparison)."""
    out = {}
    try:
        dm, dgm, dpm = ct.disk_margins(L, w, skew=0.0)
        out.update(disk_margin=float(dm), disk_gm_db=float(dgm), disk_pm_deg=float(dpm))
    except Exception as exc:  # noqa: BLE001 - keep the margins usable, say why
        warnings.warn(f"control.disk_margins failed on {L.name!r}: {exc}", stacklevel=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pc = ct.stability_margins(L)
    out.update(gm=float(pc[0]), pm=float(pc[1]), wpc=float(pc[3]), wgc=float(pc[4]))
    return out


def loop_margins(loop, omega=None, axis=None, full=True):
    """:func:`margins` of one axis of a :class:`~rcm_cosim.stability.models.Loop`.

    Parameters
    ----------
    loop : rcm_cosim.stability.models.Loop
    omega : array_like or None
        Grid (rad/s).
    full : bool
        See :func:`margins`.
    axis : int or None
        Plane axis (in ``loop.axes``); default the first. For a multi-axis loop this is
        the loop-at-a-time margin of that axis with the other axes' loops closed only if
        they are decoupled (our loops are; the servo coupling is neglected here).

    Returns
    -------
    Margins
    """
    axis = loop.axes[0] if axis is None else axis
    if axis not in loop.axes:
        raise ValueError(f"axis {axis} not in the loop's axes {loop.axes}")
    i = loop.axes.index(axis)
    L = loop.loop[i, i] if len(loop.axes) > 1 else loop.loop
    return margins(L, omega=omega, closed_loop_poles=models.poles(loop), full=full)


def sensitivity(L):
    """Sensitivity ``S = 1/(1+L)`` and complementary sensitivity ``T = L/(1+L)``.

    Parameters
    ----------
    L : control.StateSpace
        Discrete SISO loop transfer.

    Returns
    -------
    S, T : control.StateSpace
    """
    L = _check_siso(L)
    one = ct.ss([], [], [], [[1.0]], L.dt)
    Ls = ct.ss(L)
    S = ct.feedback(one, Ls, sign=-1)
    T = ct.feedback(Ls, one, sign=-1)
    return ct.ss(S, name="S"), ct.ss(T, name="T")


def sensitivity_response(L, omega):
    """Frequency responses of ``S`` and ``T`` (python-control FrequencyResponseData).

    Parameters
    ----------
    L : control.StateSpace
        Discrete SISO loop transfer.
    omega : array_like
        Frequencies (rad/s), below ``pi/dt``.

    Returns
    -------
    S, T : control.FrequencyResponseData
    """
    S, T = sensitivity(L)
    w = np.asarray(omega, dtype=float)
    return ct.frequency_response(S, w), ct.frequency_response(T, w)


@dataclass(frozen=True)
class MismatchPoint:
    """Margins of ``scale * z^-extra_delay * L``.

    Attributes
    ----------
    gain_scale : float
        Loop-gain factor (-).
    extra_delay : int
        Extra delay (samples).
    stable : bool
    spectral_radius : float
        Largest closed-loop pole modulus (-).
    gain_margin_db, phase_margin_deg : float
    """

    gain_scale: float
    extra_delay: int
    stable: bool
    spectral_radius: float
    gain_margin_db: float
    phase_margin_deg: float


def _extra_delay(L, n):
    if n == 0:
        return L
    return ct.ss(L) * ct.ss(ct.tf([1.0], [1.0] + [0.0] * n, L.dt))


def mismatch(L, gain_scales=(0.5, 1.0, 1.5, 2.0), extra_delays=(0, 1, 2), omega=None):
    """Margins under model mismatch: loop gain scaled, extra samples of delay.

    Parameters
    ----------
    L : control.StateSpace
        Discrete SISO loop transfer of the model.
    gain_scales : sequence of float
        Factors on the loop gain (-), > 0.
    extra_delays : sequence of int
        Extra delays (samples), >= 0.
    omega : array_like or None
        Grid (rad/s).

    Returns
    -------
    list of MismatchPoint
    """
    L = _check_siso(L)
    out = []
    for n in extra_delays:
        if int(n) != n or n < 0:
            raise ValueError(f"extra delay must be a non-negative integer of samples, got {n!r}")
        Ln = _extra_delay(ct.ss(L), int(n))
        for a in gain_scales:
            if not a > 0:
                raise ValueError(f"gain scale must be > 0, got {a!r}")
            La = ct.ss(Ln) * float(a)
            cl = ct.feedback(La, 1.0)
            p = np.linalg.eigvals(np.asarray(cl.A)) if np.asarray(cl.A).size else np.zeros(0)
            rho = float(np.max(np.abs(p))) if p.size else 0.0
            m = margins(La, omega=omega, closed_loop_poles=p, full=False)
            out.append(MismatchPoint(gain_scale=float(a), extra_delay=int(n), stable=rho < 1 - 1e-9,
                                     spectral_radius=rho, gain_margin_db=m.gain_margin_db,
                                     phase_margin_deg=m.phase_margin_deg))
    return out


# ---------------------------------------------------------------------------------------------- multi-loop

@dataclass(frozen=True)
class SimultaneousMargins:
    """Margins of a square multi-loop system for the same change on every loop at once.

    Attributes
    ----------
    gain_margin : float
        Of :attr:`gain_increase` and :attr:`gain_decrease`, the factor closest to 1 in the log sense
        (python-control's choice for one loop) (-); NaN if the closed loop is unstable.
    gain_margin_db : float
        The same in dB.
    gain_increase : float
        Smallest factor ``c > 1`` on all loops at which the closed loop turns unstable (-); inf if
        none up to ``c_max``.
    gain_decrease : float
        Largest factor ``c < 1`` at which it turns unstable (-); 0 if none down to ``1/c_max``.
    phase_margin_deg : float
        Smallest phase lag ``phi`` (``exp(-j phi)`` on all loops) at which it turns unstable (deg);
        inf if none up to 180 deg.
    omega_gain : float
        Frequency of the closed-loop pole on the unit circle at ``gain_increase`` (rad/s); NaN if none.
    omega_phase : float
        The same at the phase margin (rad/s).
    stable : bool
        The closed loop at ``c = 1``.
    spectral_radius : float
        Largest closed-loop pole modulus at ``c = 1`` (-).
    """

    gain_margin: float
    gain_margin_db: float
    gain_increase: float
    gain_decrease: float
    phase_margin_deg: float
    omega_gain: float
    omega_phase: float
    stable: bool
    spectral_radius: float

    def slack(self, requirement):
        """Excess (dB or deg) of the simultaneous gain and phase margins over ``requirement``."""
        if not self.stable:
            return -math.inf
        return requirement.slack((self.gain_margin_db,), (self.phase_margin_deg,))


def _check_square(L):
    if not isinstance(L, (ct.StateSpace, ct.TransferFunction)):
        raise TypeError(f"loop transfer must be a control.StateSpace or TransferFunction, "
                        f"got {type(L).__name__}")
    if L.ninputs != L.noutputs:
        raise ValueError(f"loop transfer must be square, got {L.noutputs}x{L.ninputs}")
    if L.isctime() or L.dt is True or not L.dt:
        raise ValueError(f"loop transfer must be discrete with a numeric dt, got dt = {L.dt!r}")
    return ct.ss(L)


def closed_loop_poles(L, g=1.0):
    """Poles of ``g L`` closed with unit negative feedback, ``g`` real or complex (-).

    ``A - g B (I + g D)^-1 C`` of the state-space form of ``L``.
    """
    S = _check_square(L)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (S.A, S.B, S.C, S.D))
    if A.size == 0:
        return np.zeros(0, dtype=complex)
    K = g * np.linalg.solve(np.eye(D.shape[0]) + g * D, C)
    return np.linalg.eigvals(A - B @ K)


def _rho(L, g):
    p = closed_loop_poles(L, g)
    return float(np.max(np.abs(p))) if p.size else 0.0


def _first_unstable(rho, grid, rel_tol, log=True):
    """First parameter of the increasing ``grid`` where ``rho >= 1``, refined by bisection; None if none."""
    prev = None
    for x in grid:
        if rho(x) >= 1.0:
            if prev is None:
                return x
            lo, hi = prev, x
            while (hi / lo - 1.0 if log else hi - lo) > rel_tol:
                mid = math.sqrt(lo * hi) if log else 0.5 * (lo + hi)
                lo, hi = (mid, hi) if rho(mid) < 1.0 else (lo, mid)
            return hi
        prev = x
    return None


def _omega_on_circle(L, g, dt):
    """Frequency (rad/s) of the closed-loop pole of ``g L`` nearest the unit circle."""
    p = closed_loop_poles(L, g)
    return float(abs(np.angle(p[np.argmax(np.abs(p))])) / dt) if p.size else math.nan


def simultaneous_margins(L, c_max=1e3, c_min=1e-2, rel_tol=1e-6, scan=(1.1, 1.25, 5.0)):
    """Gain and phase margins of a square discrete loop for the same change on every loop at once.

    The closed loop is ``c L`` (or ``exp(-j phi) L``) with unit negative feedback; the margin is the
    change at which its largest pole modulus reaches 1, found by a scan and bisection. Like any gain
    margin this takes the first crossing the scan meets (an unstable window narrower than a scan step
    would be missed); the characteristic loci (:func:`characteristic_loci_response`) show every
    crossing.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Discrete square loop transfer (negative feedback convention), e.g.
        :attr:`rcm_cosim.stability.models.FullLoop.loop`.
    c_max, c_min : float
        Search range of the gain factor, ``[c_min, c_max]`` (-).
    rel_tol : float
        Relative tolerance of the factors, absolute (rad) of the phase.
    scan : tuple of 3 float
        Scan steps: factor up (-), factor down (-), phase (deg).

    Returns
    -------
    SimultaneousMargins
    """
    S = _check_square(L)
    dt = float(S.dt)
    rho1 = _rho(S, 1.0)
    stable = rho1 < 1.0 - 1e-9
    if not stable:
        nan = math.nan
        return SimultaneousMargins(nan, nan, nan, nan, nan, nan, nan, False, rho1)
    up_grid = np.append(scan[0] ** np.arange(1, math.ceil(math.log(c_max) / math.log(scan[0]))), c_max)
    down_grid = np.append(scan[1] ** np.arange(1, math.ceil(-math.log(c_min) / math.log(scan[1]))), 1.0 / c_min)
    up = _first_unstable(lambda c: _rho(S, c), up_grid, rel_tol)
    down = _first_unstable(lambda x: _rho(S, 1.0 / x), down_grid, rel_tol)
    phi = _first_unstable(lambda f: _rho(S, np.exp(-1j * f)), np.radians(np.append(np.arange(scan[2], 180.0, scan[2]),
                                                                                   180.0)), rel_tol, log=False)
    inc = math.inf if up is None else float(up)
    dec = 0.0 if down is None else float(1.0 / down)
    gm = inc if (dec == 0.0 or abs(math.log(inc)) <= abs(math.log(dec))) else dec
    return SimultaneousMargins(
        gain_margin=gm, gain_margin_db=_db(gm), gain_increase=inc, gain_decrease=dec,
        phase_margin_deg=math.inf if phi is None else math.degrees(phi),
        omega_gain=_omega_on_circle(S, inc, dt) if up is not None else math.nan,
        omega_phase=_omega_on_circle(S, np.exp(-1j * phi), dt) if phi is not None else math.nan,
        stable=True, spectral_radius=rho1)


def characteristic_loci_response(L, omega=None):
    """Characteristic loci: the eigenvalues of ``L(exp(j omega dt))``, sorted into continuous branches.

    ``c L`` closed with unit negative feedback has a pole on the unit circle at ``omega`` when an
    eigenvalue equals ``-1/c`` there: where a branch crosses the negative real axis its ``-1/lambda``
    is a critical factor for a gain change on all loops at once.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        Discrete square loop transfer.
    omega : array_like or None
        Grid (rad/s) up to ``pi/dt``; default :func:`frequency_grid`.

    Returns
    -------
    omega : numpy.ndarray
        Frequencies (rad/s), the Nyquist frequency last.
    loci : numpy.ndarray of complex, shape (n_loops, len(omega))
        Branch ``i`` at each frequency (-); consecutive points matched by nearest distance.
    """
    S = _check_square(L)
    w = _grid_to_nyquist(S, omega)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (S.A, S.B, S.C, S.D))
    z = np.exp(1j * w * S.dt)
    X = np.linalg.solve(z[:, None, None] * np.eye(A.shape[0]) - A, np.broadcast_to(B, (z.size,) + B.shape))
    lam = np.linalg.eigvals(C @ X + D)
    for k in range(1, len(w)):
        _, j = linear_sum_assignment(np.abs(lam[k - 1][:, None] - lam[k][None, :]))
        lam[k] = lam[k][j]
    return w, lam.T
