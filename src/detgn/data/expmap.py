"""Exponential maps and the forward kinematics of the Human3.6M and CMU exp-map releases, and what the
two share as datasets (:class:`ExpmapRelease`)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from detgn.data.cache import cached_arrays
from detgn.data.datasets import Actions, DatasetDefaults, GroupTask, Loaded, WindowSpec, load_parts
from detgn.data.groups import GroupedMotion
from detgn.data.motion import DataError, Motion, SkippedFiles
from detgn.data.textio import line_numbers, read_float_table
from detgn.data.windows import EvalWindows
from detgn.skeleton import EvalJoints, Skeleton

SINGLE_GROUP = "human"
"""The one node group of an exp-map release's recordings."""


def expmap_to_rotmat(r: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: ``(..., 3)`` exponential maps (radians) to ``(..., 3, 3)`` rotation matrices.

    ``R = I + sin(theta) K + (1 - cos(theta)) K^2`` with ``K`` the skew matrix of the unit axis; the
    zero rotation gives the identity (no division by zero).
    """
    theta = np.linalg.norm(r, axis=-1, keepdims=True)  # (..., 1)
    axis = np.divide(r, theta, out=np.zeros_like(r), where=theta > 0)
    x, y, z = axis[..., 0], axis[..., 1], axis[..., 2]
    zero = np.zeros_like(x)
    k = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=-1).reshape(*r.shape[:-1], 3, 3)
    s = np.sin(theta)[..., None]
    c = np.cos(theta)[..., None]
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def forward_kinematics(expmaps: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Joint positions from per-joint exp-map rotations, vectorised over frames.

    Row-vector convention of the releases: ``p_j = o_j R_parent + p_parent`` and
    ``R_j = r_j R_parent``, with ``o_j`` the rest offset and ``r_j`` the joint's local rotation.

    Args:
        expmaps: ``(T, J, 3)`` local rotations (radians), root first.
        skeleton: an FK skeleton (``offsets_mm`` set), ``J`` joints.
    Returns:
        ``(T, J, 3)`` float64 positions in mm, root at its rest offset (the origin).
    """
    if skeleton.offsets_mm is None:
        raise ValueError(f"skeleton {skeleton.name} has no offsets for forward kinematics")
    local = expmap_to_rotmat(expmaps)  # (T, J, 3, 3)
    offsets = skeleton.offsets_mm
    glob = np.empty_like(local)
    pos = np.empty((*expmaps.shape[:-1], 3))  # (T, J, 3)
    for j, p in enumerate(skeleton.parents):  # loop over joints, vectorised over frames
        if p < 0:
            glob[:, j] = local[:, j]
            pos[:, j] = offsets[j]
        else:
            glob[:, j] = local[:, j] @ glob[:, p]
            pos[:, j] = offsets[j] @ glob[:, p] + pos[:, p]
    return pos


def load_expmap_positions(path: Path, skeleton: Skeleton, subsample: int) -> np.ndarray:
    """Read an exp-map release file and return joint positions with global motion removed.

    Keeps every ``subsample``-th frame starting at the first (50 fps -> 25 fps for ``subsample=2``),
    zeroes the root translation and rotation (the first 6 values), then runs forward kinematics.

    Args:
        path: ``.txt`` or ``.txt.gz``; one frame per line, ``3 + 3 J`` comma-separated values.
        skeleton: the release's skeleton (``h36m32`` or ``cmu38``).
        subsample: frame step.
    Returns:
        ``(T, J, 3)`` float32 positions in mm.
    Raises:
        DataError: malformed line (file and line), NaN/inf (file, line and frame), too few values.
    """
    columns = 3 + 3 * skeleton.num_joints
    values = read_float_table(path, ",", columns)
    if not np.isfinite(values).all():
        lines = line_numbers(path)
        row = int(np.argwhere(~np.isfinite(values))[0, 0])
        raise DataError(
            f"{path}: line {lines[row]} (source frame {row}): non-finite value "
            f"{values[row][~np.isfinite(values[row])][0]}"
        )
    values = values[::subsample].copy()
    values[:, :6] = 0.0  # remove global translation and rotation
    expmaps = values[:, 3:].reshape(len(values), skeleton.num_joints, 3)
    return forward_kinematics(expmaps, skeleton).astype(np.float32)


def load_expmap_motion(
    path: Path, dataset: str, skeleton: Skeleton, subsample: int, fps: float, meta: dict, use_cache: bool
) -> Motion:
    """One exp-map release file as a :class:`Motion` of ``(T, J, 3)`` float32 positions in mm at ``fps``
    (:func:`load_expmap_positions`, through the conversion cache), with meta ``dataset``, then ``meta``
    (subject, action, sub-sequence), then ``source``."""
    arrays = cached_arrays(
        path,
        f"{dataset}-fk-sub{subsample}",
        lambda: {"positions": load_expmap_positions(path, skeleton, subsample)},
        use_cache,
        expect={"positions": (None, skeleton.num_joints, 3)},
    )
    return Motion(arrays["positions"], fps, "mm", skeleton, {"dataset": dataset, **meta, "source": str(path)})


class ExpmapRelease:
    """What the Human3.6M and CMU exp-map releases share as :class:`detgn.data.datasets.Dataset`: one
    person per recording (group :data:`SINGLE_GROUP`), positions in mm at 25 fps with global motion
    removed, y vertical, and a fixed task (``--target``, ``--context``, ``--fps`` and ``--split-seed`` do
    not apply).

    Subclasses set ``name``, ``defaults``, ``actions``, :attr:`joints`, :attr:`fps`, :attr:`read_parts`
    and :attr:`read_file`, and implement ``check_parts`` and ``test_windows``.
    """

    name: str
    defaults: DatasetDefaults
    actions: tuple[str, ...]
    read_parts: Callable[[Path, tuple[str, ...], tuple[str, ...]], tuple[list[Motion], SkippedFiles]]
    """The release's loader of ``(root, parts, actions)``: the motions, the files absent
    (:func:`detgn.data.cmu.load_cmu`, ...)."""
    read_file: Callable[[Path], Motion]
    """The release's reader of one file (:func:`detgn.data.cmu.load_cmu_file`, ...)."""
    grouped = False
    vertical_axis: int | None = 1
    joints: EvalJoints
    """The predicted and scored joints (:data:`detgn.skeleton.H36M_EVAL`, ...)."""
    fps: float
    """The rate of the loaded motions."""
    frame = "the body's: global translation and rotation removed, y vertical"
    """The coordinate frame of the recordings (:attr:`detgn.data.groups.GroupedMotion.frame`)."""

    def task(self, requested: GroupTask | None = None) -> GroupTask:
        """Always the one group, no context, the release's own rate (``requested`` does not apply)."""
        return GroupTask(SINGLE_GROUP, (), 0.0, 0)

    def load(
        self, root: Path, part: str, task: GroupTask, actions: Actions = None, min_frames: int = 0
    ) -> Loaded:
        motions, skipped = self.read_parts(Path(root), (part,), actions or self.actions)
        return [self.recording(m) for m in motions], skipped

    def load_file(self, path: Path) -> GroupedMotion:
        return self.recording(self.read_file(Path(path)))

    def check_parts(self, flag: str, parts: tuple[str, ...], root: Path) -> None:
        raise NotImplementedError

    def test_windows(self, root: Path, parts: tuple[str, ...], spec: WindowSpec) -> EvalWindows:
        raise NotImplementedError

    def recording(self, motion: Motion) -> GroupedMotion:
        """``motion`` as a one-group recording."""
        return GroupedMotion({SINGLE_GROUP: motion}, self.frame, dict(motion.meta))

    def eval_joints(self, target: Skeleton) -> EvalJoints:
        return self.joints

    def motions(
        self, root: Path, parts: tuple[str, ...], actions: tuple[str, ...]
    ) -> tuple[list[Motion], SkippedFiles]:
        """The motions of ``parts`` (:func:`detgn.data.datasets.load_parts`), in part order."""
        recordings, skipped = load_parts(self, root, parts, self.task(), actions)
        return [r.group(SINGLE_GROUP) for r in recordings], skipped
