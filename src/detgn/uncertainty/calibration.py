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

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.special import erf

from detgn.data.motion import DataError
from detgn.uncertainty.ellipsoid import (
    Backend,
    chi2_threshold,
    compiled_kernels,
    student_level_factor,
)

LEVELS = (0.5, 0.9, 0.95, 0.99, 0.995)
"""Ellipsoid levels reported in the evaluation, fitted by ``detgn calibrate`` and tracked online (0.99
and 0.995: the levels a safety case asks for)."""


class Levelled(Protocol):
    """What :meth:`Calibration.factor` reads of a predictive distribution
    (:class:`detgn.uncertainty.boundaries.Predictive`, which imports this module)."""

    # read-only members, so that a frozen dataclass satisfies the protocol
    @property
    def mean(self) -> np.ndarray:
        """``(*W, T, J, 3)`` mm: gives the horizons ``T``."""
        ...

    @property
    def dof(self) -> np.ndarray | None:
        """``(T,)`` the Student-t degrees of freedom of its levels; None: Gaussian levels."""
        ...


PLAUSIBLE_FACTOR = (1e-3, 1e3)
"""The range of a covariance factor (stored or online): outside it the ellipsoid's axes would change by
more than ~30x, which no calibration of a trained model needs; a stored one outside is refused."""

MAX_MARGIN = 0.01
"""The largest online margin on the miss rate a calibration may store: the long-run coverage it aims at
stays within p + 0.01."""

CALIBRATION_FILE = "calibration.json"
"""Name of the stored recalibration in a run folder (written by ``detgn calibrate``)."""


def _numbers(path: Path, field: str, values: object, positive: bool, null: bool = False) -> list[float]:
    """``values`` as a non-empty list of floats (``positive``: each > 0, ``inf`` allowed; ``null``: JSON
    ``null``, the strict writer's infinity, read as ``inf``)."""
    if not isinstance(values, list) or not values:
        raise DataError(f"{path}: field {field}: expected a non-empty list of numbers, got {values!r:.60}")
    if null:
        values = [math.inf if v is None else v for v in values]
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or (positive and v <= 0):
            want = "a positive number" if positive else "a number"
            raise DataError(f"{path}: field {field}[{i}]: {v!r:.60} is not {want}")
        lo, hi = PLAUSIBLE_FACTOR
        if null and math.isfinite(v) and not lo <= v <= hi:
            raise DataError(f"{path}: field {field}[{i}]: factor {v:g} not in [{lo:g}, {hi:g}]")
    return [float(v) for v in values]


def _levels(path: Path, field: str, block: object) -> dict[str, list[float]]:
    """A ``{level: [factor per horizon]}`` block, levels in (0, 1), all of one length; factors as floats
    (``null``: infinite, too few calibration units for that level)."""
    if not isinstance(block, dict):
        raise DataError(f"{path}: field {field}: expected an object {{level: [factor per horizon]}}")
    out = {}
    for level, factors in block.items():
        try:
            ok = 0.0 < float(level) < 1.0
        except ValueError:
            ok = False
        if not ok:
            raise DataError(f"{path}: field {field}: level {level!r} is not a number in (0, 1)")
        out[level] = _numbers(path, f"{field}[{level!r}]", factors, positive=True, null=True)
    lengths = {len(v) for v in out.values()}
    if len(lengths) > 1:
        raise DataError(f"{path}: field {field}: levels have different horizon counts {sorted(lengths)}")
    return out


def read_calibration(path: Path) -> dict:
    """A stored recalibration (``calibration.json``, :data:`CALIBRATION_FILE`), its fields checked.

    Required: ``scale`` (``{level: [factor per horizon]}``, levels in (0, 1), factors > 0 or infinite,
    written as JSON ``null`` by the strict writer, returned as ``inf``).
    Checked when present: ``isotropic_scale`` (the same), ``levels`` and ``isotropic_variance_mm2``
    (lists of numbers), ``output_frames``, ``windows`` and ``samples_per_member`` (integers;
    ``output_frames`` equal to the horizons of ``scale``), ``fitted_on`` (an object whose ``subjects``
    is a list of strings).

    Raises:
        DataError: one line naming the file and the field (or the JSON line and column).
        FileNotFoundError: ``path`` does not exist.
    """
    path = Path(path)
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError as err:
        raise DataError(f"{path}: not a text file (byte {err.start} is not UTF-8)") from err
    except json.JSONDecodeError as err:
        raise DataError(f"{path}: not valid JSON: line {err.lineno}, column {err.colno}: {err.msg}") from err
    if not isinstance(stored, dict):
        raise DataError(f"{path}: expected a JSON object, got a {type(stored).__name__}")
    if "scale" not in stored:
        raise DataError(f"{path}: missing field scale (has {', '.join(stored) or 'no fields'})")
    stored["scale"] = scale = _levels(path, "scale", stored["scale"])
    if "isotropic_scale" in stored:
        stored["isotropic_scale"] = _levels(path, "isotropic_scale", stored["isotropic_scale"])
    for key in ("levels", "isotropic_variance_mm2"):
        if key in stored:
            _numbers(path, key, stored[key], positive=True)
    step = stored.get("online_step", 0.5)
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not 0.0 < step <= 1.0:
        raise DataError(f"{path}: field online_step: {step!r:.60} is not a number in (0, 1]")
    margin = stored.get("online_margin", 0.0)
    if isinstance(margin, bool) or not isinstance(margin, (int, float)) or not 0.0 <= margin <= MAX_MARGIN:
        raise DataError(f"{path}: field online_margin: {margin!r:.60} is not a number in [0, {MAX_MARGIN:g}]")
    for key in ("output_frames", "windows", "samples_per_member"):
        value = stored.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise DataError(f"{path}: field {key}: {value!r:.60} is not a non-negative integer")
    horizons = {len(v) for v in scale.values()}
    if "output_frames" in stored and horizons and stored["output_frames"] not in horizons:
        raise DataError(
            f"{path}: field output_frames: {stored['output_frames']}, but field scale has "
            f"{horizons.pop()} horizons"
        )
    if "fitted_on" in stored:
        fitted = stored["fitted_on"]
        if not isinstance(fitted, dict):
            raise DataError(f"{path}: field fitted_on: expected an object, got {fitted!r:.60}")
        subjects = fitted.get("subjects", [])
        if not isinstance(subjects, list) or not all(isinstance(x, str) for x in subjects):
            raise DataError(
                f"{path}: field fitted_on.subjects: expected a list of strings, got {subjects!r:.60}"
            )
    return stored


