"""The evaluation contract: per-horizon MPJPE tables and JSON of the test windows
(:func:`detgn.data.datasets.test_windows`).

Every number this module produces states its protocol: dataset, subjects (or CMU split), protocol
name, observed frames ``N``, forecast frames ``T``, fps, horizons, joint set. ``average`` is the
unweighted mean over the evaluated actions, as the literature's tables average their action columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from detgn.data.blocks import DEFAULT_BLOCK_LAYOUT
from detgn.data.windows import EvalWindows, thin_windows
from detgn.forecast import BASELINES, Forecaster, SamplingForecaster
from detgn.metrics import ade_fde_sums, apd, best_of_n_sums, horizons, mpjpe_at_frame
from detgn.skeleton import EvalJoints

if TYPE_CHECKING:
    from detgn.uncertainty.calibration import Calibration
    from detgn.uncertainty.report import UncertaintyCollector, UncertaintyReport


def _table_sums(pred: np.ndarray, future: np.ndarray, ej: EvalJoints) -> dict[str, np.ndarray]:
    """Summed (over windows) per-frame MPJPE of the predicted joints and of the full skeleton."""
    pred_idx = list(ej.predicted)
    return {
        str(len(pred_idx)): mpjpe_at_frame(pred, future[:, :, pred_idx]) * len(pred),
        str(ej.skeleton.num_joints): mpjpe_at_frame(ej.full_from_predicted(pred, future), future) * len(pred),
    }


@dataclass
class _ActionSums:
    """Sums over one action's windows, divided by ``windows`` when the action is done.

    ``tables``: per scored forecast (the model, or the ensemble mean then each member) the summed
    per-frame MPJPE ``{joints: (T,)}``, mm; ``apd`` / ``apd_members``: summed APD of all trajectory
    samples and of each member's own, mm; ``traj`` / ``best``: summed (ADE, FDE) of the point forecast
    and of the best of ``best_n`` samples, mm; ``source``: the predictive distribution's name.
    """

    windows: int
    tables: list[dict[str, np.ndarray] | None]
    apd_members: np.ndarray
    apd: float = 0.0
    traj: np.ndarray = field(default_factory=lambda: np.zeros(2))
    best: np.ndarray = field(default_factory=lambda: np.zeros(2))
    best_n: int = 0
    source: str = ""

    def add_points(self, preds: list[np.ndarray], future: np.ndarray, ej: EvalJoints) -> None:
        """Point forecasts ``preds`` (each ``(B, T, J_pred, 3)``) against ``future (B, T, J_full, 3)``, mm."""
        for i, pred in enumerate(preds):
            part = _table_sums(pred, future, ej)
            total = self.tables[i]
            self.tables[i] = part if total is None else {k: total[k] + v for k, v in part.items()}
        self.traj += ade_fde_sums(preds[0], future[:, :, list(ej.predicted)])

    def add_samples(self, s: np.ndarray, truth: np.ndarray) -> None:
        """APD and best-of-N of trajectory samples ``s (K, B, T, J_pred, 3)`` (component major) against
        ``truth (B, T, J_pred, 3)``, mm."""
        if len(s) >= 2:
            self.apd += float(apd(s).sum())
            self.best += best_of_n_sums(s, truth)
            self.best_n = len(s)

    def add_member_samples(self, s: np.ndarray) -> None:
        """Each member's APD over its own share of the samples ``s (K, B, T, J_pred, 3)``, mm."""
        n_members = len(self.apd_members)
        per_member = len(s) // max(n_members, 1)
        for m in range(n_members):
            if per_member >= 2:
                self.apd_members[m] += float(apd(s[m * per_member : (m + 1) * per_member]).sum())


def _point_forecasts(
    forecaster: Forecaster, sampling: SamplingForecaster | None, observed: np.ndarray, output_frames: int
) -> list[np.ndarray]:
    """The point forecasts to score, each ``(B, T, J_pred, 3)`` mm: the ensemble mean then each member
    for a sampling forecaster, else the forecaster's own."""
    if sampling is not None:
        members = np.asarray(sampling.forecast_members(observed, output_frames))
        return [members.mean(axis=0), *members]
    return [np.asarray(forecaster.forecast(observed, output_frames))]


