import numpy as np
import pytest

from detgn.data.expmap import forward_kinematics
from detgn.skeleton import CMU_EVAL, H36M_EVAL, PRESETS, skeleton


@pytest.mark.parametrize("name", PRESETS)
def test_presets_are_consistent(name):
    s = skeleton(name)
    assert len(s.joint_names) == len(s.parents) == s.num_joints
    for p, c in s.segments:
        assert 0 <= p < s.num_joints and 0 <= c < s.num_joints and p != c
    # left and right are disjoint and mirror each other in size
    assert not set(s.left) & set(s.right)
    assert len(s.left) == len(s.right)


def test_joint_counts():
    counts = {n: skeleton(n).num_joints for n in PRESETS}
    assert counts == {
        "h36m32": 32,
        "h36m22": 22,
        "h36m17": 17,
        "cmu38": 38,
        "cmu25": 25,
        "zed34": 34,
        "zed21": 21,
        "arm6": 6,
    }


def test_h36m22_is_the_literature_set():
    dropped = set(range(32)) - set(H36M_EVAL.predicted)
    assert dropped == {0, 1, 6, 11, 16, 20, 23, 24, 28, 31}
    s = skeleton("h36m22")
    assert s.source_indices == H36M_EVAL.predicted
    name = s.joint_names.index
    assert s.parents[name("RightFoot")] == name("RightLeg")
    # re-parenting through dropped duplicates: the arm hangs from the neck, the thumb from the hand
    assert s.parents[name("LeftArm")] == name("Neck")
    assert s.parents[name("RightThumbEnd")] == name("RightHand")
    assert s.parents[name("LeftLeg")] == -1


def test_copied_joints_are_duplicates_in_the_rest_pose():
    for ej in (H36M_EVAL, CMU_EVAL):
        rest = ej.skeleton.rest_positions_mm()
        for dst, src in ej.copies:
            np.testing.assert_allclose(rest[dst], rest[src], atol=1e-9)


def test_full_from_predicted_copies_and_ground_truth():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(2, 3, 32, 3))
    pred = rng.normal(size=(2, 3, 22, 3))
    full = H36M_EVAL.full_from_predicted(pred, gt)
    np.testing.assert_array_equal(full[..., list(H36M_EVAL.predicted), :], pred)
    np.testing.assert_array_equal(full[..., 16, :], full[..., 13, :])
    np.testing.assert_array_equal(full[..., 24, :], full[..., 13, :])
    np.testing.assert_array_equal(full[..., [0, 1, 6, 11], :], gt[..., [0, 1, 6, 11], :])


@pytest.mark.parametrize(
    ("name", "full", "expected"),
    # h36m32: 5 per leg, 4 spine/head, 5 per arm (shoulder, elbow, wrist, thumb, wrist end)
    [("h36m32", "h36m32", 24), ("h36m22", "h36m32", 19), ("cmu25", "cmu38", 22)],
)
def test_segments_are_distinct_non_zero_bones(name, full, expected):
    s = skeleton(name)
    # a random pose separates every pair of joints that is not a true duplicate
    rng = np.random.default_rng(0)
    base = skeleton(full)
    pose = forward_kinematics(rng.normal(scale=0.5, size=(1, base.num_joints, 3)), base)[0]
    pose = pose[list(s.source_indices or range(s.num_joints))]
    ends = {(tuple(pose[p].round(3)), tuple(pose[c].round(3))) for p, c in s.segments}
    assert all(np.linalg.norm(pose[p] - pose[c]) > 1.0 for p, c in s.segments)
    assert len(ends) == len(s.segments)
    assert len(s.segments) == expected


def test_unknown_preset_and_joint_name():
    with pytest.raises(KeyError, match="unknown skeleton preset"):
        skeleton("smpl")
    with pytest.raises(KeyError, match="no joints"):
        skeleton("h36m32").index(["Nose"])
