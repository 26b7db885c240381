"""Headless matplotlib pictures of a forecast: the paper-style grid, an animated GIF, error and
reliability plots.

Figures are built on :class:`matplotlib.figure.Figure` directly (Agg canvas, no pyplot, no display, no
global backend switch); the GIF is written by Pillow (:class:`matplotlib.animation.PillowWriter`), so
no ffmpeg is needed. Every 3D panel of one picture shares the same limits, equal axes (a millimetre is
as long along every axis) and a ground plane under the lowest foot of the window, and the data's
vertical axis (``ForecastScene.up``) is drawn upwards; every panel of the grid has the same ticks and
axis labels (mm, data axes, the vertical one marked ``up``). :func:`grid_figure` and
:func:`error_figure` return the figures that :func:`forecast_grid` and :func:`error_vs_horizon` write.
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.animation import PillowWriter
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator
from matplotlib.transforms import Bbox
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
from tqdm import tqdm

from detgn.fileio import atomic_named_path
from detgn.uncertainty.ellipsoid import surface_mesh
from detgn.viz import scene as sc
from detgn.viz.scene import Boundaries, ForecastScene, link_ends, tube_mesh, with_alpha

if TYPE_CHECKING:
    from matplotlib.typing import ColorType
    from mpl_toolkits.mplot3d.axes3d import Axes3D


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


def axis_labels(up: str) -> tuple[str, str, str]:
    """Labels of the plot's x, y and z axes (z up): the data axis each one shows, with its sign, in mm;
    the vertical one marked ``up`` (e.g. ``("x (mm)", "-z (mm)", "y, up (mm)")`` for ``up="y"``)."""
    rot = sc.z_up_rotation(up)  # each row holds one +-1: plot axis i = sign * data axis j
    labels = []
    for i, row in enumerate(rot):
        j = int(np.flatnonzero(row)[0])
        sign = "-" if row[j] < 0 else ""
        labels.append(f"{sign}{'xyz'[j]}{', up' if i == 2 else ''} (mm)")
    return labels[0], labels[1], labels[2]


def _setup_axes(ax: Axes3D, view: _View, labels: tuple[str, str, str] | None) -> None:
    """Limits, equal axes, camera; axis lines, ticks and the ``labels`` (:func:`axis_labels`), or none
    when ``labels`` is None (the animation's panels: the ground grid gives the scale, and ticks are slow
    to draw)."""
    c, h, v = view.centre, view.half_h, view.half_v
    ax.set_xlim(c[0] - h, c[0] + h)
    ax.set_ylim(c[1] - h, c[1] + h)
    ax.set_zlim(view.floor, view.floor + 2 * v)
    ax.set_box_aspect((h, h, v), zoom=1.15)  # equal axes: a millimetre is as long along x, y and z
    ax.view_init(elev=view.elev, azim=view.azim)
    ax.set_proj_type("ortho")
    if labels is None:
        ax.set_axis_off()
        return
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_pane_color((1.0, 1.0, 1.0, 0.0))
        axis._axinfo["grid"]["color"] = (0.88, 0.88, 0.88, 1.0)
        axis.set_major_locator(MaxNLocator(3))
    ax.tick_params(labelsize=6, pad=0)
    ax.set_xlabel(labels[0], fontsize=7, labelpad=-8)
    ax.set_ylabel(labels[1], fontsize=7, labelpad=-4)
    ax.set_zlabel(labels[2], fontsize=7, labelpad=-8)


def _draw_ground(ax: Axes3D, view: _View) -> None:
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
    ax: Axes3D,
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


def _draw_samples(ax: Axes3D, scene: ForecastScene, frame: int) -> None:
    """All samples of one frame as thin translucent skeletons (one collection)."""
    segs = scene.skeleton.segments
    lines = np.concatenate([_bones(s, segs, scene.up) for s in scene.samples[:, frame]])
    colours = np.tile(scene.bone_colours[:, :3], (scene.samples.shape[0], 1))
    alpha = float(np.clip(6.0 / scene.samples.shape[0], 0.04, 0.5))
    ax.add_collection3d(Line3DCollection(lines, colors=colours, linewidths=0.6, alpha=alpha))


def _draw_partner(ax: Axes3D, scene: ForecastScene, index: int) -> None:
    """Partner / robot nodes at window index ``index`` (0 = first observed frame), green."""
    if scene.partner is None:
        return
    p = _to_plot(scene.partner[index], scene.up)
    if scene.partner_segments:
        lines = link_ends(p, scene.partner_segments)
        ax.add_collection3d(Line3DCollection(lines, colors=sc.PARTNER_COLOUR, linewidths=3.0))
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=10, c=sc.PARTNER_COLOUR, depthshade=False)


def _draw_boundaries(ax: Axes3D, scene: ForecastScene, bounds: Boundaries, frame: int) -> None:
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


def _label(bounds: Boundaries, label: str | None) -> str:
    """``label``, or what ``bounds`` says of itself (:func:`detgn.viz.scene.boundary_label`)."""
    return label if label is not None else sc.boundary_label(bounds.p, "" if bounds.recalibrated else None)


def _legend_handles(
    scene: ForecastScene, bounds: Boundaries | None, label: str | None = None
) -> list[Artist]:
    handles: list[Artist] = [
        Line2D([], [], color=sc.SIDE_COLOURS["left"], lw=2.5, label="left limbs"),
        Line2D([], [], color=sc.SIDE_COLOURS["right"], lw=2.5, label="right limbs"),
        Line2D([], [], color=sc.SIDE_COLOURS["centre"], lw=2.5, label="spine and head"),
        Line2D([], [], color=sc.TRUTH_OVERLAY_COLOUR, lw=2.5, label="ground truth (behind forecasts)"),
    ]
    if bounds is not None:
        handles.append(Patch(facecolor=sc.rgba(sc.SIDE_COLOURS["left"], 0.3), label=_label(bounds, label)))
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
        return "members' Gaussians" if scene.predictive.dof is None else "members' Student-t"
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
    label: str | None = None,
) -> Path:
    """Write :func:`grid_figure` as a PNG to ``path``; returns ``path``."""
    fig = grid_figure(scene, bounds, frames, elev=elev, azim=azim, dpi=dpi, label=label)
    with atomic_named_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    return Path(path)


def grid_figure(
    scene: ForecastScene,
    bounds: Boundaries,
    frames: list[int],
    *,
    elev: float = 12.0,
    azim: float = -60.0,
    dpi: int = 110,
    label: str | None = None,
) -> Figure:
    """The paper's Fig. 4 layout: rows ground truth, mean forecast, samples, uncertainty boundary; one
    column per future frame in ``frames`` (0-based). Every panel has the same limits, ticks and axis
    labels (:func:`axis_labels`).

    Args:
        scene: the window (mm); bounds: its boundaries (:func:`detgn.viz.scene.boundaries`).
        frames: future frame indices, e.g. ``[1, 9, 17, 24]`` for 80, 400, 720, 1000 ms at 25 fps.
        elev, azim: camera angles (degrees). dpi: resolution.
        label: what the boundary row draws, its name and legend entry (default: raw or recalibrated, as
            ``bounds`` says; :func:`detgn.viz.render.render` adds how and the coverage it was scored at).
    """
    for f in frames:
        if not 0 <= f < scene.output_frames:
            raise ValueError(f"frame {f} outside the forecast's {scene.output_frames} frames")
    view = _view(scene, elev, azim)
    labels = axis_labels(scene.up)
    label = _label(bounds, label)
    rows = 4
    cols = len(frames)
    k = scene.samples.shape[0]
    fig = Figure(figsize=(3.0 * cols + 1.2, 3.3 * rows + 1.9), dpi=dpi)
    row_names = [
        "ground truth",
        "mean forecast\n(ensemble, dropout off)",
        f"{k} trajectory samples\n({_source(scene)})",
        textwrap.fill(label, 34),
    ]
    pred = list(scene.predicted)
    for c, f in enumerate(frames):
        for r in range(rows):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1, projection="3d", computed_zorder=False)
            _setup_axes(ax, view, labels)
            _draw_ground(ax, view)
            _draw_partner(ax, scene, scene.input_frames + f)
            _draw_grid_panel(ax, scene, bounds, r, f, pred)
            if c == 0:
                ax.text2D(-0.12, 0.5, row_names[r], transform=ax.transAxes, rotation=90, fontsize=10,
                          va="center", ha="center")  # fmt: skip
    n, t = scene.input_frames, scene.output_frames
    title = fig.suptitle(
        f"{scene.title}\n{n} observed frames -> {t} forecast frames at {scene.fps:g} fps "
        f"({_ms(scene.horizon_ms(t - 1))}); positions in mm, global translation and rotation removed",
        fontsize=12,
    )
    handles = _legend_handles(scene, bounds, label)
    legend = fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=9, frameon=False)
    fig.subplots_adjust(left=0.05, right=0.99, top=0.93, bottom=0.08, wspace=0.05, hspace=0.3)
    _fit_panels(fig, (title, legend))
    return fig


def _draw_grid_panel(
    ax: Axes3D, scene: ForecastScene, bounds: Boundaries, row: int, f: int, pred: list[int]
) -> None:
    """Panel ``row`` of :func:`grid_figure`'s column of future frame ``f``: the truth, the mean over the
    truth, the samples over the truth, or the boundaries with the truth's joints (``pred``: the predicted
    joints), each titled with its number."""
    if row == 0:
        _draw_pose(ax, scene, scene.truth[f])
        ax.set_title(f"+{_ms(scene.horizon_ms(f))} (frame {f + 1}/{scene.output_frames})", fontsize=10)
    elif row == 1:
        _draw_pose(ax, scene, scene.truth[f], colour=sc.TRUTH_OVERLAY_COLOUR, width=1.5, joints=False)
        _draw_pose(ax, scene, scene.mean[f])
        ax.set_title(f"mean joint error {_joint_errors(scene, scene.mean[f], f):.0f} mm", fontsize=9, pad=-4)
    elif row == 2:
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


def _fit_panels(fig: Figure, centred: tuple = (), pad: float = 0.08, tries: int = 4) -> None:
    """Widen ``fig`` to hold its ``centred`` artists (title, legend: few columns leave them wider than the
    panels), then narrow the margins of its panels and widen the gaps between its columns until all each
    panel draws (axis labels, ticks, row names) lies at least ``pad`` inches inside the figure and clear
    of the next column: where a 3D panel's labels fall depends on the data's box and the camera, and they
    can reach past the figure's edge or under the neighbouring panel."""
    renderer = FigureCanvasAgg(fig).get_renderer()  # the canvas PNGs are written with
    fig.draw_without_rendering()  # lays out the legend, whose extent is read next
    widest = max((a.get_window_extent(renderer).width / fig.dpi for a in centred), default=0.0)
    width, height = fig.get_size_inches()
    if widest + 2 * pad > width:
        fig.set_size_inches(widest + 2 * pad, height)
    for _ in range(tries):
        fig.draw_without_rendering()  # places the 3D panels' labels, which the extents below read
        boxes = {ax: b for ax in fig.axes if (b := ax.get_tightbbox(renderer)) is not None}  # pixels
        box = Bbox.union(list(boxes.values()))
        width, height = fig.bbox.width, fig.bbox.height
        grow = pad * fig.dpi
        left, right = max(grow - box.x0, 0.0) / width, max(box.x1 - (width - grow), 0.0) / width
        low, high = max(grow - box.y0, 0.0) / height, max(box.y1 - (height - grow), 0.0) / height
        overlap = max(_column_overlap(boxes) + grow, 0.0) / min(ax.bbox.width for ax in boxes)
        if not any((left, right, low, high, overlap)):
            return
        sp = fig.subplotpars
        fig.subplots_adjust(left=sp.left + left, right=sp.right - right, bottom=sp.bottom + low,
                            top=sp.top - high, wspace=sp.wspace + overlap)  # fmt: skip


