"""Every picture of ``detgn viz`` and ``detgn demo`` for one forecaster and one set of windows.

The numbers come from the evaluation code: MPJPE tables from :func:`detgn.evaluate.evaluate` (model,
members, zero- and constant-velocity baselines, on the same windows), coverage from
:mod:`detgn.uncertainty.report` and :mod:`detgn.uncertainty.calibration` (the same Gaussians whose
ellipsoids are drawn).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from detgn.data.motion import Motion
from detgn.data.windows import EvalWindows, cmu_protocol_starts
from detgn.evaluate import evaluate, horizons
from detgn.fileio import write_json
from detgn.forecast import BASELINES, SamplingForecaster
from detgn.skeleton import EvalJoints
from detgn.uncertainty.calibration import coverage
from detgn.uncertainty.report import collect_uncertainty
from detgn.viz.options import VizOptions
from detgn.viz.scene import ForecastScene, boundaries, forecast_scene

RELIABILITY_LEVELS = np.round(np.concatenate([np.arange(0.05, 0.951, 0.05), [0.99]]), 3)
"""Nominal levels of the reliability curves."""


@dataclass
class VizResult:
    """Written files and the numbers behind them.

    Attributes:
        files: ``{kind: path}`` (``grid``, ``gif``, ``errors``, ``reliability``, ``rrd``, ``bag``, JSON).
        model: :func:`detgn.evaluate.evaluate` result of the model, plus the uncertainty report keys.
        baselines: ``{name: evaluate result}`` on the same windows.
        scene: the drawn window.
    """

    files: dict[str, Path] = field(default_factory=dict)
    model: dict = field(default_factory=dict)
    baselines: dict[str, dict] = field(default_factory=dict)
    scene: ForecastScene | None = None


def motion_windows(
    motion: Motion, eval_joints: EvalJoints, input_frames: int, output_frames: int, label: str
) -> EvalWindows:
    """Every window (stride 1, protocol ``all``) of one recording, as :class:`EvalWindows` of one
    action ``label``; the "subject" is the file's name without extensions (e.g. ``walking_5``)."""
    if motion.units != "mm":
        raise ValueError(f"{motion.meta.get('source', label)}: positions in {motion.units}; expected mm")
    if motion.skeleton.num_joints != eval_joints.skeleton.num_joints:
        raise ValueError(
            f"{motion.meta.get('source', label)}: {motion.skeleton.num_joints} joints, the model's data "
            f"has {eval_joints.skeleton.num_joints} ({eval_joints.skeleton.name})"
        )
    starts = cmu_protocol_starts("all", motion.num_frames, input_frames, output_frames)
    if not len(starts):
        raise ValueError(
            f"{motion.meta.get('source', label)}: {motion.num_frames} frames, a window needs "
            f"{input_frames + output_frames}"
        )
    tw = EvalWindows(
        dataset=str(motion.meta.get("dataset", "file")), protocol="all", subjects=(_stem(motion, label),),
        input_frames=input_frames, output_frames=output_frames, fps=motion.fps, eval_joints=eval_joints,
    )  # fmt: skip
    tw.starts[label] = [(motion, starts)]
    return tw


def _stem(motion: Motion, default: str) -> str:
    source = motion.meta.get("source")
    return Path(str(source)).name.split(".")[0] if source else default


def thin_windows(tw: EvalWindows, max_windows: int) -> EvalWindows:
    """At most ``max_windows`` windows in all, evenly spaced within each recording (all if fewer)."""
    total = sum(len(s) for v in tw.starts.values() for _, s in v)
    if total <= max_windows:
        return tw
    keep = max_windows / total
    starts = {
        a: [(m, s[np.unique(np.linspace(0, len(s) - 1, max(1, round(len(s) * keep))).round().astype(int))])
            for m, s in v]
        for a, v in tw.starts.items()
    }  # fmt: skip
    return replace(tw, starts=starts)


