"""The one builder of uncertainty boundaries: a forecast's predictive distribution in, joint ellipsoids and
segment tubes out, recalibrated by one rule.

Evaluation (:mod:`detgn.uncertainty.report`), pictures (:mod:`detgn.viz.scene`), the streaming
:class:`detgn.realtime.predictor.Predictor` and its proximity queries all go through here, so what is
scored is what is drawn and what a robot plans around.

- **Ellipsoids** come from the predictive covariance (:class:`Predictive`; with covariance heads the
  mixture's total covariance), its eigenvalues floored at ``floor_mm2`` (see
  :mod:`detgn.uncertainty.ellipsoid`).
- **Tubes** come from the trajectory samples (the segment between two sampled joints is a sampled
  segment; :func:`detgn.uncertainty.segment.skeleton_tubes`).
- **Recalibration** (``calibration.json`` of ``detgn calibrate``, split-conformal per horizon and level):
  the covariance of horizon ``t`` is multiplied by the stored factor ``c_t``; the samples' deviations from
  their mean by ``sqrt(c_t)``, which multiplies the tubes' section covariances by the same ``c_t``.
  Without one, a Student-t predictive (``Predictive.dof``) is drawn at its own level: ``c_t`` is
  :func:`~detgn.uncertainty.ellipsoid.student_level_factor` (3D for the ellipsoids, 2D for the tubes'
  sections); a Gaussian one at ``c_t = 1``. The rule is
  :meth:`detgn.uncertainty.calibration.Calibration.factor`.

Units: mm, mm^2, mm^3.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from detgn.uncertainty.calibration import Calibration
from detgn.uncertainty.ellipsoid import (
    Ellipsoids,
    ellipsoid_mahalanobis_sq,
    ellipsoids_from_covariance,
    joint_ellipsoids,
    student_level_factor,
)
from detgn.uncertainty.segment import Tubes, skeleton_tubes

Source = Literal["heads", "mc-dropout"]


@dataclass(frozen=True, eq=False)
class Predictive:
    """A forecast's predictive distribution, mm, batch shape ``(*W, T, J)`` (``W``: windows, may be empty).

    Attributes:
        mean: ``(*W, T, J, 3)`` the point forecast (all members, dropout off, averaged).
        center: ``(*W, T, J, 3)`` the distribution's mean (the ellipsoids' centres).
        covariance: ``(*W, T, J, 3, 3)`` its covariance per frame and joint, mm^2 (before the floor).
        samples: ``(K, *W, T, J, 3)`` whole trajectories drawn from it (``K`` may be 0).
        source: ``"heads"`` (mixture of the members' predicted Gaussians or Student-t's) or
            ``"mc-dropout"`` (the paper's: the sample covariance of the MC-dropout samples).
        dof: Student-t heads: ``(T,)`` the degrees of freedom its levels are drawn at per frame (the
            members' mean); None: Gaussian levels.
    """

    mean: np.ndarray
    center: np.ndarray
    covariance: np.ndarray
    samples: np.ndarray
    source: Source
    dof: np.ndarray | None = None

    def level_factor(self, p: float, dim: int = 3) -> np.ndarray | float:
        """``(T,)`` the factors on ``chi2_dim(p)`` of this distribution's own level-``p`` region per frame
        (1.0: Gaussian)."""
        return 1.0 if self.dof is None else student_level_factor(p, self.dof, dim)

    @classmethod
    def from_samples(cls, mean: np.ndarray, samples: np.ndarray) -> Predictive:
        """The paper's distribution of ``(K, *W, T, J, 3)`` samples: their mean and shrunk covariance
        (:func:`detgn.uncertainty.ellipsoid.joint_ellipsoids`'s repair without the absolute floor)."""
        ell = joint_ellipsoids(samples, 0.5, floor_mm2=0.0)
        return cls(np.asarray(mean), ell.center, ell.covariance, np.asarray(samples), "mc-dropout")

    def window(self, i: int) -> Predictive:
        """Window ``i`` of a batch."""
        return replace(
            self, mean=self.mean[i], center=self.center[i], covariance=self.covariance[i],
            samples=self.samples[:, i],
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Boundaries:
    """The level-``p`` uncertainty boundaries of one forecast.

    Attributes:
        ellipsoids: batch ``(T, J)``: one ellipsoid per predicted joint and frame, mm.
        tubes: batch ``(T, S)``: one tube per bone and frame, mm; None when no segments were asked.
        p: the level.
        recalibrated: whether the stored conformal factors were applied.
    """

    ellipsoids: Ellipsoids
    tubes: Tubes | None
    p: float
    recalibrated: bool


def joint_boundaries(
    pred: Predictive, p: float, factor: np.ndarray | None = None, floor_mm2: float = 1.0
) -> Ellipsoids:
    """Level-``p`` ellipsoids of ``pred``'s covariance (floored), times ``factor[t]`` ``(T,)`` if given."""
    return scaled(ellipsoids_from_covariance(pred.center, pred.covariance, p, floor_mm2=floor_mm2), factor)


def gaussian_scores(pred: Predictive, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared Mahalanobis distance of the truth and log-determinant of the predictive covariance (the
    one the ellipsoids are drawn from, :func:`joint_boundaries`): what the coverage and NLL score.

    Args:
        pred: the predictive distribution, batch ``(W, T, J)``, mm.
        target: ``(W, T, J, 3)`` ground truth, mm.
    Returns:
        ``(d2, logdet)``, each ``(W, T, J)`` (``logdet`` of the covariance in mm^2 units).
    """
    ell = joint_boundaries(pred, 0.5)  # the level changes neither the covariance nor the distance
    return ellipsoid_mahalanobis_sq(ell, target), np.log(ell.eigenvalues).sum(axis=-1)


def scaled(ell: Ellipsoids, factor: np.ndarray | None) -> Ellipsoids:
    """Ellipsoids of batch ``(..., T, J)`` with each horizon's covariance times ``factor[t]`` ``(T,)``."""
    if factor is None:
        return ell
    c = np.asarray(factor, np.float64)[:, None]  # (T, 1) against the (..., T, J) batch
    return replace(
        ell, half_axes=ell.half_axes * np.sqrt(c)[..., None], eigenvalues=ell.eigenvalues * c[..., None],
        covariance=ell.covariance * c[..., None, None],
    )  # fmt: skip


def calibrated_samples(samples: np.ndarray, factor: np.ndarray | None) -> np.ndarray:
    """``(K, ..., T, J, 3)`` samples with their deviations from their mean scaled by ``sqrt(factor[t])``."""
    x = np.asarray(samples, np.float64)
    if factor is None:
        return x
    centre = x.mean(axis=0, keepdims=True)
    return centre + (x - centre) * np.sqrt(np.asarray(factor, np.float64))[:, None, None]


def tube_boundaries(
    samples: np.ndarray,
    segments: Sequence[tuple[int, int]],
    p: float,
    factor: np.ndarray | None = None,
    n_stations: int = 8,
) -> Tubes:
    """Level-``p`` tubes, batch ``(T, S)``, of the bones ``segments`` from ``(K, T, J, 3)`` trajectory
    samples, recalibrated by ``factor`` ``(T,)`` if given (:func:`calibrated_samples`)."""
    if len(samples) < 2:
        raise ValueError("segment tubes need at least 2 trajectory samples (draws or MC samples)")
    return skeleton_tubes(calibrated_samples(samples, factor), segments, p, n_stations)


def boundaries(
    pred: Predictive,
    p: float = 0.95,
    calibration: Calibration | None = None,
    segments: Sequence[tuple[int, int]] = (),
    n_stations: int = 8,
    tube_samples: np.ndarray | None = None,
) -> Boundaries:
    """Joint ellipsoids and segment tubes of one forecast (``pred`` of batch ``(T, J)``) at level ``p``.

    Args:
        calibration: a stored recalibration, applied by its rule (:meth:`Calibration.factor`: its
            factors of level ``p``, else the forecast's own level); None: the own level.
        segments: the bones ``(a, b)`` to tube, joint indices into the samples (none: no tubes).
        tube_samples: ``(K, T, J', 3)`` the samples the segments index, when they are not
            ``pred.samples`` (e.g. laid out on a full skeleton); the same distribution's draws.
    """
    cal = calibration or Calibration()
    ell = joint_boundaries(pred, p, cal.factor(pred, p))
    tubes = None
    if segments:
        x = pred.samples if tube_samples is None else tube_samples
        tubes = tube_boundaries(x, segments, p, cal.factor(pred, p, dim=2), n_stations)
    recalibrated = cal.stored(p, pred.mean.shape[-3]) is not None
    return Boundaries(ellipsoids=ell, tubes=tubes, p=p, recalibrated=recalibrated)
