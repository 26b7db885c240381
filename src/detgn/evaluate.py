"""The evaluation contract of DESIGN.md section 2: per-horizon MPJPE tables and JSON of the test windows
(:func:`detgn.data.windows.test_windows`).

Every number this module produces states its protocol: dataset, subjects (or CMU split), protocol
name, observed frames ``N``, forecast frames ``T``, fps, horizons, joint set. ``average`` is the
unweighted mean over the evaluated actions, as the literature's tables average their action columns.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from detgn.data.windows import EvalWindows
from detgn.forecast import Forecaster, SamplingForecaster
from detgn.metrics import ade_fde_sums, apd, best_of_n_sums, mpjpe_at_frame
from detgn.skeleton import EvalJoints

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
    ej = tw.eval_joints
    pred_idx = list(ej.predicted)
    sampling = forecaster if isinstance(forecaster, SamplingForecaster) else None
    context = 0 if sampling is None else sampling.context_joints
    hz = horizons(tw.output_frames, tw.fps)
    frames = [k for _, k in hz]
    n_members = 0 if sampling is None else sampling.members
    tables = [{} for _ in range(1 + n_members)]  # [ensemble or model, member 0, ...]
    apd_all, apd_members = {}, [{} for _ in range(n_members)]
    # the predictive distribution: MC-dropout passes (samples > 0), or the heads' Gaussians alone
    stochastic = sampling is not None and (samples > 0 or sampling.heads)
    collector, source = None, ""
    if uncertainty:
        if not stochastic:
            raise ValueError(
                "uncertainty metrics need a model with a predictive distribution: covariance heads, "
                "or MC-dropout samples (--samples >= 1; paper-mode models need M x S >= 2)"
            )
        from detgn.uncertainty.report import UncertaintyCollector

        collector = UncertaintyCollector()
    bar = tqdm(total=sum(tw.counts().values()), unit="window", desc=f"eval {forecaster.name}", leave=False)
    traj, traj_best = {}, {}  # {action: (ADE, FDE)} of the point forecast and best of the samples
    for action in tw.starts:
        win = tw.windows(action)  # (W, N + T, J_full, 3)
        folds = tw.folds(action)
        sums = [None] * len(tables)
        apd_sum, apd_member_sum = 0.0, np.zeros(n_members)
        traj_sum, best_sum, best_n = np.zeros(2), np.zeros(2), 0
        for b in range(0, len(win), batch_size):
            chunk = win[b : b + batch_size]
            observed, future = tw.split(chunk, context)  # (B, N, J_pred [+ context], 3), (B, T, J_full, 3)
            if sampling is not None:
                members = np.asarray(sampling.forecast_members(observed, tw.output_frames))
                preds = [members.mean(axis=0), *members]
            else:
                preds = [np.asarray(forecaster.forecast(observed, tw.output_frames))]
            for i, pred in enumerate(preds):
                if pred.shape != (len(chunk), tw.output_frames, len(pred_idx), 3):
                    raise ValueError(f"{forecaster.name} returned shape {pred.shape}")
                part = _table_sums(pred, future, ej)
                sums[i] = part if sums[i] is None else {k: sums[i][k] + v for k, v in part.items()}
            traj_sum += ade_fde_sums(preds[0], future[:, :, pred_idx])
            if stochastic:
                dist = sampling.predictive(observed, tw.output_frames, samples)
                s, source = dist.samples, dist.source  # (K, B, T, J, 3) trajectories, component major
                per_member = len(s) // max(n_members, 1)
                if len(s) >= 2:
                    apd_sum += float(apd(s).sum())
                    best_sum += best_of_n_sums(s, future[:, :, pred_idx])
                    best_n = len(s)
                if collector is not None:
                    collector.add(dist, future[:, :, pred_idx], folds[b : b + batch_size])
                for m in range(n_members):
                    if per_member >= 2:
                        apd_member_sum[m] += float(apd(s[m * per_member : (m + 1) * per_member]).sum())
            bar.update(len(chunk))
        for table, total in zip(tables, sums, strict=True):
            for key, value in total.items():
                table.setdefault(key, {})[action] = [float(v) for v in (value / len(win))[frames]]
        traj[action] = traj_sum / len(win)
        if best_n:
            traj_best[action] = best_sum / len(win)
        if stochastic:
            apd_all[action] = apd_sum / len(win)
            for m in range(n_members):
                apd_members[m][action] = float(apd_member_sum[m] / len(win))
    bar.close()
    for table in tables:
        for rows in table.values():
            rows["average"] = [float(v) for v in np.mean(list(rows.values()), axis=0)]
    for d in [apd_all, *apd_members]:
        if d:
            d["average"] = float(np.mean(list(d.values())))
    table = tables[0]
    extra: dict = {}
    if sampling is not None:
        extra["members"] = tables[1:]
        if len(tables) > 2:  # the paper's Table II claim: the ensemble beats each of its members
            extra["ensemble_vs_best_member_pct"] = {
                joints: [100.0 * (e / min(col) - 1.0) for e, *col in
                         zip(rows["average"], *(t[joints]["average"] for t in tables[1:]), strict=True)]
                for joints, rows in table.items()
            }  # fmt: skip
    if apd_all:
        extra.update(apd_mm=apd_all, apd_members_mm=apd_members, samples_per_member=samples)
        extra.update(predictive=source)  # docs/UNCERTAINTY.md: the two predictive distributions
        if source == "heads":
            extra.update(draws_per_component=sampling.draws)
    extra.update(trajectory_block(traj, traj_best, best_n, len(pred_idx)))
    if collector is not None:
        extra.update(collector.report(frames, calibration))
    return {
        "dataset": tw.dataset,
        "model": forecaster.name,
        "protocol": tw.protocol,
        "subjects": list(tw.subjects),
        "input_frames": tw.input_frames,
        "output_frames": tw.output_frames,
        "fps": tw.fps,
        "horizons_ms": [ms for ms, _ in hz],
        "metric": "mpjpe_at_frame",
        "mpjpe_mm": table,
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
