"""The evaluation contract of DESIGN.md section 2: test windows, per-horizon MPJPE tables and JSON.

Every number this module produces states its protocol: dataset, subjects (or CMU split), protocol
name, observed frames ``N``, forecast frames ``T``, fps, horizons, joint set. ``average`` is the
unweighted mean over the evaluated actions, as the literature's tables average their action columns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from detgn.data.cmu import CMU_ACTIONS, load_cmu
from detgn.data.h36m import H36M_ACTIONS, load_h36m, subject_name
from detgn.data.motion import Motion
from detgn.data.windows import cmu_protocol_starts, gather_windows, h36m_protocol_starts
from detgn.forecast import Forecaster
from detgn.metrics import apd, mpjpe_at_frame
from detgn.skeleton import CMU_EVAL, H36M_EVAL, EvalJoints

STANDARD_HORIZONS_MS = (80, 160, 320, 400, 560, 720, 880, 1000, 2000)
"""Horizons the literature reports; those that fall on a forecast frame are reported."""

DATASETS = ("h36m", "cmu")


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


@dataclass
class EvalWindows:
    """The windows of one protocol, grouped by action, drawn on demand from the loaded motions.

    Attributes:
        starts: ``{action: [(motion, (W,) start frames), ...]}``; each window is
            ``[start, start + input_frames + output_frames)`` of the motion.
        missing: actions that could not be evaluated as the protocol requires (``S7/discussion``
            style when several subjects are requested).
        missing_files: every requested file that was absent.
    """

    dataset: str
    protocol: str
    subjects: tuple[str, ...]
    input_frames: int
    output_frames: int
    fps: float
    eval_joints: EvalJoints
    starts: dict[str, list[tuple[Motion, np.ndarray]]] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)
    missing_files: list[str] = field(default_factory=list)

    def windows(self, action: str) -> np.ndarray:
        """``(W, N + T, J_full, 3)`` float32 windows of ``action`` in mm, in protocol order."""
        length = self.input_frames + self.output_frames
        parts = [gather_windows(m.positions, s, length) for m, s in self.starts.get(action, [])]
        if not parts:
            return np.zeros((0, length, self.eval_joints.skeleton.num_joints, 3), np.float32)
        return np.concatenate(parts)

    def folds(self, action: str) -> np.ndarray:
        """``(W,)`` 0/1 fold of each window of ``action``: parity of its recording's sub-sequence."""
        parts = [
            np.full(len(s), int(m.meta.get("subsequence", 0)) % 2) for m, s in self.starts.get(action, [])
        ]
        return np.concatenate(parts) if parts else np.zeros(0, int)

    def counts(self) -> dict[str, int]:
        return {a: int(sum(len(s) for _, s in v)) for a, v in self.starts.items()}


