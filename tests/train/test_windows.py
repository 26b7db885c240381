"""The training windows' augmentation (:mod:`detgn.train.windows`, issue 17): rigid motions of each
window, drawn per seed, member and epoch."""

import numpy as np
import pytest
import torch

from detgn.skeleton import H36M_EVAL
from detgn.train import Augmentation, TrainConfig

SKELETON = H36M_EVAL.predicted_skeleton


J = SKELETON.num_joints


class _Data:  # what Augmentation reads of TrainingWindows
    def __init__(self, context_joints: int = 0) -> None:
        self.skeleton, self.context_joints = SKELETON, context_joints


def _bone_lengths(win: torch.Tensor) -> torch.Tensor:
    """Every window's bone lengths over all frames, sorted: invariant to mirror, rotation and reversal."""
    seg = np.array(SKELETON.segments)
    x = win.reshape(*win.shape[:3], J, 3)
    lengths = (x[..., seg[:, 0], :] - x[..., seg[:, 1], :]).norm(dim=-1)  # (B, M, L, S)
    return lengths.flatten(2).sort(dim=-1).values


@pytest.mark.parametrize("kinds", [("mirror",), ("rotate",), ("reverse",), ("mirror", "reverse", "rotate")])
def test_augmentation_is_a_rigid_motion_of_each_window(kinds):
    aug = Augmentation(TrainConfig.from_flat(augment=kinds, batch_size=6, members=2), _Data())
    draw = {k: v[0] for k, v in aug.draws(steps=1, epoch=0).items()}
    win = torch.randn(6, 2, 35, J * 3)
    out = aug(win, draw)
    assert not torch.allclose(out, win)
    torch.testing.assert_close(_bone_lengths(out), _bone_lengths(win))
    # the vertical axis (Human3.6M: y) is kept: same heights, up to the order of joints and frames
    height = lambda w: w.reshape(*w.shape[:3], J, 3)[..., 1].flatten(2).sort(dim=-1).values  # noqa: E731
    torch.testing.assert_close(height(out), height(win))


def test_mirror_swaps_sides_and_reflects():
    aug = Augmentation(TrainConfig.from_flat(augment=("mirror",), batch_size=1, members=1), _Data())
    pose = torch.randn(1, 1, 2, J * 3)
    flip = {"mirror": np.ones((1, 1), bool), "reverse": np.zeros((1, 1), bool), "angle": np.zeros((1, 1))}
    out = aug(pose, flip)
    x, y = pose.reshape(2, J, 3), out.reshape(2, J, 3)
    left, right = SKELETON.index(["LeftHand"])[0], SKELETON.index(["RightHand"])[0]
    torch.testing.assert_close(y[:, right], x[:, left] * torch.tensor([-1.0, 1.0, 1.0]))
    # twice is the identity
    torch.testing.assert_close(aug(out, flip), pose)


def test_augmentation_draws_depend_on_seed_member_epoch_only():
    kinds = ("rotate", "mirror")
    both = Augmentation(TrainConfig.from_flat(augment=kinds, members=2), _Data()).draws(5, epoch=3)
    alone = Augmentation(TrainConfig.from_flat(augment=kinds, members=2, member=1), _Data()).draws(5, epoch=3)
    for k in both:
        np.testing.assert_array_equal(both[k][..., 1], alone[k][..., 0])
    assert not np.array_equal(both["angle"][..., 0], both["angle"][..., 1])
    assert not both["reverse"].any()  # not asked for


def test_augmentation_refuses_what_it_cannot_do():
    with pytest.raises(SystemExit, match="no vertical axis"):
        Augmentation(TrainConfig.from_flat(dataset="npz", augment=("rotate",)), _Data())
    with pytest.raises(SystemExit, match="context groups"):
        Augmentation(TrainConfig.from_flat(augment=("mirror",)), _Data(context_joints=3))
    Augmentation(TrainConfig.from_flat(dataset="npz", augment=("reverse",)), _Data())  # time needs no axis


def test_training_frames_are_memory_mapped_from_the_cache(tmp_path):
    from conftest import shared, tiny_train_config

    from detgn.train import TrainingWindows

    cfg = tiny_train_config(shared("h36m"), tmp_path).resolve()
    in_memory = TrainingWindows(cfg, use_cache=False)
    mapped = TrainingWindows(cfg)
    assert type(in_memory.frames) is np.ndarray and isinstance(mapped.frames, np.memmap)
    np.testing.assert_array_equal(mapped.frames, in_memory.frames)
    np.testing.assert_array_equal(mapped.starts, in_memory.starts)
    assert mapped.frames.shape == (in_memory.frames.shape[0], J, 3) and mapped.frames.dtype == np.float32
    starts = mapped.starts[[[0, 5], [9, 2]]]
    assert torch.equal(mapped.batch(starts), in_memory.batch(starts))
    hit = TrainingWindows(cfg)  # the same entry, read again
    assert hit.frames.filename == mapped.frames.filename
    assert mapped.motion_scale(10) == in_memory.motion_scale(10)