def _column_overlap(boxes: dict[Axes, Bbox]) -> float:
    """How far (pixels) a panel's drawing reaches into the next column's, at most over the rows (negative:
    the gap left)."""
    by_cell = {(spec.rowspan.start, spec.colspan.start): b for ax, b in boxes.items()
               if (spec := ax.get_subplotspec()) is not None}  # fmt: skip
    gaps = [b.x1 - by_cell[(r, c + 1)].x0 for (r, c), b in by_cell.items() if (r, c + 1) in by_cell]
    return max(gaps, default=-np.inf)


def forecast_gif(
    scene: ForecastScene,
    bounds: Boundaries,
    path: Path,
    *,
    elev: float = 12.0,
    azim: float = -60.0,
    dpi: int = 80,
    playback: float = 1.0,
    label: str | None = None,
) -> Path:
    """Animated GIF of the whole window, one frame per motion frame (``N + T`` frames): the observed
    frames, then the forecast. Panels: ground truth | mean forecast and samples | uncertainty boundary.

    Args:
        playback: speed relative to real time (1 = the data's fps).
        label: what the boundary panel draws (as :func:`grid_figure`'s).
    Returns:
        ``path``.
    """
    view = _view(scene, elev, azim)
    fig = Figure(figsize=(11.0, 4.6), dpi=dpi)
    axes = [fig.add_subplot(1, 3, i + 1, projection="3d", computed_zorder=False) for i in range(3)]
    fig.subplots_adjust(left=0.0, right=1.0, top=0.84, bottom=0.13, wspace=0.0)
    label = _label(bounds, label)
    handles = _legend_handles(scene, bounds, label)
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, frameon=False)
    names = [
        "ground truth",
        f"mean forecast + {scene.samples.shape[0]} samples",
        textwrap.fill(label, 44),
    ]
    # matplotlib's stub says int; Pillow takes a fractional frame rate (a slowed-down 25 fps clip)
    writer = PillowWriter(fps=scene.fps * playback)  # type: ignore[arg-type]
    path = Path(path)
    n, t = scene.input_frames, scene.output_frames
    pred = list(scene.predicted)
    title = fig.suptitle("", fontsize=11)
    for k, ax in enumerate(axes):
        _setup_axes(ax, view, None)
        _draw_ground(ax, view)
        ax.set_title(names[k], fontsize=10)
    static = [len(ax.collections) for ax in axes]  # the ground stays; the rest is redrawn per frame
    with atomic_named_path(path) as tmp, writer.saving(fig, str(tmp), dpi):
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
    horizons_ms: Sequence[float],
    curves: dict[str, list[float]],
    path: Path,
    title: str,
    *,
    thin: tuple[str, ...] = (),
) -> Path:
    """Write :func:`error_figure` as a PNG to ``path``; returns ``path``."""
    fig = error_figure(horizons_ms, curves, title, thin=thin)
    with atomic_named_path(path) as tmp:
        fig.savefig(tmp)
    return Path(path)


