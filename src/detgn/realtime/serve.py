"""``detgn serve``: a streaming Predictor on a live pose stream.

Poses come in one frame at a time on a Zenoh key (or as JSON lines on stdin), in the formats of
detgn.realtime.wire. Each frame is stepped through the predictor as it arrives, so the server runs
at the input rate, and its outcome goes out at once:

- on Zenoh, CDR-encoded ROS 2 messages: ``detgn_msgs/msg/Forecast`` on ``PREFIX/forecast`` (one per input
  frame: the status, the mean forecast, the ellipsoids' centres and covariances) and
  ``visualization_msgs/msg/MarkerArray`` on the marker keys (detgn.realtime.wire.Keys.markers);
- a live Foxglove scene (detgn.realtime.views.FoxgloveView);
- optionally one JSON line per frame on stdout (detgn.realtime.wire.forecast_json: the mean, the
  ellipsoids' axes, the status and, for a frame with a ``robot``, its links' proximity).

The pictures are drawn only when a sink wants them (Zenoh markers, Foxglove), on a thread of their own from
the newest forecast whenever it is free, so they never hold up the forecasts (a forecast they had no time
for is skipped, and counted). Frames that wait while the predictor is busy are dropped oldest first beyond
ServeConfig.queue (live input only); a frame whose forecast is ready later than ServeConfig.deadline_ms
after its receipt is late. Both are counted in every ``Forecast`` message and in the report on stderr
(every ``report_every_s`` and at the end). A frame that cannot be read (not JSON, wrong joint count, a
field of the wrong type) gets the status ``bad_input`` and a one-line message; faulty values (NaN joints or
timestamps, repeated timestamps, metres sent as mm) get the predictor's Status. No input stops the server.

docs/REALTIME.md ("detgn serve") shows the keys, the messages and how a ROS 2 system connects.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections import Counter, deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal, TextIO

import tyro

from detgn.config import PredictorConfig

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy as np

    from detgn.realtime.predictor import Forecast, Predictor
    from detgn.realtime.transport import Received
    from detgn.uncertainty.proximity import Proximity


@dataclass(frozen=True)
class ServeConfig:
    """Forecast a live pose stream (Zenoh, or JSON lines on stdin) and publish the forecasts as ROS 2
    messages on Zenoh and as a live Foxglove scene (docs/REALTIME.md, "detgn serve")."""

    model: str = "cmu-demo-10-25"
    """Trained run folder (its calibration.json, if any, recalibrates the ellipsoids), .safetensors ensemble
    or shipped model name."""
    predictor: Annotated[PredictorConfig, tyro.conf.OmitArgPrefixes] = field(default_factory=PredictorConfig)
    """How the predictor runs and treats faulty input (detgn.config.PredictorConfig)."""
    input: Literal["zenoh", "stdin"] = "zenoh"
    """Where the poses come from: the Zenoh key PREFIX/pose, or JSON lines on stdin (ends at its end)."""
    key_prefix: str = "detgn"
    """First chunk(s) of every Zenoh key: PREFIX/pose in, PREFIX/forecast and the marker keys out."""
    zenoh: bool = True
    """Publish the forecasts and markers on Zenoh (needs eclipse-zenoh; a Zenoh input opens the session
    anyway)."""
    listen: tuple[str, ...] = ()
    """Zenoh endpoints to listen on, e.g. tcp/0.0.0.0:7447; none given: Zenoh's own choice."""
    connect: tuple[str, ...] = ()
    """Zenoh endpoints to connect to, e.g. a router or zenoh-bridge-ros2dds at tcp/192.168.1.2:7447."""
    multicast: bool = True
    """Zenoh multicast scouting (finds peers and bridges on the LAN); off: only --listen/--connect."""
    zenoh_config: Path | None = None
    """A Zenoh JSON5 config file to start from (--listen, --connect, --no-multicast apply on top)."""
    foxglove: bool = True
    """Serve the live Foxglove view (needs foxglove-sdk)."""
    foxglove_host: str = "127.0.0.1"
    """Address of the Foxglove WebSocket server (0.0.0.0: every interface)."""
    foxglove_port: int = 8765
    """Port of the Foxglove WebSocket server (0: a free one, printed)."""
    stdout: bool = False
    """Also write one JSON line per input frame to stdout: seq, t, status, message, latency_ms, the mean
    forecast (mean_mm, T x J x 3), the level-p ellipsoids (center_mm, axes_mm) and the robot's proximity
    (docs/REALTIME.md, "JSON lines")."""
    robot_links: tuple[str, ...] = ()
    """The robot's links as i-j index pairs into a frame's "robot" points, e.g. 0-1 1-2 (none given: a
    chain through the points in their order); a frame with "robot" gets each link's closest approach to
    the forecast's level-p segment tubes (needs trajectory samples: --draws > 0 with heads)."""
    frame_id: str = "world"
    """frame_id of the published messages (the poses' frame)."""
    up: Literal["x", "y", "z"] = "y"
    """The poses' vertical axis (the shipped models': y); the markers and the Foxglove scene turn it to +z."""
    queue: int = 2
    """Frames that may wait for the predictor; a live input drops the oldest beyond it (stdin waits)."""
    deadline_ms: float | None = None
    """A frame whose forecast is ready later than this after its receipt is late (default: one model
    frame, 1000 / fps)."""
    publish_samples: bool = False
    """Also put the trajectory samples (K x T x J x 3) into every Forecast message."""
    draw_step: int = 8
    """The pictures show the forecast's last frame and every draw_step-th one before it (25 frames, 8:
    at 360, 680 and 1000 ms)."""
    draw_hz: float = 10.0
    """The pictures are drawn at most this often (0: whenever the picture thread is free), from the newest
    forecast: they take CPU time the forecasts may need."""
    draw_samples: int = 8
    """Trajectory samples drawn per shown frame (0: none)."""
    tubes: bool = True
    """Draw the segment tubes (from the samples: needs a model with draws or MC samples)."""
    view_lifetime_s: float = 0.5
    """How long a drawn forecast stays on screen without a newer one."""
    report_every_s: float = 5.0
    """Print the counts and latencies to stderr this often (0: only at the end)."""
    max_frames: int = 0
    """Stop after this many input frames (0: run until interrupted, or until stdin ends)."""
    torch_threads: int = 1
    """torch's threads for this process (detgn.realtime.predictor.set_torch_threads; 0: torch's default,
    one per core). One: a step of the shipped models gains little from more, and a second thread that
    has to wait for a core another process holds stalls every step (docs/BENCHMARKS.md, "detgn serve")."""

    def __post_init__(self) -> None:
        for name, low in (
            ("queue", 1),
            ("draw_step", 1),
            ("draw_samples", 0),
            ("max_frames", 0),
            ("draw_hz", 0),
            ("report_every_s", 0),
        ):
            if getattr(self, name) < low:
                raise ValueError(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(self, name)}")
        if self.deadline_ms is not None and not self.deadline_ms > 0:
            raise ValueError(f"--deadline-ms must be > 0, got {self.deadline_ms}")
        if not 0 <= self.foxglove_port < 65536:
            raise ValueError(f"--foxglove-port {self.foxglove_port}: not a port")
        for link in self.robot_links:
            a, dash, b = link.partition("-")
            if not (dash and a.isdigit() and b.isdigit() and a != b):
                raise ValueError(f"--robot-links {link!r}: not an i-j pair of two point indices, e.g. 0-1")

    def links(self) -> list[tuple[int, int]] | None:
        """``robot_links`` as index pairs (None: a chain through a frame's robot points)."""
        if not self.robot_links:
            return None
        return [(int(a), int(b)) for a, _, b in (link.partition("-") for link in self.robot_links)]


