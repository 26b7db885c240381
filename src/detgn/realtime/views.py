"""The pictures of ``detgn serve``: a forecast drawn as ROS 2 markers and as a live Foxglove scene.

:class:`Painter` turns one forecast into a :class:`Drawing`: numpy geometry in metres in a z-up frame (the
poses' vertical axis turned to +z, :func:`detgn.viz.scene.to_z_up`), at a few of the forecast's frames.
Two encoders draw it:

- :class:`MarkerView`: ``visualization_msgs/msg/MarkerArray`` messages (CDR) per key of
  :attr:`detgn.realtime.wire.Keys.markers`, built with :class:`detgn.viz.ros_bag.MarkerMessages` (the
  markers of ``detgn viz``'s ROS 2 bag);
- :class:`FoxgloveView`: a ``foxglove-sdk`` WebSocket server with a ``foxglove.SceneUpdate`` channel
  ``/detgn/scene`` (entities ``observed``, ``mean``, ``samples``, ``ellipsoids``, ``tubes``) and a JSON
  channel ``/detgn/status`` (one row per input frame: status, latency, late and dropped counts).

Both stamp their messages with the wall clock when drawn (so that the viewers' lifetimes, relative to
the stamp, hold whatever clock the tracker's timestamps use). Colours: by the person's side, as in every
picture of detgn (:data:`detgn.viz.scene.SIDE_COLOURS`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from detgn.data.groups import link_skeleton
from detgn.uncertainty.boundaries import tube_boundaries
from detgn.uncertainty.calibration import Calibration
from detgn.uncertainty.ellipsoid import rotation_to_quaternion_xyzw
from detgn.viz.ros_bag import M_PER_MM, MarkerMessages, MessageTypes, bone_points
from detgn.viz.scene import SIDE_COLOURS, joint_sides, rgba, segment_sides, to_z_up, tube_mesh, z_up_rotation

if TYPE_CHECKING:
    from foxglove.messages import Color, LinePrimitive, Point3, SpherePrimitive, Vector3

    from detgn.realtime.predictor import Forecast

SCENE_TOPIC = "/detgn/scene"
STATUS_TOPIC = "/detgn/status"
ENTITIES = ("observed", "mean", "samples", "ellipsoids", "tubes")
"""The ids of the Foxglove scene's entities."""


@dataclass(frozen=True, eq=False)
class Drawing:
    """One input frame's pictures, metres, z up; a part is None when there is nothing to draw.

    Attributes:
        stamp_ns: wall-clock time of the drawing (ns since the epoch).
        observed: ``(2 S, 3)`` the bone end points of the newest input pose (held joints filled).
        horizons: the drawn forecast frames ``H`` (0-based).
        mean: ``(H, 2 S, 3)`` the mean forecast's bones at those frames.
        samples: ``(H, k, 2 S, 3)`` the bones of up to ``k`` trajectory samples.
        ellipsoids: the joint ellipsoids at those frames; tubes: the segment tubes' mesh.
    """

    stamp_ns: int
    observed: np.ndarray | None = None
    horizons: tuple[int, ...] = ()
    mean: np.ndarray | None = None
    samples: np.ndarray | None = None
    ellipsoids: DrawnEllipsoids | None = None
    tubes: DrawnTubes | None = None


@dataclass(frozen=True, eq=False)
class DrawnEllipsoids:
    """The joint ellipsoids of a :class:`Drawing`, metres, z up.

    Attributes:
        centres, quaternions, diameters: ``(H, J, 3)``, ``(H, J, 4)`` (x, y, z, w), ``(H, J, 3)``: the
            centres, the axes' rotation and the full diameters along the axes.
    """

    centres: np.ndarray
    quaternions: np.ndarray
    diameters: np.ndarray

    def faded(self, colours: Sequence[tuple]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, tuple]]:
        """``(centre, quaternion, diameters, colour)`` of each drawn frame ``k`` then joint ``i``, coloured
        ``colours[i]`` fading over the frames (:func:`_fade`, opacity 0.35)."""
        n, j = self.centres.shape[:2]
        return [
            (self.centres[k, i], self.quaternions[k, i], self.diameters[k, i], _fade(colours[i], k, n, 0.35))
            for k in range(n)
            for i in range(j)
        ]