def error_figure(
    horizons_ms: Sequence[float], curves: dict[str, list[float]], title: str, *, thin: tuple[str, ...] = ()
) -> Figure:
    """MPJPE (mm) against the horizon (ms), one line per forecaster. A curve that runs away (constant
    velocity) leaves the chart rather than squash the others; where it is off the chart a triangle on the
    top edge marks it, with its value (mm) under it.

    Args:
        horizons_ms: ``(H,)`` horizons. curves: ``{label: (H,) MPJPE in mm}``, drawn in order.
        thin: labels drawn as thin dashed lines (e.g. the ensemble's members).
        title: what was evaluated (data, windows, joints).
    """
    fig = Figure(figsize=(7.5, 4.8), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    styles = {"zero-velocity": ("#7f7f7f", "s"), "constant-velocity": ("#bcbd22", "^")}
    colours: dict[str, ColorType] = {}
    for label, values in curves.items():
        style: dict[str, Any]
        if label in thin:
            style = dict(ls="--", lw=1.0, marker=".", alpha=0.8)
        elif label in styles:
            style = dict(color=styles[label][0], marker=styles[label][1], lw=1.8)
        else:
            style = dict(color="black", marker="o", lw=2.5)
        (line,) = ax.plot(horizons_ms, values, label=label, **style)
        colours[label] = line.get_color()
    ax.set_xlabel("forecast horizon (ms after the last observed frame)")
    ax.set_ylabel("MPJPE at that frame (mm)")
    ax.set_xlim(0, max(horizons_ms) * 1.03)
    tops = sorted(max(v) for v in curves.values())
    top = 1.1 * (tops[-1] if len(tops) < 2 or tops[-1] < 1.3 * tops[-2] else tops[-2])
    ax.set_ylim(0, top)
    off_chart = [_mark_off_chart(ax, horizons_ms, v, colours[k], top) for k, v in curves.items()]
    handles = ax.get_legend_handles_labels()[0]
    if any(off_chart):
        handles.append(Line2D([], [], ls="", marker="^", color="#555555", label="off the chart (value, mm)"))
    ax.grid(alpha=0.3)
    ax.legend(handles=handles, fontsize=9)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def _mark_off_chart(
    ax: Axes, horizons_ms: Sequence[float], values: list[float], colour: ColorType, top: float
) -> bool:
    """Triangles on the top edge (y = ``top``, mm) where ``values`` exceed it, each value written under its
    triangle; returns whether there were any."""
    x, v = np.asarray(horizons_ms, np.float64), np.asarray(values, np.float64)
    off = v > top
    if not off.any():
        return False
    marker: dict[str, Any] = dict(
        ls="", marker="^", ms=8, markeredgecolor="black", markeredgewidth=0.5, zorder=5
    )
    ax.plot(x[off], np.full(off.sum(), top), color=colour, clip_on=False, gid="off-chart", **marker)
    for xi, vi in zip(x[off], v[off], strict=True):
        text: dict[str, Any] = dict(ha="center", va="top", fontsize=7, color="#333333", gid="off-chart")
        ax.annotate(f"{vi:.0f}", (xi, top), xytext=(0, -8), textcoords="offset points", **text)
    return True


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
    with atomic_named_path(path) as tmp:
        fig.savefig(tmp)
    return Path(path)
