"""What ``detgn serve`` reads and writes on the wire: the pose input, the key names and the ROS 2 messages.

Pure Python and numpy, plus ``rosbags`` for the CDR messages (imported when a :class:`Codec` is made);
no transport, no torch. docs/REALTIME.md ("detgn serve") describes the formats for other languages.

**Pose input** (one frame per Zenoh sample, or per line on stdin), either of:

- JSON, an object: ``{"t": 12.34, "joints": [[x, y, z], ...], "seq": 17, "names": [...], "units": "mm",
  "context": [[x, y, z], ...]}``. ``t``: the capture time in seconds (any origin, increasing);
  ``joints``: ``J`` rows of ``x, y, z``, in the model's joint order, or in the order of ``names`` (then
  every model joint must be named; other names are ignored); ``null`` (or NaN) for a lost joint or
  coordinate. Optional: ``seq`` (an integer the output echoes), ``units`` (``"mm"``, the default, or
  ``"m"``), ``context`` (the context joints of a model with context nodes, same units), ``robot`` (a
  robot's points for the proximity of ``detgn serve``, same units: ``L`` rows ``[x, y, z]`` held over the
  horizon, or ``T`` such lists, its planned points at each forecast frame).
- CDR, a ROS 2 ``geometry_msgs/msg/PoseArray``: ``header.stamp`` is ``t``, ``poses[j].position`` joint
  ``j`` in the model's order, in metres (a ROS 2 tracker node publishing through a Zenoh bridge). A
  payload is CDR when it starts with a CDR encapsulation header (``00 01`` or ``00 00``), else JSON.

**JSON lines** (``detgn serve --stdout``): one object per input frame, :func:`forecast_json`.

**Output**, CDR-encoded ROS 2 messages (ROS 2 Humble definitions) on keys under a prefix
(:class:`Keys`): ``detgn_msgs/msg/Forecast`` (the status and the numbers; its definition ships with the
package, :func:`ros_package_path`) and ``visualization_msgs/msg/MarkerArray`` (the pictures,
:mod:`detgn.realtime.views`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from detgn.realtime.transport import MAX_LINE_CHARS, TooLongLine

if TYPE_CHECKING:
    from detgn.realtime.predictor import Forecast
    from detgn.uncertainty.proximity import Proximity

FORECAST_TYPE = "detgn_msgs/msg/Forecast"
"""The ROS 2 type of the numbers (``assets/ros/detgn_msgs/msg/Forecast.msg``)."""
MARKERS_TYPE = "visualization_msgs/msg/MarkerArray"
POSES_TYPE = "geometry_msgs/msg/PoseArray"
BAD_INPUT = "bad_input"
"""The status of a frame that could not be read (not a :class:`detgn.realtime.stream.Status`: the frame
never reached the predictor)."""


def ros_package_path() -> Path:
    """The ROS 2 interface package ``detgn_msgs`` shipped with detgn (``package.xml``, ``CMakeLists.txt``,
    ``msg/Forecast.msg``): copy it into a colcon workspace to read the forecasts in ROS 2."""
    return Path(str(resources.files("detgn") / "assets" / "ros" / "detgn_msgs"))


@dataclass(frozen=True)
class Keys:
    """The Zenoh keys of ``detgn serve`` under ``prefix``; with ``zenoh-bridge-ros2dds`` key ``a/b`` is the
    ROS 2 topic ``/a/b``."""

    prefix: str = "detgn"
    """The first chunk(s) of every key (no leading or trailing ``/``)."""

    def __post_init__(self) -> None:
        if not self.prefix or self.prefix.startswith("/") or self.prefix.endswith("/") or "*" in self.prefix:
            raise ValueError(f"key prefix {self.prefix!r}: chunks without a leading or trailing '/' or '*'")

    @property
    def pose(self) -> str:
        """Input: one pose frame per sample (JSON or a CDR ``PoseArray``)."""
        return f"{self.prefix}/pose"

    @property
    def forecast(self) -> str:
        """``detgn_msgs/msg/Forecast``, one per input frame."""
        return f"{self.prefix}/forecast"

    @property
    def markers(self) -> dict[str, str]:
        """``MarkerArray`` keys by what they draw (:mod:`detgn.realtime.views`): the observed pose, the mean
        forecast, samples, joint ellipsoids, segment tubes; the names of :mod:`detgn.viz.ros_bag`'s topics."""
        names = {
            "observed": "observed",
            "mean": "forecast/mean",
            "samples": "forecast/samples",
            "joints": "uncertainty/joints",
            "segments": "uncertainty/segments",
        }
        return {what: f"{self.prefix}/{name}" for what, name in names.items()}


