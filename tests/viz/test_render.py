"""Rendering windows of a forecaster (:mod:`detgn.viz.render`): every picture and a consistent JSON, also
through ``detgn viz`` on a file; the boundary row draws, names and prints the kind of boundary (raw or
recalibrated) whose coverage is reported."""

from __future__ import annotations

import json
import re
from dataclasses import replace

import numpy as np
import pytest
from conftest import write_arm_takes
from PIL import Image

from detgn.cli import main
from detgn.data.windows import thin_windows
from detgn.demo import demo_clip_path, shipped_calibration, shipped_model_path
from detgn.evaluate import score_windows
from detgn.uncertainty.boundaries import Predictive
from detgn.uncertainty.calibration import Calibration, conformal_scale
from detgn.uncertainty.report import UncertaintyCollector
from detgn.viz import figures
from detgn.viz.render import DrawnBoundaries, VizOptions, VizResult, _stats_position, drawn_scene, render
from detgn.viz.scene import boundaries
from viz.conftest import NoisyZeroVelocity


def _render(forecaster, tw, action: str, window: int, out, options: VizOptions) -> VizResult:
    """What ``detgn viz`` does: the drawn window's scene, the numbers (cross-fitted), the pictures."""
    scene = drawn_scene(forecaster, tw, action, window, options)
    scored = score_windows(forecaster, tw, forecaster.mc_samples(options.samples), None, options.max_windows)
    return render(scene, scored, tw, action, window, out, options)


