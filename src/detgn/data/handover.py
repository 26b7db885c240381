"""Dynamic human-to-human handover dataset (Kim et al., ICRA 2025; hyeonseong-kim98/dynamic_handover_dataset).

Files ``motion_{variant}_{i}.npz`` (``variant`` is ``normal`` for the 900 in-distribution motions,
``variation`` for the out-of-distribution ones), each holding

- ``pose_giver``, ``pose_receiver``: ``(T, 34, 3)`` ZED2i BODY_34 keypoints, metres, world frame
  (z up: pelvis at about 0.8 m, head at about 1.4 m);
- ``pose_object``: ``(T, 3)`` OptiTrack object position, metres;
- ``quat_object``: ``(T, 4)`` OptiTrack object orientation, scalar first ``(w, x, y, z)``;
- ``fps``: the frame rate (30 in every file of the release).

Nothing is repaired: NaN/inf, keypoints at exactly ``(0, 0, 0)`` (a tracking-loss placeholder, not a
measurement), bodies not in metres (a frame whose median segment length is outside
:data:`~detgn.data.motion.PLAUSIBLE_SEGMENT_MM`: a file in millimetres), non-unit quaternions, wrong
shapes and unreadable files are :class:`DataError`.

The dataset ``handover`` is :class:`Handover`.
"""

from __future__ import annotations

import re
import zipfile
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from detgn.data.datasets import Loaded
from detgn.data.groups import GroupedMotion, link_skeleton
from detgn.data.hrc import NodeGroupDataset, split_defaults, split_keys
from detgn.data.motion import (
    DataError,
    Motion,
    SkippedFiles,
    open_npz,
    require_plausible_units,
    skip_invalid_file,
)
from detgn.skeleton import skeleton

QUATERNION_ORDER = "wxyz"
"""Component order of ``quat_object``: scalar first (see :class:`HandoverRecording`)."""

FIELDS = ("pose_giver", "pose_receiver", "pose_object", "quat_object", "fps")
_NAME = re.compile(r"^motion_([a-z]+)_(\d+)\.npz$")
_QUAT_NORM_TOLERANCE = 1e-2
HANDOVER_BODY = "zed21"
"""Skeleton of the handover bodies as node groups (a subset of the files' ``zed34``)."""


@dataclass(frozen=True, eq=False)
class HandoverRecording:
    """One handover: giver, receiver and the handed object, all ``T`` frames long.

    Attributes:
        giver: :class:`Motion`, ``(T, 34, 3)`` float32 metres, skeleton ``zed34``, fps from the file.
        receiver: same for the receiver.
        object_position: ``(T, 3)`` float32 object position, metres, same world frame as the bodies.
        object_quaternion: ``(T, 4)`` float32 unit quaternions, **scalar first** ``(w, x, y, z)``,
            as stored. Evidence: upstream's only consumer (``notebooks/demo_h2h_motion_player.ipynb``)
            passes each row to ``quat2r`` in ``package/helper/transformation.py``, which treats
            ``Q[0]`` as the scalar; and in the data (all 900 files) ``|q[0]|`` averages 0.94, so read
            as ``wxyz`` the object's local z axis stays within about 26 degrees of world up (5th
            percentile of its z component 0.90; the upstream player draws the object as a cylinder
            along that axis), whereas read as ``xyzw`` it would point mostly downward. The sign
            (hemisphere) is not canonicalised but is continuous: no file flips sign between frames.
        meta: ``source`` (the file), ``dataset``, ``variant`` and ``motion_index`` (the ``i`` of
            ``motion_{variant}_{i}.npz``; absent if the file name does not follow that pattern).
    """

    giver: Motion
    receiver: Motion
    object_position: np.ndarray
    object_quaternion: np.ndarray
    meta: dict[str, str | int | float] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return self.giver.num_frames

    @property
    def fps(self) -> float:
        return self.giver.fps


def _read_fields(path: Path) -> dict[str, np.ndarray]:
    data = open_npz(path, ", ".join(FIELDS))
    with data:
        missing = [k for k in FIELDS if k not in data.files]
        if missing:
            raise DataError(f"{path}: missing field(s) {', '.join(missing)} (has {', '.join(data.files)})")
        out = {}
        for key in FIELDS:
            try:
                out[key] = data[key]
            except (zipfile.BadZipFile, ValueError, OSError, EOFError, zlib.error) as err:
                raise DataError(f"{path}: field {key}: unreadable (truncated or corrupt?): {err}") from err
    return out


