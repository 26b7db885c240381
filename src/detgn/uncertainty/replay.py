"""``detgn eval --online``: every test recording replayed frame by frame through the online calibration.

Each subject (or split part) is one stream: its recordings in file order, the state carried across them
as across a gap (:meth:`~detgn.uncertainty.online.OnlineCalibration.forget_pending`). At every frame the
truth of the earlier forecasts' horizons is fed back (:meth:`~detgn.uncertainty.online.OnlineCalibration.
observe`), then the forecast from the window ending there is issued with the current factors, exactly as
:meth:`detgn.realtime.predictor.Predictor.step` does; the forecasts themselves are computed in batches
(the same sampling graph), because the update does not change them.

The isotropic ball ``N(mean, sigma_t^2 I)`` gets the same update. Both start from the model's stored
calibration when it may score these subjects (:func:`~detgn.uncertainty.calibration.stored_calibration`);
else from what needs no truth at all: the model's own levels, and for the ball ``sigma_t^2`` = the
model's mean predictive variance per axis over the stream's first recording, at factor 1.

Reported per level and horizon: long-run coverage; per-recording coverage (minimum, 10th percentile,
share within ``p +- 0.05``); the mean equivalent radius of the sets as issued; and, under the adapted
scale of level 0.95 (the online factor over the own level's), NLL and energy score. Units: mm, nats.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaln
from tqdm import tqdm

from detgn.data.windows import gather_windows
from detgn.forecast import SamplingForecaster
from detgn.metrics import horizons
from detgn.uncertainty.boundaries import Predictive, joint_boundaries
from detgn.uncertainty.calibration import LEVELS, Calibration, energy_score, isotropic_energy_score
from detgn.uncertainty.ellipsoid import Ellipsoids, chi2_threshold
from detgn.uncertainty.online import OnlineCalibration, initial_factors, own_factors

SCALE_LEVEL = 0.95
"""The level whose online factor scales the distribution for the NLL and the energy score."""


@dataclass
class _Tally:
    """Sums of one set kind (model or ball) over the scored (forecast, horizon) pairs."""

    levels: tuple[float, ...]
    horizons: int
    covered: np.ndarray = field(init=False)
    units: np.ndarray = field(init=False)
    radius: np.ndarray = field(init=False)
    nll: np.ndarray = field(init=False)
    energy: np.ndarray = field(init=False)
    windows: np.ndarray = field(init=False)
    recordings: list = field(default_factory=list)  # (L, T) coverage per recording

    def __post_init__(self) -> None:
        shape = (len(self.levels), self.horizons)
        self.covered, self.units, self.radius = np.zeros(shape), np.zeros(self.horizons), np.zeros(shape)
        self.nll, self.energy, self.windows = (np.zeros(self.horizons) for _ in range(3))

    def block(self, frames: list[int]) -> dict:
        def at(v) -> list[float]:
            return [float(x) for x in np.asarray(v)[frames]]

        per_rec = np.array(self.recordings)  # (R, L, T)
        p = np.asarray(self.levels)[None, :, None]
        with np.errstate(invalid="ignore"):
            within = (np.abs(per_rec - p) <= 0.05).mean(axis=0)

        def by_level(v) -> dict[str, list[float]]:
            return {str(p): at(row) for p, row in zip(self.levels, v, strict=True)}

        return {
            "coverage": by_level(self.covered / self.units),
            "radius_mm": by_level(self.radius / self.units),
            "recording_coverage_p10": by_level(np.nanpercentile(per_rec, 10, axis=0)),
            "recording_coverage_min": by_level(np.nanmin(per_rec, axis=0)),
            "recording_within_0.05": by_level(within),
            "nll": at(self.nll / self.units),
            **({"energy_score_mm": at(self.energy / self.windows)} if self.windows.all() else {}),
        }


@dataclass(frozen=True, eq=False)
class Recording:
    """One recording's forecasts, ready to replay (:func:`prepare`).

    Attributes:
        stream: the subject or part it belongs to; truth: ``(F, J, 3)`` mm, the predicted joints;
        starts: ``(W,)`` window starts (window ``w`` is issued at frame ``starts[w] + N - 1``);
        sets: the unscaled floored ellipsoids, batch ``(W, T, J)``; mean: ``(W, T, J, 3)`` point forecast;
        samples: ``(K, W, T, J, 3)`` trajectories, or None (no energy score); dof: ``(T,)`` or None.
    """

    stream: str
    truth: np.ndarray
    starts: np.ndarray
    sets: Ellipsoids
    mean: np.ndarray
    samples: np.ndarray | None
    dof: np.ndarray | None

    @property
    def logdet(self) -> np.ndarray:
        return np.log(self.sets.eigenvalues).sum(axis=-1)  # (W, T, J)


def prepare(forecaster: SamplingForecaster, tw, samples: int = 0, batch_size: int = 256,
            keep_samples: bool = True) -> Iterator[Recording]:  # fmt: skip
    """Every recording of the every-window layout ``tw`` (an :class:`~detgn.data.windows.EvalWindows` of
    protocol ``all``: each recording's windows at stride 1), stream by stream, recordings in file order,
    with the forecaster's predictive distribution of every window. Shows a progress bar."""
    bar = tqdm(total=sum(tw.counts().values()), unit="window", desc="online replay", leave=False)
    for stream, recordings in _streams(tw).items():
        for motion, starts in recordings:
            pred = _forecasts(forecaster, tw, motion, starts, samples, batch_size)
            t = tw.output_frames
            dof = None if pred.dof is None else np.broadcast_to(np.asarray(pred.dof, np.float64), (t,))
            yield Recording(
                stream, motion.positions[:, list(tw.eval_joints.predicted)].astype(np.float64), starts,
                joint_boundaries(pred, 0.5), pred.mean, pred.samples if keep_samples else None, dof,
            )  # fmt: skip
            bar.update(len(starts))
    bar.close()


def online_report(
    forecaster: SamplingForecaster,
    tw,
    step: float,
    stored: Calibration | None = None,
    samples: int = 0,
    batch_size: int = 256,
    frozen: bool = False,
    margin: float = 0.0,
) -> dict:
    """The ``online`` JSON block of ``detgn eval --online``: :func:`replay` of :func:`prepare`.

    Args:
        forecaster: the model (its :meth:`~detgn.forecast.SamplingForecaster.predictive`).
        tw: every window of the recordings (protocol ``all``, stride 1).
        step: the update's step (:attr:`detgn.config.PredictorConfig.online_step`).
        stored: the model's stored calibration, usable on these subjects, or None (see the module doc).
        samples: MC-dropout passes per member.
        frozen: score the starting factors without moving them (the update's baseline).
        margin: the update's margin on the miss rate (:func:`~detgn.uncertainty.online.online_margin`).
    """
    recordings = prepare(forecaster, tw, samples, batch_size)
    return replay(recordings, tw.input_frames, tw.output_frames, tw.fps, step, stored, frozen, margin)


def replay(
    recordings: Iterable[Recording],
    input_frames: int,
    output_frames: int,
    fps: float,
    step: float,
    stored: Calibration | None = None,
    frozen: bool = False,
    margin: float = 0.0,
) -> dict:
    """Stream ``recordings`` (stream by stream, in order) through the online calibration of the model and
    of the isotropic ball; the ``online`` JSON block (see the module doc). Arguments as
    :func:`online_report`."""
    t, n_in = output_frames, input_frames
    horizons_s = np.arange(1, t + 1) / fps
    frames = [k for _, k in horizons(t, fps)]
    levels = LEVELS
    model, ball = _Tally(levels, t), _Tally(levels, t)
    streams, count, current = set(), 0, None
    cal = ball_cal = ball_var = None
    for rec in recordings:
        if rec.stream != current:  # a new stream: both start again
            own = own_factors(levels, t, rec.dof)  # (L, T) the distribution's own levels
            current = rec.stream
            streams.add(current)
            start = initial_factors(levels, t, stored, rec.dof)
            cal = OnlineCalibration(levels, start, horizons_s, step, frozen, margin=margin)
            ball_cal, ball_var = None, None
            if stored is not None and stored.isotropic_variance_mm2 is not None:
                ball_var = stored.isotropic_variance_mm2
                iso_start = initial_factors(levels, t, Calibration(scale=stored.isotropic_scale), None)
                ball_cal = OnlineCalibration(levels, iso_start, horizons_s, step, frozen, margin=margin)
        assert cal is not None  # made at the first recording (a new stream)
        ell, logdet = rec.sets, rec.logdet
        # no stored state: the ball starts at the model's own mean variance
        if ball_cal is None or ball_var is None:
            ball_var = np.trace(ell.covariance, axis1=-2, axis2=-1).mean(axis=(0, 2)) / 3.0
            ball_cal = OnlineCalibration(
                levels, np.ones((len(levels), t)), horizons_s, step, frozen, margin=margin
            )
        rec_m = _replay(cal, ell, rec.truth, rec.starts, n_in, fps)
        rec_b = _replay(ball_cal, _ball(rec.mean, ball_var), rec.truth, rec.starts, n_in, fps)
        future = np.stack([rec.truth[s + n_in : s + n_in + t] for s in rec.starts])  # (W, T, J, 3)
        _tally(model, rec_m, logdet, own[levels.index(SCALE_LEVEL)], rec.dof, rec.samples, rec.mean, future)
        ball_logdet = np.broadcast_to(3.0 * np.log(ball_var)[None, :, None], logdet.shape)
        _tally(ball, rec_b, ball_logdet, np.ones(t), None, None, rec.mean, future, ball_var)
        cal.forget_pending()
        ball_cal.forget_pending()
        count += 1
    return {
        "levels": [float(p) for p in levels],
        "step": step,
        "margin": margin,
        "frozen": frozen,
        "start": "stored calibration" if stored is not None else "own levels (no stored calibration usable)",
        "streams": len(streams),
        "recordings": count,
        "scale_level": SCALE_LEVEL,
        **model.block(frames),
        "isotropic": ball.block(frames),
    }


def _streams(tw) -> dict[str, list]:
    """``{subject or part: [(motion, (W,) starts), ...]}``, recordings in file order."""
    out: dict[str, list] = defaultdict(list)
    for pairs in tw.starts.values():
        for motion, starts in pairs:
            key = str(motion.meta.get("subject", motion.meta.get("part", "/".join(tw.subjects))))
            out[key].append((motion, starts))
    for key in out:
        out[key].sort(key=lambda pair: str(pair[0].meta.get("source", "")))
    return dict(out)


def _forecasts(forecaster, tw, motion, starts, samples: int, batch_size: int) -> Predictive:
    """The predictive distribution of every window of one recording, batch ``(W, T, J)``."""
    length = tw.input_frames + tw.output_frames
    parts = []
    for b in range(0, len(starts), batch_size):
        chunk = gather_windows(motion.positions, starts[b : b + batch_size], length)
        observed, _ = tw.split(chunk, forecaster.context_joints)
        parts.append(forecaster.predictive(observed, tw.output_frames, samples))
    first = parts[0]

    def joined(name: str, axis: int) -> np.ndarray:
        return np.concatenate([getattr(p, name) for p in parts], axis=axis)

    return Predictive(
        joined("mean", 0), joined("center", 0), joined("covariance", 0), joined("samples", 1), first.source,
        first.dof,
    )  # fmt: skip


@dataclass(frozen=True, eq=False)
class _Sets:
    """Per-window ellipsoids the calibration scores: centres, axes (columns) and eigenvalues."""

    center: np.ndarray
    rotation: np.ndarray
    eigenvalues: np.ndarray


def _ball(mean: np.ndarray, var: np.ndarray) -> _Sets:
    w, t, j, _ = mean.shape
    eig = np.broadcast_to(np.asarray(var)[None, :, None, None], (w, t, j, 3))
    return _Sets(mean, np.broadcast_to(np.eye(3), (w, t, j, 3, 3)), eig)


def _replay(cal: OnlineCalibration, sets, truth: np.ndarray, starts: np.ndarray, n_in: int, fps: float):
    """Stream one recording through ``cal``: observe every frame, issue each window's sets at its last
    observed frame. Returns ``(window, horizon, d2 (J,), log factors (L,))`` arrays of every scored pair."""
    issue_at = {int(s) + n_in - 1: w for w, s in enumerate(starts)}
    window_of: dict[int, int] = {}
    got = []
    for f in range(len(truth)):
        scored = cal.observe(f / fps, truth[f])
        if scored is not None:
            got.append(scored)
        w = issue_at.get(f)
        if w is not None:
            fid = cal.issue(f / fps, sets.center[w], sets.rotation[w], sets.eigenvalues[w])
            window_of[fid] = w
    win = np.concatenate([[window_of[i] for i in s.forecast] for s in got]).astype(np.int64)
    return (win, np.concatenate([s.horizon for s in got]), np.concatenate([s.d2 for s in got]),
            np.concatenate([s.log_factor for s in got]))  # fmt: skip


def _tally(out: _Tally, rec, logdet, own, dof, samples, mean, future, ball_var=None) -> None:
    """Add one recording's scored pairs to ``out``: coverage, radius, NLL and energy score.

    Args:
        rec: :func:`_replay`'s scored pairs; logdet: ``(W, T, J)`` of the unscaled sets (mm^2 units);
        own: ``(T,)`` the own factors of :data:`SCALE_LEVEL`; dof: ``(T,)`` Student-t, or None;
        samples: ``(K, W, T, J, 3)`` the model's trajectories (None: no energy score); mean: ``(W, T, J,
        3)`` point forecast; future: ``(W, T, J, 3)`` truth, mm; ball_var: the ball's ``(T,)`` variances
        (None: the model).
    """
    win, k, d2, log_c = rec
    levels = out.levels
    chi2 = np.array([chi2_threshold(p, 3) for p in levels])
    c = np.exp(log_c)  # (K, L)
    inside = (d2[:, None, :] <= c[:, :, None] * chi2[None, :, None]).sum(axis=2)  # (K, L)
    jn = d2.shape[1]
    cov = np.zeros((len(levels), out.horizons))
    units = np.zeros(out.horizons)
    np.add.at(cov.T, k, inside)
    np.add.at(units, k, jn)
    out.covered += cov
    out.units += units
    out.recordings.append(cov / units)
    ld = logdet[win, k]  # (K, J)
    rad = np.sqrt(c[:, :, None] * chi2[None, :, None]) * np.exp(ld / 6.0)[:, None, :]  # (K, L, J)
    np.add.at(out.radius.T, k, rad.sum(axis=2))
    # the adapted scale: the online factor of SCALE_LEVEL over the own level's
    s = c[:, out.levels.index(SCALE_LEVEL)] / own[k]  # (K,)
    d2s, lds = d2 / s[:, None], ld + 3.0 * np.log(s)[:, None]
    if dof is None:
        nll = 0.5 * (d2s + lds + 3.0 * math.log(2.0 * math.pi))
    else:
        nu = dof[k][:, None]
        const = gammaln(nu / 2.0) - gammaln((nu + 3.0) / 2.0) + 1.5 * np.log((nu - 2.0) * math.pi)
        nll = const + 0.5 * lds + (nu + 3.0) / 2.0 * np.log1p(d2s / (nu - 2.0))
    np.add.at(out.nll, k, nll.sum(axis=1))
    # energy score per horizon over the windows, with each (window, horizon) scaled as it was issued
    w_n = len(future)
    scale = np.ones((w_n, out.horizons))
    scale[win, k] = s
    if ball_var is None and samples is not None:
        x = samples
        centre = x.mean(axis=0, keepdims=True)
        x = centre + (x - centre) * np.sqrt(scale)[None, :, :, None, None]
        out.energy += energy_score(x, future) * w_n
        out.windows += w_n
    elif ball_var is not None:
        out.energy += isotropic_energy_score(mean, future, ball_var[None, :] * scale) * w_n
        out.windows += w_n


def format_online(online: dict, horizons_ms: list[int]) -> str:
    """The console table of :func:`online_report`'s block: coverage at every level, per-recording 10th
    percentile and radius at 0.95 and 0.99, NLL and energy score, model then ball."""
    hz = " ".join(f"{h:>7}" for h in horizons_ms)
    lines = [
        f"online calibration ({online['streams']} stream(s), {online['recordings']} recordings, step "
        f"{online['step']:g}, start: {online['start']}); horizons (ms) {hz}"
    ]
    for name, block in (("model", online), ("isotropic", online["isotropic"])):
        for key in ("coverage", "recording_coverage_p10", "radius_mm"):
            for p in online["levels"]:
                if key == "coverage" or p in (0.95, 0.99):
                    row = " ".join(f"{v:7.3g}" for v in block[key][str(p)])
                    lines.append(f"{name:<9} {key:<24} p={p:<5} {row}")
        for key in ("nll", "energy_score_mm"):
            if key in block:
                lines.append(f"{name:<9} {key:<32} " + " ".join(f"{v:7.2f}" for v in block[key]))
    return "\n".join(lines)
