"""Online calibration of a stream's ellipsoids: an adaptive conformal update per horizon and level.

In a live stream the truth of horizon ``k`` (``(k + 1) / fps`` seconds ahead) arrives ``k + 1`` frames
after its forecast. :class:`OnlineCalibration` keeps each recent forecast's ellipsoids, scores them when
their truth arrives and moves each ``(level, horizon)`` factor by adaptive conformal inference on the log
threshold (Gibbs & Candes 2021; the quantile tracker of Angelopoulos et al. 2023)::

    theta <- theta + gamma (miss - (1 - p)),      factor = exp(theta)

where ``miss`` is the fraction of the forecast's joints outside its level-``p`` ellipsoid, that ellipsoid
being ``d2 <= factor chi2_3(p)`` as the forecast was issued. With a margin ``m`` (stored with the
calibration, chosen on validation) the update aims at ``1 - p - min(m, (1 - p) / 2)`` misses instead:
it spends part of the long-run tolerance on covering short recordings, whose truth arrives late.
``theta`` starts at the stored calibration's log factor (else the distribution's own level, the Student-t
factor) and is kept inside
:data:`~detgn.uncertainty.calibration.PLAUSIBLE_FACTOR`. The long-run coverage guarantee, which needs no
exchangeability, is written out in docs/UNCERTAINTY.md ("Online calibration").

The state belongs to the stream: :meth:`forget_pending` (a reset of the observation window, timestamps
may start over) keeps the factors; :meth:`reset` (a new person) returns to the initial ones. Frozen, the
factors never move (coverage is still counted). Pure numpy, one instance per stream; the streaming
``Predictor`` and ``detgn eval --online`` run the same class.

Units: positions mm, covariances mm^2, timestamps s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from detgn.config import ONLINE_STEP
from detgn.uncertainty.calibration import PLAUSIBLE_FACTOR, Calibration
from detgn.uncertainty.ellipsoid import chi2_threshold, student_level_factor


def online_step(requested: float | None, calibration: Calibration | None) -> float:
    """The update's step: ``requested``, else the ``online_step`` stored with the model's calibration
    (chosen on its validation data), else :data:`~detgn.config.ONLINE_STEP`."""
    if requested is not None:
        return float(requested)
    stored = None if calibration is None else calibration.online_step
    return float(ONLINE_STEP if stored is None else stored)


def online_margin(calibration: Calibration | None) -> float:
    """The update's margin on the miss rate: the ``online_margin`` stored with the model's calibration
    (chosen on its validation data), else 0."""
    return 0.0 if calibration is None else float(calibration.online_margin)


def own_factors(levels: Sequence[float], output_frames: int, dof: np.ndarray | None) -> np.ndarray:
    """``(L, T)`` the distribution's own level-``p`` factors on ``chi2_3(p)`` (Student-t:
    :func:`~detgn.uncertainty.ellipsoid.student_level_factor` at ``dof`` ``(T,)``; Gaussian: 1)."""
    if dof is None:
        return np.ones((len(levels), output_frames))
    return np.stack([np.broadcast_to(student_level_factor(p, dof), (output_frames,)) for p in levels])


def initial_factors(
    levels: Sequence[float], output_frames: int, calibration: Calibration | None, dof: np.ndarray | None
) -> np.ndarray:
    """``(L, T)`` where the online update starts: per level the factors of
    :meth:`~detgn.uncertainty.calibration.Calibration.factor` (the stored ones, else the distribution's own
    level), the own level (:func:`own_factors`) where stored ones are not finite."""
    cal = calibration or Calibration()
    out = own_factors(levels, output_frames, dof).copy()
    for i, p in enumerate(levels):
        factor = cal.factor_at(dof, p, output_frames)
        if factor is not None and np.all(np.isfinite(factor)):
            out[i] = factor
    return np.clip(out, *PLAUSIBLE_FACTOR)


@dataclass(frozen=True, eq=False)
class Scored:
    """The forecasts one :meth:`OnlineCalibration.observe` scored (``K`` forecast-horizon pairs).

    Attributes:
        forecast: ``(K,)`` the ids :meth:`OnlineCalibration.issue` returned.
        horizon: ``(K,)`` the future-frame index ``k`` scored.
        d2: ``(K, J)`` squared Mahalanobis distance of the truth under the unscaled covariance (NaN: the
            joint was missing).
        log_factor: ``(K, L)`` the log factors the forecast was issued with, per level.
    """

    forecast: np.ndarray
    horizon: np.ndarray
    d2: np.ndarray
    log_factor: np.ndarray


class OnlineCalibration:
    """Adaptive conformal factors of one stream's ellipsoids (see the module docstring).

    Args:
        levels: ``L`` levels ``p``.
        initial: ``(L, T)`` the starting factors on ``chi2_3(p)`` (stored calibration or own level).
        horizons_s: ``(T,)`` seconds from a forecast's timestamp to each of its horizons.
        step: ``gamma``, the log factor's step (one for all levels, or ``(L,)``).
        frozen: never move the factors.
        margin: aim at ``p + min(margin, (1 - p) / 2)`` (the module docstring).
        max_gap_s: a horizon whose truth falls in a longer gap between two frames is not scored.
        capacity: forecasts kept until their last horizon is scored (the oldest is dropped beyond).
    """

    def __init__(
        self,
        levels: Sequence[float],
        initial: np.ndarray,
        horizons_s: np.ndarray,
        step: float | Sequence[float] = ONLINE_STEP,
        frozen: bool = False,
        max_gap_s: float = 0.12,
        capacity: int | None = None,
        margin: float = 0.0,
    ) -> None:
        self.levels = tuple(float(p) for p in levels)
        self.horizons_s = np.asarray(horizons_s, np.float64)
        lo, hi = PLAUSIBLE_FACTOR
        init = np.asarray(initial, np.float64)
        want = (len(self.levels), len(self.horizons_s))
        if init.shape != want:
            raise ValueError(f"initial factors {init.shape}, expected {want}")
        if not np.all((init >= lo) & (init <= hi)):
            raise ValueError(
                f"initial factors must lie in [{lo:g}, {hi:g}], got {init.min():g}..{init.max():g}"
            )
        self.step = np.broadcast_to(np.asarray(step, np.float64), (len(self.levels),)).copy()
        if not np.all(self.step >= 0):
            raise ValueError(f"step must be >= 0, got {step}")
        self.frozen, self.max_gap_s = frozen, max_gap_s
        self._log_bounds = (math.log(lo), math.log(hi))
        self._theta0 = np.log(init)
        if not 0.0 <= margin < 0.5:
            raise ValueError(f"margin must be in [0, 0.5), got {margin}")
        self.margin = float(margin)
        alpha = 1.0 - np.asarray(self.levels)  # (L,)
        self._alpha = alpha - np.minimum(self.margin, alpha / 2)  # the miss rate aimed at
        self._chi2 = np.array([chi2_threshold(p, 3) for p in self.levels])  # (L,)
        self._tol = 1e-6 + 1e-3 * (self.horizons_s[0] if len(self.horizons_s) else 0.0)
        self.capacity = capacity or 4 * len(self.horizons_s) + 4
        self._next_id = 0
        self._center: np.ndarray | None = None  # the ring of pending forecasts, made at the first issue
        self.reset()

    def reset(self) -> None:
        """Back to the initial factors, with no pending forecasts and no counts (a new person)."""
        self.theta = self._theta0.copy()  # (L, T) log factors
        self.covered = np.zeros_like(self.theta)  # (L, T) scored joints inside, since the reset
        self.units = np.zeros(self.theta.shape[1])  # (T,) scored joints
        self.forget_pending()

    def forget_pending(self) -> None:
        """Drop the forecasts still waiting for their truth and the last frame; keep the factors (a reset
        of the observation window: its timestamps may start over)."""
        self._open = np.zeros((self.capacity, len(self.horizons_s)), bool)  # (P, T) horizons to score
        self._last: tuple[float, np.ndarray] | None = None

    def factors(self) -> np.ndarray:
        """``(L, T)`` the current factors on ``chi2_3(p)``."""
        return np.exp(self.theta)

    def factor(self, p: float) -> np.ndarray:
        """``(T,)`` the current factors of level ``p``."""
        return np.exp(self.theta[self.levels.index(float(p))])

    def ratio(self, p: float) -> np.ndarray:
        """``(T,)`` the current factors of level ``p`` over the initial ones (what the update changed)."""
        i = self.levels.index(float(p))
        return np.exp(self.theta[i] - self._theta0[i])

    def aimed(self) -> np.ndarray:
        """``(L,)`` the long-run coverage aimed at: ``p`` plus the margin (capped at half the misses)."""
        return 1.0 - self._alpha

    def coverage(self) -> np.ndarray:
        """``(L, T)`` the fraction of scored joints inside their ellipsoid since the reset (NaN: none)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.covered / self.units

    def issue(self, timestamp: float, center: np.ndarray, eigvecs: np.ndarray, eigvals: np.ndarray) -> int:
        """Keep a forecast issued at ``timestamp`` (s) with the current factors, until its truth arrives
        (in a ring of :attr:`capacity` slots: the oldest forecast's unscored horizons are dropped).

        Args:
            center: ``(T, J, 3)`` mm, the ellipsoids' centres.
            eigvecs: ``(T, J, 3, 3)`` eigenvectors (columns) of the unscaled covariance.
            eigvals: ``(T, J, 3)`` its eigenvalues, mm^2 (floored, > 0).
        Returns:
            The forecast's id (:attr:`Scored.forecast`).
        """
        center = np.asarray(center, np.float64)
        if self._center is None or self._center.shape[2] != center.shape[1]:
            p, (t, j) = self.capacity, center.shape[:2]
            self._center, self._vecs = np.zeros((p, t, j, 3)), np.zeros((p, t, j, 3, 3))
            self._inv = np.zeros((p, t, j, 3))
            self._targets, self._issued = np.zeros((p, t)), np.zeros((p, *self.theta.shape))
            self._ids = np.zeros(p, np.int64)
            self._open[:] = False
        fid = self._next_id
        self._next_id += 1
        i = fid % self.capacity
        self._center[i], self._vecs[i], self._inv[i] = center, eigvecs, 1.0 / np.asarray(eigvals, np.float64)
        self._targets[i] = float(timestamp) + self.horizons_s
        self._issued[i], self._ids[i], self._open[i] = self.theta, fid, True
        return fid

    def observe(self, timestamp: float, joints: np.ndarray) -> Scored | None:
        """Score every pending horizon whose time has come against this frame and update the factors.

        A horizon's truth is the pose linearly interpolated between the previous frame and this one at
        its time (at the model's rate: this frame itself); one that falls in a gap longer than
        ``max_gap_s`` is dropped unscored.

        Args:
            timestamp: the frame's time, s (later than the previous frame's).
            joints: ``(J, 3)`` mm; NaN marks a missing joint (not scored).
        Returns:
            What was scored, or None.
        """
        t, x = float(timestamp), np.asarray(joints, np.float64)
        last, self._last = self._last, (t, x)
        if last is None or t <= last[0] or self._center is None or not self._open.any():
            return None  # the first frame, time going back, or no forecast pending (none issued yet)
        t_prev, x_prev = last
        due = self._open & (self._targets <= t + self._tol)  # (P, T)
        if not due.any():
            return None
        self._open &= ~due
        if t - t_prev > self.max_gap_s + self._tol:
            return None  # the truth fell in a gap
        slot, k = np.nonzero(due & (self._targets >= t_prev - self._tol))
        if not len(k):
            return None
        w = np.clip((self._targets[slot, k] - t_prev) / (t - t_prev), 0.0, 1.0)[:, None, None]
        e = x_prev + w * (x - x_prev) - self._center[slot, k]  # (K, J, 3)
        z = np.einsum("kjab,kja->kjb", self._vecs[slot, k], e)
        d2 = (z * z * self._inv[slot, k]).sum(axis=-1)  # (K, J)
        scored = Scored(self._ids[slot], k, d2, self._issued[slot, :, k])
        self._update(scored)
        return scored

    def _update(self, s: Scored) -> None:
        valid = np.isfinite(s.d2)  # (K, J)
        n = valid.sum(axis=1)  # (K,)
        has = n > 0
        if not has.any():
            return
        limit = np.exp(s.log_factor)[:, :, None] * self._chi2[None, :, None]  # (K, L, 1)
        inside_n = ((s.d2[:, None, :] <= limit) & valid[:, None, :]).sum(axis=2)  # (K, L)
        k = s.horizon[has]
        np.add.at(self.units, k, n[has])
        np.add.at(self.covered.T, k, inside_n[has])
        if self.frozen:
            return
        miss = 1.0 - inside_n[has] / n[has, None]  # (K', L)
        np.add.at(self.theta.T, k, self.step * (miss - self._alpha))
        np.clip(self.theta, *self._log_bounds, out=self.theta)
