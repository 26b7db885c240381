"""Pictures of a scene (:mod:`detgn.viz.figures`): the grid PNG and GIF, partner nodes, the same labelled
axes on every grid panel, a boundary row that names what it draws, curves off the error plot marked."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from detgn.uncertainty.calibration import Calibration
from detgn.viz import figures
from detgn.viz.scene import boundaries
from viz.conftest import N, T


def _non_blank(img: Image.Image) -> float:
    """Fraction of pixels that are not (near) white."""
    a = np.asarray(img.convert("L"), dtype=np.float64)
    return float((a < 200).mean())


def test_grid_png_and_gif(scene, tmp_path):
    bounds = boundaries(scene, 0.95)
    png = figures.forecast_grid(scene, bounds, [1, 9, 24], tmp_path / "grid.png", dpi=50)
    with Image.open(png) as img:
        assert img.format == "PNG" and img.width > 300 and img.height > 400
        assert 0.01 < _non_blank(img) < 0.6  # something drawn, not a solid fill
    with pytest.raises(ValueError, match="frame 25"):
        figures.forecast_grid(scene, bounds, [25], tmp_path / "bad.png")
    # the animation has one frame per motion frame: observed, then forecast (a 3 + 4 frame cut, for speed)
    from dataclasses import replace

    short = replace(scene, observed=scene.observed[-3:], truth=scene.truth[:4], mean=scene.mean[:4],
                    members=scene.members[:, :4], samples=scene.samples[:, :4])  # fmt: skip
    gif = figures.forecast_gif(short, boundaries(short, 0.95), tmp_path / "f.gif", dpi=30)
    with Image.open(gif) as img:
        assert img.format == "GIF" and img.n_frames == 3 + 4
        assert img.info["duration"] == pytest.approx(1000 / 25, abs=1)


def test_partner_nodes_are_drawn_green(scene, tmp_path):
    from dataclasses import replace

    partner = np.zeros((N + T, 3, 3))
    partner[:, :, 0] = 600.0 + np.arange(3) * 150.0  # a 3-node arm beside the person
    with_partner = replace(scene, partner=partner, partner_segments=((0, 1), (1, 2)))
    bounds = boundaries(with_partner, 0.95)
    png = figures.forecast_grid(with_partner, bounds, [24], tmp_path / "p.png", dpi=50)
    rgb = np.asarray(Image.open(png).convert("RGB")).astype(int)
    green = (rgb[..., 1] > 120) & (rgb[..., 0] < 90) & (rgb[..., 2] < 90)
    assert green.sum() > 20
    png0 = figures.forecast_grid(scene, bounds, [24], tmp_path / "q.png", dpi=50)
    rgb0 = np.asarray(Image.open(png0).convert("RGB")).astype(int)
    assert ((rgb0[..., 1] > 120) & (rgb0[..., 0] < 90) & (rgb0[..., 2] < 90)).sum() < green.sum() / 4


def test_axis_labels_name_the_data_axes_and_the_vertical_one():
    assert figures.axis_labels("y") == ("x (mm)", "-z (mm)", "y, up (mm)")  # (x, y, z) -> (x, -z, y)
    assert figures.axis_labels("z") == ("x (mm)", "y (mm)", "z, up (mm)")
    assert figures.axis_labels("x") == ("y (mm)", "z (mm)", "x, up (mm)")


def test_every_grid_panel_has_the_same_labelled_axes(scene):
    fig = figures.grid_figure(scene, boundaries(scene, 0.95), [1, 9, 24], dpi=40)
    panels = [ax for ax in fig.axes if ax.name == "3d"]
    assert len(panels) == 4 * 3
    first = panels[0]
    for ax in panels:
        assert ax._axis3don  # Axes3D's own axis switch (set_axis_off in the animation)
        assert (ax.get_xlabel(), ax.get_ylabel(), ax.get_zlabel()) == ("x (mm)", "-z (mm)", "y, up (mm)")
        for axis, ref in zip(_axes(ax), _axes(first), strict=True):
            np.testing.assert_array_equal(axis.get_view_interval(), ref.get_view_interval())
            np.testing.assert_array_equal(axis.get_majorticklocs(), ref.get_majorticklocs())
            assert len(axis.get_majorticklocs()) >= 2


def _axes(ax) -> tuple:
    return ax.xaxis, ax.yaxis, ax.zaxis


def _boundary_row_name(fig) -> str:
    """The name of the grid's last row, as one line."""
    panel = [ax for ax in fig.axes if ax.name == "3d"][3]  # column 0 holds the first four panels
    return " ".join(panel.texts[0].get_text().split())


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for t in fig.legends[0].get_texts()]