# ---- pose input -------------------------------------------------------------------------------------


class BadInput(ValueError):
    """A frame that cannot be read; the message says why in one line."""


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    """A JSON object's pairs as a dict; a key given twice is :class:`BadInput` (which one would count is
    the sender's intent, not ours to guess)."""
    out: dict = {}
    for key, value in pairs:
        if key in out:
            raise BadInput(f"field {key!r} given twice in one JSON object")
        out[key] = value
    return out


@dataclass(frozen=True, eq=False)
class PoseFrame:
    """One pose frame as read from the wire.

    Attributes:
        t: capture time (s).
        joints_mm: ``(J, 3)`` in the model's joint order, NaN for lost joints.
        seq: the sender's frame number, or None.
        context_mm: ``(J_context, 3)`` context joints, or None.
        robot_mm: a robot's points, ``(L, 3)`` now or ``(T, L, 3)`` planned over the horizon, or None.
    """

    t: float
    joints_mm: np.ndarray
    seq: int | None = None
    context_mm: np.ndarray | None = None
    robot_mm: np.ndarray | None = None


_MM_PER = {"mm": 1.0, "m": 1000.0}


def _points(value: object, what: str, rows: int | None) -> np.ndarray:
    """``(R, 3)`` float64 from a JSON list of ``[x, y, z]`` rows (None -> NaN)."""
    if not isinstance(value, list) or not all(isinstance(r, list) and len(r) == 3 for r in value):
        raise BadInput(f"{what!r} must be a list of [x, y, z] rows")
    for i, r in enumerate(value):
        for v in r:  # JSON numbers only: a string "12.5" or a boolean is the sender's bug, not a coordinate
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise BadInput(f"{what!r} row {i}: {str(v)[:40]!r} is not a number or null")
    try:
        arr = np.array([[math.nan if v is None else float(v) for v in r] for r in value], np.float64)
    except OverflowError:
        raise BadInput(f"{what!r} holds a value beyond float64's range: not a number or null") from None
    if rows is not None and len(arr) != rows:
        raise BadInput(f"{what!r} has {len(arr)} rows, expected {rows}")
    return arr.reshape(-1, 3)


def _robot(value: object) -> np.ndarray:
    """A frame's ``robot`` field: ``(L, 3)`` rows, or ``(T, L, 3)``: a list of such lists (a plan)."""
    if (
        isinstance(value, list)
        and value
        and all(isinstance(r, list) and r and isinstance(r[0], list) for r in value)
    ):
        steps = [_points(r, f"robot step {k}", None) for k, r in enumerate(value)]
        if len({len(s) for s in steps}) != 1:
            raise BadInput("'robot' plan: every step must list the same points")
        return np.stack(steps)
    points = _points(value, "robot", None)
    if not len(points):
        raise BadInput("'robot' lists no points")
    return points


