"""The training loss terms (:mod:`detgn.train.losses`, issue 17)."""

import pytest
import torch

from detgn.skeleton import H36M_EVAL
from detgn.train import forecast_loss, horizon_weights, mpjpe_loss

J = H36M_EVAL.predicted_skeleton.num_joints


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
