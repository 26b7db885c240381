"""The TGN (:mod:`detgn.model.tgn`) of every registered preset: shapes, zero velocity at init, member
independence, the paper's parameter count, context nodes, covariance heads."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from conftest import N, T, heads_model, preset_config, tiny_model

from detgn.model.tgn import PRESETS, SIGMA_AT_INIT, TGN, preset


@pytest.mark.parametrize(
    ("c", "ctx", "n", "t"), [(66, 0, 10, 25), (12, 0, 10, 10), (9, 6, 5, 50), (18, 3, 10, 25)]
)
@pytest.mark.parametrize("preset_name", PRESETS)
def test_shapes(preset_name, c, ctx, n, t):
    cfg = preset_config(
        preset_name, human_nodes=c, context_nodes=ctx, input_frames=n, output_frames=t, members=3
    )
    model = TGN(cfg)
    assert model(torch.randn(4, n, c + ctx)).shape == (4, 3, t, c)
    assert model(torch.randn(4, 3, n, c + ctx)).shape == (4, 3, t, c)
    with pytest.raises(ValueError, match="TGN expects"):
        model(torch.randn(4, n + t, c + ctx))  # a window with its future is refused


@pytest.mark.parametrize("t", [10, 25, 50])
def test_paper_preset_parameter_count(t):
    n = TGN(preset("paper", output_frames=t, members=1)).parameters_per_member()
    assert 2.99e6 <= n <= 3.68e6


@pytest.mark.parametrize("preset_name", PRESETS)
def test_untrained_model_is_zero_velocity_and_uses_only_the_last_pose_residual(preset_name):
    model = TGN(preset_config(preset_name)).eval()
    obs = torch.randn(3, 10, 12)
    out = model(obs)
    torch.testing.assert_close(out, obs[:, None, -1:, :].expand_as(out))


@pytest.mark.parametrize("preset_name", PRESETS)
def test_members_are_independent(preset_name):
    model = TGN(preset_config(preset_name, members=2))
    out = model(torch.randn(4, 2, 10, 12))
    out[:, 0].sum().backward()
    for p in model.parameters():
        if p.grad is not None:
            assert torch.count_nonzero(p.grad[1]) == 0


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


def test_heads_shapes_and_a_valid_cholesky_factor():
    model = heads_model()
    j = model.cfg.human_nodes // 3
    mean, tril = model.predict(torch.randn(3, N, model.cfg.nodes))
    assert mean.shape == (3, 2, T, 3 * j) and tril.shape == (3, 2, T, j, 3, 3)
    assert torch.equal(tril, tril.tril()) and bool((torch.diagonal(tril, dim1=-2, dim2=-1) > 0).all())
    torch.testing.assert_close(
        model(torch.zeros(1, N, model.cfg.nodes)), model.predict(torch.zeros(1, N, 12))[0]
    )
    factor = model.time_factor()
    torch.testing.assert_close(factor.norm(dim=-1), torch.ones(2, T))  # unit rows: R has unit diagonal
    # untrained: SIGMA_AT_INIT per axis (in units of 1 / input_scale metres), no correlation between axes
    fresh = TGN(replace(model.cfg, input_scale=20.0))
    tril0 = fresh.predict(torch.zeros(1, N, 12))[1]
    torch.testing.assert_close(tril0[0, 0, 0, 0], torch.eye(3) * (SIGMA_AT_INIT / 20.0 + 1e-4))
    # the paper's mode has no head parameters: its checkpoints are unchanged
    assert not any("cov" in k or "time" in k for k in tiny_model().state_dict())


def test_configs_saved_before_the_backbone_field_load_as_the_paper_trunk():
    stored = preset("cpu").to_dict()
    del stored["backbone"], stored["mlp_blocks"]
    model = TGN(type(preset("cpu"))(**stored))
    assert model.cfg.backbone == "tgn" and hasattr(model, "gat") and not hasattr(model, "mlp")


def test_unknown_backbone_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="field backbone"):
        preset("cpu", backbone="transformer")


def test_mlp_backbone_learns_a_linear_motion_that_zero_velocity_cannot():
    torch.manual_seed(0)
    model = TGN(preset("mlp", human_nodes=6, members=1, tcn_width=16, mlp_blocks=4, output_frames=5))
    t = torch.arange(15.0)[None, :, None]
    v = torch.randn(64, 1, 6)
    x = t * v  # constant velocity per node
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = None
    for _ in range(150):
        loss = (model(x[:, :10])[:, 0] - x[:, 10:]).pow(2).mean()
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.05 * first


@pytest.mark.parametrize("backbone", ["cpu", "mlp"])
def test_velocity_input_doubles_the_trunk_nodes_and_starts_at_zero_velocity(backbone):
    cfg = preset_config(backbone, velocity_input=True)
    model = TGN(cfg).eval()
    assert cfg.trunk_nodes == 2 * cfg.nodes
    obs = torch.randn(3, 10, cfg.nodes)
    out = model(obs)
    torch.testing.assert_close(out, obs[:, None, -1:, :].expand_as(out))


@pytest.mark.parametrize("backbone", ["cpu", "mlp"])
def test_short_branch_starts_off_and_maps_the_recent_frames_straight_to_the_future(backbone):
    cfg = preset_config(backbone, short_branch=2, input_scale=4.0)
    model = TGN(cfg).eval()
    obs = torch.randn(3, 10, cfg.nodes)
    last = obs[:, None, -1:, : cfg.human_nodes]
    torch.testing.assert_close(model(obs), last.expand(-1, cfg.members, cfg.output_frames, -1))
    # frame N - 1 relative to the last is -v: -(t + 1) times it is constant velocity, whatever the scale
    with torch.no_grad():
        model.fc_short[:, 0] = -torch.arange(1, cfg.output_frames + 1, dtype=torch.float32)
    v = obs[:, None, -1:, : cfg.human_nodes] - obs[:, None, -2:-1, : cfg.human_nodes]
    steps = torch.arange(1, cfg.output_frames + 1, dtype=torch.float32)[None, None, :, None]
    torch.testing.assert_close(model(obs), (last + steps * v).expand(-1, cfg.members, -1, -1))
    with pytest.raises(ValueError, match="short_branch"):
        preset_config(backbone, short_branch=cfg.input_frames + 1)
