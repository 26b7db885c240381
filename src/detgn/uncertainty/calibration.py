"""How trustworthy the uncertainty is: coverage, sharpness, NLL, energy score, and recalibration.

Every function works per horizon on an evaluation set of ``W`` windows, ``T`` future frames and ``J``
joints, in millimetres. The predictive distribution of a joint at a horizon is the Gaussian of
:class:`detgn.uncertainty.boundaries.Predictive` (floored covariance), the same one whose level-``p``
ellipsoid is drawn. Units of observation for coverage are (window, joint)
pairs: ``coverage[p][t]`` is the fraction of them whose true position lies inside the level-``p``
ellipsoid at horizon ``t``; a calibrated forecaster has ``coverage[p] = p``. Applying the factors at
inference (ellipsoids and tubes) is :mod:`detgn.uncertainty.boundaries`'s one rule.

Recalibration is split-conformal: on calibration windows, the scores ``d2 / chi2_3(p)`` (squared
Mahalanobis distance of the truth over the ellipsoid's radius) give, per horizon and level, the
factor ``c`` = the ``ceil((n + 1) p) / n`` empirical quantile of the scores; the recalibrated
ellipsoid uses ``c Sigma``. If calibration and test units are exchangeable (drawn from the same
distribution, e.g. windows of the same subjects and actions, and the model not fitted on either),
the recalibrated coverage of a new unit is at least ``p`` (and at most ``p + 1 / (n + 1)`` without
ties). Units of one window are not independent (joints of one pose, overlapping windows), which
does not break the marginal guarantee under exchangeability but widens its spread; a shift between
calibration and test data (another subject, another action mix) voids it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import erf

from detgn.uncertainty.boundaries import Predictive, joint_boundaries
from detgn.uncertainty.ellipsoid import Backend, chi2_threshold, compiled_kernels, ellipsoid_mahalanobis_sq

LEVELS = (0.5, 0.9, 0.95, 0.99)
"""Ellipsoid levels reported in the evaluation."""

CALIBRATION_FILE = "calibration.json"
"""Name of the stored recalibration in a run folder (written by ``detgn calibrate``)."""


def gaussian_scores(pred: Predictive, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Squared Mahalanobis distance of the truth and log-determinant of the predictive covariance (the
    one the ellipsoids are drawn from, :func:`detgn.uncertainty.boundaries.joint_boundaries`).

    Args:
        pred: the predictive distribution, batch ``(W, T, J)``, mm.
        target: ``(W, T, J, 3)`` ground truth, mm.
    Returns:
        ``(d2, logdet)``, each ``(W, T, J)`` (``logdet`` of the covariance in mm^2 units).
    """
    ell = joint_boundaries(pred, 0.5)  # the level changes neither the covariance nor the distance
    return ellipsoid_mahalanobis_sq(ell, target), np.log(ell.eigenvalues).sum(axis=-1)


def isotropic_scores(mean: np.ndarray, target: np.ndarray, variance_mm2: np.ndarray):
    """As :func:`gaussian_scores` for the isotropic baseline ``N(mean, sigma_t^2 I)``.

    Args:
        mean: ``(W, T, J, 3)`` point forecast; target: same shape; variance_mm2: ``(T,)`` per horizon.
    """
    err2 = ((target - mean) ** 2).sum(axis=-1)  # (W, T, J)
    var = np.asarray(variance_mm2)[None, :, None]
    return err2 / var, np.broadcast_to(3.0 * np.log(var), err2.shape)


