"""A scene as a ROS 2 bag of markers (:mod:`detgn.viz.ros_bag`) reads back."""

from __future__ import annotations

import numpy as np
import pytest

from detgn.viz.scene import boundaries, z_up_rotation
from viz.conftest import N, T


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
