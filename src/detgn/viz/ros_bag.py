"""A ROS 2 bag of ``visualization_msgs/msg/MarkerArray`` for RViz or Foxglove, written without ROS.

Needs the optional extra ``ros`` (``pip install "detgn[ros]"``, package ``rosbags``). The bag is a
folder (``metadata.yaml`` + one sqlite3 file, rosbag2 format 9, CDR, ROS 2 Humble message
definitions). One message per topic and motion frame, stamped ``(i + 1) / fps`` seconds (``i = 0`` the
first observed frame). Positions in metres in a z-up frame ``world`` (the data's vertical axis
rotated to +z, :func:`detgn.viz.scene.to_z_up`).

Topics:

- ``/detgn/ground_truth``: ``LINE_LIST`` bones (observed frames, then the true future).
- ``/detgn/forecast/mean``: ``LINE_LIST`` bones of the ensemble mean (future frames).
- ``/detgn/forecast/samples``: one ``LINE_LIST`` with the bones of the MC-dropout samples.
- ``/detgn/uncertainty/joints``: one ``SPHERE`` per predicted joint: pose = ellipsoid centre and
  orientation (the rotation of its axes), scale = the full diameters ``2 x half-axes`` (RViz scales a
  unit-diameter sphere), level ``p``.
- ``/detgn/uncertainty/segments``: one ``TRIANGLE_LIST`` with the bone tubes.
- ``/detgn/partner``: ``LINE_LIST`` links and ``SPHERE_LIST`` nodes of the robot / partner (only
  when the scene has one).
Marker ids are stable from frame to frame, so each message replaces the previous one.

:class:`MarkerMessages` and :func:`bone_points` build these markers; ``detgn serve``
(:mod:`detgn.realtime.views`) publishes live ones with them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from detgn.extras import import_extra
from detgn.fileio import atomic_named_path
from detgn.uncertainty.ellipsoid import rotation_to_quaternion_xyzw
from detgn.viz import scene as sc
from detgn.viz.scene import Boundaries, ForecastScene, link_ends, to_z_up, tube_mesh, with_alpha

M_PER_MM = 1e-3
FRAME_ID = "world"
TOPICS = (
    "/detgn/ground_truth",
    "/detgn/forecast/mean",
    "/detgn/forecast/samples",
    "/detgn/uncertainty/joints",
    "/detgn/uncertainty/segments",
    "/detgn/partner",
)


def write_bag(
    scene: ForecastScene, bounds: Boundaries, path: Path, max_samples: int = 32, overwrite: bool = True
) -> Path:
    """Write the scene and its boundaries as a rosbag2 folder at ``path``.

    Args:
        scene: the window (mm); bounds: its boundaries (:func:`detgn.viz.scene.boundaries`).
        path: the bag folder (replaced if it exists and ``overwrite``).
        max_samples: at most this many samples (evenly picked) in ``/detgn/forecast/samples``; the
            tubes use a coarser mesh than the pictures (8 vertices per ring, every other station): a
            rosbags message is built point by point in Python.
    Returns:
        ``path``.
    """
    import_extra("rosbags", "writing ROS 2 bags", "rosbags", "ros")  # missing: said before any work
    path = Path(path)
    if (path.exists() or path.is_symlink()) and not overwrite:
        raise FileExistsError(f"{path} exists")
    # moved into place when whole: a failed write keeps the old bag, a symlink is replaced, never followed
    with atomic_named_path(path) as tmp:
        _write_bag(scene, bounds, tmp, max_samples)
    return path


def _write_bag(scene: ForecastScene, bounds: Boundaries, path: Path, max_samples: int) -> None:
    """The bag's messages into a new rosbag2 folder at ``path`` (see :func:`write_bag`)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    msgs = MarkerMessages(ts)
    up = scene.up
    segs = scene.skeleton.segments
    bone_col = [tuple(c) for c in scene.bone_colours]
    ell_col = with_alpha(scene.joint_colours, 0.35)
    tube_col = with_alpha(scene.tube_colours, 0.25)
    turn = sc.z_up_rotation(up)
    n, t = scene.input_frames, scene.output_frames
    rot = turn @ bounds.ellipsoids.rotation  # (T, Jp, 3, 3) axes in the z-up frame
    quat = rotation_to_quaternion_xyzw(rot)

    def twice(colours: list) -> list:
        return [c for c in colours for _ in range(2)]

    with Writer(path, version=9) as writer:
        topics = [tp for tp in TOPICS if tp != "/detgn/partner" or scene.partner is not None]
        conns = {topic: writer.add_connection(topic, msgs.ARRAY, typestore=ts) for topic in topics}
        k = scene.samples.shape[0]
        picked = np.unique(np.linspace(0, k - 1, min(k, max_samples)).round().astype(int))
        for i in range(n + t):
            stamp_ns = round((i + 1) * 1e9 / scene.fps)
            f = i - n
            truth = scene.observed[i] if f < 0 else scene.truth[f]
            truth_bones = bone_points(truth, segs, up)
            out = {
                "/detgn/ground_truth": [
                    msgs.lines(stamp_ns, "ground_truth", 0, truth_bones, twice(bone_col), 0.012)
                ]
            }
            if scene.partner is not None:
                p = to_z_up(scene.partner[i], up) * M_PER_MM
                green = sc.rgba(sc.PARTNER_COLOUR)
                part = [msgs.spheres(stamp_ns, "partner", 1, p, green, 0.04)]
                if scene.partner_segments:
                    ends = link_ends(p, scene.partner_segments)
                    part.append(
                        msgs.lines(
                            stamp_ns, "partner", 0, ends.reshape(-1, 3), [green] * (2 * len(ends)), 0.03
                        )
                    )
                out["/detgn/partner"] = part
            if f >= 0:
                mean = bone_points(scene.mean[f], segs, up)
                out["/detgn/forecast/mean"] = [msgs.lines(stamp_ns, "mean", 0, mean, twice(bone_col), 0.01)]
                pts = np.concatenate([bone_points(s, segs, up) for s in scene.samples[picked, f]])
                faint = [(r, g, b, 0.2) for r, g, b, _ in twice(bone_col)] * len(picked)
                out["/detgn/forecast/samples"] = [msgs.lines(stamp_ns, "samples", 0, pts, faint, 0.003)]
                ell = bounds.ellipsoids
                centres = to_z_up(ell.center[f], up) * M_PER_MM
                diam = 2.0 * ell.half_axes[f] * M_PER_MM
                out["/detgn/uncertainty/joints"] = [
                    msgs.sphere(stamp_ns, "joint_ellipsoids", j, centres[j], quat[f, j], diam[j], tuple(c))
                    for j, c in enumerate(ell_col)
                ]
                verts, tris, seg_of = tube_mesh(bounds.tubes, f, n_theta=8, station_step=2)
                tri_pts = to_z_up(verts[tris.reshape(-1)], up) * M_PER_MM
                tri_col = [tuple(c) for c in tube_col[seg_of[tris.reshape(-1)]]]
                out["/detgn/uncertainty/segments"] = [
                    msgs.triangles(stamp_ns, "segment_tubes", 0, tri_pts, tri_col)
                ]
            for topic, markers in out.items():
                writer.write(conns[topic], stamp_ns, ts.serialize_cdr(msgs.array(markers), msgs.ARRAY))


