"""Rendering windows of a forecaster (:mod:`detgn.viz.render`): every picture and a consistent JSON, also
through ``detgn viz`` on a file; the boundary row draws, names and prints the kind of boundary (raw or
recalibrated) whose coverage is reported."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest
from PIL import Image

from detgn.cli import main
from detgn.demo import demo_clip_path, shipped_calibration, shipped_model_path
from detgn.uncertainty.boundaries import Predictive
from detgn.uncertainty.calibration import conformal_scale
from detgn.uncertainty.report import UncertaintyCollector
from detgn.viz import figures
from detgn.viz.render import VizOptions, _stats_position, drawn_boundaries, render, thin_windows
from detgn.viz.scene import boundaries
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
    assert set(model["coverage"]) == {"0.5", "0.9", "0.95", "0.99", "0.995"} and len(model["members"]) == 2
    # the noisy copy of the last pose is worse than the last pose itself
    assert np.all(np.array(model["mpjpe_mm"]["25"]["average"]) > np.array(zv["mpjpe_mm"]["25"]["average"]))
    with pytest.raises(ValueError, match="window 999"):
        render(NoisyZeroVelocity(), clip_windows, "walking", 999, tmp_path, VizOptions(samples=2, gif=False))


class NoisyStudent(NoisyZeroVelocity):
    """:class:`NoisyZeroVelocity` whose predictive is a Student-t with 4 degrees of freedom (its own level-p
    regions are wider than ``chi2_3(p)``)."""

    def predictive(self, observed: np.ndarray, t: int, samples: int) -> Predictive:
        return replace(super().predictive(observed, t, samples), dof=np.full(t, 4.0))


@pytest.mark.parametrize("forecaster", [NoisyZeroVelocity, NoisyStudent], ids=["gaussian", "student-t"])
def test_the_pictures_show_the_reported_coverage(clip_windows, tmp_path, monkeypatch, forecaster):
    plotted, reliability = {}, figures.reliability

    def spy(levels, coverage, *args, **kwargs):
        plotted.update(levels=levels, coverage=coverage)
        return reliability(levels, coverage, *args, **kwargs)

    monkeypatch.setattr(figures, "reliability", spy)
    res = render(
        forecaster(), clip_windows, "walking", 5, tmp_path, VizOptions(samples=3, gif=False, max_windows=12)
    )
    model = res.model
    assert ("student_t_dof" in model) is (forecaster is NoisyStudent)
    # the reliability lines at p = 0.95 are the reported raw coverage, horizon by horizon
    at = int(np.flatnonzero(np.isclose(plotted["levels"], 0.95))[0])
    lines = [plotted["coverage"][ms][at] for ms in sorted(plotted["coverage"])]
    np.testing.assert_allclose(lines, model["coverage"]["0.95"])
    # the boundary row draws the recalibrated kind, at the reported recalibrated coverage
    assert res.drawn.recalibration == model["recalibration"] == "cross-fitted over 2 folds"
    assert res.drawn.coverage == pytest.approx(np.mean(model["coverage_recalibrated"]["0.95"]))


def test_stats_position_finds_the_drawn_window_among_the_thinned(clip_windows):
    stats = thin_windows(clip_windows, 24)
    every = clip_windows.starts["walking"][0][1]
    kept = stats.starts["walking"][0][1]
    for k, start in enumerate(kept):
        assert _stats_position(clip_windows, stats, "walking", int(np.flatnonzero(every == start)[0])) == k
    dropped = next(i for i, s in enumerate(every) if s not in kept)
    assert _stats_position(clip_windows, stats, "walking", dropped) is None


def _collector(target: np.ndarray, fold: np.ndarray) -> UncertaintyCollector:
    """Scores of ``N(0, 100 I)`` (mm^2) against ``target`` ``(W, T, J, 3)``: ``d2 = |target|^2 / 100``."""
    w, t, j, _ = target.shape
    zero = np.zeros_like(target)
    covariance = np.broadcast_to(100.0 * np.eye(3), (w, t, j, 3, 3))
    pred = Predictive(zero, zero, covariance, np.zeros((0, w, t, j, 3)), "heads")
    collector = UncertaintyCollector()
    collector.add(pred, target, fold, energy=False)
    return collector


def test_the_drawn_window_is_recalibrated_by_the_fold_without_it():
    from scipy.stats import chi2

    rng = np.random.default_rng(0)
    fold = np.arange(40) % 2
    target = 10.0 * rng.normal(size=(40, 3, 5, 3)) * np.array([1.0, 2.0, 3.0])[None, :, None, None]
    how = "cross-fitted over 2 folds"
    collector = _collector(target, fold)
    d2 = (target**2).sum(-1) / 100.0  # (W, T, J)
    cal, drawn = drawn_boundaries(collector, 1, 0.9, None, how, [0, 2])
    np.testing.assert_allclose(cal["scale"]["0.9"], conformal_scale(d2[fold == 0], (0.9,))[0.9])
    assert (drawn.p, drawn.recalibration, drawn.windows) == (0.9, how, 40)
    # the drawn window's fold does not fit its factors: inflating that fold's errors leaves them unchanged
    wider = np.where((fold == 1)[:, None, None, None], 3.0 * target, target)
    assert drawn_boundaries(_collector(wider, fold), 1, 0.9, None, how, [0, 2])[0] == cal
    assert drawn_boundaries(_collector(wider, fold), 0, 0.9, None, how, [0, 2])[0] != cal
    # raw: no factors, the coverage of the model's own level-p ellipsoids
    cal, drawn = drawn_boundaries(collector, 1, 0.9, None, how, [0, 2], recalibrate=False)
    assert cal is None and drawn.recalibration is None and "raw" in drawn.label
    assert drawn.coverage == pytest.approx((d2[:, [0, 2]] <= chi2.ppf(0.9, 3)).mean())
    # too few windows for the level (infinite factors): raw as well
    cal, drawn = drawn_boundaries(_collector(target[:4], fold[:4]), 1, 0.95, None, how, [0, 2])
    assert cal is None and drawn.recalibration is None
    # a stored calibration: its factors, whichever the fold
    stored = {"scale": {"0.9": [1.5, 2.0, 2.5]}}
    cal, drawn = drawn_boundaries(collector, 0, 0.9, stored, "stored with the model", [0, 2])
    assert cal == stored and drawn.recalibration == "stored with the model"
    factor = np.array([1.5, 2.0, 2.5])[None, :, None]
    assert drawn.coverage == pytest.approx((d2 <= factor * chi2.ppf(0.9, 3))[:, [0, 2]].mean())


_COVERAGE = re.compile(r"coverage (\d\.\d{3}) on these (\d+) windows")


@pytest.mark.parametrize(
    ("model", "flags", "recalibration", "drawn", "key"),
    [
        # a bare weights file: no calibration.json, the factors are cross-fitted over two folds
        (str(shipped_model_path()), [], "cross-fitted over 2 folds", "recalibrated", "coverage_recalibrated"),
        # the name: the shipped calibration (fitted on val)
        ("cmu-demo-10-25", [], "stored with the model", "recalibrated", "coverage_recalibrated"),
        ("cmu-demo-10-25", ["--no-draw-recalibrated"], "stored with the model", "raw", "coverage"),
    ],
    ids=["weights-file", "shipped-name", "shipped-name-raw"],
)
def test_viz_cli_on_a_file(tmp_path, capsys, monkeypatch, model, flags, recalibration, drawn, key):
    grids, grid = [], figures.forecast_grid

    def forecast_grid(scene, bounds, *args, **kwargs):
        grids.append((scene, bounds, kwargs["label"]))
        return grid(scene, bounds, *args, **kwargs)

    monkeypatch.setattr(figures, "forecast_grid", forecast_grid)
    out = tmp_path / "viz"
    clip = str(demo_clip_path())
    main(["viz", "--model", model, "--dataset", "cmu", "--file", clip, "--window", "3", "--samples", "2",
          "--no-gif", "--max-windows", "16", "--out", str(out), *flags])  # fmt: skip
    for name in ("forecast_grid.png", "error_vs_horizon.png", "reliability.png", "de-tgn.json"):
        assert (out / name).is_file(), name
    result = json.loads((out / "de-tgn.json").read_text())
    assert sum(result["windows"].values()) == 16 and result["recalibration"] == recalibration
    printed = capsys.readouterr().out
    assert f"grid                     {out / 'forecast_grid.png'}" in printed
    # the picture's boundary row is named by the printed line, with the coverage the JSON reports
    ((scene, bounds, label),) = grids
    line = next(s for s in printed.splitlines() if s.startswith("drawn: "))
    assert line == f"drawn: {label}"
    assert label.startswith(f"p = 0.95 ellipsoids / tubes, {drawn} (")
    assert ("not recalibrated" if drawn == "raw" else recalibration) in label
    value, windows = _COVERAGE.search(label).groups()
    assert float(value) == pytest.approx(np.mean(result[key]["0.95"]), abs=5e-4) and int(windows) == 16
    # and draws that kind of boundary
    assert bounds.recalibrated is (drawn == "recalibrated")
    if recalibration == "stored with the model" or drawn == "raw":
        stored = shipped_calibration() if drawn == "recalibrated" else None
        expected = boundaries(scene, 0.95, stored)
        np.testing.assert_allclose(bounds.ellipsoids.covariance, expected.ellipsoids.covariance, rtol=1e-12)
    else:  # factors fitted on the other fold: the drawn window is not scored with its own
        raw = boundaries(scene, 0.95).ellipsoids.covariance
        factor = (bounds.ellipsoids.covariance / raw)[..., 0, 0, 0]  # (T,)
        assert np.all(factor > 0) and not np.allclose(factor, 1.0)