def _uncertainty_collector(stochastic: bool) -> UncertaintyCollector:
    """A collector for the uncertainty metrics; refuses a forecaster without a predictive distribution."""
    if not stochastic:
        raise ValueError(
            "uncertainty metrics need a model with a predictive distribution: covariance heads, "
            "or MC-dropout samples (--samples >= 1; paper-mode models need M x S >= 2)"
        )
    # the report loads scipy.stats; a plain MPJPE evaluation does without it
    from detgn.uncertainty.report import UncertaintyCollector

    return UncertaintyCollector()


def _score_action(
    forecaster: Forecaster,
    tw: EvalWindows,
    action: str,
    batch_size: int,
    samples: int,
    stochastic: bool,
    collector: UncertaintyCollector | None,
    bar: tqdm,
) -> _ActionSums:
    """Forecast and score the windows of one action in batches of ``batch_size``."""
    ej = tw.eval_joints
    pred_idx = list(ej.predicted)
    sampling = forecaster if isinstance(forecaster, SamplingForecaster) else None
    context = 0 if sampling is None else sampling.context_joints
    n_members = 0 if sampling is None else sampling.members
    win = tw.windows(action)  # (W, N + T, J_full, 3)
    folds = tw.folds(action)
    acc = _ActionSums(len(win), [None] * (1 + n_members), np.zeros(n_members))
    for b in range(0, len(win), batch_size):
        chunk = win[b : b + batch_size]
        observed, future = tw.split(chunk, context)  # (B, N, J_pred [+ context], 3), (B, T, J_full, 3)
        preds = _point_forecasts(forecaster, sampling, observed, tw.output_frames)
        for pred in preds:
            if pred.shape != (len(chunk), tw.output_frames, len(pred_idx), 3):
                raise ValueError(f"{forecaster.name} returned shape {pred.shape}")
        acc.add_points(preds, future, ej)
        if stochastic:
            assert sampling is not None
            dist = sampling.predictive(observed, tw.output_frames, samples)
            acc.source = dist.source
            acc.add_samples(dist.samples, future[:, :, pred_idx])  # (K, B, T, J, 3), component major
            if collector is not None:
                collector.add(dist, future[:, :, pred_idx], folds[b : b + batch_size])
            acc.add_member_samples(dist.samples)
        bar.update(len(chunk))
    return acc


def _ensemble_vs_best_member_pct(tables: list[dict]) -> dict:
    """Per joint set and horizon, how much the ensemble's average MPJPE (``tables[0]``) is above (> 0)
    or below (< 0) that of its best member (``tables[1:]``), in percent: the paper's Table II claim
    that the ensemble beats each of its members."""
    return {
        joints: [100.0 * (e / min(col) - 1.0) for e, *col in
                 zip(rows["average"], *(t[joints]["average"] for t in tables[1:]), strict=True)]
        for joints, rows in tables[0].items()
    }  # fmt: skip