def fit_isotropic_variance(mean: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(T,)`` per-horizon variance (mm^2 per axis) of the point forecast's errors: the maximum-
    likelihood ``sigma_t^2 = mean ||e||^2 / 3`` over windows and joints (fit it on validation)."""
    return ((target - mean) ** 2).sum(axis=-1).mean(axis=(0, 2)) / 3.0


def coverage(d2: np.ndarray, levels=LEVELS, scale: dict | None = None) -> dict[float, np.ndarray]:
    """``{p: (T,)}`` fraction of (window, joint) units inside the level-``p`` ellipsoid.

    Args:
        d2: ``(W, T, J)`` squared Mahalanobis distances.
        scale: optional ``{p: (T,)}`` recalibration factors of the covariance.
    """
    out = {}
    for p in levels:
        c = 1.0 if scale is None else np.asarray(scale[p])[None, :, None]
        out[p] = (d2 <= c * chi2_threshold(p, 3)).mean(axis=(0, 2))
    return out


def mean_volume_mm3(
    logdet: np.ndarray, levels=LEVELS, scale: dict | None = None, geometric: bool = False
) -> dict[float, np.ndarray]:
    """``{p: (T,)}`` mean ellipsoid volume ``4/3 pi chi2_3(p)^(3/2) sqrt(det Sigma)`` (sharpness), mm^3.

    Args:
        logdet: ``(W, T, J)`` log-determinants of the covariances (mm^2 units).
        scale: optional ``{p: (T,)}`` recalibration factors of the covariance.
        geometric: the geometric mean over (window, joint) units instead (a few large ellipsoids
            dominate the arithmetic mean, which grows with the cube of their size).
    """
    out = {}
    for p in levels:
        c = 1.0 if scale is None else np.asarray(scale[p])[None, :, None]
        log_vol = math.log(4.0 / 3.0 * math.pi) + 1.5 * np.log(c * chi2_threshold(p, 3)) + 0.5 * logdet
        out[p] = np.exp(log_vol.mean(axis=(0, 2))) if geometric else np.exp(log_vol).mean(axis=(0, 2))
    return out


def mean_radius_mm(logdet: np.ndarray, levels=LEVELS, scale: dict | None = None) -> dict[float, np.ndarray]:
    """``{p: (T,)}`` mean equivalent radius ``(3 V / 4 pi)^(1/3) = sqrt(c chi2_3(p)) det(Sigma)^(1/6)`` of
    the level-``p`` ellipsoids, mm: the radius of the ball of the same volume (the 3D analogue of an
    interval's width). Arguments as :func:`mean_volume_mm3`."""
    out = {}
    for p in levels:
        c = 1.0 if scale is None else np.asarray(scale[p])[None, :, None]
        out[p] = (np.sqrt(c * chi2_threshold(p, 3)) * np.exp(logdet / 6.0)).mean(axis=(0, 2))
    return out


def gaussian_nll(d2: np.ndarray, logdet: np.ndarray) -> np.ndarray:
    """``(T,)`` mean negative log-likelihood (nats) of the truth under the 3D Gaussians, densities in
    mm^-3: ``0.5 (d2 + log det Sigma + 3 log 2 pi)``."""
    return (0.5 * (d2 + logdet + 3.0 * math.log(2.0 * math.pi))).mean(axis=(0, 2))


def energy_score(samples: np.ndarray, target: np.ndarray, backend: Backend = "auto") -> np.ndarray:
    """``(T,)`` energy score of the samples per joint position, mm (lower is better; a proper score).

    ``ES = E||X - y|| - 0.5 E||X - X'||`` with ``X, X'`` independent draws, estimated from the ``K``
    samples (the second term over the ``K (K - 1)`` ordered pairs, unbiased), per (window, joint),
    averaged over windows and joints. ``backend``: the compiled kernel
    (:func:`detgn.uncertainty._kernels.energy_terms`) when numba is there (``"auto"``), or numpy.

    Args:
        samples: ``(K, W, T, J, 3)`` mm; target: ``(W, T, J, 3)`` mm.
    """
    k = samples.shape[0]
    if k < 2:
        raise ValueError("the energy score needs at least 2 samples")
    x = np.asarray(samples, np.float64)
    y = np.asarray(target, np.float64)
    kernels = compiled_kernels(backend)
    if kernels is not None:
        xt = np.ascontiguousarray(np.moveaxis(x, 0, -1)).reshape(-1, 3, k)  # (units, 3, K): samples last
        per_unit = kernels.energy_terms(xt, y.reshape(-1, 3))
        return per_unit.reshape(y.shape[:-1]).mean(axis=(0, 2))
    first = np.linalg.norm(x - y[None], axis=-1).mean(axis=0)  # (W, T, J)
    pair = np.zeros(first.shape)
    for i in range(k):  # O(K^2) distances without a (K, K, ...) array
        pair += np.linalg.norm(x[i + 1 :] - x[i], axis=-1).sum(axis=0)
    second = 2.0 * pair / (k * (k - 1))
    return (first - 0.5 * second).mean(axis=(0, 2))


def lag1_moments(dev: np.ndarray) -> np.ndarray:
    """``(3, T - 1)`` sums ``(sum d_t d_t+1, sum d_t^2, sum d_t+1^2)`` over all leading axes and the
    joint and coordinate axes of deviations ``dev`` ``(..., T, J, 3)`` (mm) from the predictive mean:
    the pooled lag-1 correlation of the trajectories is ``s[0] / sqrt(s[1] s[2])``
    (:func:`lag1_correlation`); sums, so that batches add up."""
    d = np.asarray(dev, np.float64)
    a, b = d[..., :-1, :, :], d[..., 1:, :, :]
    axes = (*range(d.ndim - 3), d.ndim - 2, d.ndim - 1)  # all but the time axis
    return np.stack([(a * b).sum(axis=axes), (a * a).sum(axis=axes), (b * b).sum(axis=axes)])


def lag1_correlation(moments: np.ndarray) -> np.ndarray:
    """``(T - 1,)`` pooled lag-1 correlation between horizons ``t`` and ``t + 1`` from
    :func:`lag1_moments`: near 1 for smooth trajectories, 0 for independent noise per frame."""
    return moments[0] / np.sqrt(moments[1] * moments[2])


def isotropic_energy_score(mean: np.ndarray, target: np.ndarray, variance_mm2: np.ndarray) -> np.ndarray:
    """``(T,)`` exact energy score of ``N(mean, sigma_t^2 I)`` in 3D, mm.

    ``E||X - y||`` is the mean of a non-central chi distribution with 3 degrees of freedom:
    ``sigma (sqrt(2 / pi) exp(-l^2 / 2) + (l + 1 / l) erf(l / sqrt 2))``, ``l = ||y - mean|| / sigma``;
    ``E||X - X'|| = 4 sigma / sqrt(pi)``.
    """
    sigma = np.sqrt(np.asarray(variance_mm2))[None, :, None]
    lam = np.maximum(np.linalg.norm(target - mean, axis=-1) / sigma, 1e-12)
    e_dist = sigma * (
        np.sqrt(2.0 / math.pi) * np.exp(-0.5 * lam**2) + (lam + 1.0 / lam) * erf(lam / math.sqrt(2.0))
    )
    return (e_dist - 0.5 * 4.0 * sigma / math.sqrt(math.pi)).mean(axis=(0, 2))


def conformal_scale(d2: np.ndarray, levels=LEVELS) -> dict[float, np.ndarray]:
    """Split-conformal covariance factors ``{p: (T,)}`` from calibration scores ``d2`` ``(W, T, J)``.

    Per horizon, the ``ceil((n + 1) p) / n`` empirical quantile of ``d2 / chi2_3(p)`` over the
    ``n = W J`` calibration units (see the module docstring for the guarantee). Where
    ``(n + 1) p > n`` the factor is infinite (too few units for that level).
    """
    w, t, j = d2.shape
    n = w * j
    scores = np.sort(d2.transpose(1, 0, 2).reshape(t, n), axis=1)  # (T, n)
    out = {}
    for p in levels:
        rank = math.ceil((n + 1) * p)
        out[p] = np.full(t, np.inf) if rank > n else scores[:, rank - 1] / chi2_threshold(p, 3)
    return out