def test_windows(
    dataset: str,
    root: Path,
    subjects: tuple[str, ...],
    protocol: str,
    input_frames: int,
    output_frames: int,
    actions: tuple[str, ...] | None = None,
) -> EvalWindows:
    """Load the data of ``subjects`` and lay out the windows of ``protocol``.

    Args:
        dataset: ``h36m`` (subjects ``S5``, ``S11``, ...) or ``cmu`` (subjects are split folders,
            e.g. ``test``).
        root: the dataset folder.
        subjects: subjects (H3.6M) or splits (CMU).
        protocol: ``srnn8``, ``mao256`` or ``all`` (see :mod:`detgn.data.windows`).
        input_frames: ``N``; output_frames: ``T`` (25 fps frames).
        actions: restrict to these actions (default: all of the dataset's).
    """
    root = Path(root)
    if dataset == "h36m":
        subjects = tuple(subject_name(s) for s in subjects)
        actions = actions or H36M_ACTIONS
        loaded = load_h36m(root, subjects, actions)
        tw = EvalWindows(dataset, protocol, subjects, input_frames, output_frames, 25.0, H36M_EVAL)
        by_key = {(m.meta["subject"], m.meta["action"], m.meta["subsequence"]): m for m in loaded.motions}
        for action in actions:
            for subject in subjects:
                subs = {k: by_key[(subject, action, k)] for k in (1, 2) if (subject, action, k) in by_key}
                frames = {k: m.num_frames for k, m in subs.items()}
                starts = h36m_protocol_starts(protocol, frames, input_frames, output_frames) if subs else None
                if starts is None:
                    tw.missing.append(action if len(subjects) == 1 else f"{subject}/{action}")
                    continue
                tw.starts.setdefault(action, []).extend((subs[k], s) for k, s in starts.items())
    elif dataset == "cmu":
        actions = actions or CMU_ACTIONS
        loaded = load_cmu(root, tuple(subjects), actions)
        tw = EvalWindows(dataset, protocol, tuple(subjects), input_frames, output_frames, 25.0, CMU_EVAL)
        for action in actions:
            motions = [m for m in loaded.motions if m.meta["action"] == action]
            if not motions:
                tw.missing.append(action)
                continue
            tw.starts[action] = [
                (m, cmu_protocol_starts(protocol, m.num_frames, input_frames, output_frames)) for m in motions
            ]
    else:
        raise ValueError(f"unknown dataset {dataset!r}; choose from {DATASETS}")
    tw.missing_files = [str(p) for p in loaded.missing]
    return tw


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

    Forecasters with ``forecast_members`` (ensembles) are also scored member by member (key
    ``members``: one ``mpjpe_mm``-shaped dict per member). With ``samples > 0`` and a ``sample``
    method, ``apd_mm`` holds the APD (:func:`detgn.metrics.apd`, predicted joints, mm) of the
    ``M x samples`` MC-dropout samples per action, and ``apd_members_mm`` that of each member's own
    ``samples``. With ``uncertainty=True`` (needs ``samples >= 2``), the keys of
    :meth:`detgn.uncertainty.report.UncertaintyCollector.report` are added (``coverage``,
    ``coverage_recalibrated``, ``volume_mm3``, ``nll``, ``energy_score_mm``, the same under
    ``isotropic``), using the stored ``calibration`` when given.

    Returns:
        JSON-ready dict with keys ``dataset``, ``model``, ``protocol``, ``subjects``,
        ``input_frames``, ``output_frames``, ``fps``, ``horizons_ms``, ``metric``, ``mpjpe_mm``
        (``{joints: {action: [per horizon], "average": [...]}}``), ``windows`` (``{action: count}``),
        ``missing`` and ``missing_files``, plus ``members`` / ``apd_mm`` / ``apd_members_mm`` as above.
    """
    ej = tw.eval_joints
    pred_idx = list(ej.predicted)
    hz = horizons(tw.output_frames, tw.fps)
    frames = [k for _, k in hz]
    has_members = hasattr(forecaster, "forecast_members")
    n_members = getattr(forecaster, "members", 0) if has_members else 0
    tables = [{} for _ in range(1 + n_members)]  # [ensemble or model, member 0, ...]
    apd_all, apd_members = {}, [{} for _ in range(n_members)]
    collector = None
    if uncertainty:
        if samples < 2 or not hasattr(forecaster, "sample"):
            raise ValueError("uncertainty metrics need a sampling forecaster and samples >= 2")
        from detgn.uncertainty.report import UncertaintyCollector

        collector = UncertaintyCollector()
    for action in tw.starts:
        win = tw.windows(action)  # (W, N + T, J_full, 3)
        folds = tw.folds(action)
        sums = [None] * len(tables)
        apd_sum, apd_member_sum = 0.0, np.zeros(n_members)
        for b in range(0, len(win), batch_size):
            chunk = win[b : b + batch_size]
            observed = chunk[:, : tw.input_frames, pred_idx]  # (B, N, J_pred, 3)
            future = chunk[:, tw.input_frames :]  # (B, T, J_full, 3)
            if has_members:
                members = np.asarray(forecaster.forecast_members(observed, tw.output_frames))
                preds = [members.mean(axis=0), *members]
            else:
                preds = [np.asarray(forecaster.forecast(observed, tw.output_frames))]
            for i, pred in enumerate(preds):
                if pred.shape != (len(chunk), tw.output_frames, len(pred_idx), 3):
                    raise ValueError(f"{forecaster.name} returned shape {pred.shape}")
                part = _table_sums(pred, future, ej)
                sums[i] = part if sums[i] is None else {k: sums[i][k] + v for k, v in part.items()}
            if samples > 0 and hasattr(forecaster, "sample"):
                s = np.asarray(forecaster.sample(observed, tw.output_frames, samples))  # (M * S, B, T, J, 3)
                apd_sum += float(apd(s).sum())
                if collector is not None:
                    collector.add(s, preds[0], future[:, :, pred_idx], folds[b : b + batch_size])
                for m in range(n_members):
                    apd_member_sum[m] += float(apd(s[m * samples : (m + 1) * samples]).sum())
        for table, total in zip(tables, sums, strict=True):
            for key, value in total.items():
                table.setdefault(key, {})[action] = [float(v) for v in (value / len(win))[frames]]
        if samples > 0 and hasattr(forecaster, "sample"):
            apd_all[action] = apd_sum / len(win)
            for m in range(n_members):
                apd_members[m][action] = float(apd_member_sum[m] / len(win))
    for table in tables:
        for rows in table.values():
            rows["average"] = [float(v) for v in np.mean(list(rows.values()), axis=0)]
    for d in [apd_all, *apd_members]:
        if d:
            d["average"] = float(np.mean(list(d.values())))
    table = tables[0]
    extra: dict = {}
    if has_members:
        extra["members"] = tables[1:]
    if apd_all:
        extra.update(apd_mm=apd_all, apd_members_mm=apd_members, samples_per_member=samples)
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
        **extra,
    }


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