def bone_points(pose: np.ndarray, segments: tuple[tuple[int, int], ...], up: str) -> np.ndarray:
    """``(2 S, 3)`` m in the z-up frame: the end points of the ``S`` bones of a ``(J, 3)`` mm pose whose
    vertical axis is ``up``, pair by pair (a ``LINE_LIST``'s points)."""
    return to_z_up(link_ends(pose, segments).reshape(-1, 3), up) * M_PER_MM


class MessageTypes(Protocol):
    """Message classes by ROS name (``"std_msgs/msg/Header"``): a rosbags typestore, or rclpy's classes."""

    @property
    def types(self) -> Mapping[str, Any]:  # message classes are built at run time: no static type
        ...


class MarkerMessages:
    """Builders of ``visualization_msgs`` messages from a rosbags typestore (``ts``, e.g. ROS 2 Humble's).

    Args:
        frame_id: every marker's ``header.frame_id``.
        lifetime_ns: every marker's ``lifetime`` (0: until replaced); live markers expire so that a stale
            forecast vanishes.
    """

    ARRAY = "visualization_msgs/msg/MarkerArray"

    def __init__(self, ts: MessageTypes, frame_id: str = FRAME_ID, lifetime_ns: int = 0) -> None:
        self.frame_id = frame_id
        sec, nanosec = divmod(int(lifetime_ns), 10**9)
        t = ts.types
        self.Marker = t["visualization_msgs/msg/Marker"]
        self.MarkerArray = t[self.ARRAY]
        self.Header = t["std_msgs/msg/Header"]
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.lifetime = self.Duration(sec=sec, nanosec=nanosec)
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Color = t["std_msgs/msg/ColorRGBA"]
        self.no_image = t["sensor_msgs/msg/CompressedImage"](
            header=self.Header(stamp=self.Time(sec=0, nanosec=0), frame_id=""), format="",
            data=np.zeros(0, np.uint8),
        )  # fmt: skip
        self.no_mesh = t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8))

    def _colour(self, c: tuple[float, ...]) -> object:
        return self.Color(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3]))

    def _marker(
        self, stamp_ns: int, ns: str, ident: int, kind: int, *, pose: object = None,
        scale: tuple = (1.0, 1.0, 1.0), colour: tuple = (1.0, 1.0, 1.0, 1.0),
        points: np.ndarray | None = None, colours: list | None = None,
    ) -> object:  # fmt: skip
        m = self.Marker
        pts = np.zeros((0, 3)) if points is None else np.asarray(points, np.float64)
        header = self.Header(
            stamp=self.Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=self.frame_id
        )
        identity = self.Pose(
            position=self.Point(x=0.0, y=0.0, z=0.0), orientation=self.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        )
        return m(
            header=header, ns=ns, id=ident, type=kind, action=m.ADD, pose=pose or identity,
            scale=self.Vector3(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
            color=self._colour(colour), lifetime=self.lifetime, frame_locked=False,
            points=[self.Point(x=x, y=y, z=z) for x, y, z in pts.tolist()],
            colors=[self._colour(c) for c in (colours or [])], texture_resource="",
            texture=self.no_image, uv_coordinates=[], text="", mesh_resource="", mesh_file=self.no_mesh,
            mesh_use_embedded_materials=False,
        )  # fmt: skip

    def lines(
        self, stamp_ns: int, ns: str, ident: int, points: np.ndarray, colours: list, width_m: float
    ) -> object:
        """``LINE_LIST``: consecutive point pairs are segments; ``width_m`` is the line width (scale.x)."""
        return self._marker(
            stamp_ns,
            ns,
            ident,
            self.Marker.LINE_LIST,
            scale=(width_m, 0.0, 0.0),
            points=points,
            colours=colours,
        )

    def spheres(
        self, stamp_ns: int, ns: str, ident: int, points: np.ndarray, colour: tuple, diam_m: float
    ) -> object:
        """``SPHERE_LIST`` of equal spheres of diameter ``diam_m``."""
        return self._marker(
            stamp_ns, ns, ident, self.Marker.SPHERE_LIST, scale=(diam_m,) * 3, colour=colour, points=points
        )

    def sphere(
        self, stamp_ns: int, ns: str, ident: int, centre: np.ndarray, quat_xyzw: np.ndarray,
        diam_m: np.ndarray, colour: tuple,
    ) -> object:  # fmt: skip
        """``SPHERE`` scaled to an ellipsoid: full diameters along its (rotated) axes."""
        pose = self.Pose(
            position=self.Point(x=float(centre[0]), y=float(centre[1]), z=float(centre[2])),
            orientation=self.Quaternion(
                x=float(quat_xyzw[0]), y=float(quat_xyzw[1]), z=float(quat_xyzw[2]), w=float(quat_xyzw[3])
            ),
        )
        return self._marker(
            stamp_ns, ns, ident, self.Marker.SPHERE, pose=pose, scale=tuple(diam_m), colour=colour
        )

    def triangles(self, stamp_ns: int, ns: str, ident: int, points: np.ndarray, colours: list) -> object:
        """``TRIANGLE_LIST``: consecutive point triples are triangles, one colour per vertex."""
        return self._marker(
            stamp_ns,
            ns,
            ident,
            self.Marker.TRIANGLE_LIST,
            points=points,
            colours=colours,
            colour=(1, 1, 1, 1),
        )

    def array(self, markers: list) -> object:
        return self.MarkerArray(markers=markers)