@dataclass
class ServeStats:
    """The running counts of a server (a snapshot is reported; Server.run returns the last)."""

    received: int = 0
    """Input frames that arrived."""
    dropped: int = 0
    """Frames dropped unforecast (newer ones were waiting)."""
    processed: int = 0
    """Frames stepped through the predictor or refused as bad input."""
    late: int = 0
    """Processed frames whose forecast was ready more than the deadline after their receipt."""
    statuses: Counter = field(default_factory=Counter)
    """Processed frames by status (a Status value, or bad_input)."""
    latencies_ms: deque = field(default_factory=lambda: deque(maxlen=10_000))
    """Receipt to forecast ready (ms), of the latest 10 000 processed frames."""
    drawn: int = 0
    """Frames the pictures were drawn for."""
    undrawn: int = 0
    """Frames the pictures skipped, busy with an earlier one."""
    input_hz: float = float("nan")
    """The mean rate of the input frames (first to latest)."""
    elapsed_s: float = 0.0
    """Time since the server started running."""

    def line(self, deadline_ms: float) -> str:
        """One line: counts, statuses and latency percentiles."""
        import numpy as np

        lat = np.asarray(self.latencies_ms)
        pct = (
            " ".join(
                f"p{q} {v:.1f}" for q, v in zip((50, 90, 99), np.percentile(lat, [50, 90, 99]), strict=True)
            )
            if len(lat)
            else "-"
        )
        statuses = ", ".join(f"{k} {v}" for k, v in sorted(self.statuses.items()))
        return (
            f"{self.received} frames in at {self.input_hz:.1f} Hz, {self.elapsed_s:.1f} s: "
            f"{self.processed} processed ({statuses or 'none'}), {self.dropped} dropped, "
            f"{self.late} late (> {deadline_ms:g} ms); "
            f"latency ms {pct}; pictures {self.drawn} drawn, {self.undrawn} skipped"
        )


