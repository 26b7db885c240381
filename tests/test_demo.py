"""The demo (:mod:`detgn.demo`) end to end on the shipped clip and model: tables, JSON and pictures in
``./detgn-demo/`` by default, listed as ``detgn viz`` lists them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from detgn.cli import DemoConfig
from detgn.demo import DEFAULT_OUT, run_demo
from detgn.model.ensemble import DEFAULT_DRAWS


def test_demo_end_to_end_on_the_shipped_assets(tmp_path, capsys, monkeypatch):
    assert DemoConfig().out == DEFAULT_OUT == Path("detgn-demo")  # the CLI's default is the library's
    monkeypatch.chdir(tmp_path)
    res = run_demo(gif=False, max_windows=24)  # the shipped model has covariance heads: S = 0
    out = capsys.readouterr().out
    assert "zero-velocity" in out and "DE-TGN (ensemble mean)" in out and "recalibrated" in out
    folder = tmp_path / DEFAULT_OUT
    model = json.loads((folder / "de-tgn.json").read_text())
    zv = json.loads((folder / "zero-velocity.json").read_text())
    assert model["recalibration"] == "stored with the model"
    assert model["windows"] == zv["windows"] == {"walking": 24}
    # the trained ensemble beats repeating the last pose at the long horizons of a held-out clip
    assert model["mpjpe_mm"]["25"]["average"][-1] < zv["mpjpe_mm"]["25"]["average"][-1]
    for name in ("forecast_grid.png", "error_vs_horizon.png", "reliability.png"):
        with Image.open(folder / name) as img:
            assert img.format == "PNG"
    assert res.scene.predictive.source == "heads" and model["predictive"] == "heads"
    assert res.scene.samples.shape[0] == 3 * DEFAULT_DRAWS  # trajectories drawn from the members' Gaussians
    # every written file is listed, one "kind  path" line each
    assert len(res.files) >= 6 and f"{res.listing()}\n" in out
    for kind, file in res.files.items():
        assert file.parent == DEFAULT_OUT and (tmp_path / file).is_file(), kind
        assert f"{kind:<24} {file}\n" in out
    # it draws the stored recalibration, the one its table prints, and says so
    assert f"drawn: {res.drawn.label}\n" in out and res.drawn.recalibration == "stored with the model"
    assert res.drawn.coverage == pytest.approx(np.mean(model["coverage_recalibrated"]["0.95"]))
