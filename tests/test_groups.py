"""Node groups: alignment, resampling, stacking, splits, context nodes in the TGN, grouped eval windows."""

import numpy as np
import pytest
import torch
from conftest import shared

from detgn.data.datasets import get_dataset
from detgn.data.groups import GroupedMotion, link_skeleton, resample_positions, stack_skeletons
from detgn.data.hrc import GroupTask, split_counts, split_keys, task_for_model
from detgn.data.motion import DataError, Motion
from detgn.data.windows import EvalWindows
from detgn.model.tgn import TGN, preset
from detgn.skeleton import EvalJoints, skeleton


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


def test_split_counts_and_keys():
    assert split_counts(900, (0.8, 0.1, 0.1)) == [720, 90, 90]
    assert split_counts(20, (0.75, 0.125, 0.125)) == [15, 3, 2]
    assert sum(split_counts(7, (0.8, 0.1, 0.1))) == 7
    parts = split_keys(range(100), (0.8, 0.1, 0.1), seed=3)
    assert [len(v) for v in parts.values()] == [80, 10, 10]
    assert sorted(k for v in parts.values() for k in v) == list(range(100))
    assert parts == split_keys(list(reversed(range(100))), (0.8, 0.1, 0.1), seed=3)  # order-free
    assert parts != split_keys(range(100), (0.8, 0.1, 0.1), seed=4)


def test_task_for_model_prefers_explicit_fields():
    info = {"groups": {"target": "receiver", "context": ["giver"], "fps": 25.0, "split_seed": 2}}
    assert task_for_model(info) == GroupTask("receiver", ("giver",), 25.0, 2)
    assert task_for_model(info, context=()) == GroupTask("receiver", (), 25.0, 2)
    assert task_for_model(None, "giver", ("receiver",)) == GroupTask("giver", ("receiver",), 25.0, 0)


def test_tgn_consumes_context_nodes_and_forecasts_the_human_only():
    torch.manual_seed(0)
    cfg = preset("cpu", human_nodes=12, context_nodes=9, members=2, tcn_width=16, gat_heads=2)
    model = TGN(cfg).eval()
    torch.nn.init.normal_(model.fc_w, std=0.1)  # an untrained net forecasts the last pose exactly
    x = torch.randn(3, 10, 21)
    y = model(x)
    assert y.shape == (3, 2, 25, 12)
    x2 = x.clone()
    x2[:, :, 12:] += torch.randn(3, 10, 9)  # change the context only
    y2 = model(x2)
    assert not torch.allclose(y, y2, atol=1e-4)
    # the global residual is the human's last pose, not the context's
    x3 = x.clone()
    x3[:, :, :12] += 1.0  # shift the human rigidly: relative input unchanged
    torch.testing.assert_close(model(x3), y + 1.0, atol=1e-4, rtol=1e-4)


def test_eval_windows_split_feeds_context_after_the_predicted_joints():
    ej = EvalJoints(skeleton("arm6"), (0, 1, 2, 3), (), (4, 5))
    tw = EvalWindows(
        "icl", "all", ("val",), 10, 5, 25.0, ej, context_joints=2, input_groups=("human", "robot")
    )
    chunk = np.arange(4 * 15 * 8 * 3, dtype=np.float32).reshape(4, 15, 8, 3)
    obs, fut = tw.split(chunk)
    assert obs.shape == (4, 10, 4, 3) and fut.shape == (4, 5, 6, 3)
    obs, _ = tw.split(chunk, 2)
    np.testing.assert_array_equal(obs[:, :, 4:], chunk[:, :10, 6:])
    np.testing.assert_array_equal(obs[:, :, :4], chunk[:, :10, :4])
    with pytest.raises(ValueError, match="takes 3 context joints; these windows carry 2"):
        tw.split(chunk, 3)


def test_real_handover_and_icl_splits():
    handover = shared("handover")
    parts = {p: get_dataset("handover").load(handover, p, GroupTask(fps=0))[0] for p in ("val", "test")}
    assert [len(v) for v in parts.values()] == [90, 90]
    ids = [{r.meta["motion_index"] for r in v} for v in parts.values()]
    assert not ids[0] & ids[1]
    rec = parts["val"][0]
    assert set(rec.groups) == {"receiver", "giver", "object"} and rec.fps == 30.0
    assert rec.group("receiver").positions.shape[1:] == (21, 3) and rec.group("object").positions.shape[
        1:
    ] == (1, 3)
    r25 = rec.resampled(25.0)
    assert r25.num_frames == int((rec.num_frames - 1) * 25 / 30 + 1e-9) + 1
    icl = shared("icl_assembly")
    with pytest.warns(UserWarning, match="Task3/Human2/trial2"):
        got = {p: get_dataset("icl").load(icl, p, GroupTask()) for p in ("train", "val", "test")}
    assert [len(got[p][0]) + len(got[p][1]) for p in got] == [15, 3, 2]
    trials = [{(m.meta["task"], m.meta["human"], m.meta["trial"]) for m in got[p][0]} for p in got]
    assert not (trials[0] & trials[1]) and not (trials[0] & trials[2]) and not (trials[1] & trials[2])