def _check_array(path: Path, key: str, values: np.ndarray, tail: tuple[int, ...]) -> None:
    if values.ndim != 1 + len(tail) or values.shape[1:] != tail:
        expected = ", ".join(["T", *map(str, tail)])
        raise DataError(f"{path}: field {key}: shape {values.shape}, expected ({expected})")
    if not (np.issubdtype(values.dtype, np.floating) or np.issubdtype(values.dtype, np.integer)):
        raise DataError(f"{path}: field {key}: dtype {values.dtype}, expected numbers")
    flat = values.reshape(len(values), -1)
    bad = ~np.isfinite(flat)
    if bad.any():
        frame = int(np.argwhere(bad)[0, 0])
        raise DataError(
            f"{path}: field {key}: frame {frame}: non-finite value {flat[frame][bad[frame]][0]}; "
            f"{int(bad.any(axis=1).sum())} frame(s) affected"
        )


def _check_no_origin(path: Path, key: str, points: np.ndarray, names: tuple[str, ...] | None) -> None:
    """Points (``(T, 3)`` or ``(T, J, 3)``) at exactly (0, 0, 0) are placeholders for lost tracking."""
    at_origin = np.all(points == 0, axis=-1).reshape(len(points), -1)
    if at_origin.any():
        frame, joint = (int(i) for i in np.argwhere(at_origin)[0])
        what = f", joint {joint} ({names[joint]})" if names else ""
        raise DataError(
            f"{path}: field {key}: frame {frame}{what}: at exactly (0, 0, 0), a tracking-loss placeholder; "
            f"{int(at_origin.any(axis=1).sum())} frame(s) affected"
        )


def load_handover_file(path: Path) -> HandoverRecording:
    """Read and validate one ``motion_{variant}_{i}.npz``.

    Returns:
        :class:`HandoverRecording`: bodies ``(T, 34, 3)``, object position ``(T, 3)`` (metres),
        quaternion ``(T, 4)`` ``wxyz``, all float32, at the file's ``fps``.
    Raises:
        DataError: naming the file and the field (and frame): unreadable/truncated archive, missing
            field, wrong shape or dtype, frame counts that differ between fields, NaN/inf, a point at
            exactly (0, 0, 0), a body not in metres (e.g. millimetres: the message says which unit it
            looks like), a quaternion whose norm is not 1, a non-positive ``fps``.
        FileNotFoundError: ``path`` does not exist.
    """
    path = Path(path)
    arrays = _read_fields(path)
    skel = skeleton("zed34")
    tails: dict[str, tuple[int, ...]] = {
        "pose_giver": (skel.num_joints, 3),
        "pose_receiver": (skel.num_joints, 3),
    }
    tails |= {"pose_object": (3,), "quat_object": (4,)}
    for key, tail in tails.items():
        _check_array(path, key, arrays[key], tail)
    lengths = {key: len(arrays[key]) for key in tails}
    if len(set(lengths.values())) != 1:
        detail = ", ".join(f"{k} {n}" for k, n in lengths.items())
        raise DataError(f"{path}: fields have different frame counts: {detail}")
    if lengths["pose_giver"] == 0:
        raise DataError(f"{path}: no frames")

    fps_raw = arrays["fps"]
    if fps_raw.size != 1 or not np.issubdtype(fps_raw.dtype, np.number):
        raise DataError(f"{path}: field fps: expected one number, got shape {fps_raw.shape} {fps_raw.dtype}")
    fps = float(fps_raw.reshape(()))
    if not np.isfinite(fps) or fps <= 0:
        raise DataError(f"{path}: field fps: {fps} is not a positive frame rate")

    _check_no_origin(path, "pose_giver", arrays["pose_giver"], skel.joint_names)
    _check_no_origin(path, "pose_receiver", arrays["pose_receiver"], skel.joint_names)
    _check_no_origin(path, "pose_object", arrays["pose_object"], None)
    for key in ("pose_giver", "pose_receiver"):
        require_plausible_units(arrays[key], skel.segments, "m", f"{path}: field {key}")
    quat = arrays["quat_object"].astype(np.float32)
    off = np.abs(np.linalg.norm(quat.astype(np.float64), axis=1) - 1.0)
    if (off > _QUAT_NORM_TOLERANCE).any():
        frame = int(np.argmax(off > _QUAT_NORM_TOLERANCE))
        raise DataError(
            f"{path}: field quat_object: frame {frame}: norm {np.linalg.norm(quat[frame]):.4g}, expected a "
            f"unit quaternion"
        )

    meta: dict[str, str | int | float] = {"dataset": "handover", "source": str(path)}
    match = _NAME.match(path.name)
    if match:
        meta["variant"] = match.group(1)
        meta["motion_index"] = int(match.group(2))

    def person(key: str, role: str) -> Motion:
        positions = np.ascontiguousarray(arrays[key], dtype=np.float32)
        return Motion(positions, fps, "m", skel, {**meta, "role": role})

    return HandoverRecording(
        giver=person("pose_giver", "giver"),
        receiver=person("pose_receiver", "receiver"),
        object_position=np.ascontiguousarray(arrays["pose_object"], dtype=np.float32),
        object_quaternion=quat,
        meta=meta,
    )


