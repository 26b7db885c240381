"""Uncertainty metrics of an evaluation run, for ``detgn eval --uncertainty`` and ``detgn calibrate``.

Collects, window by window, the model's predictive distribution (:class:`~detgn.uncertainty.boundaries.
Predictive`: the Gaussian whose ellipsoids :func:`~detgn.uncertainty.boundaries.joint_boundaries` draws,
and the trajectory samples) and the point forecast, then reports coverage, sharpness (mean and
geometric-mean volume, mean equivalent radius), NLL and energy score per horizon for the model and for
the isotropic baseline (one ``sigma_t`` per horizon), raw and recalibrated.

Whatever is fitted (the conformal factors, the baseline's ``sigma_t``) is never scored on the data it
was fitted on: either it comes stored with the model, fitted on other subjects (``calibration.json``
from ``detgn calibrate``), or it is cross-fitted over two folds of the evaluation windows (fold =
parity of the sub-sequence, i.e. Human3.6M's ``_1`` and ``_2`` recordings; window parity where
there is only one).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from detgn.forecast import SamplingForecaster
from detgn.uncertainty.boundaries import Predictive, gaussian_scores
from detgn.uncertainty.calibration import (
    LEVELS,
    Calibration,
    conformal_scale,
    coverage,
    energy_score,
    fit_isotropic_variance,
    gaussian_nll,
    isotropic_energy_score,
    isotropic_scores,
    lag1_correlation,
    lag1_moments,
    mean_radius_mm,
    mean_volume_mm3,
    student_nll,
)
from detgn.uncertainty.ellipsoid import student_level_factor


@dataclass(frozen=True)
class Scores:
    """The scores of one predictive distribution (the model's, or the isotropic baseline's) at the
    reported horizons; ``{p: [...]}`` holds one value per horizon and level ``p``.

    Attributes:
        coverage, coverage_recalibrated: fraction of (window, joint) units inside the level-``p``
            region, raw and recalibrated.
        sharpness: ``{name: {p: [...]}}``: ``volume_mm3``, ``volume_mm3_geomean`` and ``radius_mm``
            (mm^3, mm^3, mm), each raw and ``_recalibrated``.
        nll: nats per unit; energy_score_mm: mm.
    """

    coverage: dict[float, list[float]]
    coverage_recalibrated: dict[float, list[float]]
    sharpness: dict[str, dict[float, list[float]]]
    nll: list[float]
    energy_score_mm: list[float]

    def to_json(self) -> dict:
        """The block's JSON (levels as keys ``str(p)``)."""

        def by_level(block: dict[float, list[float]]) -> dict[str, list[float]]:
            return {str(p): v for p, v in block.items()}

        sharp = {name: by_level(block) for name, block in self.sharpness.items()}
        recalibrated = by_level(self.coverage_recalibrated)
        return {"coverage": by_level(self.coverage), "coverage_recalibrated": recalibrated, **sharp,
                "nll": self.nll, "energy_score_mm": self.energy_score_mm}  # fmt: skip

    def format(self, name: str, levels: Sequence[float]) -> list[str]:
        """The console rows of ``name`` (``model`` or ``isotropic``): coverage at every level, sharpness at
        0.95, NLL and energy score."""
        lines = []
        for p in levels:
            for key in ("coverage", "coverage_recalibrated"):
                row = " ".join(f"{v:7.3f}" for v in getattr(self, key)[p])
                lines.append(f"{name:<9} {key:<32} p={p:<5} {row}")
        for key, fmt in (("volume_mm3", "7.3g"), ("volume_mm3_recalibrated", "7.3g"),
                         ("volume_mm3_geomean_recalibrated", "7.3g"), ("radius_mm", "7.2f"),
                         ("radius_mm_recalibrated", "7.2f")):  # fmt: skip
            row = " ".join(f"{v:{fmt}}" for v in self.sharpness[key][0.95])
            lines.append(f"{name:<9} {key + ' p=0.95':<40} {row}")
        lines.append(f"{name:<9} {'nll (nats)':<40} " + " ".join(f"{v:7.2f}" for v in self.nll))
        lines.append(
            f"{name:<9} {'energy_score_mm':<40} " + " ".join(f"{v:7.2f}" for v in self.energy_score_mm)
        )
        return lines