def _by_level(block: Mapping[str, Sequence[float]]) -> dict[float, np.ndarray]:
    """``{p: (T,)}`` of a ``{str(p): [factor per horizon]}`` block of the file (``null``: ``inf``)."""
    return {float(p): np.array([math.inf if x is None else x for x in v], float) for p, v in block.items()}


@dataclass(frozen=True, eq=False)
class Calibration:
    """A stored recalibration (``calibration.json`` of ``detgn calibrate``), read by :meth:`read`.

    Holds the one rule of applying it: :meth:`factor`, the stored factor of a horizon and level, else the
    forecast's own level. ``Calibration()`` stores nothing: every factor is the forecast's own.

    Attributes:
        scale: ``{p: (T,)}`` split-conformal factors on the model's covariance per level and horizon
            (``inf``: too few calibration units for that level).
        isotropic_scale: ``{p: (T,)}`` the same for the isotropic baseline (may be empty).
        isotropic_variance_mm2: ``(T,)`` the baseline's fitted variance per axis, mm^2, or None.
        online_step: the stored step of the online update, or None (the default then applies).
        online_margin: the stored margin of the online update on the miss rate (0: none;
            :class:`~detgn.uncertainty.online.OnlineCalibration`).
        fitted_on: the subjects (or split parts) it was fitted on.
        output_frames: the horizons it was fitted for, or None (not stated).
        path: the file it was read from (named in errors), or None.
    """

    scale: dict[float, np.ndarray] = field(default_factory=dict)
    isotropic_scale: dict[float, np.ndarray] = field(default_factory=dict)
    isotropic_variance_mm2: np.ndarray | None = None
    online_step: float | None = None
    online_margin: float = 0.0
    fitted_on: tuple[str, ...] = ()
    output_frames: int | None = None
    path: Path | None = None

    @classmethod
    def from_json(cls, stored: Mapping, path: Path | None = None) -> Calibration:
        """The calibration of a ``calibration.json`` object (fields as :func:`read_calibration` checks them;
        factors written as JSON ``null`` are ``inf``)."""

        variance = stored.get("isotropic_variance_mm2")
        return cls(
            scale=_by_level(stored["scale"]),
            isotropic_scale=_by_level(stored.get("isotropic_scale", {})),
            isotropic_variance_mm2=None if variance is None else np.asarray(variance, np.float64),
            online_step=None if stored.get("online_step") is None else float(stored["online_step"]),
            online_margin=float(stored.get("online_margin", 0.0)),
            fitted_on=tuple(stored.get("fitted_on", {}).get("subjects", [])),
            output_frames=stored.get("output_frames"),
            path=path,
        )

    @classmethod
    def read(cls, path: Path) -> Calibration:
        """The calibration stored at ``path``, its fields checked (:func:`read_calibration`)."""
        return cls.from_json(read_calibration(path), Path(path))

    def may_score(self, subjects: Sequence[str], output_frames: int) -> bool:
        """Whether it may score ``subjects`` over ``output_frames`` horizons: fitted on other subjects
        (scoring on the fitting data would flatter it) and for the same horizons."""
        return not set(self.fitted_on) & set(subjects) and self.output_frames == output_frames

    def stored(self, p: float, output_frames: int) -> np.ndarray | None:
        """``(T,)`` the stored factors of level ``p``, or None where it stores none for ``p``; a
        ValueError where they are for another number of horizons."""
        factor = self.scale.get(float(p))
        if factor is None:
            return None
        if factor.shape != (output_frames,):
            where = f"{self.path}: " if self.path else ""
            raise ValueError(
                f"{where}calibration has {factor.shape[0]} horizons, the forecast {output_frames} frames"
            )
        return factor

    def factor(self, pred: Levelled, p: float, dim: int = 3) -> np.ndarray | None:
        """``(T,)`` the factors on ``chi2_dim(p)`` that ``pred``'s level-``p`` regions are drawn and scored
        with: the stored factors of level ``p``, else ``pred``'s own level (None: Gaussian, factor 1)."""
        return self.factor_at(pred.dof, p, pred.mean.shape[-3], dim)

    def factor_at(
        self, dof: np.ndarray | None, p: float, output_frames: int, dim: int = 3
    ) -> np.ndarray | None:
        """:meth:`factor` of a distribution with Student-t levels ``dof`` ``(T,)`` (None: Gaussian) over
        ``output_frames`` horizons."""
        stored = self.stored(p, output_frames)
        if stored is not None:
            return stored
        return (
            None
            if dof is None
            else np.broadcast_to(student_level_factor(p, dof, dim), (output_frames,)).copy()
        )

    def require(self, p: float, output_frames: int) -> Calibration:
        """Itself if it holds finite factors of level ``p`` for ``output_frames`` horizons (what a stream
        recalibrates with); else a ValueError saying why."""
        factor = self.stored(p, output_frames)
        if factor is None:
            raise ValueError(
                f"{self.path}: no factors for p={p} in 'scale' (levels: {list(map(str, self.scale))})"
            )
        if not np.all(np.isfinite(factor)):
            raise ValueError(f"{self.path}: 'scale' for p={p} is not finite (too few calibration windows)")
        return self

    def scales_or(self, fitted: dict[float, np.ndarray], isotropic: bool = False) -> dict[float, np.ndarray]:
        """``{p: (T,)}`` the stored factors (``isotropic``: the baseline's) where it has the level, else
        ``fitted``'s (a level added after the file was written is fitted)."""
        block = self.isotropic_scale if isotropic else self.scale
        return {p: block.get(float(p), v) for p, v in fitted.items()}