@dataclass(frozen=True, eq=False)
class DrawnTubes:
    """The segment tubes of a :class:`Drawing` as one mesh per drawn frame, metres, z up.

    Attributes:
        vertices: ``(H, V, 3)``; triangles: ``(F, 3)`` vertex indices; segment: ``(V,)`` each vertex's bone.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    segment: np.ndarray


class Painter:
    """Lays out forecasts of a model's joints as :class:`Drawing` s.

    Args:
        joint_names: the model's joints; segments: its bones (index pairs; the run's ``info["segments"]``).
        up: the poses' vertical axis.
        output_frames: ``T``; draw_step: the drawn forecast frames are the last and every ``draw_step``-th
            one before it (``T - 1``, ``T - 1 - draw_step``, ..., 0-based).
        draw_samples: at most this many trajectory samples (0: none).
        tubes: draw the level-``p`` segment tubes (from the samples: needs 2 or more).
        p: the level; calibration: the predictor's stored recalibration, or None (the tubes follow the
            rule of :func:`detgn.uncertainty.boundaries.boundaries`: its factors, else the model's own level).
        tube_stations, tube_ring: the tube mesh: sections along a bone, vertices per section (a live
            marker is built point by point in Python: coarser than the pictures of ``detgn viz``).
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        segments: Sequence[Sequence[int]],
        up: str,
        output_frames: int,
        draw_step: int,
        draw_samples: int,
        tubes: bool,
        p: float,
        calibration: Calibration | None,
        tube_stations: int = 4,
        tube_ring: int = 6,
    ) -> None:
        self.segments = tuple((int(a), int(b)) for a, b in segments)
        skeleton = link_skeleton("human", joint_names, self.segments)
        self.up = up
        self.bone_colours = [rgba(SIDE_COLOURS[s]) for s in segment_sides(skeleton, self.segments)]
        self.joint_colours = [rgba(SIDE_COLOURS[s]) for s in joint_sides(skeleton)]
        t = output_frames
        self.horizons = tuple(int(h) for h in np.arange(t - 1, draw_step - 2, -draw_step)[::-1]) or (t - 1,)
        self.draw_samples, self.tubes, self.p = draw_samples, tubes and bool(self.segments), p
        self.calibration = calibration
        self.output_frames = t
        self.tube_stations, self.tube_ring = tube_stations, tube_ring

    def bones(self, poses: np.ndarray) -> np.ndarray:
        """``(..., 2 S, 3)`` m, z up, of ``(..., J, 3)`` mm poses."""
        poses = np.asarray(poses, np.float64)
        flat = poses.reshape(-1, *poses.shape[-2:])
        out = np.stack([bone_points(p, self.segments, self.up) for p in flat])
        return out.reshape(*poses.shape[:-2], *out.shape[-2:])

    def draw(self, stamp_ns: int, observed_mm: np.ndarray | None, forecast: Forecast | None) -> Drawing:
        """The drawing of one frame: its pose ``(J, 3)`` mm (None: none to show) and its
        :class:`~detgn.realtime.predictor.Forecast` (None: no forecast)."""
        observed = None if observed_mm is None else self.bones(observed_mm)
        if forecast is None:
            return Drawing(stamp_ns, observed)
        h = list(self.horizons)
        parts: dict[str, np.ndarray] = {"mean": self.bones(forecast.mean[h])}
        samples = forecast.samples
        if samples is not None and self.draw_samples:
            picked = np.unique(np.linspace(0, len(samples) - 1, min(len(samples), self.draw_samples)).round())
            parts["samples"] = self.bones(samples[picked.astype(int)][:, h].swapaxes(0, 1))
        ell, drawn_ell = forecast.ellipsoids, None
        if ell is not None:
            rot = z_up_rotation(self.up) @ ell.rotation[h]  # (H, J, 3, 3) axes in the z-up frame
            drawn_ell = DrawnEllipsoids(
                centres=to_z_up(ell.center[h], self.up) * M_PER_MM,
                quaternions=rotation_to_quaternion_xyzw(rot),
                diameters=2.0 * ell.half_axes[h] * M_PER_MM,
            )
        tubes = None
        if self.tubes and samples is not None and len(samples) >= 2:
            tubes = self._tubes(samples, forecast, h)
        return Drawing(stamp_ns, observed, self.horizons, ellipsoids=drawn_ell, tubes=tubes, **parts)

    def _tubes(self, samples: np.ndarray, forecast: Forecast, h: list[int]) -> DrawnTubes:
        """The tube mesh at the drawn frames: the builder's tubes, recalibrated by its rule."""
        t = self.output_frames
        cal = self.calibration or Calibration()
        pred = forecast.predictive
        factor = cal.stored(self.p, t) if pred is None else cal.factor(pred, self.p, dim=2)
        tubes = tube_boundaries(
            samples[:, h],
            self.segments,
            self.p,
            None if factor is None else factor[h],
            self.tube_stations,
        )
        meshes = [tube_mesh(tubes, k, n_theta=self.tube_ring) for k in range(len(h))]
        vertices = np.stack([to_z_up(v, self.up) * M_PER_MM for v, _, _ in meshes])
        return DrawnTubes(vertices, meshes[0][1], meshes[0][2])


def _fade(colour: tuple, k: int, n: int, alpha: float = 1.0) -> tuple:
    """``colour`` at opacity ``alpha``, fading to 40 % of it over the ``n`` drawn frames (``k``-th)."""
    return (*colour[:3], alpha * (1.0 - 0.6 * k / max(n - 1, 1)))