def render(
    forecaster: SamplingForecaster,
    tw: EvalWindows,
    action: str,
    window: int,
    out: Path,
    options: VizOptions = VizOptions(),
    calibration: dict | None = None,
    title: str = "",
) -> VizResult:
    """Evaluate on ``tw`` and draw window ``window`` of ``action``; write everything into ``out``.

    Args:
        forecaster: e.g. :class:`detgn.model.ensemble.EnsembleForecaster`, mm.
        tw: the windows (the error and reliability plots use up to ``options.max_windows`` of them).
        action, window: the drawn window: index into ``tw.windows(action)``.
        out: output folder (created).
        calibration: stored recalibration (``calibration.json``) fitted on other data, or ``None``
            (the reliability plot then shows recalibration cross-fitted over two folds of ``tw``).
        title: describes the data on every picture (default: dataset, action, window).
    Returns:
        :class:`VizResult`.
    """
    from detgn.viz import figures

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wins = tw.windows(action)
    if not 0 <= window < len(wins):
        raise ValueError(f"window {window}: {action} has {len(wins)} windows (0 to {len(wins) - 1})")
    n, t = tw.input_frames, tw.output_frames
    samples = forecaster.mc_samples(options.samples)
    title = title or f"{tw.dataset} {'/'.join(tw.subjects)} {action}, window {window}"
    frames = sorted({min(max(round(ms * tw.fps / 1000.0) - 1, 0), t - 1) for ms in options.horizons_ms})
    j = tw.eval_joints.skeleton.num_joints  # windows may carry context joints (partner, robot) after these
    model_input, _ = tw.split(wins[window : window + 1], forecaster.context_joints)
    partner = wins[window][:, j:] if wins.shape[2] > j else None
    scene = forecast_scene(
        forecaster, wins[window][:, :j], tw.eval_joints, n, samples, title, fps=tw.fps,
        partner=partner, model_input=model_input[0],
    )  # fmt: skip
    bounds = boundaries(scene, options.p, calibration if options.draw_recalibrated else None)
    res = VizResult(scene=scene)
    res.files["grid"] = figures.forecast_grid(
        scene, bounds, frames, out / "forecast_grid.png", elev=options.elev, azim=options.azim
    )
    if options.gif:
        res.files["gif"] = figures.forecast_gif(
            scene, bounds, out / "forecast.gif", elev=options.elev, azim=options.azim
        )
    if options.rerun:
        from detgn.viz.rerun_rrd import write_rrd

        res.files["rrd"] = write_rrd(scene, bounds, out / "forecast.rrd")
    if options.ros:
        from detgn.viz.ros_bag import write_bag

        res.files["bag"] = write_bag(scene, bounds, out / "forecast_bag")

    # numbers over (up to max_windows of) all windows
    stats = thin_windows(tw, options.max_windows)
    res.model = evaluate(forecaster, stats)
    for name, cls in BASELINES.items():
        res.baselines[name] = evaluate(cls(), stats)
    hz = horizons(t, tw.fps)
    hz_frames = [k for _, k in hz]
    collector = collect_uncertainty(forecaster, stats, samples)
    res.model.update(collector.report(hz_frames, calibration), samples_per_member=samples)
    d2 = collector.arrays()["d2"]  # (W, T, J_pred)
    curves = coverage(d2, tuple(float(p) for p in RELIABILITY_LEVELS))
    count = sum(res.model["windows"].values())
    where = f"{tw.dataset} {'/'.join(tw.subjects)} {', '.join(stats.starts)}: {count} windows"
    joints = str(len(tw.eval_joints.predicted))
    mpjpe = {"DE-TGN (ensemble mean)": res.model["mpjpe_mm"][joints]["average"]}
    for k, member in enumerate(res.model.get("members", [])):
        mpjpe[f"member {k}"] = member[joints]["average"]
    for name, r in res.baselines.items():
        mpjpe[name] = r["mpjpe_mm"][joints]["average"]
    res.files["errors"] = figures.error_vs_horizon(
        res.model["horizons_ms"], mpjpe, out / "error_vs_horizon.png",
        f"MPJPE of the {joints} predicted joints ({where})",
        thin=tuple(k for k in mpjpe if k.startswith("member")),
    )  # fmt: skip
    recal = {
        ms: {float(p): res.model["coverage_recalibrated"][p][i] for p in res.model["coverage_recalibrated"]}
        for i, (ms, _) in enumerate(hz)
    }
    how = res.model["recalibration"]
    res.files["reliability"] = figures.reliability(
        RELIABILITY_LEVELS, {ms: np.array([curves[float(p)][k] for p in RELIABILITY_LEVELS]) for ms, k in hz},
        out / "reliability.png",
        f"Joint ellipsoid coverage vs level, per horizon\n({where}; recalibration {how})",
        recalibrated=recal,
    )  # fmt: skip
    res.files["model_json"] = write_json(out / "de-tgn.json", res.model)
    for name, r in res.baselines.items():
        res.files[f"{name}_json"] = write_json(out / f"{name}.json", r)
    return res
