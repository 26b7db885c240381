"""Headless matplotlib pictures of a forecast: the paper-style grid, an animated GIF, error and
reliability plots.

Figures are built on :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot, no display, no
global backend switch); the GIF is written by Pillow (:class:`matplotlib.animation.PillowWriter`), so
no ffmpeg is needed. Every 3D panel of one picture shares the same limits, equal axes (a millimetre is
as long along every axis) and a ground plane under the lowest foot of the window, and the data's
vertical axis (``ForecastScene.up``) is drawn upwards.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
from tqdm import tqdm

from detgn.uncertainty.ellipsoid import surface_mesh
from detgn.viz import scene as sc
from detgn.viz.scene import Boundaries, ForecastScene, link_ends, tube_mesh, with_alpha


def _to_plot(points: np.ndarray, up: str) -> np.ndarray:
    """``(..., 3)`` data coordinates to plot coordinates (z up), same units."""
    return sc.to_z_up(points, up)


@dataclass(frozen=True)
class _View:
    """Shared limits of all 3D panels of a picture, plot coordinates (z up), mm."""

    centre: np.ndarray  # (3,) centre of the box shown
    half_h: float  # half the horizontal side of the box
    half_v: float  # half its height
    floor: float  # z of the ground plane
    elev: float
    azim: float


def _view(scene: ForecastScene, elev: float, azim: float) -> _View:
    """Limits that hold the observed frames, the truth, the mean and the bulk of the samples."""
    up = scene.up
    solid = _to_plot(np.concatenate([scene.observed, scene.truth, scene.mean]).reshape(-1, 3), up)
    cloud = _to_plot(scene.samples.reshape(-1, 3), up)
    lo = np.minimum(solid.min(axis=0), np.percentile(cloud, 1.0, axis=0))
    hi = np.maximum(solid.max(axis=0), np.percentile(cloud, 99.0, axis=0))
    if scene.partner is not None:
        part = _to_plot(scene.partner.reshape(-1, 3), up)
        lo, hi = np.minimum(lo, part.min(axis=0)), np.maximum(hi, part.max(axis=0))
    floor = float(solid[:, 2].min())
    half_v = 0.5 * float(hi[2] - floor) * 1.04
    half_h = max(0.5 * float((hi - lo)[:2].max()) * 1.1, 0.3 * half_v)
    centre = 0.5 * (lo + hi)
    centre[2] = floor + half_v
    return _View(centre=centre, half_h=half_h, half_v=half_v, floor=floor, elev=elev, azim=azim)


def _setup_axes(ax: object, view: _View, ticks: bool) -> None:
    """Limits, equal axes, camera; axis lines and ticks (mm) only where ``ticks`` (one reference panel
    per picture: the ground grid gives the scale elsewhere, and ticks are slow to draw)."""
    c, h, v = view.centre, view.half_h, view.half_v
    ax.set_xlim(c[0] - h, c[0] + h)
    ax.set_ylim(c[1] - h, c[1] + h)
    ax.set_zlim(view.floor, view.floor + 2 * v)
    ax.set_box_aspect((h, h, v), zoom=1.15)  # equal axes: a millimetre is as long along x, y and z
    ax.view_init(elev=view.elev, azim=view.azim)
    ax.set_proj_type("ortho")
    if not ticks:
        ax.set_axis_off()
        return
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((1.0, 1.0, 1.0, 0.0))
        axis._axinfo["grid"]["color"] = (0.88, 0.88, 0.88, 1.0)
        axis.set_major_locator(MaxNLocator(3))
    ax.tick_params(labelsize=6, pad=0)
    ax.set_xlabel("x (mm)", fontsize=7, labelpad=-8)
    ax.set_ylabel("depth (mm)", fontsize=7, labelpad=-8)
    ax.set_zlabel("up (mm)", fontsize=7, labelpad=-8)


def _draw_ground(ax: object, view: _View) -> None:
    """A light square at the floor height with a 250 mm grid."""
    c, h, z = view.centre, view.half_h, view.floor
    x0, x1, y0, y1 = c[0] - h, c[0] + h, c[1] - h, c[1] + h
    quad = [[(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)]]
    ax.add_collection3d(Poly3DCollection(quad, facecolor=(0.80, 0.78, 0.72, 0.45), edgecolor="none"))
    step = 250.0
    xs = np.arange(np.ceil(x0 / step) * step, x1, step)
    ys = np.arange(np.ceil(y0 / step) * step, y1, step)
    lines = [[(x, y0, z), (x, y1, z)] for x in xs] + [[(x0, y, z), (x1, y, z)] for y in ys]
    ax.add_collection3d(Line3DCollection(lines, colors=[(0.55, 0.53, 0.48, 0.5)], linewidths=0.5))


def _bones(pose: np.ndarray, segments: tuple[tuple[int, int], ...], up: str) -> np.ndarray:
    """``(S, 2, 3)`` bone end points in plot coordinates."""
    return link_ends(_to_plot(pose, up), segments)


def _draw_pose(
    ax: object,
    scene: ForecastScene,
    pose: np.ndarray,
    *,
    colour: str | None = None,
    alpha: float = 1.0,
    width: float = 2.0,
    joints: bool = True,
) -> None:
    """One skeleton (``(J, 3)`` mm): bones coloured by side (or all ``colour``), joints as dots."""
    segs = scene.skeleton.segments
    colours = colour if colour is not None else scene.bone_colours
    ax.add_collection3d(
        Line3DCollection(_bones(pose, segs, scene.up), colors=colours, linewidths=width, alpha=alpha)
    )
    if joints:
        p = _to_plot(pose[list(scene.predicted)], scene.up)
        jc = colour if colour is not None else scene.joint_colours
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=4, c=jc, alpha=alpha, depthshade=False, linewidths=0)


def _draw_samples(ax: object, scene: ForecastScene, frame: int) -> None:
    """All samples of one frame as thin translucent skeletons (one collection)."""
    segs = scene.skeleton.segments
    lines = np.concatenate([_bones(s, segs, scene.up) for s in scene.samples[:, frame]])
    colours = np.tile(scene.bone_colours[:, :3], (scene.samples.shape[0], 1))
    alpha = float(np.clip(6.0 / scene.samples.shape[0], 0.04, 0.5))
    ax.add_collection3d(Line3DCollection(lines, colors=colours, linewidths=0.6, alpha=alpha))


def _draw_partner(ax: object, scene: ForecastScene, index: int) -> None:
    """Partner / robot nodes at window index ``index`` (0 = first observed frame), green."""
    if scene.partner is None:
        return
    p = _to_plot(scene.partner[index], scene.up)
    if scene.partner_segments:
        lines = link_ends(p, scene.partner_segments)
        ax.add_collection3d(Line3DCollection(lines, colors=sc.PARTNER_COLOUR, linewidths=3.0))
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=10, c=sc.PARTNER_COLOUR, depthshade=False)


def _draw_boundaries(ax: object, scene: ForecastScene, bounds: Boundaries, frame: int) -> None:
    """Ellipsoids of the predicted joints and tubes of the bones at one future frame, one collection
    (so that matplotlib sorts their depth together), translucent, coloured by side."""
    verts, faces = surface_mesh(bounds.ellipsoids, n_theta=14, n_phi=7)  # (T, Jp, V, 3), (F, 3)
    tri = _to_plot(verts[frame], scene.up)[:, faces]  # (Jp, F, 3, 3)
    jcol = np.repeat(with_alpha(scene.joint_colours, 0.30), faces.shape[0], axis=0)
    verts_t, tris_t, seg_of = tube_mesh(bounds.tubes, frame, n_theta=14)
    tube_tri = _to_plot(verts_t, scene.up)[tris_t]  # (F_t, 3, 3)
    tcol = with_alpha(scene.tube_colours, 0.16)[seg_of[tris_t[:, 0]]]
    polys = [*tri.reshape(-1, 3, 3), *tube_tri]
    ax.add_collection3d(
        Poly3DCollection(polys, facecolors=np.concatenate([jcol, tcol]), edgecolor="none", linewidths=0)
    )


def _legend_handles(scene: ForecastScene, bounds: Boundaries | None) -> list:
    handles = [
        Line2D([], [], color=sc.SIDE_COLOURS["left"], lw=2.5, label="left limbs"),
        Line2D([], [], color=sc.SIDE_COLOURS["right"], lw=2.5, label="right limbs"),
        Line2D([], [], color=sc.SIDE_COLOURS["centre"], lw=2.5, label="spine and head"),
        Line2D([], [], color=sc.TRUTH_OVERLAY_COLOUR, lw=2.5, label="ground truth (behind forecasts)"),
    ]
    if bounds is not None:
        recal = ", recalibrated" if bounds.recalibrated else ""
        handles.append(
            Patch(
                facecolor=sc.rgba(sc.SIDE_COLOURS["left"], 0.3),
                label=f"p = {bounds.p:g} ellipsoid / tube{recal}",
            )
        )
        handles.append(Line2D([], [], ls="", marker="o", ms=4, color="black", label="true joint position"))
    if scene.partner is not None:
        handles.append(Line2D([], [], color=sc.PARTNER_COLOUR, lw=3, label="robot / partner"))
    handles.append(Patch(facecolor=(0.80, 0.78, 0.72, 0.6), label="ground plane (250 mm grid)"))
    return handles


def _ms(ms: float) -> str:
    return f"{ms:.0f} ms"


def _joint_errors(scene: ForecastScene, pose: np.ndarray, frame: int) -> float:
    """Mean joint error (mm) of a ``(J, 3)`` forecast pose over the predicted joints at ``frame``."""
    from detgn.metrics import mpjpe_at_frame

    pred = list(scene.predicted)
    return float(mpjpe_at_frame(pose[None, None, pred], scene.truth[None, frame : frame + 1, pred])[0])


def _source(scene: ForecastScene) -> str:
    """What the scene's samples are drawn from, for a picture's label."""
    if scene.predictive is not None and scene.predictive.source == "heads":
        return "members' Gaussians"
    return "MC dropout, all members"


def forecast_grid(
    scene: ForecastScene,
    bounds: Boundaries,
    frames: list[int],
    path: Path,
    *,
    elev: float = 12.0,
    azim: float = -60.0,
    dpi: int = 110,
) -> Path:
    """The paper's Fig. 4 layout as a PNG: rows ground truth, mean forecast, samples, uncertainty
    boundary; one column per future frame in ``frames`` (0-based).

    Args:
        scene: the window (mm); bounds: its boundaries (:func:`detgn.viz.scene.boundaries`).
        frames: future frame indices, e.g. ``[1, 9, 17, 24]`` for 80, 400, 720, 1000 ms at 25 fps.
        path: the PNG to write. elev, azim: camera angles (degrees). dpi: resolution.
    Returns:
        ``path``.
    """
    for f in frames:
        if not 0 <= f < scene.output_frames:
            raise ValueError(f"frame {f} outside the forecast's {scene.output_frames} frames")
    view = _view(scene, elev, azim)
    rows = 4
    cols = len(frames)
    k = scene.samples.shape[0]
    fig = Figure(figsize=(3.0 * cols + 1.2, 3.0 * rows + 1.6), dpi=dpi)
    row_names = [
        "ground truth",
        "mean forecast\n(ensemble, dropout off)",
        f"{k} trajectory samples\n({_source(scene)})",
        f"p = {bounds.p:g} boundary\n(joint ellipsoids, bone tubes)",
    ]
    pred = list(scene.predicted)
    for c, f in enumerate(frames):
        for r in range(rows):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1, projection="3d", computed_zorder=False)
            _setup_axes(ax, view, ticks=(r == rows - 1 and c == 0))
            _draw_ground(ax, view)
            _draw_partner(ax, scene, scene.input_frames + f)
            if r == 0:
                _draw_pose(ax, scene, scene.truth[f])
                ax.set_title(
                    f"+{_ms(scene.horizon_ms(f))} (frame {f + 1}/{scene.output_frames})", fontsize=10
                )
            elif r == 1:
                _draw_pose(ax, scene, scene.truth[f], colour=sc.TRUTH_OVERLAY_COLOUR, width=1.5, joints=False)
                _draw_pose(ax, scene, scene.mean[f])
                ax.set_title(
                    f"mean joint error {_joint_errors(scene, scene.mean[f], f):.0f} mm", fontsize=9, pad=-4
                )
            elif r == 2:
                _draw_pose(ax, scene, scene.truth[f], colour=sc.TRUTH_OVERLAY_COLOUR, width=1.5, joints=False)
                _draw_samples(ax, scene, f)
                spread = np.linalg.norm(scene.samples[:, f, pred] - scene.mean[f, pred], axis=-1).mean()
                ax.set_title(f"spread {spread:.0f} mm (mean distance to the mean)", fontsize=9, pad=-4)
            else:
                _draw_pose(ax, scene, scene.mean[f], width=1.0, joints=False, alpha=0.7)
                _draw_boundaries(ax, scene, bounds, f)
                truth = _to_plot(scene.truth[f, pred], scene.up)
                ax.scatter(*truth.T, s=5, c="black", depthshade=False, linewidths=0)
                from detgn.uncertainty.ellipsoid import ellipsoid_mahalanobis_sq

                d2 = ellipsoid_mahalanobis_sq(bounds.ellipsoids, scene.truth[None, :, pred])[0, f]
                inside = int((d2 <= bounds.ellipsoids.chi2).sum())
                ax.set_title(f"{inside}/{len(pred)} true joints inside", fontsize=9, pad=-4)
            if c == 0:
                ax.text2D(-0.12, 0.5, row_names[r], transform=ax.transAxes, rotation=90, fontsize=10,
                          va="center", ha="center")  # fmt: skip
    n, t = scene.input_frames, scene.output_frames
    fig.suptitle(
        f"{scene.title}\n{n} observed frames -> {t} forecast frames at {scene.fps:g} fps "
        f"({_ms(scene.horizon_ms(t - 1))}); positions in mm, global translation and rotation removed",
        fontsize=12,
    )
    fig.legend(handles=_legend_handles(scene, bounds), loc="lower center", ncol=4, fontsize=9, frameon=False)
    fig.subplots_adjust(left=0.05, right=0.99, top=0.92, bottom=0.075, wspace=0.0, hspace=0.14)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path


def forecast_gif(
    scene: ForecastScene,
    bounds: Boundaries,
    path: Path,
    *,
    elev: float = 12.0,
    azim: float = -60.0,
    dpi: int = 80,
    playback: float = 1.0,
) -> Path:
    """Animated GIF of the whole window, one frame per motion frame (``N + T`` frames): the observed
    frames, then the forecast. Panels: ground truth | mean forecast and samples | uncertainty boundary.

    Args:
        playback: speed relative to real time (1 = the data's fps).
    Returns:
        ``path``.
    """
    view = _view(scene, elev, azim)
    fig = Figure(figsize=(11.0, 4.6), dpi=dpi)
    axes = [fig.add_subplot(1, 3, i + 1, projection="3d", computed_zorder=False) for i in range(3)]
    fig.subplots_adjust(left=0.0, right=1.0, top=0.84, bottom=0.10, wspace=0.0)
    fig.legend(handles=_legend_handles(scene, bounds), loc="lower center", ncol=4, fontsize=8, frameon=False)
    names = [
        "ground truth",
        f"mean forecast + {scene.samples.shape[0]} samples",
        f"p = {bounds.p:g} boundary",
    ]
    writer = PillowWriter(fps=scene.fps * playback)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n, t = scene.input_frames, scene.output_frames
    pred = list(scene.predicted)
    title = fig.suptitle("", fontsize=11)
    for k, ax in enumerate(axes):
        _setup_axes(ax, view, ticks=False)
        _draw_ground(ax, view)
        ax.set_title(names[k], fontsize=10)
    static = [len(ax.collections) for ax in axes]  # the ground stays; the rest is redrawn per frame
    with writer.saving(fig, str(path), dpi):
        for i in tqdm(range(n + t), desc=f"animation {path.name}", unit="frame", leave=False):
            f = i - n  # future frame index, negative while observing
            for k, ax in enumerate(axes):
                for artist in ax.collections[static[k] :]:
                    artist.remove()
                _draw_partner(ax, scene, i)
                if f < 0:
                    _draw_pose(ax, scene, scene.observed[i])
                    continue
                if k == 0:
                    _draw_pose(ax, scene, scene.truth[f])
                elif k == 1:
                    _draw_pose(
                        ax, scene, scene.truth[f], colour=sc.TRUTH_OVERLAY_COLOUR, width=1.5, joints=False
                    )
                    _draw_samples(ax, scene, f)
                    _draw_pose(ax, scene, scene.mean[f])
                else:
                    _draw_pose(ax, scene, scene.mean[f], width=1.0, joints=False, alpha=0.7)
                    _draw_boundaries(ax, scene, bounds, f)
                    truth = _to_plot(scene.truth[f, pred], scene.up)
                    ax.scatter(*truth.T, s=5, c="black", depthshade=False, linewidths=0)
            if f < 0:
                when = f"observed frame {i + 1}/{n} ({(i + 1 - n) * 1000.0 / scene.fps:+.0f} ms)"
            else:
                err = _joint_errors(scene, scene.mean[f], f)
                when = f"forecast +{_ms(scene.horizon_ms(f))} (frame {f + 1}/{t}), mean error {err:.0f} mm"
            title.set_text(f"{scene.title}\n{when}")
            writer.grab_frame()
    return path


def error_vs_horizon(
    horizons_ms: list[float],
    curves: dict[str, list[float]],
    path: Path,
    title: str,
    *,
    thin: tuple[str, ...] = (),
) -> Path:
    """MPJPE (mm) against the horizon (ms), one line per forecaster.

    Args:
        horizons_ms: ``(H,)`` horizons. curves: ``{label: (H,) MPJPE in mm}``, drawn in order.
        thin: labels drawn as thin dashed lines (e.g. the ensemble's members).
        title: what was evaluated (data, windows, joints).
    """
    fig = Figure(figsize=(7.5, 4.8), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    styles = {"zero-velocity": ("#7f7f7f", "s"), "constant-velocity": ("#bcbd22", "^")}
    for label, values in curves.items():
        if label in thin:
            ax.plot(horizons_ms, values, ls="--", lw=1.0, marker=".", label=label, alpha=0.8)
        elif label in styles:
            col, mk = styles[label]
            ax.plot(horizons_ms, values, color=col, marker=mk, lw=1.8, label=label)
        else:
            ax.plot(horizons_ms, values, color="black", marker="o", lw=2.5, label=label)
    ax.set_xlabel("forecast horizon (ms after the last observed frame)")
    ax.set_ylabel("MPJPE at that frame (mm)")
    ax.set_xlim(0, max(horizons_ms) * 1.03)
    # a baseline that runs away (constant velocity) leaves the chart rather than squash the others
    tops = sorted(max(v) for v in curves.values())
    top = tops[-1] if len(tops) < 2 or tops[-1] < 1.3 * tops[-2] else tops[-2]
    ax.set_ylim(0, 1.1 * top)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=9)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def reliability(
    levels: np.ndarray,
    coverage: dict[float, np.ndarray],
    path: Path,
    title: str,
    *,
    recalibrated: dict[float, dict[float, float]] | None = None,
) -> Path:
    """Reliability diagram: empirical coverage of the level-``p`` ellipsoids against ``p``, per horizon.

    Args:
        levels: ``(L,)`` nominal levels ``p`` in (0, 1).
        coverage: ``{horizon_ms: (L,) fraction of true joint positions inside}``.
        recalibrated: optional ``{horizon_ms: {p: coverage}}`` after recalibration (drawn as squares).
        title: what was evaluated.
    """
    import matplotlib as mpl

    fig = Figure(figsize=(6.4, 6.0), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0, 1], [0, 1], color="black", ls=":", lw=1.2, label="perfectly calibrated")
    ax.plot([], [], color="grey", lw=1.8, label="lines: the model's own ellipsoids")
    cmap = mpl.colormaps["viridis"]
    hz = sorted(coverage)
    for i, ms in enumerate(hz):
        col = cmap(i / max(len(hz) - 1, 1))
        ax.plot(levels, coverage[ms], color=col, lw=1.8, label=f"+{ms:.0f} ms")
        if recalibrated and ms in recalibrated:
            ps = sorted(recalibrated[ms])
            ax.plot(ps, [recalibrated[ms][p] for p in ps], ls="", marker="s", ms=5, color=col,
                    markeredgecolor="black", markeredgewidth=0.5)  # fmt: skip
    if recalibrated:
        ax.plot(
            [], [], ls="", marker="s", color="white", markeredgecolor="black", label="squares: recalibrated"
        )
    ax.set_xlim(0, 1.01)
    ax.set_ylim(0, 1.02)
    ax.set_aspect("equal")
    ax.set_xlabel("nominal level p of the joint ellipsoid")
    ax.set_ylabel("empirical coverage (fraction of true joints inside)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", title="horizon", title_fontsize=8)
    ax.set_title(title, fontsize=10)
    ax.text(0.97, 0.03, "below the diagonal: overconfident\nabove: too cautious", fontsize=8,
            ha="right", va="bottom", transform=ax.transAxes, color="#555555")  # fmt: skip
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path
