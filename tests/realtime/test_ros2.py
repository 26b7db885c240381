"""``detgn ros2`` (:mod:`detgn.realtime.ros2`): the forecast array's layout and the joint order, then with
real rclpy on this machine only (DDS discovery on localhost, a domain of this test's own): a publisher
replays the shipped CMU clip as PoseArrays (joints in another order, extra poses, a lost joint, a frame
with the wrong pose count, a repeated stamp, a frame in mm sent as metres), and the forecasts, statuses
and markers received are checked against the offline Predictor fed the same frames; bad parameters are
one-line errors, on the node and through the CLI."""

from __future__ import annotations

import json
import os
import time
from types import SimpleNamespace

import numpy as np
import pytest

from detgn.config import Ros2Config
from detgn.realtime.ros2 import (
    HEADER_FIELDS,
    SKIP,
    VALUE_LABEL,
    forecast_array,
    input_order,
    read_forecast_array,
)

# ---- without ROS -------------------------------------------------------------------------------------


def _as_msg(dims, offset, data) -> SimpleNamespace:
    """What a Float32MultiArray offers read_forecast_array."""
    dim = [SimpleNamespace(label=label, size=size, stride=stride) for label, size, stride in dims]
    return SimpleNamespace(layout=SimpleNamespace(dim=dim, data_offset=offset), data=data)


def test_forecast_array_reads_back_exact_stamps_and_nan_without_uncertainty():
    from detgn.realtime.predictor import Forecast

    rng = np.random.default_rng(0)
    t, j = 3, 2
    forecast = Forecast(
        timestamp=0.0, horizons_s=np.arange(1, t + 1) / 25.0, joint_names=("a", "b"),
        mean=rng.normal(size=(t, j, 3)) * 500, samples=None, covariances=None, ellipsoids=None, p=0.9,
        recalibrated=False, held_joints=(),
    )  # fmt: skip
    stamp = (2**31 - 7, 999_999_937)  # float32 alone would lose both
    dims, offset, data = forecast_array(
        forecast, seq=2**24 + 5, stamp_sec=stamp[0], stamp_nanosec=stamp[1], latency_ms=3.5, late=2, dropped=1
    )
    assert dims == [("horizon", t, t * j * 15), ("joint", j, j * 15), (VALUE_LABEL, 15, 15)]
    assert offset == len(HEADER_FIELDS) + t and data.dtype == np.float32 and len(data) == offset + t * j * 15
    got = read_forecast_array(_as_msg(dims, offset, data))
    assert (got.stamp_sec, got.stamp_nanosec) == stamp and got.seq == 5
    assert (got.late, got.dropped, got.recalibrated) == (2, 1, False)
    assert got.latency_ms == 3.5 and got.p == pytest.approx(0.9)
    np.testing.assert_allclose(got.horizons_s, forecast.horizons_s, rtol=1e-6)
    np.testing.assert_allclose(got.mean_mm, forecast.mean, rtol=1e-6)
    assert np.isnan(got.center_mm).all() and got.covariance_mm2.shape == (t, j, 3, 3)
    assert np.isnan(got.covariance_mm2).all()
    with pytest.raises(ValueError, match="not a detgn forecast array"):
        read_forecast_array(_as_msg(dims[:2], offset, data))


def test_input_order_maps_named_poses_and_refuses_unknown_repeated_or_missing_joints():
    model = ("hip", "knee", "ankle")
    np.testing.assert_array_equal(input_order((), model), [0, 1, 2])
    np.testing.assert_array_equal(input_order(("ankle", SKIP, "hip", "knee", SKIP), model), [2, 3, 0])
    with pytest.raises(
        ValueError, match=r"^parameter joints: unknown joint name\(s\) Nose .*hip, knee, ankle"
    ):
        input_order(("hip", "knee", "ankle", "Nose"), model)
    with pytest.raises(ValueError, match="knee named more than once"):
        input_order(("hip", "knee", "knee", "ankle"), model)
    with pytest.raises(ValueError, match=r"2 names without the model's joint\(s\) ankle"):
        input_order(("hip", "knee"), model)


# ---- with rclpy --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ros():
    """rclpy in a context of its own, DDS kept on this machine: localhost discovery, no static peers, a
    domain from the pid (set before rclpy's init, which reads them)."""
    for module in ("rclpy", "geometry_msgs.msg", "std_msgs.msg", "visualization_msgs.msg", "sensor_msgs.msg"):
        pytest.importorskip(module, reason='the ROS 2 wheels cannot be imported: pip install "detgn[ros2]"')
    import rclpy

    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(100 + os.getpid() % 100)}
    saved = {k: os.environ.get(k) for k in (*env, "ROS_STATIC_PEERS")}
    os.environ.update(env)
    os.environ.pop("ROS_STATIC_PEERS", None)
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.shutdown(context=context)
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="module")
def shipped():
    from detgn.demo import MODEL_NAME
    from detgn.realtime.predictor import Predictor

    return Predictor.from_run(MODEL_NAME)