def handover_file(root: Path, index: int, variant: str = "normal") -> Path:
    """The path of motion ``index`` (whether or not it exists)."""
    return Path(root) / f"motion_{variant}_{int(index)}.npz"


def handover_indices(root: Path, variant: str = "normal") -> list[int]:
    """Sorted motion indices of the ``motion_{variant}_{i}.npz`` files in the folder ``root``.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such handover data folder")
    matches = (_NAME.match(p.name) for p in root.iterdir())
    return sorted(int(m.group(2)) for m in matches if m and m.group(1) == variant)


def load_handover(
    root: Path,
    indices: Iterable[int] | None = None,
    variant: str = "normal",
    skip_invalid: bool = False,
) -> tuple[list[HandoverRecording], SkippedFiles]:
    """Load handover motions from the folder ``root``.

    Args:
        root: folder of ``motion_{variant}_{i}.npz`` files.
        indices: motion indices to load; ``None`` loads every file present.
        variant: ``"normal"`` (in-distribution) or ``"variation"`` (out-of-distribution).
        skip_invalid: ``False`` (default) raises on the first invalid file; ``True`` skips invalid
            files with a warning naming the file and the problem, and lists them as skipped.
    Returns:
        ``(recordings, skipped)``: recordings sorted by motion index; ``skipped`` (:class:`SkippedFiles`)
        lists requested files that do not exist (``skipped.absent``; for ``indices=None``: gaps in the
        numbering below the highest index present), then, with ``skip_invalid``, the invalid files
        (``skipped.invalid``: path to the error). Nothing is invented.
    Raises:
        FileNotFoundError: ``indices`` is ``None`` and ``root`` is not a folder.
        DataError: an invalid file (unless ``skip_invalid``).
    """
    root = Path(root)
    if indices is None:
        found = handover_indices(root, variant)
        wanted = list(range(found[-1] + 1)) if found else []
    else:
        wanted = sorted({int(i) for i in indices})
    recordings: list[HandoverRecording] = []
    missing: list[Path] = []
    invalid: dict[Path, str] = {}
    for index in wanted:
        path = handover_file(root, index, variant)
        if not path.is_file():
            missing.append(path)
            continue
        try:
            recordings.append(load_handover_file(path))
        except DataError as err:
            skip_invalid_file(err, path, skip_invalid, invalid, "handover")
    return recordings, SkippedFiles(missing, invalid)


def node_groups(rec: HandoverRecording) -> GroupedMotion:
    """``rec`` as groups ``receiver`` and ``giver`` (:data:`HANDOVER_BODY` joints) and ``object`` (its
    position), metres, world frame; the object's orientation is not a group."""
    obj = link_skeleton("object", ("Object",))
    body = skeleton(HANDOVER_BODY)
    keep = list(body.source_indices or range(body.num_joints))  # a subset of zed34: its joints there

    def person(m: Motion) -> Motion:
        return Motion(np.ascontiguousarray(m.positions[:, keep]), m.fps, m.units, body, dict(m.meta))

    position = Motion(rec.object_position[:, None], rec.fps, "m", obj, {**rec.meta, "role": "object"})
    groups = {"receiver": person(rec.receiver), "giver": person(rec.giver), "object": position}
    return GroupedMotion(groups, "world (ZED / OptiTrack), z up", dict(rec.meta))


class Handover(NodeGroupDataset):
    """The handover dataset (``handover``) as node groups (:func:`node_groups`): ``receiver`` (forecast
    by default), ``giver``, ``object``; metres, world frame, z up, 30 fps. The partner plays the role of
    the paper's robot. Split: 80/10/10 of the motion indices ``0 .. max index present`` (900 in the
    release: 720/90/90); absent and invalid files are skipped and listed."""

    name = "handover"
    defaults = split_defaults("handover")
    default_target = "receiver"
    vertical_axis = 2  # split_fractions: NodeGroupDataset's 80/10/10

    def recordings(self, root: Path, part: str, seed: int) -> Loaded:
        found = handover_indices(root)
        keys = split_keys(range(found[-1] + 1) if found else [], self.split_fractions, seed)[part]
        recs, skipped = load_handover(root, indices=keys, skip_invalid=True)
        return [node_groups(r) for r in recs], skipped

    def load_file(self, path: Path) -> GroupedMotion:
        return node_groups(load_handover_file(path))
