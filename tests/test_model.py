"""TGN, the batched ensemble, MC dropout, checkpoints, and training (resume, end to end)."""

import json

import numpy as np
import pytest
import scipy.fft
import torch
from conftest import shared
from conftest import tiny_train_config as _cfg

from detgn.cli import main
from detgn.model.dct import dct_matrix
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.io import CheckpointError, concat_members, load_ensemble, save_ensemble
from detgn.model.layers import MemberConv1d, MemberDropout
from detgn.model.tgn import TGN, preset
from detgn.train import TrainStep, init_members, train


def tiny(**over):
    base = dict(tcn_width=16, gat_heads=2, gat_attention_features=8, members=2, human_nodes=12)
    return preset("cpu", **{**base, **over})


def test_dct_matches_scipy_and_inverts():
    x = np.random.default_rng(0).normal(size=(35, 4))
    d = dct_matrix(35)
    np.testing.assert_allclose(d @ x, scipy.fft.dct(x, type=2, norm="ortho", axis=0), atol=1e-12)
    np.testing.assert_allclose(d.T @ (d @ x), x, atol=1e-12)


@pytest.mark.parametrize(
    ("c", "ctx", "n", "t"), [(66, 0, 10, 25), (12, 0, 10, 10), (9, 6, 5, 50), (18, 3, 10, 25)]
)
def test_shapes(c, ctx, n, t):
    cfg = tiny(human_nodes=c, context_nodes=ctx, input_frames=n, output_frames=t, members=3)
    model = TGN(cfg)
    assert model(torch.randn(4, n, c + ctx)).shape == (4, 3, t, c)
    assert model(torch.randn(4, 3, n, c + ctx)).shape == (4, 3, t, c)
    with pytest.raises(ValueError, match="TGN expects"):
        model(torch.randn(4, n + t, c + ctx))  # a window with its future is refused


@pytest.mark.parametrize("t", [10, 25, 50])
def test_paper_preset_parameter_count(t):
    n = TGN(preset("paper", output_frames=t, members=1)).parameters_per_member()
    assert 2.99e6 <= n <= 3.68e6


def test_causal_convolution():
    conv = MemberConv1d(2, 3, 4, kernel=3, dilation=2)
    x = torch.randn(2, 5, 20, 3)
    y = conv(x)
    x2 = x.clone()
    x2[:, :, 12:] += 10.0  # change the "future" from step 12 on
    y2 = conv(x2)
    torch.testing.assert_close(y[:, :, :12], y2[:, :, :12])
    assert not torch.allclose(y[:, :, 12:], y2[:, :, 12:])


@pytest.mark.parametrize("dilation", [1, 4, 8])
def test_compiled_convolution_shifts_outputs_like_eager_stacks_inputs(dilation):
    """Under ``torch.compile`` the convolution shifts its taps' outputs instead of stacking shifted
    inputs: same values and gradients, also where a tap reaches back past the first step
    (dilation 8, 2 taps back = 16 > 12 steps)."""
    torch.manual_seed(0)
    conv = MemberConv1d(2, 3, 4, kernel=3, dilation=dilation)
    x = torch.randn(2, 5, 12, 3, requires_grad=True)
    y = conv(x)
    grads = torch.autograd.grad(y.square().sum(), [x, conv.weight, conv.bias])
    compiled = torch.compile(conv)
    yc = compiled(x)
    torch.testing.assert_close(yc, y)
    for g, gc in zip(grads, torch.autograd.grad(yc.square().sum(), [x, conv.weight, conv.bias]), strict=True):
        torch.testing.assert_close(gc, g)


def test_untrained_model_is_zero_velocity_and_uses_only_the_last_pose_residual():
    model = TGN(tiny()).eval()
    obs = torch.randn(3, 10, 12)
    out = model(obs)
    torch.testing.assert_close(out, obs[:, None, -1:, :].expand_as(out))


def test_members_are_independent():
    model = TGN(tiny(members=2))
    out = model(torch.randn(4, 2, 10, 12))
    out[:, 0].sum().backward()
    for p in model.parameters():
        if p.grad is not None:
            assert torch.count_nonzero(p.grad[1]) == 0


def test_init_members_matches_single_member_jobs():
    cfg = tiny(members=3)
    batched = init_members(cfg, seed=5, members=[0, 1, 2])
    alone = init_members(tiny(members=1), seed=5, members=[2])
    for k, v in alone.state_dict().items():
        torch.testing.assert_close(batched.state_dict()[k][2:3], v)


def test_mc_dropout_random_and_deterministic_mean_repeatable():
    torch.manual_seed(0)
    model = TGN(tiny(dropout=0.3, spatial_dropout=0.3))
    with torch.no_grad():
        for p in model.parameters():  # leave the zero-velocity start so dropout shows in the output
            p.add_(torch.randn_like(p) * 0.05)
    f = EnsembleForecaster(model)
    obs = np.random.default_rng(0).normal(scale=300, size=(2, 10, 4, 3))
    np.testing.assert_array_equal(f.forecast(obs, 25), f.forecast(obs, 25))
    s = f.sample(obs, 25, 5)
    assert s.shape == (2 * 5, 2, 25, 4, 3)
    assert np.abs(s[0] - s[1]).max() > 1e-3 and np.abs(s[5] - s[6]).max() > 1e-3
    assert not model.training and not any(getattr(m, "mc", False) for m in model.modules())
    members = f.forecast_members(obs, 25)
    np.testing.assert_allclose(f.forecast(obs, 25), members.mean(axis=0), rtol=1e-6)


