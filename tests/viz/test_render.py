"""Rendering windows of a forecaster (:mod:`detgn.viz.render`): every picture and a consistent JSON, also
through ``detgn viz`` on a file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from detgn.cli import main
from detgn.demo import demo_clip_path, shipped_model_path
from detgn.viz.render import VizOptions, render, thin_windows
from viz.conftest import NoisyZeroVelocity


def test_render_writes_every_picture_and_consistent_json(clip_windows, tmp_path):
    small = thin_windows(clip_windows, 24)
    assert sum(len(s) for _, s in small.starts["walking"]) == 24
    res = render(
        NoisyZeroVelocity(),
        clip_windows,
        "walking",
        5,
        tmp_path,
        VizOptions(samples=3, gif=False, max_windows=24),
    )
    for kind in ("grid", "errors", "reliability", "model_json", "zero-velocity_json"):
        assert res.files[kind].is_file() and res.files[kind].stat().st_size > 1000, kind
    with Image.open(res.files["reliability"]) as img:
        assert img.format == "PNG"
    model = json.loads(res.files["model_json"].read_text())
    zv = json.loads(res.files["zero-velocity_json"].read_text())
    assert sum(model["windows"].values()) == sum(zv["windows"].values()) == 24
    assert set(model["coverage"]) == {"0.5", "0.9", "0.95", "0.99"} and len(model["members"]) == 2
    # the noisy copy of the last pose is worse than the last pose itself
    assert np.all(np.array(model["mpjpe_mm"]["25"]["average"]) > np.array(zv["mpjpe_mm"]["25"]["average"]))
    with pytest.raises(ValueError, match="window 999"):
        render(NoisyZeroVelocity(), clip_windows, "walking", 999, tmp_path, VizOptions(samples=2, gif=False))


@pytest.mark.parametrize(
    ("model", "recalibration"),
    [
        (str(shipped_model_path()), "cross-fitted over 2 folds"),  # a bare weights file: no calibration.json
        ("cmu-demo-10-25", "stored with the model"),  # the name: the shipped calibration (fitted on val)
    ],
    ids=["weights-file", "shipped-name"],
)
def test_viz_cli_on_a_file(tmp_path, model, recalibration):
    out = tmp_path / "viz"
    clip = str(demo_clip_path())
    main(["viz", "--model", model, "--dataset", "cmu", "--file", clip, "--window", "3", "--samples", "2",
          "--no-gif", "--max-windows", "16", "--out", str(out)])  # fmt: skip
    for name in ("forecast_grid.png", "error_vs_horizon.png", "reliability.png", "de-tgn.json"):
        assert (out / name).is_file(), name
    result = json.loads((out / "de-tgn.json").read_text())
    assert sum(result["windows"].values()) == 16 and result["recalibration"] == recalibration