@runtime_checkable
class CdrTypestore(MessageTypes, Protocol):
    """A rosbags typestore: message classes and their CDR encoding."""

    def serialize_cdr(self, message: object, typename: str) -> memoryview: ...


class MarkerView:
    """Drawings as ``visualization_msgs/msg/MarkerArray`` CDR messages, one per marker key.

    Args:
        painter: its colours; ts: a rosbags typestore (:class:`detgn.realtime.wire.Codec`'s);
        keys: what -> key (:attr:`detgn.realtime.wire.Keys.markers`); frame_id: the markers' frame;
        lifetime_s: how long a marker stays without a newer one (a stale forecast vanishes).
    """

    def __init__(
        self, painter: Painter, ts: MessageTypes, keys: dict[str, str], frame_id: str, lifetime_s: float
    ):
        self.painter, self.ts, self.keys = painter, ts, keys
        self.msgs = MarkerMessages(ts, frame_id, round(lifetime_s * 1e9))

    def messages(self, d: Drawing) -> dict[str, bytes]:
        """Key -> CDR bytes of the parts ``d`` has (``ts`` a rosbags typestore: rclpy's classes publish
        the ``Marker`` objects of :meth:`markers`)."""
        ts = self.ts
        if not isinstance(ts, CdrTypestore):
            raise TypeError("MarkerView.messages encodes CDR: it needs a rosbags typestore")
        return {
            self.keys[what]: bytes(ts.serialize_cdr(self.msgs.array(markers), self.msgs.ARRAY))
            for what, markers in self.markers(d).items()
        }

    def markers(self, d: Drawing) -> dict[str, list]:
        """What (a key of ``keys``) -> the ``Marker`` objects of that part of ``d`` (the parts it has), of
        the typestore's classes (the ROS 2 node passes rclpy's)."""
        m, stamp, pt = self.msgs, d.stamp_ns, self.painter
        pairs = [c for c in pt.bone_colours for _ in range(2)]
        n = len(d.horizons)
        out: dict[str, list] = {}
        if d.observed is not None:
            out["observed"] = [m.lines(stamp, "observed", 0, d.observed, pairs, 0.012)]
        if d.mean is not None:
            out["mean"] = [
                m.lines(stamp, "mean", k, d.mean[k], [_fade(c, k, n) for c in pairs], 0.01) for k in range(n)
            ]
        if d.samples is not None:
            out["samples"] = [
                m.lines(
                    stamp,
                    "samples",
                    k,
                    d.samples[k].reshape(-1, 3),
                    [_fade(c, k, n, 0.2) for c in pairs] * d.samples.shape[1],
                    0.003,
                )
                for k in range(n)
            ]
        if d.ellipsoids is not None:
            out["joints"] = [
                m.sphere(stamp, "joint_ellipsoids", index, *sphere)
                for index, sphere in enumerate(d.ellipsoids.faded(pt.joint_colours))
            ]
        if d.tubes is not None:
            corners = d.tubes.triangles.reshape(-1)
            seg = d.tubes.segment[corners]
            faded = [[_fade(c, k, n, 0.25) for c in pt.bone_colours] for k in range(n)]
            out["segments"] = [
                m.triangles(
                    stamp, "segment_tubes", k, d.tubes.vertices[k][corners], [faded[k][s] for s in seg]
                )
                for k in range(n)
            ]
        return out


STATUS_SCHEMA = {
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "t": {"type": "number"},
        "status": {"type": "string"},
        "message": {"type": "string"},
        "latency_ms": {"type": "number"},
        "late": {"type": "integer"},
        "dropped": {"type": "integer"},
    },
}
"""The JSON schema of the Foxglove ``/detgn/status`` rows."""


