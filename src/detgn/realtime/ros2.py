"""``detgn ros2``: the streaming Predictor as a native ROS 2 node (rclpy), on standard messages only.

**In**: ``geometry_msgs/msg/PoseArray`` on ``input_topic``, one pose per joint: ``poses[i].position`` is
the joint named ``joints[i]`` (the parameter; empty: the model's joint order), in ``units`` (``m``, ROS's
unit, or ``mm``); orientations are ignored; ``header.stamp`` is the frame's time. Sensor-data QoS (best
effort, the newest few kept): a node that falls behind forecasts from the newest frames.

**Out**, per input frame, stamped with its ``header.stamp`` and in its ``header.frame_id`` (or the
``frame_id`` parameter), on reliable QoS:

- ``status_topic``, ``std_msgs/msg/String``: a JSON object with the fields of ``detgn serve``'s status
  row (``seq``, ``t``, ``status``, ``message``, ``latency_ms``, ``late``, ``dropped``), ``frame_id`` and
  ``held_joints``;
- ``forecast_topic``, ``std_msgs/msg/Float32MultiArray``, for frames with a forecast (status ``ok``): the
  numbers of ``detgn serve``'s ``detgn_msgs/msg/Forecast`` (:mod:`detgn.realtime.wire`), laid out as
  :func:`forecast_array` says (docs/REALTIME.md, "ROS 2"); :func:`read_forecast_array` reads it back;
- ``markers_topic``, ``visualization_msgs/msg/MarkerArray``, at most ``draw_hz`` times a second: the
  input pose, the mean forecast, samples, the level-``p`` joint ellipsoids and segment tubes
  (:class:`detgn.realtime.views.Painter`, the pictures of ``detgn serve``), in metres, in the input's
  frame as given (no axis is turned: a y-up tracker frame needs a transform to a z-up one in TF).

Nothing reads the node's clock: stamps come from the input messages, so ``use_sim_time`` (rclpy's own
parameter) and a replayed bag work as they do for any node. The numbers and the layout need no rclpy
(:func:`forecast_array`, :func:`read_forecast_array`, :func:`input_order`); :class:`ForecastNode` and
:func:`run` import it.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from detgn.realtime.wire import BAD_INPUT, BadInput

if TYPE_CHECKING:
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from rclpy.subscription import MessageInfo

    from detgn.config import Ros2Config
    from detgn.realtime.predictor import Forecast, Predictor

SKIP = "_"
"""A ``joints`` entry for a pose the model does not use (a tracker's extra joints)."""
HEADER_FIELDS = (
    "seq",
    "stamp_sec_high",
    "stamp_sec_low",
    "stamp_nanosec_high",
    "stamp_nanosec_low",
    "latency_ms",
    "late",
    "dropped",
    "p",
    "recalibrated",
)
"""The first values of a forecast array, in this order (then ``T`` horizons; see :func:`forecast_array`)."""
VALUE_LABEL = "mean_mm:3,center_mm:3,covariance_mm2:9"
"""The label of a forecast array's last dimension: its 15 values per horizon and joint."""
_SEQ_MOD = 2**24  # float32 holds every integer below it exactly
_MM_PER = {"m": 1000.0, "mm": 1.0}

# ---- the forecast array: pure numpy ---------------------------------------------------------------


def _halves(n: int) -> tuple[float, float]:
    """An integer as ``(n // 2^16, n % 2^16)``: two values float32 holds exactly."""
    return float(n >> 16), float(n & 0xFFFF)


def forecast_array(
    forecast: Forecast,
    *,
    seq: int,
    stamp_sec: int,
    stamp_nanosec: int,
    latency_ms: float,
    late: int,
    dropped: int,
) -> tuple[list[tuple[str, int, int]], int, np.ndarray]:
    """One forecast as a ``Float32MultiArray``'s layout and data.

    ``data[:10]`` are :data:`HEADER_FIELDS`: ``seq`` modulo 2^24; the input's stamp as four 16-bit halves
    (``sec = high * 65536 + low``, the same for ``nanosec``: exact); ``latency_ms``; the ``late`` and
    ``dropped`` counts; the level ``p``; ``recalibrated`` (1 or 0). ``data[10 : 10 + T]`` are the horizons
    (s after the stamp). From ``data_offset = 10 + T`` on, a ``(T, J, 15)`` row-major array: per horizon
    and joint the mean forecast (x, y, z mm), the ellipsoid's centre (x, y, z mm) and its covariance (3 x 3
    row-major, mm^2); centre and covariance are NaN for a model without uncertainty.

    Returns:
        ``dims``: ``(label, size, stride)`` per dimension (``horizon``, ``joint``, :data:`VALUE_LABEL`);
        ``data_offset``; ``data``: ``(data_offset + T * J * 15,)`` float32.
    """
    mean = np.asarray(forecast.mean, np.float32)
    t, j = mean.shape[:2]
    ell = forecast.ellipsoids
    if ell is None:
        centre = np.full((t, j, 3), np.nan, np.float32)
        cov = np.full((t, j, 9), np.nan, np.float32)
    else:
        centre = np.asarray(ell.center, np.float32)
        cov = np.asarray(ell.covariance, np.float32).reshape(t, j, 9)
    header = [
        float(seq % _SEQ_MOD),
        *_halves(int(stamp_sec)),
        *_halves(int(stamp_nanosec)),
        latency_ms,
        late,
        dropped,
        forecast.p,
        float(forecast.recalibrated),
    ]
    values = np.concatenate([mean, centre, cov], axis=-1)  # (T, J, 15)
    data = np.concatenate([np.asarray(header, np.float32), np.asarray(forecast.horizons_s, np.float32)])
    dims = [("horizon", t, t * j * 15), ("joint", j, j * 15), (VALUE_LABEL, 15, 15)]
    return dims, len(data), np.concatenate([data, values.reshape(-1)])


@dataclass(frozen=True, eq=False)
class ForecastArray:
    """A forecast array read back (:func:`read_forecast_array`): the fields of ``detgn serve``'s
    ``Forecast`` message that are numbers. ``mean_mm`` and ``center_mm`` ``(T, J, 3)``, ``covariance_mm2``
    ``(T, J, 3, 3)``, ``horizons_s`` ``(T,)``; ``seq`` modulo 2^24."""

    seq: int
    stamp_sec: int
    stamp_nanosec: int
    latency_ms: float
    late: int
    dropped: int
    p: float
    recalibrated: bool
    horizons_s: np.ndarray
    mean_mm: np.ndarray
    center_mm: np.ndarray
    covariance_mm2: np.ndarray

    @property
    def stamp_s(self) -> float:
        return self.stamp_sec + 1e-9 * self.stamp_nanosec


def read_forecast_array(msg: Any) -> ForecastArray:
    """A ``std_msgs/msg/Float32MultiArray`` of :func:`forecast_array` (any object with ``layout.dim``,
    ``layout.data_offset`` and ``data``), reshaped. Raises ValueError for another layout."""
    dims = [(d.label, d.size) for d in msg.layout.dim]
    if len(dims) != 3 or dims[0][0] != "horizon" or dims[1][0] != "joint" or dims[2] != (VALUE_LABEL, 15):
        raise ValueError(f"not a detgn forecast array: dims {dims}")
    (_, t), (_, j) = dims[:2]
    data = np.asarray(msg.data, np.float32)
    offset = msg.layout.data_offset
    if offset != len(HEADER_FIELDS) + t or len(data) != offset + t * j * 15:
        raise ValueError(f"a forecast array of {len(data)} values, data_offset {offset}: not {t} x {j} x 15")
    h = dict(zip(HEADER_FIELDS, data[: len(HEADER_FIELDS)].astype(np.int64), strict=True))
    values = data[offset:].reshape(t, j, 15)
    return ForecastArray(
        seq=int(h["seq"]),
        stamp_sec=int(h["stamp_sec_high"] * 65536 + h["stamp_sec_low"]),
        stamp_nanosec=int(h["stamp_nanosec_high"] * 65536 + h["stamp_nanosec_low"]),
        latency_ms=float(data[5]),
        late=int(h["late"]),
        dropped=int(h["dropped"]),
        p=float(data[8]),
        recalibrated=bool(data[9]),
        horizons_s=data[len(HEADER_FIELDS) : offset],
        mean_mm=values[..., :3],
        center_mm=values[..., 3:6],
        covariance_mm2=values[..., 6:].reshape(t, j, 3, 3),
    )


# ---- the pose input -------------------------------------------------------------------------------


def input_order(joints: Sequence[str], model_joints: Sequence[str]) -> np.ndarray:
    """``(J,)`` the index into a PoseArray's poses of each model joint, for the ``joints`` parameter (the
    poses' names in order, :data:`SKIP` for a pose the model does not use; empty: the model's order).
    Raises ValueError, one line, for an unknown, repeated or missing joint."""
    if not joints:
        return np.arange(len(model_joints))
    known = ", ".join(model_joints)
    unknown = [n for n in joints if n != SKIP and n not in model_joints]
    if unknown:
        raise ValueError(
            f"parameter joints: unknown joint name(s) {', '.join(unknown[:5])} ('{SKIP}' skips a pose); "
            f"the model's joints: {known}"
        )
    twice = sorted({n for n in joints if n != SKIP and joints.count(n) > 1})
    if twice:
        raise ValueError(f"parameter joints: {', '.join(twice[:5])} named more than once")
    absent = [n for n in model_joints if n not in joints]
    if absent:
        raise ValueError(
            f"parameter joints: {len(joints)} names without the model's joint(s) {', '.join(absent[:5])}; "
            f"the model's joints: {known}"
        )
    return np.array([list(joints).index(n) for n in model_joints])


# ---- the node ---------------------------------------------------------------------------------------

PARAMETERS = {
    "model": "trained run folder, .safetensors ensemble or shipped model name (read at start)",
    "level": "level p of the ellipsoids and tubes (with a stored calibration: one of its levels)",
    "joints": f"the PoseArray's poses, by model joint name, in order ('{SKIP}': unused); empty: model order",
    "units": "units of the pose positions: m or mm",
    "frame_id": "frame of the outputs; empty: each input message's header.frame_id",
    "input_topic": "geometry_msgs/PoseArray in, one pose per joint",
    "forecast_topic": "std_msgs/Float32MultiArray out, per forecast (docs/REALTIME.md, ROS 2)",
    "status_topic": "std_msgs/String out, a JSON status per input frame",
    "markers_topic": "visualization_msgs/MarkerArray out",
    "deadline_ms": "a forecast ready later than this after its frame's receipt is late (0: one model frame)",
    "draw_hz": "markers at most this often (0: every frame)",
    "draw_step": "markers at the last forecast frame and every draw_step-th one before it",
    "draw_samples": "trajectory samples drawn per shown frame (0: none)",
    "tubes": "draw the segment tubes (needs trajectory samples)",
    "marker_lifetime_s": "how long a marker stays without a newer one",
}
"""The node's ROS parameters (all read-only once it runs) and their descriptions; their defaults are the
config's fields of the same names, ``level``'s its ``predictor.p``."""


class ForecastNode:
    """The ``detgn ros2`` node (see the module docstring): a :class:`~detgn.realtime.predictor.Predictor`
    stepped once per input ``PoseArray``.

    Args:
        cfg: the settings, the parameters' defaults (``detgn.config.Ros2Config``).
        predictor: the predictor to serve (default: made from the ``model`` and ``level`` parameters and
            ``cfg.predictor``); given, its level must be the ``level`` parameter's.
        context: the rclpy context (default: the global one); parameter_overrides: parameter values over
            the defaults, like ``--ros-args -p`` (which applies as well).
    Raises:
        ValueError: a bad parameter (one line, naming it); ImportError: no rclpy.
    """

    def __init__(
        self,
        cfg: Ros2Config,
        predictor: Predictor | None = None,
        *,
        context: Context | None = None,
        parameter_overrides: Sequence[Parameter[Any]] = (),
    ) -> None:
        from rclpy.node import Node

        self.node = Node(cfg.node_name, context=context, parameter_overrides=list(parameter_overrides))
        try:
            self._setup(cfg, predictor)
        except BaseException:
            self.node.destroy_node()
            raise

    def _param(self, name: str, default: object) -> Any:
        from rcl_interfaces.msg import ParameterDescriptor
        from rclpy.exceptions import ParameterException
        from rclpy.parameter import Parameter

        descriptor = ParameterDescriptor(description=PARAMETERS[name], read_only=True)
        value = default
        if isinstance(default, tuple):  # an empty list's type cannot be inferred: declare it typed
            value = list(default) if default else Parameter.Type.STRING_ARRAY
        try:
            p: Parameter[Any] = self.node.declare_parameter(name, value, descriptor)
        except ParameterException as err:
            raise ValueError(f"parameter {name}: {str(err).removesuffix(f': {name}')}") from None
        if p.type_ is Parameter.Type.NOT_SET:
            return ()
        return tuple(p.value) if isinstance(default, tuple) else p.value

    def _setup(self, cfg: Ros2Config, predictor: Predictor | None) -> None:
        from detgn.realtime.views import MarkerView, Painter

        self.params = params = self._read_params(cfg)
        self.predictor = pred = self._predictor(cfg, predictor, params)
        self.order = input_order(params["joints"], pred.joint_names)
        self.poses = len(params["joints"]) or pred.joints
        self.mm_per = _MM_PER[params["units"]]
        self.frame_id = params["frame_id"]
        self.deadline_ms = params["deadline_ms"] or 1000.0 / pred.fps
        self.draw_period_s = 1.0 / params["draw_hz"] if params["draw_hz"] else 0.0
        self.painter = Painter(
            pred.joint_names,
            pred.info.get("segments", ()),
            "z",  # no turn: the markers are in the input's frame, as TF expects
            pred.output_frames,
            params["draw_step"],
            params["draw_samples"],
            params["tubes"],
            pred.config.p,
            pred.calibration,
        )
        self.markers = MarkerView(self.painter, _RclpyTypes(), {}, self.frame_id, params["marker_lifetime_s"])
        self.counts: dict[str, int] = {}
        """Processed frames by status (a Status value, or bad_input)."""
        self.received = self.late = self.dropped = self.drawn = 0
        self._last_seq: dict[bytes, int] = {}
        self._last_draw_s = -math.inf
        self._connect(params)

    def _read_params(self, cfg: Ros2Config) -> dict[str, Any]:
        """The node's parameters (declared, defaults from ``cfg``), checked (``ValueError`` naming one)."""
        defaults = {name: cfg.predictor.p if name == "level" else getattr(cfg, name) for name in PARAMETERS}
        params = {name: self._param(name, default) for name, default in defaults.items()}
        if params["units"] not in _MM_PER:
            raise ValueError(f"parameter units: {params['units']!r}, expected 'm' or 'mm'")
        for name in ("deadline_ms", "draw_hz", "marker_lifetime_s", "draw_samples"):
            if not params[name] >= 0:
                raise ValueError(f"parameter {name}: must be >= 0, got {params[name]}")
        if params["draw_step"] < 1:
            raise ValueError(f"parameter draw_step: must be >= 1, got {params['draw_step']}")
        for name in ("input_topic", "forecast_topic", "status_topic", "markers_topic"):
            if not params[name]:
                raise ValueError(f"parameter {name}: empty")
        return params

    @staticmethod
    def _predictor(cfg: Ros2Config, predictor: Predictor | None, params: dict[str, Any]) -> Predictor:
        """The predictor of parameters model and level (``predictor``, if given, checked against them)."""
        try:
            pcfg = replace(cfg.predictor, p=params["level"])
        except ValueError as err:
            raise ValueError(f"parameter level: {err}") from None
        if predictor is None:
            from detgn.realtime.predictor import Predictor

            predictor = Predictor.from_run(params["model"], **asdict(pcfg))
        elif not math.isclose(predictor.config.p, params["level"]):
            raise ValueError(
                f"parameter level {params['level']}: the predictor given runs {predictor.config.p}"
            )
        if predictor.context_joints:
            raise ValueError(
                f"model {params['model']}: it takes {predictor.context_joints} context joints, which a "
                "PoseArray of the person does not carry; detgn serve reads them (JSON input)"
            )
        return predictor

    def _connect(self, params: dict[str, Any]) -> None:
        """The publishers and the input subscription on the topics of ``params``."""
        from geometry_msgs.msg import PoseArray
        from rclpy.qos import (
            QoSDurabilityPolicy,
            QoSHistoryPolicy,
            QoSProfile,
            QoSReliabilityPolicy,
            qos_profile_sensor_data,
        )
        from std_msgs.msg import Float32MultiArray, String
        from visualization_msgs.msg import MarkerArray

        out = QoSProfile(
            history=QoSHistoryPolicy.KEEP_LAST,
            depth=10,
            reliability=QoSReliabilityPolicy.RELIABLE,
            durability=QoSDurabilityPolicy.VOLATILE,
        )
        node = self.node
        self._String, self._Array, self._MarkerArray = String, Float32MultiArray, MarkerArray
        self.status_pub = node.create_publisher(String, params["status_topic"], out)
        self.forecast_pub = node.create_publisher(Float32MultiArray, params["forecast_topic"], out)
        self.markers_pub = node.create_publisher(MarkerArray, params["markers_topic"], out)
        self.subscription = node.create_subscription(
            PoseArray, params["input_topic"], self._on_pose, qos_profile_sensor_data
        )

    def describe(self) -> str:
        """What the node reads and publishes, in a few lines."""
        p, pr = self.params, self.predictor
        topic = {
            k: self.node.resolve_topic_name(p[f"{k}_topic"])
            for k in ("input", "forecast", "status", "markers")
        }
        order = "the order of parameter joints" if p["joints"] else "the model's joint order"
        return "\n".join(
            [
                f"model {p['model']}: {pr.joints} joints, {pr.input_frames} -> {pr.output_frames} frames at "
                f"{pr.fps:g} fps, backend {pr.config.backend}, level {pr.config.p:g}; deadline "
                f"{self.deadline_ms:g} ms",
                f"in: {topic['input']} (geometry_msgs/msg/PoseArray: {self.poses} poses in {p['units']}, "
                f"{order})",
                f"out: {topic['forecast']} (std_msgs/msg/Float32MultiArray), {topic['status']} "
                f"(std_msgs/msg/String), {topic['markers']} (visualization_msgs/msg/MarkerArray)",
                f"forecast joint order: {', '.join(pr.joint_names)}",
            ]
        )

    def summary(self) -> str:
        """The counts in one line."""
        statuses = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())) or "none"
        return (
            f"{self.received} frames ({statuses}), {self.dropped} dropped, {self.late} late "
            f"(> {self.deadline_ms:g} ms), markers drawn {self.drawn} times"
        )

    def _read(self, msg: Any) -> np.ndarray:
        """The ``(J, 3)`` mm pose of a PoseArray, in the model's joint order. Raises BadInput."""
        if len(msg.poses) != self.poses:
            raise BadInput(f"PoseArray has {len(msg.poses)} poses, expected {self.poses} (parameter joints)")
        xyz = np.array([(q.position.x, q.position.y, q.position.z) for q in msg.poses], np.float64)
        return xyz[self.order] * self.mm_per

    def _count_dropped(self, info: MessageInfo) -> None:
        """Frames a publisher sent that never reached the callback (its sequence numbers skip them)."""
        number, gid = info.get("publication_sequence_number"), info.get("publisher_gid")
        if number is None or gid is None:
            return
        key = bytes(gid.get("data", b""))
        last = self._last_seq.get(key)
        if last is not None and number > last + 1:
            self.dropped += number - last - 1
        self._last_seq[key] = number

    def _on_pose(self, msg: Any, info: MessageInfo) -> None:
        """Step one PoseArray through the predictor and publish its status, forecast and markers."""
        received = time.monotonic()
        seq = self.received
        self.received += 1
        self._count_dropped(info)
        stamp = msg.header.stamp
        t = stamp.sec + 1e-9 * stamp.nanosec
        forecast, pose = None, None
        try:
            pose = self._read(msg)
            result = self.predictor.step(pose, t)
        except ValueError as err:  # BadInput, or the predictor's ValueError for what the reader let by
            status, message = BAD_INPUT, str(err)
            self.node.get_logger().warning(f"bad input, frame {seq}: {message}", throttle_duration_sec=1.0)
        else:
            status, message, forecast = result.status.value, result.message, result.forecast
        latency_ms = 1e3 * (time.monotonic() - received)
        self.counts[status] = self.counts.get(status, 0) + 1
        self.late += latency_ms > self.deadline_ms
        header = msg.header if not self.frame_id else type(msg.header)(stamp=stamp, frame_id=self.frame_id)
        if forecast is not None:
            dims, offset, data = forecast_array(
                forecast, seq=seq, stamp_sec=stamp.sec, stamp_nanosec=stamp.nanosec,
                latency_ms=latency_ms, late=self.late, dropped=self.dropped,
            )  # fmt: skip
            self.forecast_pub.publish(self._array(dims, offset, data))
        row = {
            "seq": seq,
            "t": t,
            "frame_id": header.frame_id,
            "status": status,
            "message": message,
            "latency_ms": round(latency_ms, 3),
            "late": self.late,
            "dropped": self.dropped,
            "held_joints": [] if forecast is None else list(forecast.held_joints),
        }
        self.status_pub.publish(self._String(data=json.dumps(row)))
        now = time.monotonic()
        if pose is not None and now - self._last_draw_s >= self.draw_period_s:
            self._last_draw_s = now
            self._draw(header, pose, forecast)

    def _array(self, dims: list[tuple[str, int, int]], offset: int, data: np.ndarray) -> Any:
        from std_msgs.msg import MultiArrayDimension, MultiArrayLayout

        layout = MultiArrayLayout(
            dim=[MultiArrayDimension(label=label, size=size, stride=stride) for label, size, stride in dims],
            data_offset=offset,
        )
        return self._Array(layout=layout, data=data)

    def _draw(self, header: Any, pose: np.ndarray, forecast: Forecast | None) -> None:
        """The markers of one frame (its pose unless a joint is lost, its forecast if any)."""
        stamp_ns = header.stamp.sec * 10**9 + header.stamp.nanosec
        drawing = self.painter.draw(stamp_ns, pose if np.isfinite(pose).all() else None, forecast)
        self.markers.msgs.frame_id = header.frame_id
        parts = self.markers.markers(drawing)
        if parts:
            self.markers_pub.publish(self._MarkerArray(markers=[m for part in parts.values() for m in part]))
            self.drawn += 1

    def close(self) -> None:
        self.node.destroy_node()


