"""Pictures, recordings and bags of a forecast: files are valid and hold what the scene holds; the
demo runs end to end on the shipped assets."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from detgn.cli import main
from detgn.data.cmu import load_cmu_file
from detgn.demo import demo_clip_path, run_demo, shipped_model_path
from detgn.model.ensemble import DEFAULT_DRAWS
from detgn.model.shipped import ChecksumError, sha256, verify
from detgn.skeleton import CMU_EVAL
from detgn.uncertainty.boundaries import Predictive
from detgn.viz import figures
from detgn.viz.render import VizOptions, motion_windows, render, thin_windows
from detgn.viz.scene import ForecastScene, boundaries, forecast_scene, z_up_rotation

N, T = 10, 25


class NoisyZeroVelocity:
    """A sampling forecaster with known behaviour: members and samples are the last observed pose plus
    Gaussian noise growing with the horizon (``spread_mm`` per axis at the last frame)."""

    name = "noisy-zero-velocity"
    members = 2
    context_joints = 0
    heads = False
    draws = 1

    def __init__(self, spread_mm: float = 30.0, seed: int = 0) -> None:
        self.info: dict = {}
        self.spread = spread_mm
        self.rng = np.random.default_rng(seed)

    def _noisy(self, observed: np.ndarray, t: int, k: int) -> np.ndarray:
        last = np.repeat(observed[None, :, -1:], t, axis=2)  # (1, B, T, J, 3)
        scale = self.spread * np.linspace(0.2, 1.0, t)[None, None, :, None, None]
        return (last + scale * self.rng.normal(size=(k, *last.shape[1:]))).astype(np.float32)

    def forecast_members(self, observed: np.ndarray, t: int) -> np.ndarray:
        return self._noisy(observed, t, self.members)

    def forecast(self, observed: np.ndarray, t: int) -> np.ndarray:
        return self.forecast_members(observed, t).mean(axis=0)

    def sample(self, observed: np.ndarray, t: int, samples: int) -> np.ndarray:
        return self._noisy(observed, t, self.members * samples)

    def predictive(self, observed: np.ndarray, t: int, samples: int) -> Predictive:
        return Predictive.from_samples(self.forecast(observed, t), self.sample(observed, t, samples))

    def mc_samples(self, requested: int | None) -> int:
        return 6 if requested is None else requested


@pytest.fixture(scope="module")
def clip_windows():
    return motion_windows(load_cmu_file(demo_clip_path(), use_cache=False), CMU_EVAL, N, T, "walking")


@pytest.fixture(scope="module")
def scene(clip_windows) -> ForecastScene:
    window = clip_windows.windows("walking")[40]
    return forecast_scene(NoisyZeroVelocity(), window, CMU_EVAL, N, 6, "test scene")


def test_scene_is_the_evaluated_full_skeleton(scene, clip_windows):
    window = clip_windows.windows("walking")[40]
    assert scene.samples.shape == (12, T, 38, 3) and scene.members.shape == (2, T, 38, 3)
    np.testing.assert_array_equal(scene.truth, window[N:])
    # joints the model does not predict come from the ground truth or copy a predicted joint
    gt = list(CMU_EVAL.from_ground_truth)
    np.testing.assert_array_equal(
        scene.samples[:, :, gt], np.broadcast_to(window[N:, gt], (12, T, len(gt), 3))
    )
    for dst, src in CMU_EVAL.copies:
        np.testing.assert_array_equal(scene.mean[:, dst], scene.mean[:, src])
    assert all(a in scene.predicted or b in scene.predicted for a, b in scene.uncertain_segments)
    with pytest.raises(ValueError, match=r"ForecastScene\.mean"):
        ForecastScene(scene.skeleton, scene.observed, scene.truth, scene.mean[:, :5], None, scene.samples,
                      scene.predicted, 25.0, "bad")  # fmt: skip


def test_recalibration_scales_ellipsoids_and_tubes(scene):
    raw = boundaries(scene, 0.9)
    cal = {"scale": {"0.9": [4.0] * T}}  # covariance x 4: every half-axis x 2
    big = boundaries(scene, 0.9, cal)
    assert big.recalibrated and not raw.recalibrated
    np.testing.assert_allclose(big.ellipsoids.half_axes, 2.0 * raw.ellipsoids.half_axes, rtol=1e-6)
    ratio = big.tubes.half_axes / raw.tubes.half_axes
    assert np.median(ratio) == pytest.approx(2.0, rel=0.05)
    with pytest.raises(ValueError, match="horizons"):
        boundaries(scene, 0.9, {"scale": {"0.9": [1.0] * 3}})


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


def test_rerun_recording_reads_back(scene, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from detgn.viz.rerun_rrd import write_rrd

    bounds = boundaries(scene, 0.95)
    path = write_rrd(scene, bounds, tmp_path / "f.rrd")
    chunks = RrdReader(path).stream().collect().stream().to_chunks()
    by_entity: dict[str, list] = {}
    for c in chunks:
        by_entity.setdefault(c.entity_path, []).append(c.to_record_batch())
    for entity in ("/world/ground_truth/bones", "/world/forecast/mean/bones", "/world/forecast/samples",
                   "/world/uncertainty/joints", "/world/uncertainty/segments", "/world/ground"):  # fmt: skip
        assert entity in by_entity, entity
    rows = {}
    for batch in by_entity["/world/uncertainty/joints"]:
        frames = batch.column("frame").to_pylist()
        half = batch.column("Ellipsoids3D:half_sizes").to_pylist()
        quats = batch.column("Ellipsoids3D:quaternions").to_pylist()
        rows.update({f - N: (np.array(h), np.array(q)) for f, h, q in zip(frames, half, quats, strict=True)})
    assert sorted(rows) == list(range(T))  # one ellipsoid set per future frame
    half, quat = rows[T - 1]
    np.testing.assert_allclose(half, bounds.ellipsoids.half_axes[T - 1] / 1000.0, rtol=1e-5)
    np.testing.assert_allclose(quat, bounds.ellipsoids.quaternion_xyzw[T - 1], atol=1e-6)
    gt_frames = sum(b.num_rows for b in by_entity["/world/ground_truth/bones"])
    assert gt_frames == N + T


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def test_ros_bag_reads_back(scene, tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from detgn.viz.ros_bag import write_bag

    bounds = boundaries(scene, 0.95)
    path = write_bag(scene, bounds, tmp_path / "bag", max_samples=4)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/detgn/ground_truth"] == N + T and counts["/detgn/uncertainty/joints"] == T
        assert "/detgn/partner" not in counts
        last = {}
        for conn, stamp, raw in reader.messages():
            last[conn.topic] = (stamp, ts.deserialize_cdr(raw, conn.msgtype))
    stamp, joints = last["/detgn/uncertainty/joints"]
    assert stamp == round((N + T) * 1e9 / 25.0)
    marker_type = ts.types["visualization_msgs/msg/Marker"]
    assert len(joints.markers) == len(scene.predicted)
    turn = z_up_rotation(scene.up)
    for j, m in enumerate(joints.markers):
        assert m.type == marker_type.SPHERE and m.header.frame_id == "world"
        scale = np.array([m.scale.x, m.scale.y, m.scale.z])
        np.testing.assert_allclose(scale, 2.0 * bounds.ellipsoids.half_axes[T - 1, j] / 1000.0, rtol=1e-6)
        centre = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
        np.testing.assert_allclose(centre, turn @ bounds.ellipsoids.center[T - 1, j] / 1000.0, atol=1e-9)
        q = np.array([m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w])
        rot = _quat_to_matrix(q)  # the marker's local x axis is the ellipsoid's longest axis
        np.testing.assert_allclose(rot, turn @ bounds.ellipsoids.rotation[T - 1, j], atol=1e-6)
    _, bones = last["/detgn/ground_truth"]
    line = bones.markers[0]
    assert line.type == marker_type.LINE_LIST and len(line.points) == 2 * len(scene.skeleton.segments)
    _, samples = last["/detgn/forecast/samples"]
    assert len(samples.markers[0].points) == 4 * 2 * len(scene.skeleton.segments)


def test_shipped_model_checksum(tmp_path):
    path = shipped_model_path()  # verified
    assert path.stat().st_size < 5_000_000
    bad = tmp_path / path.name
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    bad.write_bytes(bytes(data))
    (tmp_path / (path.name + ".sha256")).write_text(f"{sha256(path)}  {path.name}\n")
    with pytest.raises(ChecksumError, match=path.name):
        verify(bad, tmp_path / (path.name + ".sha256"))
    with pytest.raises(ChecksumError, match="missing"):
        verify(bad, tmp_path / "absent.sha256")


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
