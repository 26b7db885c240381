"""Every picture of ``detgn viz`` and ``detgn demo`` for one forecaster and one set of windows.

Viz draws what the evaluation measured: the numbers come in as :func:`detgn.evaluate.score_windows`
(MPJPE of the model, its members and the zero- and constant-velocity baselines on the same windows, and
the uncertainty report of :mod:`detgn.uncertainty.report`: the same Gaussians whose ellipsoids are
drawn). The drawn boundaries are recalibrated by the rule of the reported recalibrated
coverage (the stored factors, else those cross-fitted on the other fold), and the boundary row says so
and at what coverage (:class:`DrawnBoundaries`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from detgn.data.windows import EvalWindows
from detgn.evaluate import EvalResult, ScoredWindows, horizons
from detgn.fileio import write_json
from detgn.forecast import SamplingForecaster
from detgn.uncertainty.boundaries import Boundaries
from detgn.uncertainty.calibration import Calibration
from detgn.uncertainty.report import boundary_calibration, raw_coverage
from detgn.viz.options import VizOptions
from detgn.viz.scene import ForecastScene, boundaries, boundary_label, forecast_scene

RELIABILITY_LEVELS = np.round(np.concatenate([np.arange(0.05, 0.951, 0.05), [0.99]]), 3)
"""Nominal levels of the reliability curves."""


@dataclass(frozen=True)
class DrawnBoundaries:
    """What the boundary row of the pictures draws, and how often that kind of boundary holds the truth."""

    p: float
    """Level of the ellipsoids and tubes."""
    recalibration: str | None
    """How they are recalibrated: the report's ``recalibration`` (``"stored with the model"``, or
    ``"cross-fitted over 2 folds"``: the drawn window gets the factors fitted on the fold without it), or
    None: raw, the model's own level-``p`` regions."""
    coverage: float
    """Fraction of the true joint positions inside that kind of level-``p`` ellipsoid, over the scored
    windows and predicted joints, averaged over the report's horizons (at a level of the report: the mean
    of its printed ``coverage`` or ``coverage_recalibrated`` row)."""
    windows: int
    """Scored windows."""

    @property
    def label(self) -> str:
        """The boundary row's name and legend entry, and the line ``detgn viz`` and ``detgn demo`` print
        (:func:`detgn.viz.scene.boundary_label`)."""
        return boundary_label(self.p, self.recalibration, self.coverage, self.windows)


@dataclass
class VizResult:
    """Written files and the numbers behind them.

    Attributes:
        files: ``{kind: path}`` (``grid``, ``gif``, ``errors``, ``reliability``, ``rrd``, ``bag``, JSON).
        model: the model's :class:`~detgn.evaluate.EvalResult`, its uncertainty report included.
        baselines: ``{name: result}`` on the same windows.
        scene: the drawn window.
        drawn: what the boundary row draws.
    """

    model: EvalResult
    scene: ForecastScene
    drawn: DrawnBoundaries
    baselines: dict[str, EvalResult] = field(default_factory=dict)
    files: dict[str, Path] = field(default_factory=dict)

    def listing(self) -> str:
        """The written files, one ``kind  path`` line each (what ``detgn viz`` and ``detgn demo`` print)."""
        return "\n".join(f"{kind:<24} {file}" for kind, file in self.files.items())


def drawn_scene(
    forecaster: SamplingForecaster,
    tw: EvalWindows,
    action: str,
    window: int,
    options: VizOptions = VizOptions(),
    title: str = "",
) -> ForecastScene:
    """The forecast of window ``window`` of ``action`` (an index into ``tw.windows(action)``) to draw, with
    the context groups' (partner, robot) skeletons the windows carry; ``title`` describes the data on every
    picture (default: dataset, action, window)."""
    wins = tw.windows(action)
    if not 0 <= window < len(wins):
        raise ValueError(f"window {window}: {action} has {len(wins)} windows (0 to {len(wins) - 1})")
    title = title or f"{tw.dataset} {'/'.join(tw.subjects)} {action}, window {window}"
    j = tw.eval_joints.skeleton.num_joints  # windows may carry context joints (partner, robot) after these
    model_input, _ = tw.split(wins[window : window + 1], forecaster.context_joints)
    partner = wins[window][:, j:] if wins.shape[2] > j else None
    samples = forecaster.mc_samples(options.samples)
    return forecast_scene(
        forecaster, wins[window][:, :j], tw.eval_joints, tw.input_frames, samples, title, fps=tw.fps,
        partner=partner, partner_segments=context_links(tw, action), up=options.up or "y",
        model_input=model_input[0],
    )  # fmt: skip