@dataclass(frozen=True)
class UncertaintyReport:
    """The uncertainty metrics of an evaluation (:meth:`UncertaintyCollector.report`); :meth:`to_json` is
    their block of ``detgn eval --json``, :meth:`format` their console table.

    Attributes:
        levels: the reported levels; predictive: the distribution (``heads`` or ``mc-dropout``);
        windows: the scored windows; recalibration: how the recalibrated rows were recalibrated
            (``"stored with the model"`` or ``"cross-fitted over 2 folds"``).
        student_t_dof: Student-t heads: the degrees of freedom per reported horizon, else None.
        model, isotropic: the scores of the model and of the isotropic baseline.
        lag1_correlation: ``samples`` and ``truth``: correlation of the deviations from the predictive
            mean between consecutive horizons ``(t, t + 1)``, every horizon pair.
    """

    levels: list[float]
    predictive: str
    windows: int
    recalibration: str
    student_t_dof: list[float] | None
    model: Scores
    isotropic: Scores
    lag1_correlation: dict[str, list[float]]

    def to_json(self) -> dict:
        """The JSON keys of ``detgn eval --uncertainty`` (the model's scores at the top level)."""
        return {
            "levels": self.levels, "predictive": self.predictive, "uncertainty_windows": self.windows,
            "recalibration": self.recalibration,
            **({"student_t_dof": self.student_t_dof} if self.student_t_dof is not None else {}),
            **self.model.to_json(), "lag1_correlation": self.lag1_correlation,
            "isotropic": self.isotropic.to_json(),
        }  # fmt: skip

    def format(self, horizons_ms: Sequence[int]) -> str:
        """Coverage (raw and recalibrated), volume, NLL and energy score per horizon (``horizons_ms``, the
        report's), model vs isotropic."""
        head = (f"uncertainty ({self.windows} windows, predictive {self.predictive}, "
                f"recalibration {self.recalibration})")  # fmt: skip
        lines = [f"{head}; horizons (ms) " + " ".join(f"{h:>7}" for h in horizons_ms)]
        lines += self.model.format("model", self.levels) + self.isotropic.format("isotropic", self.levels)
        return "\n".join(lines)


def collect_uncertainty(
    forecaster: SamplingForecaster, tw, samples: int, batch_size: int = 256, energy: bool = True
) -> UncertaintyCollector:
    """Run the forecaster's predictive distribution on every window of ``tw`` (a
    :class:`detgn.data.windows.EvalWindows`) and collect its uncertainty quantities (predicted joints, mm),
    for :meth:`UncertaintyCollector.fit` or :meth:`UncertaintyCollector.report`. Shows a progress bar.

    Args:
        forecaster: its :meth:`~detgn.forecast.SamplingForecaster.predictive` is scored (e.g.
            :class:`detgn.model.ensemble.EnsembleForecaster`).
        samples: MC-dropout passes per member (0: dropout off, covariance-heads models only).
        batch_size: windows per forward pass.
        energy: also accumulate the energy score (needed by ``report``, not by ``fit``).
    """
    pred = list(tw.eval_joints.predicted)
    t = tw.output_frames
    context = forecaster.context_joints  # partner/robot joints the model also observes
    collector = UncertaintyCollector()
    bar = tqdm(total=sum(tw.counts().values()), unit="window", desc="uncertainty", leave=False)
    for action in tw.starts:
        win, folds = tw.windows(action), tw.folds(action)
        for b in range(0, len(win), batch_size):
            chunk = win[b : b + batch_size]  # (B, N + T, J_full [+ context], 3)
            obs, fut = tw.split(chunk, context)
            collector.add(forecaster.predictive(obs, t, samples), fut[:, :, pred], folds[b : b + batch_size],
                          energy)  # fmt: skip
            bar.update(len(chunk))
    bar.close()
    return collector