def test_render_writes_every_picture_and_consistent_json(clip_windows, tmp_path):
    small = thin_windows(clip_windows, 24)
    assert sum(len(s) for _, s in small.starts["walking"]) == 24
    res = _render(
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
        drawn_scene(NoisyZeroVelocity(), clip_windows, "walking", 999, VizOptions(samples=2, gif=False))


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
    res = _render(
        forecaster(), clip_windows, "walking", 5, tmp_path, VizOptions(samples=3, gif=False, max_windows=12)
    )
    model = res.model.to_json()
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


def drawn_boundaries(collector, drawn_fold, p, calibration, how, frames, recalibrate=True):
    """What ``render`` draws for a window of ``drawn_fold``: the report's rule, then the boundary row."""
    from detgn.uncertainty.report import boundary_calibration

    cal, named, covered = boundary_calibration(
        collector, drawn_fold, p, calibration, how, frames, recalibrate
    )
    return cal, DrawnBoundaries(p, named, covered, len(collector.arrays()["d2"]))


def test_the_drawn_window_is_recalibrated_by_the_fold_without_it():
    from scipy.stats import chi2

    rng = np.random.default_rng(0)
    fold = np.arange(40) % 2
    target = 10.0 * rng.normal(size=(40, 3, 5, 3)) * np.array([1.0, 2.0, 3.0])[None, :, None, None]
    how = "cross-fitted over 2 folds"
    collector = _collector(target, fold)
    d2 = (target**2).sum(-1) / 100.0  # (W, T, J)
    cal, drawn = drawn_boundaries(collector, 1, 0.9, None, how, [0, 2])
    np.testing.assert_allclose(cal.scale[0.9], conformal_scale(d2[fold == 0], (0.9,))[0.9])
    assert (drawn.p, drawn.recalibration, drawn.windows) == (0.9, how, 40)
    # the drawn window's fold does not fit its factors: inflating that fold's errors leaves them unchanged
    wider = np.where((fold == 1)[:, None, None, None], 3.0 * target, target)
    same = drawn_boundaries(_collector(wider, fold), 1, 0.9, None, how, [0, 2])[0]
    other = drawn_boundaries(_collector(wider, fold), 0, 0.9, None, how, [0, 2])[0]
    np.testing.assert_array_equal(same.scale[0.9], cal.scale[0.9])
    assert not np.array_equal(other.scale[0.9], cal.scale[0.9])
    # raw: no factors, the coverage of the model's own level-p ellipsoids
    cal, drawn = drawn_boundaries(collector, 1, 0.9, None, how, [0, 2], recalibrate=False)
    assert cal is None and drawn.recalibration is None and "raw" in drawn.label
    assert drawn.coverage == pytest.approx((d2[:, [0, 2]] <= chi2.ppf(0.9, 3)).mean())
    # too few windows for the level (infinite factors): raw as well
    cal, drawn = drawn_boundaries(_collector(target[:4], fold[:4]), 1, 0.95, None, how, [0, 2])
    assert cal is None and drawn.recalibration is None
    # a stored calibration: its factors, whichever the fold
    stored = Calibration(scale={0.9: np.array([1.5, 2.0, 2.5])})
    cal, drawn = drawn_boundaries(collector, 0, 0.9, stored, "stored with the model", [0, 2])
    assert cal is not None and list(cal.scale) == [0.9] and drawn.recalibration == "stored with the model"
    np.testing.assert_array_equal(cal.scale[0.9], stored.scale[0.9])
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


def test_the_default_window_is_the_one_that_moves_most():
    from conftest import eval_windows, linear_motion

    from detgn.data.windows import moving_window

    motion = linear_motion(frames=200, speed=0.0)
    pos = motion.positions.copy()
    wave = np.zeros(len(pos))
    wave[120:140] = 30.0 * np.sin(np.linspace(0.0, 6.0 * np.pi, 20))  # the arms swing in frames 120-139
    pos[:, 15:, 1] += wave[:, None]
    tw = eval_windows(replace(motion, positions=pos), n=10, t=25)  # every 7th window
    k = moving_window(tw, "walking")
    start = tw.starts["walking"][0][1][k]
    assert start + 10 <= 120 and start + 35 >= 139  # its horizon holds the whole swing
    assert moving_window(tw, "walking") == k  # deterministic
    still = eval_windows(motion)
    assert moving_window(still, "walking") == 0  # nothing moves: the first of equals
    with pytest.raises(ValueError, match="no running windows"):
        moving_window(tw, "running")


def _grids(monkeypatch) -> list:
    """The scenes ``detgn viz`` draws in its grid, as they are drawn."""
    grids, grid = [], figures.forecast_grid

    def forecast_grid(scene, bounds, *args, **kwargs):
        grids.append(scene)
        return grid(scene, bounds, *args, **kwargs)

    monkeypatch.setattr(figures, "forecast_grid", forecast_grid)
    return grids


FAST = ["--samples", "2", "--no-gif", "--max-windows", "8", "--device", "cpu"]


def test_viz_cli_on_own_recordings_with_the_robot_as_context(tmp_path, capsys, monkeypatch):
    """--dataset npz: a tiny model trained with the robot as context draws the human's forecast and the
    robot's links as observed, from the folder's test part and from one --file."""
    data = tmp_path / "data"
    write_arm_takes(data)
    run = tmp_path / "run"
    main(["train", "--dataset", "npz", "--root", str(data), "--context", "robot", "--input-frames", "10",
          "--output-frames", "10", "--members", "2", "--preset", "cpu", "--max-steps", "1",
          "--batch-size", "4", "--device", "cpu", "--out", str(run)])  # fmt: skip
    grids = _grids(monkeypatch)
    capsys.readouterr()
    main(
        [
            "viz",
            "--model",
            str(run),
            "--dataset",
            "npz",
            "--root",
            str(data),
            *FAST,
            "--out",
            str(tmp_path / "a"),
        ]
    )
    printed = capsys.readouterr().out
    # the test part: 1 file of 60 frames at 30 fps -> 50 at 25 fps -> 31 windows of 20
    assert "window: npz " in printed and " of 31 (the one that moves most over the horizon)" in printed
    result = json.loads((tmp_path / "a" / "de-tgn.json").read_text())
    assert result["input_groups"] == ["human", "robot"] and result["subjects"] == ["test"]
    (scene,) = grids
    assert scene.skeleton.num_joints == 3 and scene.partner.shape == (20, 2, 3)
    assert scene.partner_segments == ((0, 1),) and scene.up == "y"  # npz: no vertical axis known
    main(["viz", "--model", str(run), "--dataset", "npz", "--file", str(data / "take03.npz"), "--window", "4",
          "--actions", "reach", *FAST, "--out", str(tmp_path / "b")])  # fmt: skip
    printed = capsys.readouterr().out
    assert "window: reach 4 of 31 (--window)" in printed
    take = json.loads((tmp_path / "b" / "de-tgn.json").read_text())
    assert take["subjects"] == ["take03"] and take["windows"] == {"reach": 8}
    np.testing.assert_allclose(grids[1].partner[0], 1000.0 * _robot(data / "take03.npz", 4), rtol=1e-4)
    with pytest.raises(SystemExit):  # --file reads one recording: --root does not apply
        main(["viz", "--model", str(run), "--dataset", "npz", "--file", str(data / "take03.npz"), "--root",
              str(data), *FAST])  # fmt: skip
    assert "--root do not apply" in capsys.readouterr().err


def _robot(path, frame: int) -> np.ndarray:
    """The robot's links at ``frame`` of the recording resampled to 25 fps, metres."""
    from detgn.data.fileformat import read_recording

    return read_recording(path).resampled(25.0).group("robot").positions[frame]


def test_viz_cli_on_handover_draws_the_partner_as_observed(tmp_path, capsys, monkeypatch):
    from conftest import shared

    root = shared("handover")
    grids = _grids(monkeypatch)
    main(["viz", "--model", "handover-giver-receiver-10-25", "--dataset", "handover", "--root", str(root),
          *FAST, "--out", str(tmp_path)])  # fmt: skip
    printed = capsys.readouterr().out
    assert "window: handover " in printed and "(the one that moves most over the horizon)" in printed
    (scene,) = grids
    j = scene.skeleton.num_joints  # the giver forecast, the receiver observed: the same person skeleton
    assert scene.up == "z" and scene.partner.shape == (35, j, 3)
    assert scene.partner_segments == scene.skeleton.segments  # drawn as a skeleton, not bare nodes
    result = json.loads((tmp_path / "de-tgn.json").read_text())
    assert (
        result["input_groups"] == ["giver", "receiver"] and result["recalibration"] == "stored with the model"
    )


def test_viz_cli_on_icl(tmp_path, capsys, monkeypatch):
    from conftest import shared

    root = shared("icl_assembly")
    run = tmp_path / "run"
    main(["train", "--dataset", "icl", "--root", str(root), "--input-frames", "10", "--output-frames", "10",
          "--members", "2", "--preset", "cpu", "--max-steps", "1", "--batch-size", "4", "--device", "cpu",
          "--out", str(run)])  # fmt: skip
    grids = _grids(monkeypatch)
    capsys.readouterr()
    main(["viz", "--model", str(run), "--dataset", "icl", "--root", str(root), "--up=-y", *FAST,
          "--out", str(tmp_path / "viz")])  # fmt: skip
    line = next(s for s in capsys.readouterr().out.splitlines() if s.startswith("window: "))
    assert line.startswith("window: task") and line.endswith("(the one that moves most over the horizon)")
    (scene,) = grids
    assert scene.up == "-y" and scene.partner is None and scene.skeleton.num_joints == 6
    assert (tmp_path / "viz" / "forecast_grid.png").is_file()