class PoseReader:
    """Reads pose frames (the module docstring's formats) for a model's joints.

    Args:
        joint_names: the model's ``J`` joint names, in its order.
        context_joints: the model's context joints (0: none).
        codec: decodes CDR ``PoseArray`` payloads (None: JSON only).
    """

    def __init__(
        self, joint_names: Sequence[str], context_joints: int = 0, codec: Codec | None = None
    ) -> None:
        self.joint_names = tuple(joint_names)
        self.context_joints = context_joints
        self.codec = codec

    def read(self, payload: bytes | str) -> PoseFrame:
        """One frame from a JSON text or a CDR ``PoseArray``. Raises :class:`BadInput`."""
        if isinstance(payload, TooLongLine) or len(payload) > MAX_LINE_CHARS:
            size = int(payload) if isinstance(payload, TooLongLine) else len(payload)
            raise BadInput(f"a message of {size} characters, over the {MAX_LINE_CHARS} read: skipped")
        if isinstance(payload, bytes) and payload[:2] in (b"\x00\x01", b"\x00\x00"):
            return self._pose_array(payload)
        try:
            obj = json.loads(payload, object_pairs_hook=_unique_keys)
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise BadInput(f"not JSON: {err}") from None
        except RecursionError:
            raise BadInput("not JSON: nested too deeply") from None
        if not isinstance(obj, dict):
            raise BadInput(f"a JSON object expected, got {type(obj).__name__}")
        return self._json(obj)

    def _json(self, obj: dict) -> PoseFrame:
        unknown = set(obj) - {"t", "joints", "seq", "names", "units", "context", "robot"}
        if unknown:
            raise BadInput(
                f"unknown field(s) {sorted(unknown)}; known: t, joints, seq, names, units, context, robot"
            )
        for field in ("t", "joints"):
            if field not in obj:
                raise BadInput(f"missing field {field!r}")
        t = obj["t"]
        if isinstance(t, bool) or not isinstance(t, int | float) or (isinstance(t, int) and abs(t) > 2**53):
            raise BadInput(f"'t' must be a number of seconds, got {str(t)[:40]}")
        seq = obj.get("seq")
        if seq is not None and (isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**63):
            raise BadInput(f"'seq' must be an integer in [0, 2^63), got {str(seq)[:40]}")
        units = obj.get("units", "mm")
        if units not in _MM_PER:
            raise BadInput(f"'units' must be 'mm' or 'm', got {units!r}")
        names = obj.get("names")
        j = len(self.joint_names)
        if names is None:
            joints = _points(obj["joints"], "joints", j)
        else:
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise BadInput("'names' must be a list of joint names")
            twice = sorted({n for n in names if names.count(n) > 1})
            if twice:
                raise BadInput(f"'names' lists joint(s) {', '.join(twice[:5])} more than once")
            rows = _points(obj["joints"], "joints", len(names))
            where = {n: i for i, n in enumerate(names)}
            absent = [n for n in self.joint_names if n not in where]
            if absent:
                raise BadInput(f"'names' lacks the model's joint(s) {', '.join(absent[:5])}")
            joints = rows[[where[n] for n in self.joint_names]]
        context = None
        if "context" in obj or self.context_joints:
            if self.context_joints == 0:
                raise BadInput("'context' given, but the model has no context joints")
            if "context" not in obj:
                raise BadInput(f"the model needs 'context' ({self.context_joints} rows) with every frame")
            context = _points(obj["context"], "context", self.context_joints) * _MM_PER[units]
        robot = _robot(obj["robot"]) * _MM_PER[units] if obj.get("robot") is not None else None
        return PoseFrame(float(t), joints * _MM_PER[units], seq, context, robot)

    def _pose_array(self, payload: bytes) -> PoseFrame:
        if self.codec is None:
            raise BadInput("a CDR payload, but no ROS 2 codec (rosbags) to read it")
        if self.context_joints:
            raise BadInput("a PoseArray cannot carry the context joints this model needs: send JSON")
        try:
            msg: Any = self.codec.ts.deserialize_cdr(payload, POSES_TYPE)  # a generated message class
        except Exception as err:  # rosbags raises several types on truncated or foreign payloads
            raise BadInput(f"not a CDR {POSES_TYPE}: {type(err).__name__}: {err}") from None
        j = len(self.joint_names)
        if len(msg.poses) != j:
            raise BadInput(f"PoseArray has {len(msg.poses)} poses, the model {j} joints")
        joints = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], np.float64)
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        return PoseFrame(t, joints * 1000.0)


def pose_json(
    t: float,
    joints_mm: np.ndarray,
    seq: int | None = None,
    names: Sequence[str] | None = None,
    context_mm: np.ndarray | None = None,
) -> str:
    """A pose frame as JSON text (the input format), NaN written as ``null``; what a tracker sends."""

    def rows(a: np.ndarray) -> list:
        return [[None if not math.isfinite(v) else float(v) for v in r] for r in np.asarray(a, np.float64)]

    obj: dict = {"t": float(t), "joints": rows(joints_mm)}
    if seq is not None:
        obj["seq"] = int(seq)
    if names is not None:
        obj["names"] = list(names)
    if context_mm is not None:
        obj["context"] = rows(context_mm)
    return json.dumps(obj, separators=(",", ":"))


# ---- ROS 2 messages -----------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class ForecastMessage:
    """A decoded ``detgn_msgs/msg/Forecast`` (see its ``.msg`` for the fields), arrays reshaped: ``mean_mm``
    and ``center_mm`` ``(T, J, 3)``, ``covariance_mm2`` ``(T, J, 3, 3)``, ``samples_mm`` ``(K, T, J, 3)``
    (zero-size when absent)."""

    stamp_s: float
    frame_id: str
    seq: int
    status: str
    message: str
    latency_ms: float
    late: int
    dropped: int
    p: float
    recalibrated: bool
    joint_names: tuple[str, ...]
    held_joints: tuple[str, ...]
    horizons_s: np.ndarray
    mean_mm: np.ndarray
    center_mm: np.ndarray
    covariance_mm2: np.ndarray
    samples_mm: np.ndarray