def test_checkpoint_round_trip_and_corruption(tmp_path):
    model = TGN(tiny()).eval()
    with torch.no_grad():
        model.fc_w.normal_()
    path = tmp_path / "m.safetensors"
    save_ensemble(model, path, {"dataset": "h36m"})
    loaded, info = load_ensemble(path)
    x = torch.randn(2, 10, 12)
    torch.testing.assert_close(loaded(x), model(x))
    assert info == {"dataset": "h36m"} and loaded.cfg == model.cfg
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match=r"m\.safetensors"):
        load_ensemble(path)
    with pytest.raises(FileNotFoundError):
        load_ensemble(tmp_path / "none.safetensors")


def test_concat_members():
    a, b = TGN(tiny(members=1)), TGN(tiny(members=2))
    both = concat_members([a, b])
    assert both.cfg.members == 3
    x = torch.randn(2, 10, 12)
    with torch.no_grad():
        torch.testing.assert_close(both(x)[:, :1], a.eval()(x))
        torch.testing.assert_close(both(x)[:, 1:], b.eval()(x))



def test_members_trained_on_different_data_keep_their_input_scales(tmp_path):
    # members trained as separate jobs on different subjects have different input scales; the
    # assembled ensemble forecasts as each member alone, also after a save/load round trip
    torch.manual_seed(0)
    a = TGN(tiny(members=2, input_scale=17.0, covariance_heads=True))
    b = TGN(tiny(members=1, input_scale=19.0, covariance_heads=True))
    for m in (a, b):
        with torch.no_grad():
            m.fc_w.normal_(0.0, 0.05)
            m.fc_cov_w.normal_(0.0, 0.05)
    both = concat_members([a, b])
    assert both.cfg.input_scale == (17.0, 17.0, 19.0)
    save_ensemble(both, tmp_path / "w.safetensors", {})
    loaded, _ = load_ensemble(tmp_path / "w.safetensors")
    assert loaded.cfg == both.cfg
    x = torch.randn(2, 10, 12) * 0.05
    with torch.no_grad():
        mean, tril = loaded.predict(x)
        for part, members in ((a, slice(0, 2)), (b, slice(2, 3))):
            m_alone, t_alone = part.eval().predict(x)
            torch.testing.assert_close(mean[:, members], m_alone)
            torch.testing.assert_close(tril[:, members], t_alone)
    assert concat_members([a, a]).cfg.input_scale == 17.0  # one shared scale stays one number
    with pytest.raises(ValueError, match="input_scale has 2 values per member for 3 members"):
        TGN(tiny(members=3, input_scale=(1.0, 2.0)))

RECIPE = {"augment": ("mirror", "reverse", "rotate"), "schedule": "cosine", "warmup_steps": 3,
          "velocity_weight": 1.0, "horizon_decay": 0.5}  # fmt: skip
"""Every recipe option of issue 17 that draws or counts steps."""


@pytest.mark.parametrize("recipe", [{}, RECIPE], ids=["default", "recipe"])
def test_resume_is_bit_for_bit(tmp_path, recipe):
    root = shared("h36m")
    straight = train(_cfg(root, tmp_path / "a", **recipe))
    _ = train(_cfg(root, tmp_path / "b", max_steps=4, **recipe))  # killed after epoch 1 of 2
    resumed = train(_cfg(root, tmp_path / "b", epochs=2, resume=True, **recipe))
    for name in ("last.safetensors", "best.safetensors"):
        from safetensors.torch import load_file

        a, b = load_file(str(straight.parent / name)), load_file(str(resumed.parent / name))
        assert a.keys() == b.keys()
        for k in a:
            if not k.startswith("rng"):
                torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    rows = (tmp_path / "b" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("epoch,steps,lr")


def test_train_two_steps_then_eval_end_to_end(tmp_path):
    root = shared("h36m")
    best = train(_cfg(root, tmp_path / "run", max_steps=2, epochs=1))
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["model"]["members"] == 2 and config["train"]["max_steps"] == 2
    out = tmp_path / "eval.json"
    args = f"--model {best.parent} --root {root} --subjects S11 --actions walking --protocol srnn8"
    main(["eval", *args.split(), "--output-frames", "10", "--samples", "3", "--json", str(out)])
    result = json.loads(out.read_text())
    assert len(result["members"]) == 2 and result["windows"] == {"walking": 8}
    assert result["apd_mm"]["walking"] > 0 and len(result["apd_members_mm"]) == 2
    assert set(result["mpjpe_mm"]) == {"22", "32"}


def test_compiled_train_step_matches_eager_and_drops_at_the_rate():
    """``TrainStep(compile=True)`` (``detgn train --compile``): without dropout it takes the eager
    step's step (same weights after two steps); with dropout its hashed masks drop at the rate."""
    cfg = tiny(gat_blocks=1, tcn_blocks=1, dropout=0.0, spatial_dropout=0.0)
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
