"""The evaluation contract: per-horizon MPJPE tables and JSON of the test windows
(:func:`detgn.data.windows.test_windows`).

Every number this module produces states its protocol: dataset, subjects (or CMU split), protocol
name, observed frames ``N``, forecast frames ``T``, fps, horizons, joint set. ``average`` is the
unweighted mean over the evaluated actions, as the literature's tables average their action columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from detgn.data.windows import EvalWindows
from detgn.forecast import Forecaster, SamplingForecaster
from detgn.metrics import ade_fde_sums, apd, best_of_n_sums, mpjpe_at_frame
from detgn.skeleton import EvalJoints

if TYPE_CHECKING:
    from detgn.uncertainty.report import UncertaintyCollector

STANDARD_HORIZONS_MS = (80, 160, 320, 400, 560, 720, 880, 1000, 2000)
"""Horizons the literature reports; those that fall on a forecast frame are reported."""


def horizons(output_frames: int, fps: float) -> list[tuple[int, int]]:
    """``(milliseconds, future frame index)`` of the standard horizons within ``output_frames`` frames.

    Future frame ``k`` (0-based) lies ``(k + 1) / fps`` seconds after the last observed frame: at 25
    fps, 80 ms is index 1 and 1000 ms index 24.
    """
    out = []
    for ms in STANDARD_HORIZONS_MS:
        frames = ms * fps / 1000.0
        if abs(frames - round(frames)) < 1e-9 and 1 <= round(frames) <= output_frames:
            out.append((ms, round(frames) - 1))
    return out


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
            for key, value in total.items():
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


def _sampling_block(sampling: SamplingForecaster, rows: _ActionRows, samples: int) -> dict:
    """The keys of a sampling forecaster: ``members`` (their tables), ``ensemble_vs_best_member_pct``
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


def _protocol(forecaster: Forecaster, tw: EvalWindows, hz: list[tuple[int, int]]) -> dict:
    """The keys that state what was evaluated and how (dataset, model, protocol, frames, windows)."""
    return {
        "dataset": tw.dataset,
        "model": forecaster.name,
        "protocol": tw.protocol,
        **({"blocks": tw.blocks} if tw.blocks != "all" else {}),
        "subjects": list(tw.subjects),
        "input_frames": tw.input_frames,
        "output_frames": tw.output_frames,
        "fps": tw.fps,
        "horizons_ms": [ms for ms, _ in hz],
        "metric": "mpjpe_at_frame",
    }


def evaluate(
    forecaster: Forecaster,
    tw: EvalWindows,
    batch_size: int = 2048,
    samples: int = 0,
    uncertainty: bool = False,
    calibration: dict | None = None,
) -> dict:
    """MPJPE at each standard horizon, per action, for the predicted joints and the full skeleton.

    The forecaster sees the ``N`` observed frames of the predicted joints only; its output is scored
    on those joints (``"22"`` for Human3.6M, ``"25"`` for CMU) and on the literature's full skeleton
    (``"32"`` / ``"38"``: copies of predicted joints plus ground-truth joints, see
    :class:`detgn.skeleton.EvalJoints`).

    A :class:`detgn.forecast.SamplingForecaster` (e.g. :class:`detgn.model.ensemble.EnsembleForecaster`)
    is scored by the mean of its members and member by member (key ``members``: one ``mpjpe_mm``-shaped
    dict per member), and with covariance heads, or with ``samples > 0`` MC-dropout passes per member,
    also gets ``apd_mm``: the APD (:func:`detgn.metrics.apd`, predicted joints, mm) of the predictive
    distribution's trajectory samples per action, and ``apd_members_mm`` that of each member's own.
    With ``uncertainty=True`` (a sampling forecaster only), the keys of
    :meth:`detgn.uncertainty.report.UncertaintyCollector.report` are added (``coverage``,
    ``coverage_recalibrated``, ``volume_mm3``, ``radius_mm``, ``nll``, ``energy_score_mm``, ..., the
    same under ``isotropic``), using the stored ``calibration`` when given. Shows a progress bar.

    Returns:
        JSON-ready dict with keys ``dataset``, ``model``, ``protocol``, ``subjects``,
        ``input_frames``, ``output_frames``, ``fps``, ``horizons_ms``, ``metric``, ``mpjpe_mm``
        (``{joints: {action: [per horizon], "average": [...]}}``), ``windows`` (``{action: count}``),
        ``missing`` and ``missing_files``, plus ``members`` / ``apd_mm`` / ``apd_members_mm`` as above.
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
    extra = {} if sampling is None else _sampling_block(sampling, rows, samples)
    best_n = 0 if rows.last is None else rows.last.best_n
    extra.update(trajectory_block(rows.traj, rows.traj_best, best_n, len(tw.eval_joints.predicted)))
    if collector is not None:
        extra.update(collector.report(frames, calibration))
    return {
        **_protocol(forecaster, tw, hz),
        "mpjpe_mm": rows.tables[0],
        "windows": tw.counts(),
        "missing": list(tw.missing),
        "missing_files": list(tw.missing_files),
        **({"input_groups": list(tw.input_groups)} if tw.input_groups else {}),
        **extra,
    }


def trajectory_block(traj: dict, best: dict, n: int, joints: int) -> dict:
    """The JSON of the trajectory metrics: ``ade_mm`` and ``fde_mm`` (``{action: value, "average": ...}``,
    the point forecast's, on the ``joints`` predicted joints) and, with trajectory samples, ``min_ade_mm``
    and ``min_fde_mm`` (best of ``best_of_n`` samples)."""

    def table(rows: dict, k: int) -> dict:
        out = {a: float(v[k]) for a, v in rows.items()}
        return {**out, "average": float(np.mean(list(out.values())))}

    out = {"trajectory_joints": joints, "ade_mm": table(traj, 0), "fde_mm": table(traj, 1)}
    if best:
        out.update(best_of_n=n, min_ade_mm=table(best, 0), min_fde_mm=table(best, 1))
    return out


def format_table(result: dict, joints: str) -> str:
    """A per-action x per-horizon text table of ``result["mpjpe_mm"][joints]``."""
    rows = result["mpjpe_mm"][joints]
    hz = result["horizons_ms"]
    head = (
        f"{result['model']} | {result['dataset']} {'/'.join(result['subjects'])} | "
        f"protocol {result['protocol']} | "
        f"{result['input_frames']} -> {result['output_frames']} frames @ {result['fps']:g} fps | "
        f"MPJPE at frame (mm), {joints} joints"
    )
    width = max([len(a) for a in rows] + [8])
    lines = [head, f"{'action':<{width}} {'windows':>7} " + " ".join(f"{h:>7}" for h in hz)]
    for action, values in rows.items():
        count = result["windows"].get(action, sum(result["windows"].values()))
        lines.append(f"{action:<{width}} {count:>7} " + " ".join(f"{v:7.2f}" for v in values))
    if result["missing"]:
        lines.append(f"missing (not evaluated): {', '.join(result['missing'])}")
    return "\n".join(lines)