class UncertaintyCollector:
    """Accumulates the per-window quantities of the uncertainty report."""

    def __init__(self) -> None:
        self.d2: list[np.ndarray] = []
        self.logdet: list[np.ndarray] = []
        self.mean: list[np.ndarray] = []
        self.target: list[np.ndarray] = []
        self.fold: list[np.ndarray] = []
        self.energy_sum, self.count = 0.0, 0
        self.source = ""  # the predictive distribution's kind (Predictive.source)
        self.dof: np.ndarray | None = None  # Student-t heads: (T,) the degrees of freedom of its levels
        # lag-1 moments of deviations from the centre, (3, T - 1) once a batch with samples is added
        self.lag1_samples: np.ndarray | float = 0.0
        self.lag1_truth: np.ndarray | float = 0.0

    def add(self, pred: Predictive, target: np.ndarray, fold: np.ndarray, energy: bool = True) -> None:
        """pred of batch ``(B, T, J)``, target ``(B, T, J, 3)`` mm, fold ``(B,)`` 0/1.

        ``energy=False`` skips the energy score (``O(K^2)`` per unit over the ``K`` samples; :meth:`fit`
        does not need it, :meth:`report` then cannot be called)."""
        d2, logdet = gaussian_scores(pred, target)
        self.source, self.dof = pred.source, pred.dof
        self.d2.append(d2)
        self.logdet.append(logdet)
        self.mean.append(np.asarray(pred.mean, np.float64))
        self.target.append(np.asarray(target, np.float64))
        self.fold.append(np.asarray(fold))
        if len(pred.samples):
            self.lag1_samples = self.lag1_samples + lag1_moments(pred.samples - pred.center)
            self.lag1_truth = self.lag1_truth + lag1_moments(np.asarray(target) - pred.center)
        if energy:
            if len(pred.samples) < 2:
                raise ValueError("the energy score needs at least 2 trajectory samples (draws or MC samples)")
            self.energy_sum = self.energy_sum + energy_score(pred.samples, target) * len(target)
            self.count += len(target)

    def own_scale(self, levels: Sequence[float], output_frames: int) -> dict[float, np.ndarray] | None:
        """The distribution's own level-``p`` regions before recalibration as factors ``{p: (T,)}`` on
        ``chi2_3(p)`` (Student-t heads: not ``chi2_3(p)`` itself); None: Gaussian, factor 1."""
        if self.dof is None:
            return None
        return {p: np.broadcast_to(student_level_factor(p, self.dof), (output_frames,)) for p in levels}

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: np.concatenate(getattr(self, k)) for k in ("d2", "logdet", "mean", "target", "fold")}
        if len(np.unique(out["fold"])) < 2:  # one recording only: fold by window parity
            out["fold"] = np.arange(len(out["fold"])) % 2
        return out

    def fit(self) -> dict:
        """Conformal factors and isotropic variances fitted on everything collected (for storing)."""
        a = self.arrays()
        iso = fit_isotropic_variance(a["mean"], a["target"])
        iso_d2, _ = isotropic_scores(a["mean"], a["target"], iso)
        return {
            "levels": list(LEVELS),
            "scale": {str(p): v.tolist() for p, v in conformal_scale(a["d2"]).items()},
            "isotropic_variance_mm2": iso.tolist(),
            "isotropic_scale": {str(p): v.tolist() for p, v in conformal_scale(iso_d2).items()},
            "windows": len(a["d2"]),
        }

    def report(self, frames: list[int], stored: Calibration | None = None) -> UncertaintyReport:
        """The :class:`UncertaintyReport` at the horizon ``frames``: coverage raw and recalibrated, NLL,
        energy score and sharpness (``volume_mm3``: mean over units, ``volume_mm3_geomean``, ``radius_mm``:
        mean equivalent radius ``(3 V / 4 pi)^(1/3)``; each raw and ``_recalibrated``) of the model and
        of the isotropic baseline, and the lag-1 correlations."""
        a = self.arrays()
        d2, logdet, mean, target, fold = a["d2"], a["logdet"], a["mean"], a["target"], a["fold"]

        def at(v):
            return [float(x) for x in np.asarray(v)[frames]]

        def by_level(d):
            return {p: at(v) for p, v in d.items()}

        own = self.own_scale(LEVELS, d2.shape[1])
        nll = gaussian_nll(d2, logdet) if self.dof is None else student_nll(d2, logdet, self.dof)

        # the isotropic baseline's sigma_t and both recalibrations, each fitted on data it is not scored on
        iso_d2, iso_logdet = np.empty_like(d2), np.empty_like(logdet)
        scales = fold_scales(d2, fold, stored)
        recal = {p: fold_coverage(d2, fold, scales, p) for p in LEVELS}
        iso_recal = {p: np.zeros(d2.shape[1]) for p in LEVELS}
        iso_energy = np.zeros(d2.shape[1])
        # sharpness after recalibration: the volumes the recalibrated coverages come with
        sharp = {k: {p: np.zeros(d2.shape[1]) for p in LEVELS} for k in ("vol", "geo", "rad")}
        iso_sharp = {k: {p: np.zeros(d2.shape[1]) for p in LEVELS} for k in ("vol", "geo", "rad")}
        for f in (0, 1):
            test, fit = fold == f, fold != f
            scale = scales[f]
            stored_var = None if stored is None else stored.isotropic_variance_mm2
            if stored is not None and stored_var is not None:
                var = stored_var
                iso_fit_d2, _ = isotropic_scores(mean[fit], target[fit], var)
                iso_scale = stored.scales_or(conformal_scale(iso_fit_d2), isotropic=True)
            else:
                var = fit_isotropic_variance(mean[fit], target[fit])
                iso_fit_d2, _ = isotropic_scores(mean[fit], target[fit], var)
                iso_scale = conformal_scale(iso_fit_d2)
            iso_d2[test], iso_logdet[test] = isotropic_scores(mean[test], target[test], var)
            share = test.sum() / len(fold)
            for out, ld, sc in ((sharp, logdet[test], scale), (iso_sharp, iso_logdet[test], iso_scale)):
                parts = _sharpness(ld, sc)
                for key in out:
                    for p in LEVELS:
                        out[key][p] += parts[key][p] * share
            for p in LEVELS:
                iso_recal[p] += coverage(iso_d2[test], (p,), iso_scale)[p] * share
            iso_energy += isotropic_energy_score(mean[test], target[test], var) * share
        return UncertaintyReport(
            levels=list(LEVELS),
            predictive=self.source,
            windows=len(d2),
            recalibration="stored with the model" if stored is not None else "cross-fitted over 2 folds",
            student_t_dof=at(self.dof) if self.dof is not None else None,
            model=Scores(
                by_level(coverage(d2, scale=own)),
                by_level(recal),
                _sharpness_block(_sharpness(logdet, own), sharp, by_level),
                at(nll),
                at(self.energy_sum / self.count),
            ),
            isotropic=Scores(
                by_level(coverage(iso_d2)),
                by_level(iso_recal),
                _sharpness_block(_sharpness(iso_logdet), iso_sharp, by_level),
                at(gaussian_nll(iso_d2, iso_logdet)),
                at(iso_energy),
            ),
            # smoothness of the trajectory samples against the truth's: correlation of the deviations
            # from the predictive mean between consecutive horizons (t, t + 1), t = 0..T-2
            lag1_correlation={
                "samples": [float(v) for v in lag1_correlation(np.asarray(self.lag1_samples))],
                "truth": [float(v) for v in lag1_correlation(np.asarray(self.lag1_truth))],
            },
        )


