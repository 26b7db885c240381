"""``detgn serve`` (:mod:`detgn.realtime.serve`): the pose input and the Forecast message on the wire, the
inbox's drop policy, JSON lines on stdin with bad lines among them, and end to end on loopback: a real
recording replayed at 25 Hz over Zenoh, decoded forecasts checked against the offline Predictor fed the
same frames, markers decoded, and a Foxglove client receiving the scene."""

from __future__ import annotations

import io
import json
import math
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from conftest import NAMES, J, grid, heads_model, pose

from detgn.config import PredictorConfig
from detgn.realtime.predictor import Predictor
from detgn.realtime.transport import Inbox
from detgn.realtime.wire import BAD_INPUT, BadInput, Keys, PoseReader, pose_json

pytest.importorskip("rosbags", reason="detgn serve needs rosbags (the live extra)")


def tiny_predictor(**kw) -> Predictor:
    """The conftest heads model (4 joints, 6 -> 5 frames) with 4 trajectory draws."""
    cfg = PredictorConfig(**{"draws": 4, **kw})
    return Predictor(heads_model(), {"joints": list(NAMES), "segments": [[0, 1], [1, 2], [2, 3]]}, cfg)


# ---- the wire ----------------------------------------------------------------------------------------


def test_pose_json_reads_back_with_names_units_and_lost_joints():
    reader = PoseReader(NAMES)
    frame = pose(0.2)
    lost = frame.copy()
    lost[1] = np.nan
    got = reader.read(pose_json(0.2, lost, seq=7))
    assert got.t == 0.2 and got.seq == 7 and got.context_mm is None
    np.testing.assert_array_equal(np.isnan(got.joints_mm), np.isnan(lost))
    # rows named in another order, with an extra joint, in metres
    order = [3, 0, 2, 1]
    obj = {"t": 1.5, "names": [NAMES[i] for i in order] + ["Extra"], "units": "m",
           "joints": [list(frame[i] / 1000) for i in order] + [[0, 0, 0]]}  # fmt: skip
    np.testing.assert_allclose(reader.read(json.dumps(obj)).joints_mm, frame, rtol=1e-12)


def test_pose_array_cdr_is_read_as_metres_in_model_order():
    from detgn.realtime.wire import Codec

    codec = Codec()
    got = PoseReader(NAMES, codec=codec).read(codec.pose_array(3.25, pose(0.0)))
    assert got.t == 3.25
    np.testing.assert_allclose(got.joints_mm, pose(0.0), atol=1e-9)