def test_boundary_row_says_raw_or_recalibrated(scene):
    raw = boundaries(scene, 0.95)
    fig = figures.grid_figure(scene, raw, [24], dpi=40)
    assert _boundary_row_name(fig) == "p = 0.95 ellipsoids / tubes, raw (not recalibrated)"
    assert _boundary_row_name(fig) in _legend_texts(fig)
    scaled = boundaries(scene, 0.95, Calibration.from_json({"scale": {"0.95": [2.0] * T}}))
    fig = figures.grid_figure(scene, scaled, [24], dpi=40)
    assert _boundary_row_name(fig) == "p = 0.95 ellipsoids / tubes, recalibrated"
    label = (
        "p = 0.95 ellipsoids / tubes, recalibrated (stored with the model; coverage 0.950 on these 8 windows)"
    )
    fig = figures.grid_figure(scene, scaled, [24], dpi=40, label=label)
    assert _boundary_row_name(fig) == label and label in _legend_texts(fig)


def test_a_curve_off_the_error_plot_is_marked_with_its_values():
    hz = [80.0, 400.0, 720.0, 1000.0]
    curves = {
        "model": [15.0, 50.0, 75.0, 95.0],
        "zero-velocity": [38.0, 170.0, 265.0, 315.0],
        "constant-velocity": [16.0, 139.0, 400.0, 512.0],
    }
    ax = figures.error_figure(hz, curves, "test").axes[0]
    top = ax.get_ylim()[1]
    assert top == pytest.approx(1.1 * 315.0)  # the runaway baseline does not set the scale
    marks = [line for line in ax.lines if line.get_gid() == "off-chart"]
    assert len(marks) == 1 and marks[0].get_marker() == "^" and not marks[0].get_clip_on()
    np.testing.assert_array_equal(marks[0].get_xdata(), [720.0, 1000.0])
    np.testing.assert_array_equal(marks[0].get_ydata(), [top, top])
    cv = next(line for line in ax.lines if line.get_label() == "constant-velocity")
    assert marks[0].get_color() == cv.get_color()
    assert [t.get_text() for t in ax.texts if t.get_gid() == "off-chart"] == ["400", "512"]
    assert "off the chart (value, mm)" in [t.get_text() for t in ax.get_legend().get_texts()]
    # nothing off the chart: no marks, no legend entry
    close = {"model": curves["model"], "member 0": [16.0, 52.0, 80.0, 101.0]}
    ax = figures.error_figure(hz, close, "t", thin=("member 0",)).axes[0]
    assert not [a for a in [*ax.lines, *ax.texts] if a.get_gid() == "off-chart"]
    assert "off the chart (value, mm)" not in [t.get_text() for t in ax.get_legend().get_texts()]


def _outside(fig) -> list[str]:
    """The labels of ``fig`` (every panel's axis labels, titles and row names, the title and the legend's
    entries) whose drawn extent leaves the figure."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw_without_rendering()
    texts = [fig._suptitle, *fig.legends[0].get_texts()]
    for ax in fig.axes:
        texts += [ax.xaxis.label, ax.yaxis.label, ax.zaxis.label, ax.title, *ax.texts]
    box = fig.bbox
    out = []
    for t in texts:
        e = t.get_window_extent(renderer)
        if t.get_text() and (e.x0 < box.x0 or e.x1 > box.x1 or e.y0 < box.y0 or e.y1 > box.y1):
            out.append(t.get_text())
    return out


@pytest.mark.parametrize("case", ["h36m-like", "wide partner", "two columns"])
def test_no_grid_label_leaves_the_figure(scene, case):
    from dataclasses import replace

    frames = [1, 9, 17, 24]
    if case == "wide partner":  # a partner beside the person widens the box: the labels move outwards
        partner = np.zeros((N + T, 3, 3))
        partner[:, :, 0] = 900.0 + np.arange(3) * 300.0
        scene = replace(scene, partner=partner, partner_segments=((0, 1), (1, 2)))
    elif case == "two columns":  # the title and legend are wider than two panels
        frames = [1, 9]
    fig = figures.grid_figure(scene, boundaries(scene, 0.95), frames, dpi=60)
    labels = [ax.zaxis.label for ax in fig.axes if ax.name == "3d"]
    assert len(labels) == 4 * len(frames) and labels[-1].get_text() == "y, up (mm)"
    assert _outside(fig) == []
    # and the panels' drawings do not reach into the next column's
    renderer = fig.canvas.get_renderer()
    cells = {(ax.get_subplotspec().rowspan.start, ax.get_subplotspec().colspan.start): ax for ax in fig.axes}
    for (r, c), ax in cells.items():
        if (r, c + 1) in cells:
            assert ax.get_tightbbox(renderer).x1 < cells[(r, c + 1)].get_tightbbox(renderer).x0