class Codec:
    """CDR encoding of the ROS 2 messages: a rosbags typestore (ROS 2 Humble) with ``detgn_msgs`` added."""

    def __init__(self) -> None:
        try:
            from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        except ImportError as err:
            raise ImportError('detgn serve needs rosbags: pip install "detgn[live]"') from err
        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        text = (ros_package_path() / "msg" / "Forecast.msg").read_text()
        self.ts.register(get_types_from_msg(text, FORECAST_TYPE))
        types = self.ts.types
        self._Forecast = types[FORECAST_TYPE]
        self._Header, self._Time = types["std_msgs/msg/Header"], types["builtin_interfaces/msg/Time"]

    def header(self, stamp_s: float, frame_id: str) -> Any:  # the typestore's class: no static type
        """A ``std_msgs/Header`` stamped ``stamp_s`` seconds (0 when not finite, or beyond the int32 seconds
        of a ROS time)."""
        ok = math.isfinite(stamp_s) and -(2**31) <= stamp_s < 2**31 - 1
        sec, nanosec = divmod(round(stamp_s * 1e9) if ok else 0, 10**9)
        return self._Header(stamp=self._Time(sec=int(sec), nanosec=int(nanosec)), frame_id=frame_id)

    def forecast(
        self,
        *,
        stamp_s: float,
        frame_id: str,
        seq: int,
        status: str,
        message: str,
        latency_ms: float,
        late: int,
        dropped: int,
        p: float,
        joint_names: Sequence[str],
        forecast: Forecast | None = None,
        samples: bool = False,
    ) -> bytes:
        """The CDR bytes of one ``Forecast`` message; the arrays from ``forecast`` (a
        :class:`detgn.realtime.predictor.Forecast`, or None: empty), its samples only if ``samples``."""

        def flat(a: np.ndarray | None) -> np.ndarray:
            return np.zeros(0, np.float32) if a is None else np.ascontiguousarray(a, np.float32).reshape(-1)

        f = forecast
        ell = None if f is None else f.ellipsoids
        draws = f.samples if f is not None and samples and f.samples is not None else None
        msg = self._Forecast(
            header=self.header(stamp_s, frame_id),
            seq=int(seq),
            status=status,
            message=message,
            latency_ms=float(latency_ms),
            late=int(late),
            dropped=int(dropped),
            p=float(p),
            recalibrated=bool(f is not None and f.recalibrated),
            joint_names=list(joint_names),
            held_joints=[] if f is None else list(f.held_joints),
            horizons_s=flat(None if f is None else f.horizons_s),
            mean_mm=flat(None if f is None else f.mean),
            center_mm=flat(None if ell is None else ell.center),
            covariance_mm2=flat(None if ell is None else ell.covariance),
            samples=0 if draws is None else len(draws),
            samples_mm=flat(draws),
        )
        return bytes(self.ts.serialize_cdr(msg, FORECAST_TYPE))

    def decode_forecast(self, payload: bytes) -> ForecastMessage:
        """A ``Forecast`` message's CDR bytes, decoded and reshaped (:class:`ForecastMessage`)."""
        m: Any = self.ts.deserialize_cdr(payload, FORECAST_TYPE)  # a generated message class
        j, t = len(m.joint_names), len(m.horizons_s)

        def shaped(a: np.ndarray, *shape: int) -> np.ndarray:
            return (
                np.asarray(a, np.float32).reshape(shape) if len(a) else np.zeros((0, *shape[1:]), np.float32)
            )

        return ForecastMessage(
            stamp_s=m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec,
            frame_id=m.header.frame_id,
            seq=int(m.seq),
            status=m.status,
            message=m.message,
            latency_ms=float(m.latency_ms),
            late=int(m.late),
            dropped=int(m.dropped),
            p=float(m.p),
            recalibrated=bool(m.recalibrated),
            joint_names=tuple(m.joint_names),
            held_joints=tuple(m.held_joints),
            horizons_s=np.asarray(m.horizons_s, np.float32),
            mean_mm=shaped(m.mean_mm, t, j, 3),
            center_mm=shaped(m.center_mm, t, j, 3),
            covariance_mm2=shaped(m.covariance_mm2, t, j, 3, 3),
            samples_mm=shaped(m.samples_mm, m.samples, t, j, 3),
        )

    def pose_array(self, stamp_s: float, joints_mm: np.ndarray, frame_id: str = "world") -> bytes:
        """A ``(J, 3)`` mm pose as the CDR bytes of a ``geometry_msgs/msg/PoseArray`` (positions in metres,
        identity orientations): the ROS 2 form of the pose input."""
        types = self.ts.types
        pose, point, quat = (types[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
        poses = [
            pose(
                position=point(x=float(x), y=float(y), z=float(z)),
                orientation=quat(x=0.0, y=0.0, z=0.0, w=1.0),
            )
            for x, y, z in np.asarray(joints_mm, np.float64) / 1000.0
        ]
        msg = types[POSES_TYPE](header=self.header(stamp_s, frame_id), poses=poses)
        return bytes(self.ts.serialize_cdr(msg, POSES_TYPE))


# ---- JSON lines -----------------------------------------------------------------------------------------

JSON_DECIMALS = 1
"""Decimals of the mm values in a JSON line: 0.1 mm, far below a tracker's noise (fewer digits encode and
parse faster)."""


def ellipsoid_axes(forecast: Forecast) -> np.ndarray | None:
    """``(T, J, 3, 3)`` the semi-axes of the forecast's level-``p`` ellipsoids, mm: row ``i`` is the ``i``-th
    axis's direction times its half-length, longest first (None without ellipsoids). A point ``x`` is
    inside joint ``j``'s ellipsoid at frame ``k`` when ``sum_i ((x - c) . a_i / |a_i|^2)^2 <= 1``, ``c`` its
    centre and ``a_i`` its rows."""
    ell = forecast.ellipsoids
    if ell is None:
        return None
    return np.swapaxes(ell.rotation, -1, -2) * ell.half_axes[..., :, None]


def _mm(a: np.ndarray | None, decimals: int) -> list | None:
    return None if a is None else np.round(np.asarray(a, np.float64), decimals).tolist()


def forecast_json(
    row: dict,
    forecast: Forecast | None,
    proximity: Proximity | None = None,
    decimals: int = JSON_DECIMALS,
) -> str:
    """One JSON line of ``detgn serve --stdout`` (docs/REALTIME.md, "JSON lines"): ``row``'s fields (seq, t,
    status, message, latency_ms, late, dropped), then the forecast's: ``p``, ``recalibrated``,
    ``held_joints``, ``mean_mm`` ``(T, J, 3)``, ``center_mm`` ``(T, J, 3)`` and ``axes_mm`` ``(T, J, 9)``: per
    joint the three semi-axis vectors of :func:`ellipsoid_axes` one after the other (nine numbers per joint
    encode faster than three lists of three), mm to ``decimals`` places, null without a forecast (or without
    uncertainty), and ``proximity`` (:func:`proximity_fields`, null without a robot)."""
    f = forecast
    ell = None if f is None else f.ellipsoids
    axes = None if f is None else ellipsoid_axes(f)
    out = {
        **row,
        "p": None if f is None else f.p,
        "recalibrated": None if f is None else f.recalibrated,
        "held_joints": None if f is None else list(f.held_joints),
        "mean_mm": _mm(None if f is None else f.mean, decimals),
        "center_mm": _mm(None if ell is None else ell.center, decimals),
        "axes_mm": _mm(None if axes is None else axes.reshape(*axes.shape[:-2], 9), decimals),
        "proximity": None if proximity is None else proximity_fields(proximity, f, decimals),
    }
    return json.dumps(out, separators=(",", ":"))


def proximity_fields(proximity: Proximity, forecast: Forecast | None, decimals: int = JSON_DECIMALS) -> dict:
    """The ``proximity`` object of a JSON line: per robot link (``L``) the closest approach to the human's
    level-``p`` segment tubes over the horizon, ``distance_mm`` (0 where the link enters a tube), the
    horizon index ``step`` and its time after ``t``, ``in_s``, and ``intersects``; ``min_mm``: the least."""
    horizons = None if forecast is None else forecast.horizons_s
    return {
        "min_mm": round(float(proximity.distance.min()), decimals) if proximity.distance.size else None,
        "distance_mm": _mm(proximity.distance, decimals),
        "step": proximity.step.astype(int).tolist(),
        "in_s": None if horizons is None else np.round(horizons[proximity.step], 4).tolist(),
        "intersects": proximity.intersects.astype(bool).tolist(),
    }