def fold_scales(
    d2: np.ndarray, fold: np.ndarray, stored: Calibration | None = None, levels: Sequence[float] = LEVELS
) -> tuple[dict[float, np.ndarray], dict[float, np.ndarray]]:
    """The conformal factors ``{p: (T,)}`` that the windows of fold 0 and those of fold 1 are scored with:
    the ``stored`` ones (``calibration.json``), else those fitted on the other fold (never on the scored
    windows).

    Args:
        d2: ``(W, T, J)`` squared Mahalanobis distances.
        fold: ``(W,)`` the fold, 0 or 1, of each window (:meth:`UncertaintyCollector.arrays`).
    """
    folds = conformal_scale(d2[fold != 0], levels), conformal_scale(d2[fold != 1], levels)
    if stored is None:
        return folds
    # a level the stored file lacks (one written before the level existed) is cross-fitted
    return stored.scales_or(folds[0]), stored.scales_or(folds[1])


def fold_coverage(d2: np.ndarray, fold: np.ndarray, scales: tuple[dict, dict], p: float) -> np.ndarray:
    """``(T,)`` fraction of (window, joint) units inside the recalibrated level-``p`` ellipsoid, the windows
    of each fold scored with its factors of :func:`fold_scales` (the report's recalibrated coverage)."""
    out = np.zeros(d2.shape[1])
    for f in (0, 1):
        test = fold == f
        out += coverage(d2[test], (p,), scales[f])[p] * (test.sum() / len(fold))
    return out