def has_calibration(path: Path) -> bool:
    """Whether a stored recalibration is at ``path``: False when nothing is there; a folder, a dangling
    link, a link loop or anything else that is not a readable file is a :class:`DataError` (never
    silently skipped: the forecasts would come out uncalibrated without a word)."""
    path = Path(path)
    if not os.path.lexists(path):
        return False
    try:
        if path.is_file():
            return True
    except OSError as err:  # a link loop on some Pythons
        raise DataError(f"{path}: not a readable calibration file: {err.strerror or err}") from None
    kind = "a folder" if path.is_dir() else "a link to nothing" if path.is_symlink() else "not a file"
    raise DataError(f"{path}: {kind}, not a calibration file; remove it, or run detgn calibrate")


def stored_calibration(
    path: Path, subjects: tuple[str, ...] | list[str], output_frames: int
) -> Calibration | None:
    """The stored recalibration at ``path`` (:meth:`Calibration.read`) if it may score ``subjects`` over
    ``output_frames`` horizons (:meth:`Calibration.may_score`), else ``None`` (the caller then cross-fits
    on the evaluated windows). A malformed file is a :class:`~detgn.data.motion.DataError`, never silently
    skipped. Used by ``detgn eval`` and ``detgn viz`` (the path from
    :func:`detgn.model.shipped.resolve_model`).
    """
    path = Path(path)
    if not has_calibration(path):
        return None
    stored = Calibration.read(path)
    return stored if stored.may_score(subjects, output_frames) else None


def isotropic_scores(mean: np.ndarray, target: np.ndarray, variance_mm2: np.ndarray):
    """As :func:`detgn.uncertainty.boundaries.gaussian_scores` for the isotropic baseline
    ``N(mean, sigma_t^2 I)``.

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


def student_nll(d2: np.ndarray, logdet: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``(T,)`` as :func:`gaussian_nll` under 3D Student-t's with these covariances and ``(T,)`` (or
    one) ``nu > 2`` degrees of freedom per frame (:func:`detgn.model.predictive.student_nll`)."""
    from scipy.special import gammaln

    nu = np.broadcast_to(np.asarray(nu, np.float64), (d2.shape[1],))[None, :, None]
    const = gammaln(nu / 2.0) - gammaln((nu + 3.0) / 2.0) + 1.5 * np.log((nu - 2.0) * math.pi)
    return (const + 0.5 * logdet + (nu + 3.0) / 2.0 * np.log1p(d2 / (nu - 2.0))).mean(axis=(0, 2))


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
    """``(T,)`` exact energy score of ``N(mean, sigma_t^2 I)`` in 3D, mm; ``variance_mm2`` ``(T,)``, or
    ``(W, T)``: one per window and horizon.

    ``E||X - y||`` is the mean of a non-central chi distribution with 3 degrees of freedom:
    ``sigma (sqrt(2 / pi) exp(-l^2 / 2) + (l + 1 / l) erf(l / sqrt 2))``, ``l = ||y - mean|| / sigma``;
    ``E||X - X'|| = 4 sigma / sqrt(pi)``.
    """
    var = np.asarray(variance_mm2)
    sigma = np.sqrt(var)[None, :, None] if var.ndim == 1 else np.sqrt(var)[:, :, None]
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