@dataclass
class _ActionRows:
    """The result's per-action rows, filled action by action from :class:`_ActionSums`.

    ``tables``: per scored forecast (the model, or the ensemble mean then each member)
    ``{joints: {action: [MPJPE per horizon]}}``; ``apd`` / ``apd_members``: ``{action: APD}`` of all
    samples and of each member's own; ``traj`` / ``traj_best``: ``{action: (ADE, FDE)}`` of the point
    forecast and of the best sample; ``last``: the last action's sums. All in mm.
    """

    tables: list[dict]
    apd: dict
    apd_members: list[dict]
    traj: dict
    traj_best: dict
    last: _ActionSums | None = None

    @classmethod
    def empty(cls, n_members: int) -> _ActionRows:
        return cls([{} for _ in range(1 + n_members)], {}, [{} for _ in range(n_members)], {}, {})

    def add(self, action: str, acc: _ActionSums, frames: list[int], stochastic: bool) -> None:
        """The means over the action's windows, MPJPE at the horizon ``frames`` only."""
        for table, total in zip(self.tables, acc.tables, strict=True):
            for key, value in (total or {}).items():  # None: no window was scored
                table.setdefault(key, {})[action] = [float(v) for v in (value / acc.windows)[frames]]
        self.traj[action] = acc.traj / acc.windows
        if acc.best_n:
            self.traj_best[action] = acc.best / acc.windows
        if stochastic:
            self.apd[action] = acc.apd / acc.windows
            for m, member in enumerate(self.apd_members):
                member[action] = float(acc.apd_members[m] / acc.windows)
        self.last = acc

    def add_averages(self) -> None:
        """``"average"``: the unweighted mean over the actions, of every table and APD row."""
        for table in self.tables:
            for rows in table.values():
                rows["average"] = [float(v) for v in np.mean(list(rows.values()), axis=0)]
        for rows in [self.apd, *self.apd_members]:
            if rows:
                rows["average"] = float(np.mean(list(rows.values())))