def spin_until(executor, condition, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        executor.spin_once(timeout_sec=0.02)


REPLAY_FRAMES = 40
"""Frames of the shipped CMU clip replayed (1.6 s at 25 fps)."""
EPOCH_S = 1_700_000_000
"""The stamps' origin: a wall-clock epoch, beyond float32's exact integers."""


def test_replay_matches_the_offline_predictor_with_statuses_and_markers(ros, shipped):
    from geometry_msgs.msg import Point, Pose, PoseArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from std_msgs.msg import Float32MultiArray, String
    from visualization_msgs.msg import MarkerArray

    from detgn.data.cmu import load_cmu_file
    from detgn.demo import demo_clip_path
    from detgn.realtime.ros2 import ForecastNode

    pred = shipped
    pred.reset(calibration=True)
    clip = load_cmu_file(demo_clip_path(), use_cache=False)
    model_idx = [clip.skeleton.joint_names.index(n) for n in pred.joint_names]
    # the tracker's order: the model's reversed, with two poses the model does not use
    names = list(reversed(pred.joint_names))
    names[3:3], names[10:10] = [SKIP], [SKIP]
    clip_idx = [clip.skeleton.joint_names.index(n) if n != SKIP else 0 for n in names]

    sent: list[tuple[np.ndarray, tuple[int, int], tuple[np.ndarray, float] | None]] = []
    at: dict[str, int] = {}  # where the faulty frames are in sent
    for i in range(REPLAY_FRAMES):
        full = clip.positions[i].astype(np.float64)
        if i == 14:
            full[clip.skeleton.joint_names.index("LeftWrist")] = np.nan  # held from the frame before
        stamp = (EPOCH_S + i // 25, (i % 25) * 40_000_000 + 123)
        t = stamp[0] + 1e-9 * stamp[1]
        poses_m = full[clip_idx] / 1000.0
        if i == 26:
            poses_m = poses_m * 1000.0  # mm sent as metres: implausible input
            at["mm"] = len(sent)
        sent.append((poses_m, stamp, (poses_m[[names.index(n) for n in pred.joint_names]] * 1000.0, t)))
        if i == 18:
            at["short"] = len(sent)
            sent.append((poses_m[:-1], stamp, None))  # one pose short: bad input
        if i == 21:
            sent.append((poses_m, stamp, (sent[-1][2][0], t)))  # the same stamp again
    offline = [None if frame is None else pred.step(*frame) for _, _, frame in sent]
    pred.reset(calibration=True)  # the node's stream starts where the offline one did
    np.testing.assert_allclose(sent[0][2][0], clip.positions[0][model_idx], atol=1e-9)

    cfg = Ros2Config(joints=tuple(names), draw_hz=0.0, draw_step=24)  # markers every frame, of one horizon
    over = [Parameter("use_sim_time", value=True)]  # nothing publishes /clock: stamps are the input's
    node = ForecastNode(cfg, pred, context=ros, parameter_overrides=over)
    tester = __import__("rclpy").create_node("detgn_test_replay", context=ros)
    got: dict[str, list] = {"status": [], "forecast": [], "markers": []}
    reliable = QoSProfile(depth=100)
    subs = [
        tester.create_subscription(String, "detgn/status", got["status"].append, reliable),
        tester.create_subscription(
            Float32MultiArray, "detgn/forecast_array", got["forecast"].append, reliable
        ),
        tester.create_subscription(MarkerArray, "detgn/markers", got["markers"].append, reliable),
    ]
    publisher = tester.create_publisher(PoseArray, "detgn/pose", qos_profile_sensor_data)
    executor = SingleThreadedExecutor(context=ros)
    executor.add_node(node.node)
    executor.add_node(tester)
    start = time.monotonic()
    try:
        spin_until(
            executor,
            lambda: publisher.get_subscription_count() and node.subscription.get_publisher_count()
            and all(s.get_publisher_count() for s in subs)
            and node.status_pub.get_subscription_count() and node.forecast_pub.get_subscription_count()
            and node.markers_pub.get_subscription_count(),
            20, "discovery",
        )  # fmt: skip
        assert node.node.get_parameter("use_sim_time").value is True
        for k, (poses_m, stamp, _) in enumerate(sent):
            msg = PoseArray()
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp
            msg.header.frame_id = "tracker"
            msg.poses = [Pose(position=Point(x=x, y=y, z=z)) for x, y, z in poses_m.tolist()]
            publisher.publish(msg)
            spin_until(executor, lambda k=k: len(got["status"]) > k, 10, f"the status of frame {k}")
        spin_until(executor, lambda: len(got["markers"]) >= node.drawn, 10, "the last markers")
    finally:
        executor.shutdown()
        tester.destroy_node()
        node.close()
    print(f"\nros2 replay of {len(sent)} frames: {node.summary()}; {time.monotonic() - start:.1f} s")

    rows = [json.loads(m.data) for m in got["status"]]
    assert [r["status"] for r in rows] == ["bad_input" if r is None else r.status.value for r in offline]
    assert [r["seq"] for r in rows] == list(range(len(sent)))
    assert {r["status"] for r in rows} >= {"filling", "ok", "bad_input", "duplicate_timestamp"}
    assert rows[at["mm"]]["status"] == "implausible_input"
    assert rows[at["short"]]["message"] == "PoseArray has 26 poses, expected 27 (parameter joints)"
    assert all(r["frame_id"] == "tracker" and r["dropped"] == 0 for r in rows)
    ok = [(r, row, stamp) for r, row, (_, stamp, _) in zip(offline, rows, sent, strict=True) if r and r.ok]
    assert len(got["forecast"]) == len(ok) >= 20
    for msg, (r, row, stamp) in zip(got["forecast"], ok, strict=True):
        a, f = read_forecast_array(msg), r.forecast
        assert (a.stamp_sec, a.stamp_nanosec) == stamp and a.seq == row["seq"]
        assert row["t"] == pytest.approx(f.timestamp, abs=1e-9) and row["held_joints"] == list(f.held_joints)
        assert a.recalibrated and a.p == pytest.approx(0.95) and a.dropped == 0
        np.testing.assert_allclose(a.horizons_s, f.horizons_s, rtol=1e-6)
        np.testing.assert_allclose(a.mean_mm, f.mean, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(a.center_mm, f.ellipsoids.center, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(a.covariance_mm2, f.covariances, rtol=1e-4, atol=1e-2)
    assert sum(row["held_joints"] == ["LeftWrist"] for _, row, _ in ok) >= 1

    # the markers of the last frame: in the input's frame, at its stamp, one ellipsoid per joint and drawn
    # forecast frame, the tubes
    last = got["markers"][-1].markers
    by_ns: dict[str, list] = {}
    for m in last:
        by_ns.setdefault(m.ns, []).append(m)
    assert set(by_ns) == {"observed", "mean", "samples", "joint_ellipsoids", "segment_tubes"}
    assert len(by_ns["joint_ellipsoids"]) == len(node.painter.horizons) * len(pred.joint_names)
    assert all(m.header.frame_id == "tracker" for m in last)
    assert (last[0].header.stamp.sec, last[0].header.stamp.nanosec) == sent[-1][1]
    e = by_ns["joint_ellipsoids"][-1]  # the last joint at the last forecast frame, in metres
    centre = ok[-1][0].forecast.ellipsoids.center[-1, -1] / 1000.0
    np.testing.assert_allclose([e.pose.position.x, e.pose.position.y, e.pose.position.z], centre, atol=1e-6)
    assert len(by_ns["segment_tubes"][0].points) % 3 == 0 and by_ns["segment_tubes"][0].points


@pytest.mark.parametrize(
    ("over", "says"),
    [
        ({"joints": ["Nose"]}, r"^parameter joints: unknown joint name\(s\) Nose \('_' skips a pose\)"),
        ({"units": "cm"}, r"^parameter units: 'cm', expected 'm' or 'mm'$"),
        ({"level": 1}, r"^parameter level: .*'INTEGER', expecting type 'DOUBLE'$"),
        ({"level": 1.5}, r"^parameter level: p must be in \(0, 1\), got 1.5$"),
        ({"draw_hz": -1.0}, r"^parameter draw_hz: must be >= 0"),
    ],
)
def test_bad_parameters_are_one_line_errors(ros, shipped, over, says):
    from rclpy.parameter import Parameter

    from detgn.realtime.ros2 import ForecastNode

    with pytest.raises(ValueError, match=says) as err:
        ForecastNode(
            Ros2Config(),
            shipped,
            context=ros,
            parameter_overrides=[Parameter(k, value=v) for k, v in over.items()],
        )
    assert "\n" not in str(err.value)


def test_cli_takes_ros_args_and_says_a_bad_parameter_in_one_line(ros, capsys):
    from detgn.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["ros2", "--ros-args", "-p", "joints:=[LeftLeg, Nose]"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("detgn ros2: error: parameter joints: unknown joint name(s) Nose")
    with pytest.raises(
        SystemExit, match=r"UnknownROSArgsError: \['--units', 'mm'\] \(detgn ros2's own flags go"
    ):
        main(["ros2", "--ros-args", "--units", "mm"])
    with pytest.raises(SystemExit, match="only detgn ros2 takes ROS 2 arguments"):
        main(["bench", "--ros-args", "-p", "a:=1"])
