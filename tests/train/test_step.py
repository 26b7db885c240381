"""One training step (:mod:`detgn.train.step`), eager and compiled, and the learning-rate schedules."""

import math

import pytest
import torch
from conftest import tiny_config

from detgn.config import OptimConfig
from detgn.model.layers import MemberDropout
from detgn.model.tgn import TGN
from detgn.train import TrainStep, learning_rate


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_compiled_train_step_matches_eager_and_drops_at_the_rate():
    """``TrainStep(compile=True)`` (``detgn train --compile``): without dropout it takes the eager
    step's step (same weights after two steps); with dropout its hashed masks drop at the rate."""
    cfg = tiny_config(gat_blocks=1, tcn_blocks=1, dropout=0.0, spatial_dropout=0.0)
    torch.manual_seed(0)
    obs, fut = torch.randn(4, 2, cfg.input_frames, 12), torch.randn(4, 2, cfg.output_frames, 12)
    eager, compiled = TGN(cfg), TGN(cfg)
    compiled.load_state_dict(eager.state_dict())
    steps = [TrainStep(eager, 1e-3, bf16=False), TrainStep(compiled, 1e-3, bf16=False, compile=True)]
    for _ in range(2):
        losses = [step(obs, fut) for step in steps]
        torch.testing.assert_close(losses[0], losses[1], rtol=1e-5, atol=1e-6)
    for (name, a), b in zip(eager.state_dict().items(), compiled.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=name)
    drop = MemberDropout(0.25, spatial=True)
    drop.hashed = True
    for run in (drop, torch.compile(drop)):  # compiled: the realized mask (layers.realized)
        kept = run(torch.ones(2, 64, 5, 256))  # (M, B, L, W): whole channels dropped for all 5 steps
        assert torch.equal(kept, kept[:, :, :1].expand_as(kept))
        assert torch.equal(kept.unique(), torch.tensor([0.0, 1.0 / 0.75]))
        assert abs(float((kept[:, :, 0] == 0).float().mean()) - 0.25) < 0.01


def test_learning_rate_schedules():
    exp = OptimConfig(lr=1e-3, lr_decay=0.5)
    assert learning_rate(exp, epoch=2, step=999, total_steps=10) == pytest.approx(2.5e-4)
    cos = OptimConfig(lr=1e-3, schedule="cosine", warmup_steps=10)
    assert learning_rate(cos, 0, 0, 100) == pytest.approx(1e-4 * 0.5 * (1 + math.cos(0.0)))
    assert learning_rate(cos, 0, 50, 100) == pytest.approx(0.5e-3)
    assert learning_rate(cos, 9, 100, 100) == pytest.approx(0.0)


def test_student_t_degrees_of_freedom_learn_at_their_own_rate():
    """``dof_lr_scale``: Adam moves each parameter by about its learning rate per step, so the degrees
    of freedom travel ``dof_lr_scale`` times further than the other parameters' rate allows."""
    cfg = tiny_config(covariance_heads=True, student_t=True, dropout=0.0, spatial_dropout=0.0)
    torch.manual_seed(0)
    obs = torch.randn(8, 2, cfg.input_frames, 12) * 0.01
    fut = torch.randn(8, 2, cfg.output_frames, 12) * 0.01
    moved = {}
    for scale in (1.0, 30.0):
        torch.manual_seed(1)
        model = TGN(cfg)
        start = model.dof()[:, 0].detach().clone()  # the first frame's: one parameter each
        step = TrainStep(model, 1e-3, bf16=False, dof_lr_scale=scale)
        assert sorted(g["lr_scale"] for g in step.opt.param_groups) == [1.0, scale]
        for _ in range(10):
            step(obs, fut)
        moved[scale] = (model.dof()[:, 0].detach() - start).abs().max().item()
    assert moved[1.0] < 10 * 1e-3 * 1.05  # about lr per step at most (softplus' slope is below 1)
    assert moved[30.0] > 10 * moved[1.0]
