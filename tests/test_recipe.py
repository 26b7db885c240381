"""The training recipe's options (issue 17): augmentation, loss terms and learning-rate schedules."""

import math

import numpy as np
import pytest
import torch

from detgn.skeleton import H36M_EVAL
from detgn.train import (
    Augmentation,
    TrainConfig,
    forecast_loss,
    horizon_weights,
    learning_rate,
    mpjpe_loss,
)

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
    aug = Augmentation(TrainConfig(augment=kinds, batch_size=6, members=2), _Data())
    draw = {k: v[0] for k, v in aug.draws(steps=1, epoch=0).items()}
    win = torch.randn(6, 2, 35, J * 3)
    out = aug(win, draw)
    assert not torch.allclose(out, win)
    torch.testing.assert_close(_bone_lengths(out), _bone_lengths(win))
    # the vertical axis (Human3.6M: y) is kept: same heights, up to the order of joints and frames
    height = lambda w: w.reshape(*w.shape[:3], J, 3)[..., 1].flatten(2).sort(dim=-1).values  # noqa: E731
    torch.testing.assert_close(height(out), height(win))


def test_mirror_swaps_sides_and_reflects():
    aug = Augmentation(TrainConfig(augment=("mirror",), batch_size=1, members=1), _Data())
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
    both = Augmentation(TrainConfig(augment=kinds, members=2), _Data()).draws(5, epoch=3)
    alone = Augmentation(TrainConfig(augment=kinds, members=2, member=1), _Data()).draws(5, epoch=3)
    for k in both:
        np.testing.assert_array_equal(both[k][..., 1], alone[k][..., 0])
    assert not np.array_equal(both["angle"][..., 0], both["angle"][..., 1])
    assert not both["reverse"].any()  # not asked for


def test_augmentation_refuses_what_it_cannot_do():
    with pytest.raises(SystemExit, match="no vertical axis"):
        Augmentation(TrainConfig(dataset="npz", augment=("rotate",)), _Data())
    with pytest.raises(SystemExit, match="context groups"):
        Augmentation(TrainConfig(augment=("mirror",)), _Data(context_joints=3))
    Augmentation(TrainConfig(dataset="npz", augment=("reverse",)), _Data())  # time needs no axis


def test_forecast_loss_terms():
    pred, target = torch.randn(4, 2, 10, J * 3), torch.randn(4, 2, 10, J * 3)
    loss, plain = forecast_loss(pred, target)
    torch.testing.assert_close(loss, mpjpe_loss(pred, target))
    torch.testing.assert_close(forecast_loss(pred, target, horizon_weights(10, 0.5), 1.0)[1], plain)
    # a constant offset: only the step out of the last observed frame errs, by the offset's length
    offset = torch.zeros(4, 2, 10, J, 3)
    offset[..., 0] = 0.01
    target = torch.zeros(4, 2, 10, J * 3)
    loss, _ = forecast_loss(offset.flatten(3), target, velocity_weight=2.0)
    torch.testing.assert_close(loss, torch.full((2,), 0.01 + 2.0 * 0.01 / 10))
    w = horizon_weights(25, 0.5)
    assert w.mean().item() == pytest.approx(1.0) and bool((w.diff() < 0).all())
    assert w[0] / w[-1] == pytest.approx(5.0)
    torch.testing.assert_close(horizon_weights(25, 0.0), torch.ones(25))


def test_learning_rate_schedules():
    exp = TrainConfig(lr=1e-3, lr_decay=0.5)
    assert learning_rate(exp, epoch=2, step=999, total_steps=10) == pytest.approx(2.5e-4)
    cos = TrainConfig(lr=1e-3, schedule="cosine", warmup_steps=10)
    assert learning_rate(cos, 0, 0, 100) == pytest.approx(1e-4 * 0.5 * (1 + math.cos(0.0)))
    assert learning_rate(cos, 0, 50, 100) == pytest.approx(0.5e-3)
    assert learning_rate(cos, 9, 100, 100) == pytest.approx(0.0)
