"""Skeletons: joint names, kinematic tree, bone segments, left/right, and the joint-set presets.

Every joint index array of the project lives in this file (presets and evaluation joint sets);
other modules refer to joints by preset name or by joint name.

Conventions:
- ``parents[j]`` is the index of joint ``j``'s parent, ``-1`` for the root.
- ``offsets_mm[j]`` (forward-kinematics skeletons only) is joint ``j``'s rest position relative to
  its parent, in millimetres, in the parent's frame (row-vector convention of the exp-map releases).
- Segments (bones) are ``(parent, child)`` pairs; for FK skeletons, links under 1 mm and repeated
  links (same parent, same offset) are not segments.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A kinematic tree with named joints.

    Attributes:
        name: preset name, e.g. ``"h36m32"``.
        joint_names: one name per joint, ``J`` in all.
        parents: parent index per joint, ``-1`` for a root.
        offsets_mm: ``(J, 3)`` rest offsets from the parent in millimetres, or ``None`` when the
            skeleton has no forward kinematics (marker / keypoint data).
        source_indices: for a subset of another skeleton, the index of each joint in the full one.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets_mm: np.ndarray | None = None
    source_indices: tuple[int, ...] | None = None
    _segments: tuple[tuple[int, int], ...] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if len(self.joint_names) != len(self.parents):
            raise ValueError(
                f"skeleton {self.name}: {len(self.joint_names)} names, {len(self.parents)} parents"
            )
        if len(set(self.joint_names)) != len(self.joint_names):
            raise ValueError(f"skeleton {self.name}: joint names are not unique")
        for j, p in enumerate(self.parents):
            if not -1 <= p < j:
                raise ValueError(
                    f"skeleton {self.name}: joint {j} has parent {p}; parents must precede children"
                )
        if self.offsets_mm is not None and self.offsets_mm.shape != (len(self.parents), 3):
            raise ValueError(f"skeleton {self.name}: offsets shape {self.offsets_mm.shape}")

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def segments(self) -> tuple[tuple[int, int], ...]:
        """Bones as ``(parent, child)`` index pairs, zero-length links excluded."""
        if self._segments is not None:
            return self._segments
        off = self.offsets_mm
        pairs = []
        for j, p in enumerate(self.parents):
            if p < 0:
                continue
            if off is not None and self.canonical(j) != j:
                continue  # a duplicated joint: its link would be a point or a bone drawn twice
            pairs.append((p, j))
        return tuple(pairs)

    def canonical(self, j: int) -> int:
        """The joint that ``j`` duplicates in every pose, or ``j`` itself (FK skeletons only).

        A joint duplicates its parent when its offset is under 1 mm, and an earlier sibling when
        both have the same offset (Human3.6M's shoulders hang from a copy of the neck).
        """
        off, p = self.offsets_mm, self.parents[j]
        if off is None or p < 0:
            return j
        if np.linalg.norm(off[j]) < _MIN_BONE_MM:
            return self.canonical(p)
        for k in range(j):
            if self.parents[k] == p and np.allclose(off[k], off[j]):
                return self.canonical(k)
        return j

    @property
    def bone_lengths_mm(self) -> np.ndarray:
        """``(len(segments),)`` rest length of each segment in mm (FK skeletons only)."""
        if self.offsets_mm is None:
            raise ValueError(f"skeleton {self.name} has no rest offsets")
        return np.array([np.linalg.norm(self.offsets_mm[c]) for _, c in self.segments])

    @property
    def left(self) -> tuple[int, ...]:
        """Indices of joints on the person's left side (by name)."""
        return tuple(j for j, n in enumerate(self.joint_names) if _side(n) == "left")

    @property
    def right(self) -> tuple[int, ...]:
        """Indices of joints on the person's right side (by name)."""
        return tuple(j for j, n in enumerate(self.joint_names) if _side(n) == "right")

    def mirror_permutation(self) -> np.ndarray:
        """``(J,)`` index of each joint's left/right counterpart (by name; itself on the midline): the
        joint order of the mirror-image person. Raises ``ValueError`` for a sided joint without one."""
        lookup = {n: i for i, n in enumerate(self.joint_names)}
        perm = np.arange(self.num_joints)
        for j, name in enumerate(self.joint_names):
            if _side(name) is None:
                continue
            other = _swap_side(name)
            if other not in lookup:
                raise ValueError(f"skeleton {self.name}: joint {name} has no counterpart {other}")
            perm[j] = lookup[other]
        return perm

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Indices of the named joints, in the given order."""
        lookup = {n: i for i, n in enumerate(self.joint_names)}
        missing = [n for n in names if n not in lookup]
        if missing:
            raise KeyError(f"skeleton {self.name} has no joints {missing}")
        return np.array([lookup[n] for n in names], dtype=np.int64)

    def subset(self, indices: Sequence[int], name: str) -> Skeleton:
        """The skeleton restricted to ``indices``; each kept joint is re-parented to its nearest kept
        ancestor, and the segments are the bones between kept joints (through dropped ones)."""
        indices = tuple(int(i) for i in indices)
        if list(indices) != sorted(set(indices)):
            raise ValueError("subset indices must be increasing and unique")
        new_of_old = {old: new for new, old in enumerate(indices)}
        parents = []
        for old in indices:
            p = self.parents[old]
            while p >= 0 and p not in new_of_old:
                # a dropped duplicate hands its children to the kept joint it duplicates
                twin = self.canonical(p)
                p = twin if twin in new_of_old else self.parents[p]
            parents.append(new_of_old.get(p, -1))
        # Segments of the subset: one per kept parent link, unless the links between the two joints
        # have no length (they coincide in every pose).
        segs = []
        if self.offsets_mm is None and self._segments is not None:
            # explicit links (keypoint skeletons such as arm6): keep those between kept joints
            kept = [(a, b) for a, b in self._segments if a in new_of_old and b in new_of_old]
            segs = [(new_of_old[a], new_of_old[b]) for a, b in kept]
        for new, old in enumerate(indices):
            p = parents[new]
            if p < 0:
                continue
            if self.offsets_mm is not None:
                chain, j, end = 0.0, old, self.canonical(indices[p])
                while j >= 0 and self.canonical(j) != end:
                    chain += float(np.linalg.norm(self.offsets_mm[j]))
                    j = self.parents[j]
                if chain < _MIN_BONE_MM:
                    continue
            segs.append((p, new))
        base = self.source_indices
        source = tuple(base[i] for i in indices) if base is not None else indices
        return Skeleton(
            name=name,
            joint_names=tuple(self.joint_names[i] for i in indices),
            parents=tuple(parents),
            offsets_mm=None,
            source_indices=source,
            _segments=tuple(segs),
        )

    def rest_positions_mm(self) -> np.ndarray:
        """``(J, 3)`` joint positions in the rest pose (all rotations zero), mm."""
        if self.offsets_mm is None:
            raise ValueError(f"skeleton {self.name} has no rest offsets")
        pos = np.zeros((self.num_joints, 3))
        for j, p in enumerate(self.parents):
            pos[j] = self.offsets_mm[j] + (pos[p] if p >= 0 else 0.0)
        return pos


_MIN_BONE_MM = 1.0  # shorter links join duplicated joints (e.g. Human3.6M's 0.1 mm hips-to-spine link)


def _side(name: str) -> str | None:
    low = name.lower()
    if low.startswith(("left", "l_")) or low.endswith("_l"):
        return "left"
    if low.startswith(("right", "r_")) or low.endswith("_r"):
        return "right"
    return None


def _swap_side(name: str) -> str:
    """``name`` with its side marker (see :func:`_side`) swapped, keeping the marker's case."""
    for a, b in (("left", "right"), ("right", "left"), ("l_", "r_"), ("r_", "l_")):
        if name.lower().startswith(a):
            head = name[: len(a)]
            swapped = b.upper() if head.isupper() else b.capitalize() if head[0].isupper() else b
            return swapped + name[len(a) :]
    for a, b in (("_l", "_r"), ("_r", "_l")):
        if name.lower().endswith(a):
            return name[: -len(a)] + (b.upper() if name[-1].isupper() else b)
    return name


@dataclass(frozen=True)
class EvalJoints:
    """Which joints a forecaster predicts and how the literature's full-skeleton average is formed.

    Attributes:
        skeleton: the full skeleton the data comes in (e.g. ``h36m32``).
        predicted: indices (into the full skeleton) that the forecaster predicts, e.g. the 22 moving
            Human3.6M joints.
        copies: ``(dst, src)`` pairs: in the full-skeleton average, joint ``dst`` of the prediction is
            a copy of predicted joint ``src`` (joints at the same place as another joint).
        from_ground_truth: joints filled from the ground truth in the full-skeleton average (constant
            joints: the root and the hips once global motion is removed); their error is zero.
    """

    skeleton: Skeleton
    predicted: tuple[int, ...]
    copies: tuple[tuple[int, int], ...]
    from_ground_truth: tuple[int, ...]

    def __post_init__(self) -> None:
        covered = set(self.predicted) | {d for d, _ in self.copies} | set(self.from_ground_truth)
        if covered != set(range(self.skeleton.num_joints)) or len(covered) != (
            len(self.predicted) + len(self.copies) + len(self.from_ground_truth)
        ):
            raise ValueError(
                f"{self.skeleton.name}: predicted, copies and ground-truth joints must partition"
            )
        if not all(s in self.predicted for _, s in self.copies):
            raise ValueError("copies must copy from predicted joints")

    @property
    def predicted_skeleton(self) -> Skeleton:
        return self.skeleton.subset(self.predicted, f"{self.skeleton.name}-predicted{len(self.predicted)}")

    def full_from_predicted(self, predicted: np.ndarray, ground_truth: np.ndarray) -> np.ndarray:
        """Assemble the full skeleton the literature averages over.

        Args:
            predicted: ``(..., len(predicted), 3)`` forecast of the predicted joints.
            ground_truth: ``(..., J_full, 3)`` ground truth (same leading shape), same units.
        Returns:
            ``(..., J_full, 3)``: predicted joints, copies of predicted joints, ground-truth joints.
        """
        full = np.array(ground_truth, dtype=np.result_type(predicted, ground_truth), copy=True)
        full[..., list(self.predicted), :] = predicted
        if self.copies:
            dst = [d for d, _ in self.copies]
            src = [s for _, s in self.copies]
            full[..., dst, :] = full[..., src, :]
        return full


# --------------------------------------------------------------------------------------------------
# Human3.6M, 32 joints (exp-map release of Martinez et al.; offsets in mm).
_H36M_NAMES = (
    "Hips", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeEnd",
    "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeEnd",
    "Spine", "Spine1", "Neck", "Head", "HeadEnd",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "LeftHandThumb", "LeftThumbEnd",
    "LeftWristEnd", "LeftWristEndSite",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightHandThumb", "RightThumbEnd",
    "RightWristEnd", "RightWristEndSite",
)  # fmt: skip
_H36M_PARENTS = (
    -1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0, 11, 12, 13, 14, 12,
    16, 17, 18, 19, 20, 19, 22, 12, 24, 25, 26, 27, 28, 27, 30,
)  # fmt: skip
_H36M_OFFSETS_MM = np.array([
    [0.0, 0.0, 0.0], [-132.948591, 0.0, 0.0], [0.0, -442.894612, 0.0], [0.0, -454.206447, 0.0],
    [0.0, 0.0, 162.767078], [0.0, 0.0, 74.999437], [132.948826, 0.0, 0.0], [0.0, -442.894413, 0.0],
    [0.0, -454.206590, 0.0], [0.0, 0.0, 162.767426], [0.0, 0.0, 74.999948], [0.0, 0.1, 0.0],
    [0.0, 233.383263, 0.0], [0.0, 257.077681, 0.0], [0.0, 121.134938, 0.0], [0.0, 115.002227, 0.0],
    [0.0, 257.077681, 0.0], [0.0, 151.034226, 0.0], [0.0, 278.882773, 0.0], [0.0, 251.733451, 0.0],
    [0.0, 0.0, 0.0], [0.0, 0.0, 99.999627], [0.0, 100.000188, 0.0], [0.0, 0.0, 0.0],
    [0.0, 257.077681, 0.0], [0.0, 151.031437, 0.0], [0.0, 278.892924, 0.0], [0.0, 251.728680, 0.0],
    [0.0, 0.0, 0.0], [0.0, 0.0, 99.999888], [0.0, 137.499922, 0.0], [0.0, 0.0, 0.0],
])  # fmt: skip

# --------------------------------------------------------------------------------------------------
# CMU, 38 joints (ConvSeq2Seq / LTD exp-map release). Offsets are the release's values x 70, the
# factor LTD uses, giving the same "mm" scale as Human3.6M. Zero-offset joints duplicate their parent.
_CMU_NAMES = (
    "Hips", "LeftHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeEnd",
    "RightHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeEnd",
    "LowerBack", "Spine", "Thorax", "LowerNeckBase", "LowerNeck", "UpperNeck", "Head",
    "LeftClavicle", "LeftShoulder", "LeftElbow", "LeftWrist", "LeftHandBase", "LeftHand", "LeftFingers",
    "LeftThumbBase", "LeftThumb",
    "RightClavicle", "RightShoulder", "RightElbow", "RightWrist", "RightHandBase", "RightHand",
    "RightFingers", "RightThumbBase", "RightThumb",
)  # fmt: skip
_CMU_PARENTS = (
    -1, 0, 1, 2, 3, 4, 5, 0, 7, 8, 9, 10, 11, 0, 13, 14, 15, 16, 17, 18, 15,
    20, 21, 22, 23, 24, 25, 23, 27, 15, 29, 30, 31, 32, 33, 34, 32, 36,
)  # fmt: skip
_CMU_OFFSETS_MM = 70.0 * np.array([
    [0, 0, 0], [0, 0, 0], [1.65674, -1.80282, 0.62477], [2.5972, -7.13576, 0], [2.49236, -6.8477, 0],
    [0.19704, -0.54136, 2.14581], [0, 0, 1.11249], [0, 0, 0], [-1.6107, -1.80282, 0.62476],
    [-2.59502, -7.12977, 0], [-2.4678, -6.78024, 0], [-0.23024, -0.63258, 2.13368], [0, 0, 1.11569],
    [0, 0, 0], [0.01961, 2.0545, -0.14112], [0.01021, 2.06436, -0.05921], [0, 0, 0],
    [0.00713, 1.56711, 0.14968], [0.03429, 1.56041, -0.10006], [0.01305, 1.6256, -0.05265], [0, 0, 0],
    [3.54205, 0.90436, -0.17364], [4.86513, 0, 0], [3.35554, 0, 0], [0, 0, 0], [0.66117, 0, 0],
    [0.53306, 0, 0], [0, 0, 0], [0.5412, 0, 0.5412], [0, 0, 0], [-3.49802, 0.75994, -0.32616],
    [-5.02649, 0, 0], [-3.36431, 0, 0], [0, 0, 0], [-0.73041, 0, 0], [-0.58887, 0, 0], [0, 0, 0],
    [-0.59786, 0, 0.59786],
])  # fmt: skip

# --------------------------------------------------------------------------------------------------
# ZED SDK BODY_34 keypoints (handover data), in the SDK's order. No rest offsets (keypoint data).
_ZED34_NAMES = (
    "Pelvis", "NavalSpine", "ChestSpine", "Neck", "LeftClavicle", "LeftShoulder", "LeftElbow",
    "LeftWrist", "LeftHand", "LeftHandTip", "LeftThumb", "RightClavicle", "RightShoulder",
    "RightElbow", "RightWrist", "RightHand", "RightHandTip", "RightThumb", "LeftHip", "LeftKnee",
    "LeftAnkle", "LeftFoot", "RightHip", "RightKnee", "RightAnkle", "RightFoot", "Head", "Nose",
    "LeftEye", "LeftEar", "RightEye", "RightEar", "LeftHeel", "RightHeel",
)  # fmt: skip
_ZED34_PARENTS = (
    -1, 0, 1, 2, 2, 4, 5, 6, 7, 8, 7, 2, 11, 12, 13, 14, 15, 14,
    0, 18, 19, 20, 0, 22, 23, 24, 3, 26, 27, 28, 27, 30, 20, 24,
)  # fmt: skip

# ICL assembly data: 6 arm keypoints in the file's column order (OpenPose on a RealSense D415).
_ARM6_NAMES = ("LeftWrist", "RightWrist", "LeftElbow", "RightElbow", "LeftShoulder", "RightShoulder")


def _arm6() -> Skeleton:
    # The file order is wrist, wrist, elbow, elbow, shoulder, shoulder: children before parents, and no
    # torso joint. Every joint is stored as a root and the segments (upper arms, forearms and the
    # shoulder-to-shoulder line) are given explicitly.
    names = _ARM6_NAMES
    segs = ((4, 2), (2, 0), (5, 3), (3, 1), (4, 5))
    return Skeleton("arm6", names, (-1, -1, -1, -1, -1, -1), None, None, segs)


def _preset(name: str) -> Skeleton:
    if name == "h36m32":
        return Skeleton("h36m32", _H36M_NAMES, _H36M_PARENTS, _H36M_OFFSETS_MM.copy())
    if name == "h36m22":
        return _preset("h36m32").subset(H36M_EVAL.predicted, "h36m22")
    if name == "h36m17":
        return _preset("h36m32").subset(_H36M17, "h36m17")
    if name == "cmu38":
        return Skeleton("cmu38", _CMU_NAMES, _CMU_PARENTS, _CMU_OFFSETS_MM.copy())
    if name == "cmu25":
        return _preset("cmu38").subset(CMU_EVAL.predicted, "cmu25")
    if name == "zed34":
        return Skeleton("zed34", _ZED34_NAMES, _ZED34_PARENTS)
    if name == "zed21":
        return _preset("zed34").subset(_ZED21, "zed21")
    if name == "arm6":
        return _arm6()
    raise KeyError(f"unknown skeleton preset {name!r}; known: {', '.join(PRESETS)}")


PRESETS = ("h36m32", "h36m22", "h36m17", "cmu38", "cmu25", "zed34", "zed21", "arm6")


def skeleton(name: str) -> Skeleton:
    """The skeleton preset ``name``, one of :data:`PRESETS`.

    - ``h36m32``: the 32-joint Human3.6M exp-map skeleton with its standard bone offsets (mm).
    - ``h36m22``: the 22 moving joints every 3D-coordinate forecaster since LTD predicts (drops the
      root and hips, constant once global motion is removed, and the 6 joints that duplicate others).
    - ``h36m17``: the paper's 17-joint set. The paper says only "17 joints after excluding joints with
      constant readings or close proximity to others" and does not list them; we take the standard
      17-joint Human3.6M set of 3D pose estimation (pelvis, hips, knees, ankles, spine, thorax, neck,
      head, shoulders, elbows, wrists). It keeps the pelvis and hips, which are constant after root
      removal, so it cannot be exactly the paper's set; no published list exists to do better.
    - ``cmu38``: the 38-joint CMU exp-map skeleton (offsets x 70, mm-scale as in LTD); ``cmu25``:
      its 25 moving joints (LTD).
    - ``zed34``: ZED BODY_34 keypoints (handover data, metres).
    - ``zed21``: the 21 body joints of ``zed34`` the handover experiments forecast: pelvis, spine,
      neck, head, shoulders, elbows, wrists, hands, hips, knees, ankles, feet. Dropped: the face
      (nose, eyes, ears), hand tips, thumbs, heels and clavicles, which the ZED SDK places around the
      kept joints, and which would cost ``(34 / 21)^2``, 2.6x, the dense attention's compute.
    - ``arm6``: wrists, elbows, shoulders of the ICL assembly data, in the file's column order.
    """
    return _preset(name)


# Evaluation joint sets (the literature's conventions).
_H36M17 = (0, 1, 2, 3, 6, 7, 8, 12, 13, 14, 15, 17, 18, 19, 25, 26, 27)
_ZED21 = (0, 1, 2, 3, 5, 6, 7, 8, 12, 13, 14, 15, 18, 19, 20, 21, 22, 23, 24, 25, 26)

H36M_EVAL = EvalJoints(
    skeleton=_preset("h36m32"),
    predicted=(2, 3, 4, 5, 7, 8, 9, 10, 12, 13, 14, 15, 17, 18, 19, 21, 22, 25, 26, 27, 29, 30),
    copies=((16, 13), (20, 19), (23, 22), (24, 13), (28, 27), (31, 30)),
    from_ground_truth=(0, 1, 6, 11),
)
"""Human3.6M: 22 predicted joints; the 32-joint average copies 16, 20, 23, 24, 28, 31 from the
prediction's 13, 19, 22, 13, 27, 30 and takes 0, 1, 6, 11 from the ground truth (HisRepItself)."""

CMU_EVAL = EvalJoints(
    skeleton=_preset("cmu38"),
    predicted=tuple(sorted(set(range(38)) - {0, 1, 2, 7, 8, 13, 16, 20, 29, 24, 27, 33, 36})),
    copies=((16, 15), (20, 15), (29, 15), (24, 23), (27, 23), (33, 32), (36, 32)),
    from_ground_truth=(0, 1, 2, 7, 8, 13),
)
"""CMU: 25 predicted joints (LTD); the 38-joint average copies 16, 20, 29 from 15, 24, 27 from 23 and
33, 36 from 32, and takes 0, 1, 2, 7, 8, 13 from the ground truth."""

ARM6_EVAL = EvalJoints(skeleton=_arm6(), predicted=(0, 1, 2, 3), copies=(), from_ground_truth=(4, 5))
"""ICL assembly arms: wrists and elbows are predicted; the shoulders, fixed in every trial of the release
(see :mod:`detgn.data.icl`), come from the ground truth in the 6-joint average."""
