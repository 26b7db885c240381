"""The demo (:mod:`detgn.demo`) end to end on the shipped clip and model: tables, JSON and pictures."""

from __future__ import annotations

import json

from PIL import Image

from detgn.demo import run_demo
from detgn.model.ensemble import DEFAULT_DRAWS


def test_demo_end_to_end_on_the_shipped_assets(tmp_path, capsys):
    res = run_demo(tmp_path, gif=False, max_windows=24)  # the shipped model has covariance heads: S = 0
    out = capsys.readouterr().out
    assert "zero-velocity" in out and "DE-TGN (ensemble mean)" in out and "recalibrated" in out
    assert str(tmp_path) in out
    model = json.loads((tmp_path / "de-tgn.json").read_text())
    zv = json.loads((tmp_path / "zero-velocity.json").read_text())
    assert model["recalibration"] == "stored with the model"
    assert model["windows"] == zv["windows"] == {"walking": 24}
    # the trained ensemble beats repeating the last pose at the long horizons of a held-out clip
    assert model["mpjpe_mm"]["25"]["average"][-1] < zv["mpjpe_mm"]["25"]["average"][-1]
    for name in ("forecast_grid.png", "error_vs_horizon.png", "reliability.png"):
        with Image.open(tmp_path / name) as img:
            assert img.format == "PNG"
    assert res.scene.predictive.source == "heads" and model["predictive"] == "heads"
    assert res.scene.samples.shape[0] == 3 * DEFAULT_DRAWS  # trajectories drawn from the members' Gaussians