def render(
    scene: ForecastScene,
    scored: ScoredWindows,
    tw: EvalWindows,
    action: str,
    window: int,
    out: Path,
    options: VizOptions = VizOptions(),
    calibration: Calibration | None = None,
) -> VizResult:
    """Draw ``scene`` (window ``window`` of ``tw``'s ``action``, :func:`drawn_scene`) and the numbers of
    ``scored`` (:func:`detgn.evaluate.score_windows` of ``tw``); write everything into ``out`` (created).

    Args:
        calibration: the stored recalibration ``scored`` was reported with, or ``None`` (the drawn
            boundaries then recalibrate cross-fitted over two folds of the scored windows;
            ``options.draw_recalibrated=False`` draws raw boundaries).
    Returns:
        :class:`VizResult`.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model, report = scored.model, scored.model.uncertainty
    assert report is not None, "score_windows reports the uncertainty"
    hz_frames = [k for _, k in horizons(tw.output_frames, tw.fps)]
    at = _stats_position(tw, scored.windows, action, window)
    drawn_fold = int(scored.collector.arrays()["fold"][at]) if at is not None else 0  # not scored: no fold
    drawn_calibration, how, covered = boundary_calibration(
        scored.collector, drawn_fold, options.p, calibration, report.recalibration, hz_frames,
        options.draw_recalibrated,
    )  # fmt: skip
    drawn = DrawnBoundaries(options.p, how, covered, len(scored.collector.arrays()["d2"]))
    res = VizResult(model=model, baselines=scored.baselines, scene=scene, drawn=drawn)
    res.files.update(
        _draw_window(scene, boundaries(scene, options.p, drawn_calibration), out, options, drawn)
    )
    res.files.update(_draw_numbers(scored, tw, out))
    res.files["model_json"] = write_json(out / "de-tgn.json", model.to_json())
    for name, r in scored.baselines.items():
        res.files[f"{name}_json"] = write_json(out / f"{name}.json", r.to_json())
    return res


def _draw_window(
    scene: ForecastScene, bounds: Boundaries, out: Path, options: VizOptions, drawn: DrawnBoundaries
) -> dict[str, Path]:
    """The drawn window's pictures: the grid, and the animation, rerun recording and ROS bag asked for."""
    from detgn.viz import figures

    t = scene.truth.shape[0]  # (T, J, 3): the forecast frames
    frames = sorted({min(max(round(ms * scene.fps / 1000.0) - 1, 0), t - 1) for ms in options.horizons_ms})
    look: dict[str, Any] = dict(elev=options.elev, azim=options.azim, label=drawn.label)
    files = {"grid": figures.forecast_grid(scene, bounds, frames, out / "forecast_grid.png", **look)}
    if options.gif:
        files["gif"] = figures.forecast_gif(scene, bounds, out / "forecast.gif", **look)
    if options.rerun:
        from detgn.viz.rerun_rrd import write_rrd

        files["rrd"] = write_rrd(scene, bounds, out / "forecast.rrd")
    if options.ros:
        from detgn.viz.ros_bag import write_bag

        files["bag"] = write_bag(scene, bounds, out / "forecast_bag")
    return files


def _draw_numbers(scored: ScoredWindows, tw: EvalWindows, out: Path) -> dict[str, Path]:
    """The error-vs-horizon plot (model, members, baselines) and the reliability plot (the report's raw
    coverage at every level of :data:`RELIABILITY_LEVELS`, and its recalibrated coverage)."""
    from detgn.viz import figures

    model, report, stats = scored.model, scored.model.uncertainty, scored.windows
    assert report is not None
    t = tw.output_frames
    hz = horizons(t, tw.fps)
    levels = tuple(float(p) for p in RELIABILITY_LEVELS)
    curves = raw_coverage(scored.collector, levels, t)  # the report's raw coverage
    count = sum(model.windows.values())
    where = f"{tw.dataset} {'/'.join(tw.subjects)} {', '.join(stats.starts)}: {count} windows"
    joints = str(len(tw.eval_joints.predicted))
    mpjpe = {"DE-TGN (ensemble mean)": model.mpjpe_mm[joints]["average"]}
    for k, member in enumerate(model.members or []):
        mpjpe[f"member {k}"] = member[joints]["average"]
    for name, r in scored.baselines.items():
        mpjpe[name] = r.mpjpe_mm[joints]["average"]
    files = {}
    files["errors"] = figures.error_vs_horizon(
        model.horizons_ms, mpjpe, out / "error_vs_horizon.png",
        f"MPJPE of the {joints} predicted joints ({where})",
        thin=tuple(k for k in mpjpe if k.startswith("member")),
    )  # fmt: skip
    recal = report.model.coverage_recalibrated
    files["reliability"] = figures.reliability(
        RELIABILITY_LEVELS, {ms: np.array([curves[float(p)][k] for p in RELIABILITY_LEVELS]) for ms, k in hz},
        out / "reliability.png",
        f"Joint ellipsoid coverage vs level, per horizon\n({where}; recalibration {report.recalibration})",
        recalibrated={ms: {p: recal[p][i] for p in recal} for i, (ms, _) in enumerate(hz)},
    )  # fmt: skip
    return files


def context_links(tw: EvalWindows, action: str) -> tuple[tuple[int, int], ...]:
    """The links of the context groups (partner, robot) that ``tw``'s windows of ``action`` carry after the
    target's joints, as index pairs into those context joints (none without context)."""
    if not tw.context_joints or not tw.starts.get(action):
        return ()
    j = tw.eval_joints.skeleton.num_joints
    links = tw.starts[action][0][0].skeleton.segments  # the recordings' stacked skeleton: target, context
    return tuple((a - j, b - j) for a, b in links if a >= j and b >= j)


def _stats_position(tw: EvalWindows, stats: EvalWindows, action: str, window: int) -> int | None:
    """Index of window ``window`` of ``tw``'s ``action`` among the windows of ``stats`` (a
    :func:`thin_windows` of ``tw``) in the order they are scored, or None if it was thinned out."""
    offset = 0
    for a, recordings in stats.starts.items():
        if a != action:
            offset += sum(len(s) for _, s in recordings)
            continue
        k = window
        for (_, every), (_, kept) in zip(tw.starts[action], recordings, strict=True):
            if k < len(every):
                hit = np.flatnonzero(kept == every[k])
                return offset + int(hit[0]) if len(hit) else None
            k -= len(every)
            offset += len(kept)
    return None
