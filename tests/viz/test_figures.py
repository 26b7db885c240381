"""Pictures of a scene (:mod:`detgn.viz.figures`): the grid PNG and GIF, partner nodes."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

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