@pytest.mark.parametrize(
    ("payload", "says"),
    [
        ("not json", "not JSON"),
        ("[1, 2]", "JSON object expected"),
        ('{"joints": []}', "missing field 't'"),
        ('{"t": "now", "joints": []}', "'t' must be a number"),
        ('{"t": 0, "joints": [[1, 2, 3]]}', "has 1 rows, expected 4"),
        ('{"t": 0, "joints": [[1, 2], [3, 4]]}', "list of [x, y, z] rows"),
        ('{"t": 0, "joints": [[1, 2, "a"], [1, 2, 3], [1, 2, 3], [1, 2, 3]]}', "not a number or null"),
        ('{"t": 0, "joints": [], "names": ["hip"]}', "has 0 rows, expected 1"),
        ('{"t": 0, "joints": [[1, 2, 3]], "names": ["hip"]}', "lacks the model's joint(s) knee"),
        ('{"t": 0, "joints": [], "colour": 1}', "unknown field(s) ['colour']"),
        ('{"t": 0, "joints": [], "units": "cm"}', "'units' must be 'mm' or 'm'"),
        ('{"t": 1' + "0" * 30 + ', "joints": []}', "'t' must be a number"),
        ('{"t": 0, "seq": -1, "joints": []}', "'seq' must be an integer in [0, 2^63)"),
        ('{"t": 0, "joints": [[1' + "0" * 400 + ", 2, 3]]}", "not a number or null"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        (b"\x00\x01\x00\x00garbage", "no ROS 2 codec"),
    ],
)
def test_unreadable_frames_raise_one_line_bad_input(payload, says):
    with pytest.raises(BadInput) as err:
        PoseReader(NAMES).read(payload)
    assert says in str(err.value) and "\n" not in str(err.value)


def test_keys_refuse_a_prefix_that_is_not_plain_chunks():
    assert Keys("lab/cell1").forecast == "lab/cell1/forecast"
    for bad in ("", "/detgn", "detgn/", "detgn/*"):
        with pytest.raises(ValueError, match="key prefix"):
            Keys(bad)


def test_forecast_message_round_trips_the_predictor_output():
    from detgn.realtime.wire import Codec

    pred = tiny_predictor()
    result = [pred.step(pose(t), t) for t in grid(6)][-1]
    f = result.forecast
    codec = Codec()
    raw = codec.forecast(
        stamp_s=f.timestamp, frame_id="world", seq=5, status="ok", message="ok", latency_ms=3.5, late=1,
        dropped=2, p=f.p, joint_names=pred.joint_names, forecast=f, samples=True,
    )  # fmt: skip
    m = codec.decode_forecast(raw)
    assert (m.seq, m.status, m.late, m.dropped, m.frame_id) == (5, "ok", 1, 2, "world")
    assert m.joint_names == NAMES and math.isclose(m.stamp_s, f.timestamp, abs_tol=1e-9)
    np.testing.assert_array_equal(m.mean_mm, f.mean.astype(np.float32))
    np.testing.assert_array_equal(m.center_mm, f.ellipsoids.center.astype(np.float32))
    np.testing.assert_array_equal(m.covariance_mm2, f.covariances.astype(np.float32))
    np.testing.assert_array_equal(m.samples_mm, f.samples.astype(np.float32))
    empty = codec.decode_forecast(codec.forecast(
        stamp_s=math.nan, frame_id="world", seq=6, status=BAD_INPUT, message="not JSON", latency_ms=0.1,
        late=1, dropped=2, p=f.p, joint_names=pred.joint_names,
    ))  # fmt: skip
    assert empty.status == BAD_INPUT and empty.stamp_s == 0.0 and empty.mean_mm.shape == (0, J, 3)
    assert codec.header(1e300, "world").stamp.sec == 0  # beyond a ROS time's int32 seconds: not an error


def test_inbox_drops_the_oldest_waiting_frame_and_stdin_waits_instead():
    inbox = Inbox(2)
    for i in range(5):
        inbox.put(f"frame {i}")
    assert (inbox.received, inbox.dropped) == (5, 3)
    assert [inbox.get(0.01).payload for _ in range(2)] == ["frame 3", "frame 4"]
    assert inbox.get(0.01) is None
    waiting = Inbox(1)
    waiting.put("a", wait=True)
    putter = threading.Thread(target=waiting.put, args=("b",), kwargs={"wait": True})
    putter.start()
    time.sleep(0.05)
    assert putter.is_alive() and waiting.dropped == 0  # no room: it waits
    assert waiting.get(1.0).payload == "a"
    putter.join(1.0)
    assert waiting.get(1.0).payload == "b" and waiting.dropped == 0


# ---- stdin -------------------------------------------------------------------------------------------


def test_stdin_lines_are_forecast_and_bad_lines_get_a_status_without_stopping_the_server(capsys):
    from detgn.realtime.serve import ServeConfig, Server

    times = grid(8)
    lost = pose(times[6])
    lost[2] = np.nan
    lines = [pose_json(t, pose(t)) for t in times[:6]]
    lines += [
        "{oops",
        '{"t": 1.0, "joints": [[1, 2, 3]]}',
        pose_json(times[6], lost),
        pose_json(times[6], pose(0)),
    ]
    lines.append(pose_json(times[7], pose(times[7]) / 1000.0))  # metres sent as mm
    cfg = ServeConfig(input="stdin", zenoh=False, foxglove=False, stdout=True, report_every_s=0)
    out = io.StringIO()
    with Server(cfg, tiny_predictor(), stdin=io.StringIO("\n".join(lines) + "\n"), stdout=out) as server:
        stats = server.run()
    rows = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [r["status"] for r in rows] == [
        "filling", "filling", "filling", "filling", "filling", "ok", BAD_INPUT, BAD_INPUT, "ok",
        "duplicate_timestamp", "implausible_input",
    ]  # fmt: skip
    assert [r["seq"] for r in rows] == list(range(len(lines)))
    assert rows[6]["t"] is None and "not JSON" in rows[6]["message"]
    assert np.asarray(rows[5]["mean_mm"]).shape == (5, J, 3) and rows[6]["mean_mm"] is None
    assert stats.processed == stats.received == len(lines) and stats.dropped == 0
    assert stats.statuses[BAD_INPUT] == 2
    err = capsys.readouterr().err
    assert "bad input, frame 6: not JSON" in err and "done:" in err


def test_json_lines_carry_the_ellipsoids_and_the_robot_links_proximity():
    """What a robot reads: mean, centres and semi-axes at level p (each axis on the boundary of the
    ellipsoid of its covariance), and per robot link its closest approach to the tubes."""
    from detgn.realtime.serve import ServeConfig, Server

    times = grid(7)
    far = [[5000.0, 0.0, 0.0], [5000.0, 1000.0, 0.0]]  # a link 5 m away
    through = [list(pose(times[-1])[0]), list(pose(times[-1])[3])]  # a link along the body itself
    lines = [pose_json(t, pose(t)) for t in times[:-1]]
    last = json.loads(pose_json(times[-1], pose(times[-1]), seq=41))
    lines.append(json.dumps({**last, "robot": far + through}))
    cfg = ServeConfig(input="stdin", zenoh=False, foxglove=False, stdout=True, report_every_s=0,
                      robot_links=("0-1", "2-3", "1-2"))  # fmt: skip
    out = io.StringIO()
    with Server(cfg, tiny_predictor(), stdin=io.StringIO("\n".join(lines) + "\n"), stdout=out) as server:
        server.run()
    rows = [json.loads(line) for line in out.getvalue().splitlines()]
    assert rows[0]["axes_mm"] is None and rows[0]["proximity"] is None  # filling: no forecast
    row = rows[-1]
    assert row["status"] == "ok" and row["seq"] == 41 and row["p"] == 0.95
    mean, center, axes = (np.asarray(row[k]) for k in ("mean_mm", "center_mm", "axes_mm"))
    assert mean.shape == center.shape == (5, J, 3) and axes.shape == (5, J, 9)
    axes = axes.reshape(5, J, 3, 3)  # three semi-axis vectors per joint
    half = np.linalg.norm(axes, axis=-1)
    assert (half > 0).all() and (np.diff(half, axis=-1) <= 0.2).all()  # longest first (0.1 mm rounding)
    # sum_i a_i a_i^T is chi2 * covariance: every axis end lies on the level-p boundary
    from scipy.stats import chi2

    cov = np.einsum("tjia,tjib->tjab", axes, axes) / chi2.ppf(0.95, 3)
    m2 = np.einsum("tjia,tjab,tjib->tji", axes, np.linalg.inv(cov), axes) / chi2.ppf(0.95, 3)
    np.testing.assert_allclose(m2, 1.0, rtol=1e-3)
    prox = row["proximity"]
    assert len(prox["distance_mm"]) == len(prox["step"]) == len(prox["intersects"]) == 3
    assert prox["distance_mm"][0] > 3000.0 and not prox["intersects"][0]  # the far link
    assert prox["distance_mm"][1] == 0.0 and prox["intersects"][1]  # along the body: inside the tubes
    assert prox["min_mm"] == 0.0 and all(0 < s <= 5 / 25 + 1e-9 for s in prox["in_s"])


def test_no_picture_work_without_a_sink_that_shows_pictures(monkeypatch):
    """stdin in, stdout out, no Zenoh, no Foxglove: no painter is made, nothing is drawn."""
    from detgn.realtime import views
    from detgn.realtime.serve import ServeConfig, Server

    def refuse(*args, **kwargs):
        raise AssertionError("picture work without a sink")

    monkeypatch.setattr(views, "Painter", refuse)
    lines = [pose_json(t, pose(t)) for t in grid(8)]
    cfg = ServeConfig(input="stdin", zenoh=False, foxglove=False, stdout=True, report_every_s=0)
    out = io.StringIO()
    with Server(cfg, tiny_predictor(), stdin=io.StringIO("\n".join(lines) + "\n"), stdout=out) as server:
        stats = server.run()
    assert server.painter is None and stats.statuses["ok"] == 3
    assert stats.drawn == stats.undrawn == 0


def test_robot_links_must_be_index_pairs():
    from detgn.realtime.serve import ServeConfig

    assert ServeConfig(robot_links=("0-1", "1-2")).links() == [(0, 1), (1, 2)]
    for bad in ("0", "a-b", "1-1", "0-1-2"):
        with pytest.raises(ValueError, match="--robot-links"):
            ServeConfig(robot_links=(bad,))


def test_serve_help_loads_no_torch_zenoh_or_foxglove():
    code = (
        "import sys; from detgn.cli import main\n"
        "try:\n    main(['serve', '--help'])\nexcept SystemExit:\n    pass\n"
        "bad = [m for m in ('torch', 'zenoh', 'foxglove', 'rosbags') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "--key-prefix" in done.stdout and "--backend" in done.stdout


# ---- end to end on loopback --------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_session(connect: str):
    """A Zenoh peer that listens nowhere, scouts nothing and connects to ``connect`` only."""
    import zenoh

    conf = zenoh.Config()
    settings = {
        "mode": '"peer"', "listen/endpoints": "[]", "connect/endpoints": json.dumps([connect]),
        "scouting/multicast/enabled": "false", "scouting/gossip/enabled": "false",
    }  # fmt: skip
    for key, value in settings.items():
        conf.insert_json5(key, value)
    return zenoh.open(conf)


def wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.02)


class FoxgloveClient(threading.Thread):
    """A foxglove.sdk.v1 WebSocket client: subscribes to every advertised channel, keeps the messages."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.channels, self.messages = url, {}, []
        self.subscribed, self.done = threading.Event(), threading.Event()
        self.start()

    def run(self) -> None:
        from websockets.sync.client import connect

        with connect(self.url, subprotocols=["foxglove.sdk.v1"]) as ws:
            while not self.done.is_set():
                try:
                    msg = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                if isinstance(msg, str):
                    body = json.loads(msg)
                    if body["op"] == "advertise":
                        self.channels.update({c["id"]: c for c in body["channels"]})
                        subs = [{"id": cid, "channelId": cid} for cid in self.channels]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                        if {c["topic"] for c in self.channels.values()} >= {"/detgn/scene", "/detgn/status"}:
                            self.subscribed.set()
                elif msg[0] == 1:  # message data: opcode, subscription id (u32), log time (u64), payload
                    _, sub, _ = struct.unpack_from("<BIQ", msg)
                    self.messages.append((self.channels[sub]["topic"], msg[13:]))

    def decoder(self, topic: str):
        """The protobuf class of ``topic``'s advertised schema."""
        import base64

        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        chan = next(c for c in self.channels.values() if c["topic"] == topic)
        files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(chan["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in files.file:
            pool.Add(f)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(chan["schemaName"]))


REPLAY_FRAMES = 40
"""Frames of the shipped CMU clip replayed (1.6 s at 25 Hz: 31 forecasts of the 10-frame model)."""


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_replay_over_zenoh_matches_the_offline_predictor_and_foxglove_receives_the_scene():
    pytest.importorskip("zenoh", reason="the live extra: eclipse-zenoh")
    pytest.importorskip("foxglove", reason="the live extra: foxglove-sdk")
    pytest.importorskip("websockets", reason="the Foxglove client of this test: websockets")
    pytest.importorskip("google.protobuf", reason="decoding the Foxglove scene: protobuf")
    from detgn.data.cmu import load_cmu_file
    from detgn.demo import MODEL_NAME, demo_clip_path
    from detgn.realtime.serve import ServeConfig, Server
    from detgn.realtime.wire import Codec

    clip = load_cmu_file(demo_clip_path(), use_cache=False)
    pred = Predictor.from_run(MODEL_NAME)
    idx = [clip.skeleton.joint_names.index(n) for n in pred.joint_names]
    # what the tracker sends: the full 38-joint skeleton by name, one lost joint, three unreadable frames,
    # one frame as a ROS 2 PoseArray; each as (payload, the offline frame and time, or None: bad input)
    codec = Codec()
    sent: list[tuple[bytes, tuple[np.ndarray, float] | None]] = []
    for i in range(REPLAY_FRAMES):
        full, t = clip.positions[i].astype(np.float64), i / clip.fps
        if i == 20:
            full[clip.skeleton.joint_names.index("LeftWrist")] = np.nan
        payload = (
            codec.pose_array(t, full[idx]) if i == 25 else pose_json(t, full, i, clip.skeleton.joint_names)
        )
        sent.append((payload if isinstance(payload, bytes) else payload.encode(), (full[idx], t)))
        if i in (12, 30):
            sent.append((b'{"t": 99.0, "joints": [[0, 0, 0]]}', None))
        if i == 31:
            sent.append((b"\xff not json", None))
    offline = [None if frame is None else pred.step(*frame) for _, frame in sent]
    pred.reset(calibration=True)  # the served stream starts where the offline one did

    port = free_port()
    keys = Keys(f"test{port}")
    cfg = ServeConfig(
        model=MODEL_NAME, key_prefix=keys.prefix, listen=(f"tcp/127.0.0.1:{port}",), multicast=False,
        foxglove_port=0, queue=len(sent), report_every_s=0,
    )  # fmt: skip
    tester = loopback_session(f"tcp/127.0.0.1:{port}")
    got: dict[str, list[bytes]] = {}

    def keep(sample) -> None:
        got.setdefault(str(sample.key_expr), []).append(sample.payload.to_bytes())

    subscriber = tester.declare_subscriber(f"{keys.prefix}/**", keep)
    publisher = tester.declare_publisher(keys.pose)
    start = time.monotonic()
    with Server(cfg, pred) as server:
        fox = FoxgloveClient(server.foxglove.url)
        wait_for(lambda: publisher.matching_status.matching, 20, "detgn serve to subscribe to the poses")
        wait_for(lambda: server.link.publishers[keys.forecast].matching_status.matching, 20, "the subscriber")
        wait_for(fox.subscribed.is_set, 20, "the Foxglove client to subscribe")
        stop = threading.Event()
        result: dict = {}
        runner = threading.Thread(target=lambda: result.update(stats=server.run(stop)))
        runner.start()
        t0 = time.perf_counter()
        for i, (payload, _) in enumerate(sent):  # 25 Hz, the bad frames in between
            time.sleep(max(0.0, t0 + i / 25.0 - time.perf_counter()))
            publisher.put(payload)
        wait_for(lambda: len(got.get(keys.forecast, [])) >= len(sent), 240, "every forecast")
        stop.set()
        runner.join(30)
        time.sleep(0.3)  # the last pictures
        fox.done.set()
        fox.join(5)
    subscriber.undeclare()
    tester.close()
    stats = result["stats"]
    print(f"\nreplay of {len(sent)} frames: {stats.line(40.0)}; {time.monotonic() - start:.1f} s")

    served = [codec.decode_forecast(p) for p in got[keys.forecast]]
    assert len(served) == len(sent) and stats.dropped == 0 and stats.received == len(sent)
    assert [m.status for m in served] == [BAD_INPUT if r is None else r.status.value for r in offline]
    assert stats.statuses["ok"] == REPLAY_FRAMES - 9
    for m, r, (_, frame) in zip(served, offline, sent, strict=True):
        assert m.late <= stats.late and m.dropped == 0
        if r is None:
            assert m.mean_mm.shape[0] == 0 and m.message
            continue
        assert m.stamp_s == pytest.approx(frame[1], abs=1e-6)
        if r.forecast is None:
            assert m.mean_mm.shape[0] == 0 and m.message == r.message
            continue
        f = r.forecast
        assert m.joint_names == pred.joint_names and m.recalibrated and m.p == pytest.approx(0.95)
        assert m.held_joints == f.held_joints
        np.testing.assert_allclose(m.mean_mm, f.mean, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(m.center_mm, f.ellipsoids.center, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(m.covariance_mm2, f.covariances, rtol=1e-4, atol=1e-2)
    assert sum(m.held_joints == ("LeftWrist",) for m in served) >= 1

    # the markers: a MarkerArray per key, the ellipsoids at the drawn frames
    ts = codec.ts
    assert set(keys.markers.values()) <= set(got)
    joints = ts.deserialize_cdr(got[keys.markers["joints"]][-1], "visualization_msgs/msg/MarkerArray")
    drawn = server.painter.horizons
    assert (
        len(joints.markers) == len(drawn) * len(pred.joint_names)
        and joints.markers[0].ns == "joint_ellipsoids"
    )
    tubes = ts.deserialize_cdr(got[keys.markers["segments"]][-1], "visualization_msgs/msg/MarkerArray")
    assert len(tubes.markers) == len(drawn) and len(tubes.markers[0].points) % 3 == 0

    # Foxglove: the scene's entities, and one status row per input frame
    scenes = [p for topic, p in fox.messages if topic == "/detgn/scene"]
    rows = [json.loads(p) for topic, p in fox.messages if topic == "/detgn/status"]
    assert scenes and len(rows) == len(sent)
    assert [r["status"] for r in rows] == [m.status for m in served]
    scene_update = fox.decoder("/detgn/scene")
    entities = {e.id: e for e in scene_update.FromString(scenes[-1]).entities}
    assert set(entities) == {"observed", "mean", "samples", "ellipsoids", "tubes"}
    assert len(entities["ellipsoids"].spheres) == len(drawn) * len(pred.joint_names)
    assert len(entities["tubes"].triangles) == len(drawn) and entities["mean"].frame_id == "world"