def fit_calibration(forecaster: SamplingForecaster, tw, samples: int | None = None) -> dict:
    """The recalibration ``detgn calibrate`` stores (``calibration.json``, read back by
    :func:`~detgn.uncertainty.calibration.read_calibration`): :meth:`UncertaintyCollector.fit` on every
    window of ``tw`` (a :class:`detgn.data.windows.EvalWindows`, no folds), and what it was fitted on and
    with: ``fitted_on`` (dataset, subjects, protocol, actions), ``samples_per_member``, ``predictive``
    (``heads`` or ``mc-dropout``) and ``output_frames``. Fit it on validation subjects, never on the ones
    it will score (:func:`~detgn.uncertainty.calibration.stored_calibration` then refuses it).

    Args:
        samples: MC-dropout passes per member (None: the forecaster's default, ``mc_samples``).
    """
    samples = forecaster.mc_samples(samples)
    fitted = collect_uncertainty(forecaster, tw, samples, energy=False).fit()
    fitted.update(
        fitted_on={
            "dataset": tw.dataset,
            "subjects": list(tw.subjects),
            "protocol": tw.protocol,
            **({"blocks": tw.blocks, "block_layout": tw.block_layout} if tw.blocks != "all" else {}),
            "actions": list(tw.starts),
        },
        samples_per_member=samples,
        predictive="heads" if forecaster.heads else "mc-dropout",
        output_frames=tw.output_frames,
    )
    return fitted


def _sharpness(logdet: np.ndarray, scale: dict | None = None) -> dict[str, dict[float, np.ndarray]]:
    """Mean volume, geometric-mean volume and mean equivalent radius per level and horizon."""
    vol = mean_volume_mm3(logdet, scale=scale)
    geo = mean_volume_mm3(logdet, scale=scale, geometric=True)
    return {"vol": vol, "geo": geo, "rad": mean_radius_mm(logdet, scale=scale)}


def _sharpness_block(raw: dict, recalibrated: dict, by_level) -> dict:
    names = {"vol": "volume_mm3", "geo": "volume_mm3_geomean", "rad": "radius_mm"}
    out = {}
    for key, name in names.items():
        out[name] = by_level(raw[key])
        out[f"{name}_recalibrated"] = by_level(recalibrated[key])
    return out


def boundary_calibration(
    collector: UncertaintyCollector,
    drawn_fold: int,
    p: float,
    calibration: Calibration | None,
    recalibration: str,
    frames: list[int],
    recalibrate: bool = True,
) -> tuple[Calibration | None, str | None, float]:
    """How one drawn window's level-``p`` boundaries are recalibrated, by the rule of the report's
    recalibrated coverage (:func:`fold_scales`), and how often that kind of boundary holds the truth.

    Recalibrated where ``recalibrate`` and the factors of level ``p`` exist and are finite: the stored
    ``calibration``'s, else those fitted on the scored windows outside ``drawn_fold``. Else raw.

    Args:
        collector: the scored windows' uncertainty (:func:`collect_uncertainty`).
        drawn_fold: the drawn window's fold (as :meth:`UncertaintyCollector.arrays` folds the scored windows).
        recalibration: the report's ``recalibration`` (how ``calibration``, or the cross-fit, recalibrates).
        frames: the report's horizon frames, over which the coverage is averaged.
    Returns:
        the drawn window's factors of level ``p`` as a Calibration (None: raw), the recalibration it names
        (None: raw), and the coverage of that kind of boundary over the scored windows and ``frames``.
    """
    scores = collector.arrays()
    d2, fold = scores["d2"], scores["fold"]  # (W, T, J), (W,)
    scales = None
    if recalibrate and (calibration is None or float(p) in calibration.scale):
        scales = fold_scales(d2, fold, calibration, (p,))
        if not all(np.isfinite(s[p]).all() for s in scales):  # too few windows for level p
            scales = None
    if scales is None:
        own = raw_coverage(collector, (p,), d2.shape[1])[p]
        return None, None, float(np.mean(own[frames]))
    covered = fold_coverage(d2, fold, scales, p)
    drawn = Calibration(scale={float(p): np.asarray(scales[drawn_fold][p], np.float64)})
    return drawn, recalibration, float(np.mean(covered[frames]))


def raw_coverage(collector: UncertaintyCollector, levels: Sequence[float], output_frames: int) -> dict:
    """``{p: (T,)}`` the scored windows' raw coverage at each of ``levels``: the fraction of true joint
    positions inside the model's own level-``p`` ellipsoids per future frame (the reliability curves)."""
    d2 = collector.arrays()["d2"]  # (W, T, J)
    return coverage(d2, levels, collector.own_scale(levels, output_frames))