class _RclpyTypes:
    """rclpy's message classes under the names of a rosbags typestore: what
    :class:`detgn.viz.ros_bag.MarkerMessages` builds the markers from."""

    def __init__(self) -> None:
        from builtin_interfaces.msg import Duration, Time
        from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
        from sensor_msgs.msg import CompressedImage
        from std_msgs.msg import ColorRGBA, Header
        from visualization_msgs.msg import Marker, MarkerArray, MeshFile

        classes = (Duration, Time, Point, Pose, Quaternion, Vector3, CompressedImage, ColorRGBA, Header)
        self.types = {f"{c.__module__.split('.')[0]}/msg/{c.__name__}": c for c in classes}
        for c in (Marker, MarkerArray, MeshFile):
            self.types[f"visualization_msgs/msg/{c.__name__}"] = c


def _import_rclpy() -> None:
    """rclpy and the message packages, or a one-line SystemExit naming the extra."""
    try:
        import geometry_msgs.msg  # noqa: F401
        import rclpy  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
        import std_msgs.msg  # noqa: F401
        import visualization_msgs.msg  # noqa: F401
    except ImportError as err:
        raise SystemExit(
            f"detgn ros2: error: {err}: the node needs ROS 2's rclpy and message packages: "
            'pip install "detgn[ros2]" (Linux x86-64 wheels), or source a ROS 2 installation'
        ) from None