@dataclass
class EvalResult:
    """What :func:`evaluate` measured, and how; :meth:`to_json` is the JSON of ``detgn eval --json`` and
    :meth:`format` its console tables. All errors in mm.

    Attributes:
        dataset, model, protocol, blocks, subjects, input_frames, output_frames, fps, horizons_ms, metric:
            what was evaluated and how (``blocks``: ``"all"`` unless the windows were cut to time blocks, laid
            out as ``block_layout``).
        mpjpe_mm: ``{joints: {action: [MPJPE per horizon], "average": [...]}}``, the (mean) forecast's.
        windows: ``{action: windows}``; missing: actions without windows; missing_files: requested files
            absent; input_groups: node-group datasets: the groups fed to the model (else empty).
        members: a sampling forecaster's: one ``mpjpe_mm``-shaped table per member (else None).
        ensemble_vs_best_member_pct: ``{joints: [% per horizon]}``, the ensemble's average MPJPE against
            its best member's (with more than one member).
        apd_mm, apd_members_mm: ``{action: APD, "average": ...}`` of the predictive distribution's samples,
            and of each member's own (with trajectory samples); samples_per_member: MC-dropout passes;
            predictive: the distribution (``heads`` or ``mc-dropout``); draws_per_component: heads' draws.
        trajectory_joints, ade_mm, fde_mm: the point forecast's ADE / FDE ``{action: value, "average": ...}``;
            best_of_n, min_ade_mm, min_fde_mm: of the best of ``best_of_n`` samples (with samples).
        uncertainty: the uncertainty report (``evaluate(..., uncertainty=True)``, or added by viz).
        uncertainty_samples: the MC-dropout passes of an uncertainty report added after the evaluation
            (JSON key ``samples_per_member``), or None.
        occupied_volume, online: the blocks of ``detgn eval --volume`` and ``--online``, or None.
        skipped: what the loader skipped, printed (not in the JSON).
    """

    dataset: str
    model: str
    protocol: str
    blocks: str
    subjects: list[str]
    input_frames: int
    output_frames: int
    fps: float
    horizons_ms: list[int]
    metric: str
    mpjpe_mm: dict
    windows: dict[str, int]
    missing: list[str]
    missing_files: list[str]
    input_groups: list[str]
    trajectory_joints: int
    ade_mm: dict
    fde_mm: dict
    best_of_n: int = 0
    min_ade_mm: dict | None = None
    min_fde_mm: dict | None = None
    members: list[dict] | None = None
    ensemble_vs_best_member_pct: dict | None = None
    apd_mm: dict | None = None
    apd_members_mm: list[dict] | None = None
    samples_per_member: int | None = None
    predictive: str | None = None
    draws_per_component: int | None = None
    uncertainty: UncertaintyReport | None = None
    uncertainty_samples: int | None = None
    occupied_volume: dict | None = None
    online: dict | None = None
    skipped: str = ""
    block_layout: str = DEFAULT_BLOCK_LAYOUT

    def to_json(self) -> dict:
        """The JSON-ready dict of ``detgn eval --json`` (keys in the order the format has always had)."""
        out: dict = {
            "dataset": self.dataset, "model": self.model, "protocol": self.protocol,
            **({"blocks": self.blocks, "block_layout": self.block_layout} if self.blocks != "all" else {}),
            "subjects": self.subjects, "input_frames": self.input_frames,
            "output_frames": self.output_frames, "fps": self.fps, "horizons_ms": self.horizons_ms,
            "metric": self.metric, "mpjpe_mm": self.mpjpe_mm,
            "windows": self.windows, "missing": self.missing, "missing_files": self.missing_files,
            **({"input_groups": self.input_groups} if self.input_groups else {}),
        }  # fmt: skip
        if self.members is not None:
            out["members"] = self.members
        if self.ensemble_vs_best_member_pct is not None:
            out["ensemble_vs_best_member_pct"] = self.ensemble_vs_best_member_pct
        if self.apd_mm is not None:
            out.update(apd_mm=self.apd_mm, apd_members_mm=self.apd_members_mm)
            out.update(samples_per_member=self.samples_per_member, predictive=self.predictive)
            if self.draws_per_component is not None:
                out["draws_per_component"] = self.draws_per_component
        out.update(trajectory_joints=self.trajectory_joints, ade_mm=self.ade_mm, fde_mm=self.fde_mm)
        if self.min_ade_mm is not None:
            out.update(best_of_n=self.best_of_n, min_ade_mm=self.min_ade_mm, min_fde_mm=self.min_fde_mm)
        if self.uncertainty is not None:
            out.update(self.uncertainty.to_json())
        if self.uncertainty_samples is not None:
            out["samples_per_member"] = self.uncertainty_samples
        for key in ("occupied_volume", "online"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        return out

    def format(self) -> str:
        """The console tables of ``detgn eval``: MPJPE per action and horizon (each joint set), the
        members, ADE / FDE, APD, and the uncertainty, volume and online blocks present."""
        lines = [format_table(self, joints) + "\n" for joints in self.mpjpe_mm]
        for k, member in enumerate(self.members or []):
            key = next(iter(member))
            lines.append(f"member {k}: average MPJPE ({key} joints) " + _row(member[key]["average"], ".2f"))
        for joints, gain in (self.ensemble_vs_best_member_pct or {}).items():
            beats = "beats" if max(gain) < 0 else "does NOT beat"
            lines.append(f"ensemble vs its best member ({joints} joints, average, %): {_row(gain, '+.1f')}: "
                         f"{beats} every member at every horizon")  # fmt: skip
        ade, fde = self.min_ade_mm, self.min_fde_mm
        best = (f"; best of {self.best_of_n} samples {ade['average']:.2f} / {fde['average']:.2f}"
                if ade is not None and fde is not None else "")  # fmt: skip
        lines.append(f"ADE / FDE (mm, {self.trajectory_joints} joints, average over actions): "
                     f"{self.ade_mm['average']:.2f} / {self.fde_mm['average']:.2f}{best}")  # fmt: skip
        if self.apd_mm is not None:
            members = _row([m["average"] for m in self.apd_members_mm or []], ".2f")
            lines.append(f"APD (mm, predictive {self.predictive}): ensemble {self.apd_mm['average']:.2f}, "
                         f"members {members}")  # fmt: skip
        lines += self._blocks()
        if self.missing_files:
            files = ", ".join(self.missing_files)
            absent = f"{len(self.missing_files)} requested file(s) absent and skipped: {files}"
            lines.append(f"skipped: {self.skipped}" if self.skipped else absent)
        return "\n".join(lines)

    def _blocks(self) -> list[str]:
        """The console tables of the uncertainty, occupied-volume and online blocks present."""
        out = [] if self.uncertainty is None else [self.uncertainty.format(self.horizons_ms)]
        if self.occupied_volume is not None:
            from detgn.uncertainty.volume import format_volume  # loads the uncertainty modules only when used

            out.append(format_volume(self.occupied_volume, self.horizons_ms))
        if self.online is not None:
            from detgn.uncertainty.replay import format_online

            out.append(format_online(self.online, self.horizons_ms))
        return out


def _row(values: list[float], fmt: str) -> str:
    return " ".join(f"{v:{fmt}}" for v in values)


def _sampling_fields(sampling: SamplingForecaster, rows: _ActionRows, samples: int) -> dict:
    """The fields of a sampling forecaster: ``members`` (their tables), ``ensemble_vs_best_member_pct``
    and, with trajectory samples, ``apd_mm`` / ``apd_members_mm`` and what the samples were."""
    out: dict = {"members": rows.tables[1:]}
    if len(rows.tables) > 2:
        out["ensemble_vs_best_member_pct"] = _ensemble_vs_best_member_pct(rows.tables)
    if rows.apd:
        source = "" if rows.last is None else rows.last.source
        out.update(apd_mm=rows.apd, apd_members_mm=rows.apd_members, samples_per_member=samples)
        out.update(predictive=source)  # docs/UNCERTAINTY.md: the two predictive distributions
        if source == "heads":
            out.update(draws_per_component=sampling.draws)
    return out


def evaluate(
    forecaster: Forecaster,
    tw: EvalWindows,
    batch_size: int = 2048,
    samples: int = 0,
    uncertainty: bool = False,
    calibration: Calibration | None = None,
) -> EvalResult:
    """MPJPE at each standard horizon, per action, for the predicted joints and the full skeleton.

    The forecaster sees the ``N`` observed frames of the predicted joints only; its output is scored
    on those joints (``"22"`` for Human3.6M, ``"25"`` for CMU) and on the literature's full skeleton
    (``"32"`` / ``"38"``: copies of predicted joints plus ground-truth joints, see
    :class:`detgn.skeleton.EvalJoints`).

    A :class:`detgn.forecast.SamplingForecaster` (e.g. :class:`detgn.model.ensemble.EnsembleForecaster`)
    is scored by the mean of its members and member by member (``members``), and with covariance heads,
    or with ``samples > 0`` MC-dropout passes per member, also gets ``apd_mm``: the APD
    (:func:`detgn.metrics.apd`, predicted joints, mm) of the predictive distribution's trajectory samples
    per action, and ``apd_members_mm`` that of each member's own. With ``uncertainty=True`` (a sampling
    forecaster only), ``uncertainty`` holds the :class:`~detgn.uncertainty.report.UncertaintyReport`,
    using the stored ``calibration`` when given. Shows a progress bar.
    """
    sampling = forecaster if isinstance(forecaster, SamplingForecaster) else None
    hz = horizons(tw.output_frames, tw.fps)
    frames = [k for _, k in hz]
    n_members = 0 if sampling is None else sampling.members
    # the predictive distribution: MC-dropout passes (samples > 0), or the heads' Gaussians alone
    stochastic = sampling is not None and (samples > 0 or sampling.heads)
    collector = _uncertainty_collector(stochastic) if uncertainty else None
    rows = _ActionRows.empty(n_members)
    bar = tqdm(total=sum(tw.counts().values()), unit="window", desc=f"eval {forecaster.name}", leave=False)
    for action in tw.starts:
        acc = _score_action(forecaster, tw, action, batch_size, samples, stochastic, collector, bar)
        rows.add(action, acc, frames, stochastic)
    bar.close()
    rows.add_averages()
    best_n = 0 if rows.last is None else rows.last.best_n
    return EvalResult(
        dataset=tw.dataset, model=forecaster.name, protocol=tw.protocol, blocks=tw.blocks,
        block_layout=tw.block_layout,
        subjects=list(tw.subjects), input_frames=tw.input_frames, output_frames=tw.output_frames, fps=tw.fps,
        horizons_ms=[ms for ms, _ in hz], metric="mpjpe_at_frame", mpjpe_mm=rows.tables[0],
        windows=tw.counts(), missing=list(tw.missing), missing_files=list(tw.missing_files),
        input_groups=list(tw.input_groups), skipped=tw.skipped,
        **trajectory_fields(rows.traj, rows.traj_best, best_n, len(tw.eval_joints.predicted)),
        **({} if sampling is None else _sampling_fields(sampling, rows, samples)),
        uncertainty=None if collector is None else collector.report(frames, calibration),
    )  # fmt: skip


def trajectory_fields(traj: dict, best: dict, n: int, joints: int) -> dict:
    """The trajectory metrics: ``ade_mm`` and ``fde_mm`` (``{action: value, "average": ...}``, the point
    forecast's, on the ``joints`` predicted joints) and, with trajectory samples, ``min_ade_mm`` and
    ``min_fde_mm`` (best of ``best_of_n`` samples)."""

    def table(rows: dict, k: int) -> dict:
        out = {a: float(v[k]) for a, v in rows.items()}
        return {**out, "average": float(np.mean(list(out.values())))}

    out = {"trajectory_joints": joints, "ade_mm": table(traj, 0), "fde_mm": table(traj, 1)}
    if best:
        out.update(best_of_n=n, min_ade_mm=table(best, 0), min_fde_mm=table(best, 1))
    return out


def format_table(result: EvalResult, joints: str) -> str:
    """A per-action x per-horizon text table of ``result.mpjpe_mm[joints]``."""
    rows = result.mpjpe_mm[joints]
    head = (
        f"{result.model} | {result.dataset} {'/'.join(result.subjects)} | protocol {result.protocol} | "
        f"{result.input_frames} -> {result.output_frames} frames @ {result.fps:g} fps | "
        f"MPJPE at frame (mm), {joints} joints"
    )
    width = max([len(a) for a in rows] + [8])
    lines = [head, f"{'action':<{width}} {'windows':>7} " + " ".join(f"{h:>7}" for h in result.horizons_ms)]
    for action, values in rows.items():
        count = result.windows.get(action, sum(result.windows.values()))
        lines.append(f"{action:<{width}} {count:>7} " + " ".join(f"{v:7.2f}" for v in values))
    if result.missing:
        lines.append(f"missing (not evaluated): {', '.join(result.missing)}")
    return "\n".join(lines)


@dataclass
class ScoredWindows:
    """A sampling forecaster's evaluation beside the baselines' on the same windows, with the per-window
    uncertainty scores that the pictures of ``detgn viz`` draw (:func:`score_windows`).

    Attributes:
        model: the forecaster's result, its ``uncertainty`` report included.
        baselines: ``{name: result}`` of :data:`detgn.forecast.BASELINES` on the same windows.
        collector: the scored windows' uncertainty quantities (squared distances, folds), per window.
        windows: the scored windows (at most ``max_windows`` of the given ones, evenly spaced).
    """

    model: EvalResult
    baselines: dict[str, EvalResult]
    collector: UncertaintyCollector
    windows: EvalWindows


def score_windows(
    forecaster: SamplingForecaster,
    tw: EvalWindows,
    samples: int,
    calibration: Calibration | None = None,
    max_windows: int = 512,
) -> ScoredWindows:
    """Evaluate ``forecaster`` and the baselines on up to ``max_windows`` of ``tw`` (evenly spaced), and
    report the uncertainty of its predictive distribution (``samples`` MC-dropout passes per member) with
    the stored ``calibration``, else cross-fitted over two folds. Shows progress bars."""
    from detgn.uncertainty.report import collect_uncertainty  # scipy.stats: only when drawn

    stats = thin_windows(tw, max_windows)
    model = evaluate(forecaster, stats)
    baselines = {name: evaluate(cls(), stats) for name, cls in BASELINES.items()}
    collector = collect_uncertainty(forecaster, stats, samples)
    model.uncertainty = collector.report([k for _, k in horizons(tw.output_frames, tw.fps)], calibration)
    model.uncertainty_samples = samples
    return ScoredWindows(model, baselines, collector, stats)