class FoxgloveView:
    """A ``foxglove-sdk`` WebSocket server on ``host:port`` (0: a free port) showing the drawings live.

    Raises:
        ImportError: no foxglove-sdk. OSError: the server does not start (e.g. the port in use).

    Open it in Foxglove (app or desktop): *Open connection* -> *Foxglove WebSocket* -> ``ws://host:port``
    (:attr:`url`), and add a 3D panel (topic ``/detgn/scene``) and a plot or raw-messages panel
    (``/detgn/status``).
    """

    def __init__(self, painter: Painter, host: str, port: int, frame_id: str, lifetime_s: float) -> None:
        try:
            import foxglove
            from foxglove import messages as fm
            from foxglove.channels import SceneUpdateChannel
        except ImportError as err:
            raise ImportError('the Foxglove view needs foxglove-sdk: pip install "detgn[live]"') from err
        self.fm, self.painter, self.frame_id = fm, painter, frame_id
        self.lifetime = fm.Duration(sec=int(lifetime_s), nsec=round((lifetime_s % 1) * 1e9))
        self.context = foxglove.Context()  # this server's own channels, not the process-wide ones
        try:
            self.server = foxglove.start_server(
                name="detgn serve", host=host, port=port, context=self.context
            )
        except RuntimeError as err:  # foxglove's error, e.g. the port in use
            raise OSError(
                f"Foxglove server on {host}:{port}: {err} (--foxglove-port 0: a free port)"
            ) from None
        self.scene = SceneUpdateChannel(SCENE_TOPIC, context=self.context)
        self.status = foxglove.Channel(STATUS_TOPIC, schema=STATUS_SCHEMA, context=self.context)
        self.host, self.port = host, self.server.port

    @property
    def url(self) -> str:
        """The WebSocket address a Foxglove client opens."""
        return f"ws://{self.host}:{self.port}"

    def _points(self, xyz: np.ndarray) -> list[Point3]:
        return [self.fm.Point3(x=float(x), y=float(y), z=float(z)) for x, y, z in xyz]

    def _vector(self, v: np.ndarray) -> Vector3:
        return self.fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def _colour(self, c: tuple) -> Color:
        return self.fm.Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))

    def _lines(self, points: np.ndarray, colours: list, thickness: float) -> LinePrimitive:
        fm = self.fm
        return fm.LinePrimitive(
            type=fm.LinePrimitiveLineType.LineList,
            thickness=thickness,
            scale_invariant=False,
            points=self._points(points),
            colors=[self._colour(c) for c in colours],
        )

    def _ellipsoid(
        self, centre: np.ndarray, quat_xyzw: np.ndarray, diameters: np.ndarray, colour: tuple
    ) -> SpherePrimitive:
        fm = self.fm
        x, y, z, w = (float(v) for v in quat_xyzw)
        pose = fm.Pose(position=self._vector(centre), orientation=fm.Quaternion(x=x, y=y, z=z, w=w))
        return fm.SpherePrimitive(pose=pose, size=self._vector(diameters), color=self._colour(colour))

    def entities(self, d: Drawing) -> dict[str, dict]:
        """Entity id -> its primitives (``SceneEntity`` keyword arguments), for the parts ``d`` has."""
        pt, n = self.painter, len(d.horizons)
        pairs = [c for c in pt.bone_colours for _ in range(2)]
        out: dict[str, dict] = {}
        if d.observed is not None:
            out["observed"] = {"lines": [self._lines(d.observed, pairs, 0.012)]}
        if d.mean is not None:
            out["mean"] = {
                "lines": [self._lines(d.mean[k], [_fade(c, k, n) for c in pairs], 0.01) for k in range(n)]
            }
        if d.samples is not None:
            per_sample = d.samples.shape[1]
            out["samples"] = {
                "lines": [
                    self._lines(
                        d.samples[k].reshape(-1, 3), [_fade(c, k, n, 0.2) for c in pairs] * per_sample, 0.003
                    )
                    for k in range(n)
                ]
            }
        if d.ellipsoids is not None:
            out["ellipsoids"] = {
                "spheres": [self._ellipsoid(*e) for e in d.ellipsoids.faded(pt.joint_colours)]
            }
        if d.tubes is not None:
            tubes = d.tubes
            indices = [int(i) for i in tubes.triangles.reshape(-1)]
            out["tubes"] = {
                "triangles": [
                    self.fm.TriangleListPrimitive(
                        points=self._points(tubes.vertices[k]),
                        indices=indices,
                        colors=[self._colour(_fade(pt.bone_colours[s], k, n, 0.25)) for s in tubes.segment],
                    )
                    for k in range(n)
                ]
            }
        return out

    def draw(self, d: Drawing) -> None:
        """Log ``d`` as one ``SceneUpdate``: each part an entity; the parts ``d`` lacks are deleted."""
        fm = self.fm
        stamp = fm.Timestamp(sec=d.stamp_ns // 10**9, nsec=d.stamp_ns % 10**9)
        entities = self.entities(d)
        deletion = fm.SceneEntityDeletionType.MatchingId
        update = fm.SceneUpdate(
            deletions=[
                fm.SceneEntityDeletion(timestamp=stamp, type=deletion, id=name)
                for name in ENTITIES
                if name not in entities
            ],
            entities=[
                fm.SceneEntity(
                    timestamp=stamp, frame_id=self.frame_id, id=name, lifetime=self.lifetime, **parts
                )
                for name, parts in entities.items()
            ],
        )
        self.scene.log(update, log_time=d.stamp_ns)

    def log_status(self, row: dict, stamp_ns: int) -> None:
        """One ``/detgn/status`` row (:data:`STATUS_SCHEMA`)."""
        self.status.log(row, log_time=stamp_ns)

    def close(self) -> None:
        self.server.stop()
