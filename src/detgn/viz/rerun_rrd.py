"""A rerun recording (``.rrd``) of a forecast window: open it with ``rerun forecast.rrd``.

Needs the optional extra ``rerun`` (``pip install "detgn[rerun]"``, package ``rerun-sdk``).

Layout (positions in metres, the data's own axes; ``world`` carries the view coordinates that put
its vertical axis up). Timelines: ``frame`` (0 = first observed frame) and ``time`` (seconds after
the last observed frame; negative while observing).

- ``world/ground``: the ground plane (static mesh under the lowest foot).
- ``world/ground_truth/{bones,joints}``: the observed frames, then the true future.
- ``world/forecast/mean/{bones,joints}``: the ensemble mean (future frames).
- ``world/forecast/samples``: every MC-dropout sample's bones, translucent.
- ``world/uncertainty/joints``: ``Ellipsoids3D`` of the predicted joints at level ``p`` (centres,
  half-axes, rotation quaternions).
- ``world/uncertainty/segments``: the bone tubes as one ``Mesh3D`` per frame.
- ``world/partner``: robot / partner nodes and links, when present.
Colours: left limbs blue, right red, spine grey, partner green (:mod:`detgn.viz.scene`).
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import numpy as np

from detgn.extras import import_extra
from detgn.fileio import atomic_named_path
from detgn.viz.scene import PARTNER_COLOUR, Boundaries, ForecastScene, link_ends, rgba, tube_mesh, with_alpha

if TYPE_CHECKING:
    from rerun import RecordingStream

M_PER_MM = 1e-3


def _u8(colours: np.ndarray) -> np.ndarray:
    """``(..., 4)`` RGBA in [0, 1] as rerun's uint8."""
    return np.round(np.asarray(colours) * 255.0).astype(np.uint8)


def write_rrd(scene: ForecastScene, bounds: Boundaries, path: Path, application_id: str = "detgn") -> Path:
    """Write the scene (mm in, m in the file) and its boundaries to ``path``.

    Args:
        scene: the window; bounds: its boundaries (:func:`detgn.viz.scene.boundaries`).
        path: the ``.rrd`` file to write.
    Returns:
        ``path``.
    """
    rr = import_extra("rerun", "writing .rrd files", "rerun-sdk", "rerun")
    path = Path(path)
    with atomic_named_path(path) as tmp:  # a failed write keeps the old file; a symlink is replaced
        rec = rr.RecordingStream(application_id)
        rec.save(str(tmp))
        _record(rec, rr, scene, bounds)
        rec.flush()
        rec.disconnect()
    return path


def _record(rec: RecordingStream, rr: ModuleType, scene: ForecastScene, bounds: Boundaries) -> None:
    """Log the scene and its boundaries into the recording ``rec`` (see :func:`write_rrd`)."""
    segs = scene.skeleton.segments
    pred = list(scene.predicted)
    bone_col, sample_col = _u8(scene.bone_colours), _u8(with_alpha(scene.bone_colours, 0.15))
    joint_col, ell_col = _u8(scene.joint_colours), _u8(with_alpha(scene.joint_colours, 0.35))
    tube_col = _u8(with_alpha(scene.tube_colours, 0.25))

    rec.log("world", getattr(rr.ViewCoordinates, f"RIGHT_HAND_{scene.up.upper()}_UP"), static=True)
    _log_ground(rec, rr, scene)

    def bones(pose: np.ndarray) -> np.ndarray:  # (S, 2, 3) m
        return link_ends(pose, segs) * M_PER_MM

    n, t = scene.input_frames, scene.output_frames
    for i in range(n + t):
        rec.set_time("frame", sequence=i)
        rec.set_time("time", duration=(i - n + 1) / scene.fps)
        f = i - n
        truth = scene.observed[i] if f < 0 else scene.truth[f]
        rec.log("world/ground_truth/bones", rr.LineStrips3D(bones(truth), colors=bone_col, radii=0.012))
        rec.log(
            "world/ground_truth/joints", rr.Points3D(truth[pred] * M_PER_MM, colors=joint_col, radii=0.018)
        )
        if scene.partner is not None:
            _log_partner(rec, rr, scene.partner[i], scene.partner_segments)
        if f < 0:
            continue
        rec.log(
            "world/forecast/mean/bones", rr.LineStrips3D(bones(scene.mean[f]), colors=bone_col, radii=0.01)
        )
        rec.log(
            "world/forecast/mean/joints",
            rr.Points3D(scene.mean[f, pred] * M_PER_MM, colors=joint_col, radii=0.015),
        )
        strips = np.concatenate([bones(s) for s in scene.samples[:, f]])
        rec.log(
            "world/forecast/samples",
            rr.LineStrips3D(strips, colors=np.tile(sample_col, (scene.samples.shape[0], 1)), radii=0.003),
        )
        ell = bounds.ellipsoids
        rec.log(
            "world/uncertainty/joints",
            rr.Ellipsoids3D(
                centers=ell.center[f] * M_PER_MM,
                half_sizes=ell.half_axes[f] * M_PER_MM,
                quaternions=ell.quaternion_xyzw[f],
                colors=ell_col,
                fill_mode="solid",
            ),
        )
        verts, tris, seg_of = tube_mesh(bounds.tubes, f)
        rec.log(
            "world/uncertainty/segments",
            rr.Mesh3D(
                vertex_positions=verts * M_PER_MM, triangle_indices=tris, vertex_colors=tube_col[seg_of]
            ),
        )


def _log_ground(rec: RecordingStream, rr: ModuleType, scene: ForecastScene) -> None:
    """A square under the lowest point of the window, 1.2 x the extent of the motion."""
    allp = np.concatenate([scene.observed, scene.truth]).reshape(-1, 3)
    up = "xyz".index(scene.up)
    other = [k for k in range(3) if k != up]
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.6 * float((hi - lo)[other].max())
    corners = np.zeros((4, 3))
    corners[:, up] = lo[up]
    for c, (s0, s1) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        corners[c, other[0]] = centre[other[0]] + s0 * half
        corners[c, other[1]] = centre[other[1]] + s1 * half
    rec.log(
        "world/ground",
        rr.Mesh3D(
            vertex_positions=corners * M_PER_MM,
            triangle_indices=[[0, 1, 2], [0, 2, 3]],
            albedo_factor=[200, 196, 184, 140],
        ),
        static=True,
    )


def _log_partner(
    rec: RecordingStream, rr: ModuleType, nodes_mm: np.ndarray, segments: tuple[tuple[int, int], ...]
) -> None:
    """The partner's ``(P, 3)`` nodes (mm) of one frame, and its links ``segments``."""
    p = nodes_mm * M_PER_MM
    colour = _u8(np.array([rgba(PARTNER_COLOUR)]))[0]
    rec.log("world/partner/nodes", rr.Points3D(p, colors=colour, radii=0.02))
    if segments:
        links = link_ends(p, segments)
        rec.log("world/partner/links", rr.LineStrips3D(links, colors=colour, radii=0.015))
