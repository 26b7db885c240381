"""Node groups (:mod:`detgn.data.groups`): alignment, resampling, unit conversion, stacking."""

import numpy as np
import pytest

from detgn.data.groups import GroupedMotion, link_skeleton, resample_positions, stack_skeletons
from detgn.data.motion import DataError, Motion
from detgn.skeleton import skeleton


def motion(frames: int, joints: int, name: str, fps: float = 30.0, units: str = "m") -> Motion:
    rng = np.random.default_rng(joints)
    skel = link_skeleton(name, [f"j{i}" for i in range(joints)], [(i, i + 1) for i in range(joints - 1)])
    return Motion(
        rng.normal(size=(frames, joints, 3)).astype(np.float32), fps, units, skel, {"source": "x.npz"}
    )


def test_resample_is_exact_on_linear_motion_and_never_extrapolates():
    t_in = np.arange(31) / 30.0  # 1 s at 30 fps
    x = np.stack([2.0 * t_in + 1.0, -t_in, 0.5 * t_in], axis=-1)[:, None]  # (31, 1, 3)
    y = resample_positions(x, 30.0, 25.0)
    assert y.shape == (26, 1, 3)  # 0 .. 1 s at 25 fps
    t_out = np.arange(26) / 25.0
    np.testing.assert_allclose(y[:, 0, 0], 2.0 * t_out + 1.0, atol=1e-6)
    np.testing.assert_allclose(y[:, 0, 1], -t_out, atol=1e-6)
    # 1.01 s of input: the frame at 1.04 s would need extrapolation and is not produced
    assert resample_positions(np.zeros((32, 1, 3)), 30.0, 25.0).shape[0] == 26
    np.testing.assert_array_equal(resample_positions(x, 30.0, 30.0), x.astype(np.float32))


def test_groups_must_be_aligned_and_missing_groups_are_named():
    with pytest.raises(DataError, match=r"x.npz: group 'robot' has frames 40, group 'human' has 41"):
        GroupedMotion(
            {"human": motion(41, 4, "human"), "robot": motion(40, 3, "robot")}, meta={"source": "x.npz"}
        )
    with pytest.raises(DataError, match="units"):
        GroupedMotion({"human": motion(41, 4, "human"), "robot": motion(41, 3, "robot", units="mm")})
    rec = GroupedMotion(
        {"human": motion(41, 4, "human"), "robot": motion(41, 3, "robot")}, meta={"source": "x.npz"}
    )
    with pytest.raises(DataError, match=r"x.npz: no node group 'giver' \(groups: human, robot\)"):
        rec.group("giver")


def test_groups_resample_and_convert_together_and_stack_target_first():
    rec = GroupedMotion({"human": motion(31, 4, "human"), "robot": motion(31, 3, "robot")}, "world")
    r25 = rec.resampled(25.0).in_units("mm")
    assert r25.fps == 25.0 and r25.units == "mm" and r25.num_frames == 26
    assert all(m.num_frames == 26 for m in r25.groups.values())
    np.testing.assert_allclose(
        r25.group("robot").positions[0], rec.group("robot").positions[0] * 1000, rtol=1e-6
    )
    st = r25.stacked("human", ("robot",))
    assert st.positions.shape == (26, 7, 3)
    np.testing.assert_array_equal(st.positions[:, 4:], r25.group("robot").positions)
    assert st.skeleton.joint_names[4] == "robot/j0"
    assert st.skeleton.segments == ((0, 1), (1, 2), (2, 3), (4, 5), (5, 6))
    skel = stack_skeletons([("a", skeleton("zed21")), ("b", skeleton("zed21"))])
    assert skel.num_joints == 42 and len(skel.segments) == 2 * len(skeleton("zed21").segments)