@dataclass(frozen=True)
class _ToDraw:
    """What the picture thread draws: a frame's pose (or None) and its forecast (or None)."""

    pose_mm: np.ndarray | None
    forecast: Forecast | None


class _PictureThread:
    """Draws the newest frame handed over whenever it is free, at most ``hz`` times a second (one slot: a
    newer frame replaces one not yet drawn); runs ``draw(item)``."""

    def __init__(self, draw: Callable[[_ToDraw], None], stats: ServeStats, hz: float) -> None:
        self._draw, self._stats = draw, stats
        self._period_s = 1.0 / hz if hz else 0.0
        self._slot: _ToDraw | None = None
        self._cond = threading.Condition()
        self._stop = False
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name="detgn-serve-pictures", daemon=True)
        self._thread.start()

    def hand(self, item: _ToDraw) -> None:
        with self._cond:
            if self._slot is not None:
                self._stats.undrawn += 1
            self._slot = item
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._slot is not None or self._stop)
                if self._slot is None:
                    return
                item, self._slot = self._slot, None
            began = time.monotonic()
            try:
                self._draw(item)
                self._stats.drawn += 1
            except Exception as err:  # a picture must never stop the forecasts; said once
                if self.error is None:
                    self.error = f"{type(err).__name__}: {err}"
                    print(f"detgn serve: drawing failed ({self.error}); forecasts go on", file=sys.stderr)
            with self._cond:  # the rest of the period, unless asked to stop
                self._cond.wait_for(
                    lambda: self._stop, timeout=max(0.0, began + self._period_s - time.monotonic())
                )

    def stop(self, timeout_s: float = 5.0) -> None:
        """Draw what is in the slot, then end."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join(timeout_s)


class Server:
    """A predictor between a pose input and the outputs of ServeConfig; run serves.

    Args:
        cfg: the settings.
        predictor: the predictor to serve (default: made from ``cfg.model`` and ``cfg.predictor``).
        stdin: the text stream of ``input="stdin"`` (default: ``sys.stdin``).
        stdout: where ``cfg.stdout`` lines go (default: ``sys.stdout``).
    Raises:
        ImportError: a package the settings need is missing (the message names the extra).
    """

    def __init__(
        self,
        cfg: ServeConfig,
        predictor: Predictor | None = None,
        stdin: TextIO | None = None,
        stdout: TextIO | None = None,
    ) -> None:
        from detgn.realtime.transport import Inbox, ZenohLink, zenoh_config
        from detgn.realtime.views import FoxgloveView, MarkerView, Painter
        from detgn.realtime.wire import Codec, Keys, PoseReader

        self.cfg = cfg
        self.keys = Keys(cfg.key_prefix)
        self.codec = Codec()  # the missing packages and a bad Zenoh config are said before the model loads
        zenoh = cfg.zenoh or cfg.input == "zenoh"
        zconf = zenoh_config(cfg.listen, cfg.connect, cfg.multicast, cfg.zenoh_config) if zenoh else None
        if predictor is None:
            from detgn.realtime.predictor import Predictor

            predictor = Predictor.from_run(cfg.model, **asdict(cfg.predictor))
        self.predictor = pred = predictor
        self.deadline_ms = cfg.deadline_ms or 1000.0 / pred.fps
        self.reader = PoseReader(pred.joint_names, pred.context_joints, self.codec)
        self.stats = ServeStats()
        self.inbox = Inbox(cfg.queue)
        self._stdin, self._stdout = stdin, stdout or sys.stdout
        self._last_error_s = -1e9
        self._suppressed = 0
        self._robot_links = cfg.links()
        self._proximity_error: str | None = None
        # pictures only for a sink that shows them: no painter, no picture thread on stdin/stdout alone
        self.painter = painter = (
            Painter(
                pred.joint_names,
                pred.info.get("segments", ()),
                cfg.up,
                pred.output_frames,
                cfg.draw_step,
                cfg.draw_samples,
                cfg.tubes,
                pred.config.p,
                pred.calibration,
            )
            if cfg.zenoh or cfg.foxglove
            else None
        )
        self.link: ZenohLink | None = None
        self.markers: MarkerView | None = None
        self.foxglove: FoxgloveView | None = None
        try:
            # a Zenoh link whenever cfg.zenoh or a Zenoh input; a painter whenever cfg.zenoh or cfg.foxglove
            self.link = link = ZenohLink(zconf) if zconf is not None else None
            if cfg.zenoh and link is not None and painter is not None:
                self.markers = MarkerView(
                    painter, self.codec.ts, self.keys.markers, cfg.frame_id, cfg.view_lifetime_s
                )
                link.declare([self.keys.forecast, *self.keys.markers.values()])
            if cfg.foxglove and painter is not None:
                self.foxglove = FoxgloveView(
                    painter, cfg.foxglove_host, cfg.foxglove_port, cfg.frame_id, cfg.view_lifetime_s
                )
            if cfg.input == "zenoh" and link is not None:
                link.subscribe(self.keys.pose, self.inbox.put)
        except BaseException:
            self.close()
            raise

    def describe(self) -> str:
        """Where the server listens and publishes, in a few lines."""
        p, c = self.predictor, self.cfg
        choice = p.backend_choice
        lines = [
            f"model {c.model}: {p.joints} joints, {p.input_frames} -> {p.output_frames} frames at "
            f"{p.fps:g} fps; deadline {self.deadline_ms:g} ms",
            choice.line() if choice is not None else f"backend {p.config.backend}",
            f"input: {'stdin (JSON lines)' if c.input == 'stdin' else f'Zenoh key {self.keys.pose}'}",
        ]
        if c.zenoh:
            lines.append(
                f"output on Zenoh: {self.keys.forecast} (detgn_msgs/msg/Forecast), "
                + ", ".join(self.keys.markers.values())
                + " (visualization_msgs/msg/MarkerArray)"
            )
        if c.stdout:
            lines.append(f"stdout: one JSON line per frame, joints in the order {', '.join(p.joint_names)}")
        if self.foxglove is not None:
            lines.append(f"Foxglove: open {self.foxglove.url} (topics /detgn/scene, /detgn/status)")
        return "\n".join(f"detgn serve: {line}" for line in lines)

    def run(self, stop: threading.Event | None = None) -> ServeStats:
        """Serve until ``stop`` is set, the input ends (stdin), ``cfg.max_frames`` frames arrived, or Ctrl-C;
        returns the counts."""
        from detgn.realtime.transport import read_lines

        stop = stop or threading.Event()
        if self.cfg.input == "stdin":
            read_lines(self._stdin or sys.stdin, self.inbox)
        pictures = _PictureThread(self._draw, self.stats, self.cfg.draw_hz) if self.painter else None
        start = time.monotonic()
        next_report = start + self.cfg.report_every_s
        try:
            while not stop.is_set():
                item = self.inbox.get(timeout_s=0.1)
                if item is not None:
                    self._process(item, pictures)
                self._tally(start)
                if self.inbox.finished or (
                    self.cfg.max_frames and self.stats.received >= self.cfg.max_frames
                ):
                    break
                if self.cfg.report_every_s and time.monotonic() >= next_report:
                    next_report += self.cfg.report_every_s
                    print(f"detgn serve: {self.stats.line(self.deadline_ms)}", file=sys.stderr)
                    self._say_calibration()
        except KeyboardInterrupt:
            pass
        finally:
            if pictures is not None:
                pictures.stop()
            self._tally(start)
        print(f"detgn serve: done: {self.stats.line(self.deadline_ms)}", file=sys.stderr)
        self._say_calibration()
        return self.stats

    def _say_calibration(self) -> None:
        line = calibration_line(self.predictor)
        if line:
            print(f"detgn serve: {line}", file=sys.stderr)

    def _tally(self, start: float) -> None:
        self.stats.received, self.stats.dropped = self.inbox.received, self.inbox.dropped
        self.stats.input_hz = self.inbox.rate_hz
        self.stats.elapsed_s = time.monotonic() - start

    def _process(self, item: Received, pictures: _PictureThread | None) -> None:
        """Read, step and publish one received frame."""
        from detgn.realtime.wire import BAD_INPUT, BadInput, forecast_json

        forecast, proximity, pose, t, seq = None, None, None, float("nan"), item.index
        try:
            frame = self.reader.read(item.payload)
            pose, t, seq = frame.joints_mm, frame.t, item.index if frame.seq is None else frame.seq
            result = self.predictor.step(frame.joints_mm, frame.t, frame.context_mm)
        except (BadInput, ValueError) as err:  # the predictor's ValueError: a shape the reader let by
            status, message = BAD_INPUT, str(err)
            self._say_bad(seq, message)
        else:
            status, message, forecast = result.status.value, result.message, result.forecast
            if forecast is not None and frame.robot_mm is not None:
                proximity = self._proximity(forecast, frame.robot_mm)
        latency_ms = 1e3 * (time.monotonic() - item.received_s)
        stats = self.stats
        stats.processed += 1
        stats.late += latency_ms > self.deadline_ms
        stats.statuses[status] += 1
        stats.latencies_ms.append(latency_ms)
        dropped = self.inbox.dropped
        if self.cfg.zenoh and self.link is not None:
            self.link.publish(
                self.keys.forecast,
                self.codec.forecast(
                    stamp_s=t,
                    frame_id=self.cfg.frame_id,
                    seq=seq,
                    status=status,
                    message=message,
                    latency_ms=latency_ms,
                    late=stats.late,
                    dropped=dropped,
                    p=self.predictor.config.p,
                    joint_names=self.predictor.joint_names,
                    forecast=forecast,
                    samples=self.cfg.publish_samples,
                ),
            )
        row = {
            "seq": seq,
            "t": t if math.isfinite(t) else None,
            "status": status,
            "message": message,
            "latency_ms": round(latency_ms, 3),
            "late": stats.late,
            "dropped": dropped,
        }
        if self.foxglove is not None:
            self.foxglove.log_status(row, time.time_ns())
        if self.cfg.stdout:
            print(forecast_json(row, forecast, proximity), file=self._stdout, flush=True)
        if pictures is not None:
            pictures.hand(_ToDraw(pose, forecast))

    def _proximity(self, forecast: Forecast, robot_mm: np.ndarray) -> Proximity | None:
        """The robot links' closest approach to the forecast's tubes; None (said once) when it cannot be
        computed (no samples, a link index beyond the frame's points)."""
        points = robot_mm.shape[-2]
        links = self._robot_links or [(i, i + 1) for i in range(points - 1)] or [(0, 0)]
        try:
            if robot_mm.ndim == 3 and len(robot_mm) != self.predictor.output_frames:
                raise ValueError(
                    f"a robot plan of {len(robot_mm)} steps, the forecast has {self.predictor.output_frames}"
                )
            return self.predictor.proximity(forecast, robot_mm, links)
        except ValueError as err:
            if self._proximity_error != str(err):
                self._proximity_error = str(err)
                print(f"detgn serve: no proximity: {err}", file=sys.stderr)
            return None

    def _say_bad(self, seq: int, message: str) -> None:
        """Print a bad frame's message, at most one a second (the others counted in the next)."""
        now = time.monotonic()
        if now - self._last_error_s < 1.0:
            self._suppressed += 1
            return
        more = f" (and {self._suppressed} more bad frames)" if self._suppressed else ""
        print(f"detgn serve: bad input, frame {seq}: {message}{more}", file=sys.stderr)
        self._last_error_s, self._suppressed = now, 0

    def _draw(self, item: _ToDraw) -> None:
        """The picture thread's work: one drawing, to the markers and to Foxglove."""
        import numpy as np

        pose = item.pose_mm
        if pose is not None and not np.isfinite(pose).all():
            pose = None  # a lost joint: no pose drawn
        if self.painter is None:  # no sink shows pictures: nothing hands this thread work
            return
        drawing = self.painter.draw(time.time_ns(), pose, item.forecast)
        if self.markers is not None and self.link is not None:
            for key, payload in self.markers.messages(drawing).items():
                self.link.publish(key, payload)
        if self.foxglove is not None:
            self.foxglove.draw(drawing)

    def close(self) -> None:
        """Stop the Foxglove server and close the Zenoh session."""
        if self.foxglove is not None:
            self.foxglove.close()
            self.foxglove = None
        if self.link is not None:
            self.link.close()
            self.link = None

    def __enter__(self) -> Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def calibration_line(predictor: Predictor) -> str:
    """The online calibration's state in one line (empty without one): per reported horizon the current
    factor of level ``p`` and the running coverage of the scored joints since the start or reset."""
    from detgn.evaluate import horizons

    online = predictor.online
    if online is None:
        return ""
    p = predictor.config.p
    i = online.levels.index(p)
    mode = "frozen" if online.frozen else f"online, step {online.step[0]:g}"
    cov = online.coverage()[i]
    cells = " ".join(
        f"{ms}ms x{f:.3g}/" + ("-" if math.isnan(c) else f"{c:.3f}")
        for ms, k in horizons(predictor.output_frames, predictor.fps)
        for f, c in [(online.factor(p)[k], cov[k])]
    )
    return f"calibration ({mode}) p={p:g} factor/coverage per horizon: {cells}"


def run_serve(cfg: ServeConfig) -> ServeStats:
    """Run ``detgn serve``: set torch's threads, make the predictor and the outputs, freeze the collector
    (the explicit steps of a serving process, detgn.realtime.predictor), serve; returns the counts."""
    from detgn.realtime.predictor import freeze_gc, set_torch_threads

    set_torch_threads(cfg.torch_threads)
    try:
        server = Server(cfg)
    except ImportError as err:  # a missing optional package: its one line, not a traceback
        raise SystemExit(f"detgn serve: error: {err}") from None
    with server:
        print(server.describe(), file=sys.stderr)
        freeze_gc()
        return server.run()
