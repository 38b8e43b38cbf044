"""The paper's metrics: tip tracking error e_traj and RCM error e_rcm, their RMSE and maximum (mm).

e_traj is the 3D distance between the actual and the desired tip. e_rcm is the distance from the RCM
point to the tool line, computed as a point-to-line distance with the unit tool axis (the paper's
formula divides by |P_rcm - X_actual| instead, which is only a distance for a unit `tool`; that slip
and its fix are in docs/paper.md). Table 1 of the paper is in millimetres.

:func:`summarise` takes every sample's error at once. :class:`RunningErrors` gets the recorded rows
chunk by chunk while a run goes on (a recording observer), so the metrics of a run longer than the
rows kept in memory are still over every sample: the maxima are exact and the sums of squares are
summed exactly (:class:`ExactSum`) and rounded once, so its RMSE is the correctly rounded mean's root.
``summarise`` sums with numpy's pairwise summation instead; the two agree to about 1e-15 relative.

The abdominal wall's force on the patient (``wall.wall_force``, N, the AbdominalWall FMU's true output)
is summarised the same way, over the same samples: its peak and RMS (:class:`WallForce`, from
:func:`summarise_force` or, chunk by chunk, :class:`RunningForce`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from rcm_cosim.model.geometry import rcm_error, tip_error


@dataclass(frozen=True)
class Metrics:
    """RMSE and maximum of both errors over a run, mm."""

    rmse_traj_mm: float
    rmse_rcm_mm: float
    max_traj_mm: float
    max_rcm_mm: float

    def as_dict(self) -> dict:
        return asdict(self)


def errors(p_tip, u_tool, p_des, p_rcm):
    """Per-sample errors.

    Parameters
    ----------
    p_tip, u_tool, p_des, p_rcm : array_like, shape (N, 3)
        Actual tip (m), tool axis (unit), desired tip (m) and RCM point (m) at each sample.

    Returns
    -------
    e_traj, e_rcm : ndarray, shape (N,)
        Tip error and RCM error, m.
    """
    return tip_error(p_tip, p_des), rcm_error(p_rcm, p_tip, u_tool)


def summarise(e_traj, e_rcm) -> Metrics:
    """RMSE and maximum of sampled errors given in metres, reported in millimetres."""
    e_traj, e_rcm = np.atleast_1d(e_traj), np.atleast_1d(e_rcm)
    if e_traj.size == 0 or e_rcm.size == 0:
        raise ValueError("metrics: no samples to summarise")
    if not (np.all(np.isfinite(e_traj)) and np.all(np.isfinite(e_rcm))):
        raise ValueError("metrics: errors contain NaN or Inf")
    mm = 1e3
    return Metrics(
        rmse_traj_mm=float(np.sqrt(np.mean(e_traj**2)) * mm),
        rmse_rcm_mm=float(np.sqrt(np.mean(e_rcm**2)) * mm),
        max_traj_mm=float(np.max(e_traj) * mm),
        max_rcm_mm=float(np.max(e_rcm) * mm),
    )


class ExactSum:
    """Exact sum of float64 values, rounded to float64 only when read (:attr:`value`).

    Each finite value is ``M 2**(E - 53)`` with an integer ``|M| < 2**53`` (``numpy.frexp``); the sum
    is kept as a Python integer count of ``2**-1126`` (below the smallest subnormal, ``2**-1074``
    is ``M 2**(E - 53)`` with ``E - 53 >= -1126``), so no addition rounds.
    """

    _UNIT = 1126  # the sum is self._total * 2**-_UNIT
    _BLOCK = 1 << 20  # values per exactly-summed block: 2**20 x 2**27 < 2**53 (float64 bincount is exact)

    def __init__(self):
        self._total = 0

    def add(self, values) -> None:
        """Add finite values (NaN and infinities are the caller's to reject)."""
        v = np.ravel(np.asarray(values, dtype=float))
        for a in range(0, v.size, self._BLOCK):
            self._add_block(v[a:a + self._BLOCK])

    def _add_block(self, v: np.ndarray) -> None:
        frac, exp = np.frexp(v)
        m = np.ldexp(frac, 53).astype(np.int64)  # exact: |frac| < 1 has 53 significant bits
        hi = m >> 26
        lo = m - (hi << 26)  # 0 <= lo < 2**26, |hi| < 2**27: float64 sums of 2**20 of them are exact
        keys, where = np.unique(exp, return_inverse=True)
        hs = np.bincount(where, weights=hi.astype(float), minlength=keys.size)
        ls = np.bincount(where, weights=lo.astype(float), minlength=keys.size)
        for e, h, l in zip(keys.tolist(), hs.tolist(), ls.tolist()):
            self._total += ((int(h) << 26) + int(l)) << (e - 53 + self._UNIT)

    @property
    def value(self) -> float:
        """The sum, correctly rounded to float64 (integer true division rounds correctly)."""
        return self._total / (1 << self._UNIT)


class RunningErrors:
    """Metrics of a run computed chunk by chunk: a recording observer (``observer(rec, rows)``).

    Needs the recorded signals ``lwr.p_tip``, ``lwr.u_tool``, ``ref.p_des`` and ``ref.p_rcm``
    (3 elements each). Memory does not grow with the number of samples.
    """

    SIGNALS = ("lwr.p_tip", "lwr.u_tool", "ref.p_des", "ref.p_rcm")

    def __init__(self):
        self.count = 0
        self._sq = (ExactSum(), ExactSum())
        self._max = [-math.inf, -math.inf]
        self._finite = True
        self._cols = None

    def __call__(self, rec, rows: np.ndarray) -> None:
        if self._cols is None:
            self._cols = [rec.columns([f"{b}[{i}]" for i in (1, 2, 3)]) for b in self.SIGNALS]
        self.add(*errors(*(rows[:, c] for c in self._cols)))

    def add(self, e_traj, e_rcm) -> None:
        """Add per-sample errors (m), same length."""
        for i, e in enumerate((np.atleast_1d(e_traj), np.atleast_1d(e_rcm))):
            if not np.all(np.isfinite(e)):
                self._finite = False
                continue
            self._sq[i].add(e**2)
            if e.size:
                self._max[i] = max(self._max[i], float(np.max(e)))
        self.count += int(np.size(e_traj))

    def metrics(self) -> Metrics:
        """RMSE and maximum over every sample added, mm (ValueError as :func:`summarise`)."""
        if self.count == 0:
            raise ValueError("metrics: no samples to summarise")
        if not self._finite:
            raise ValueError("metrics: errors contain NaN or Inf")
        mm = 1e3
        return Metrics(
            rmse_traj_mm=float(np.sqrt(self._sq[0].value / self.count) * mm),
            rmse_rcm_mm=float(np.sqrt(self._sq[1].value / self.count) * mm),
            max_traj_mm=float(np.float64(self._max[0]) * mm),
            max_rcm_mm=float(np.float64(self._max[1]) * mm),
        )


@dataclass(frozen=True)
class WallForce:
    """Peak and RMS of the abdominal wall's force on the tool (the force on the patient) over a run, N."""

    peak_wall_force_n: float
    rms_wall_force_n: float

    FIELDS = ("peak_wall_force_n", "rms_wall_force_n")

    def as_dict(self) -> dict:
        return asdict(self)


def summarise_force(force) -> WallForce:
    """Peak and RMS of sampled force magnitudes given in N (ValueError on no sample, NaN or Inf)."""
    force = np.atleast_1d(np.asarray(force, dtype=float))
    if force.size == 0:
        raise ValueError("metrics: no wall-force samples to summarise")
    if not np.all(np.isfinite(force)):
        raise ValueError("metrics: the wall force contains NaN or Inf")
    return WallForce(peak_wall_force_n=float(np.max(np.abs(force))),
                     rms_wall_force_n=float(np.sqrt(np.mean(force**2))))


class RunningForce:
    """:func:`summarise_force` computed chunk by chunk: a recording observer (``observer(rec, rows)``) of the
    recorded signal :attr:`SIGNAL`, with the exact sum of squares of :class:`ExactSum`. Memory does not grow
    with the number of samples."""

    SIGNAL = "wall.wall_force"

    def __init__(self):
        self.count = 0
        self._sq = ExactSum()
        self._peak = 0.0
        self._finite = True
        self._col = None

    def __call__(self, rec, rows: np.ndarray) -> None:
        if self._col is None:
            self._col = rec.columns([self.SIGNAL])[0]
        self.add(rows[:, self._col])

    def add(self, force) -> None:
        """Add force samples (N)."""
        f = np.atleast_1d(np.asarray(force, dtype=float))
        self.count += int(f.size)
        if not np.all(np.isfinite(f)):
            self._finite = False
            return
        self._sq.add(f**2)
        if f.size:
            self._peak = max(self._peak, float(np.max(np.abs(f))))

    def metrics(self) -> WallForce:
        """Peak and RMS over every sample added, N (ValueError as :func:`summarise_force`)."""
        if self.count == 0:
            raise ValueError("metrics: no wall-force samples to summarise")
        if not self._finite:
            raise ValueError("metrics: the wall force contains NaN or Inf")
        return WallForce(peak_wall_force_n=self._peak, rms_wall_force_n=float(np.sqrt(self._sq.value / self.count)))