def run(cfg: Ros2Config) -> dict[str, int]:
    """Run ``detgn ros2``: rclpy with ``cfg.ros_args``, set torch's threads, make the node, freeze the
    collector (the steps of a serving process, :mod:`detgn.realtime.predictor`) and spin until Ctrl-C or
    the context's shutdown; returns the counts by status."""
    _import_rclpy()
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from detgn.realtime.predictor import freeze_gc, set_torch_threads

    try:
        rclpy.init(args=["detgn", *cfg.ros_args])
    except Exception as err:  # rclpy raises its own types for unknown or malformed ROS arguments
        raise SystemExit(
            f"detgn ros2: error: ROS 2 arguments {' '.join(cfg.ros_args)!r}: {type(err).__name__}: {err} "
            "(detgn ros2's own flags go before --ros-args)"
        ) from None
    try:
        set_torch_threads(cfg.torch_threads)
        node = ForecastNode(cfg)
        try:
            for line in node.describe().splitlines():
                print(f"detgn ros2: {line}", file=sys.stderr)
            freeze_gc()
            try:
                rclpy.spin(node.node)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
            print(f"detgn ros2: done: {node.summary()}", file=sys.stderr)
            return dict(node.counts)
        finally:
            node.close()
    finally:
        rclpy.try_shutdown()
