"""Weights files and assembled ensembles (:mod:`detgn.model.io`): the round trip of every preset,
corruption, members concatenated with their own input scales and covariance heads."""

from __future__ import annotations

import pytest
import torch
from conftest import N, heads_model, preset_config, tiny_config

from detgn.model.io import CheckpointError, concat_members, load_ensemble, save_ensemble
from detgn.model.tgn import PRESETS, TGN


@pytest.mark.parametrize("preset_name", PRESETS)
def test_checkpoint_round_trip_and_corruption(tmp_path, preset_name):
    model = TGN(preset_config(preset_name)).eval()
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
    a, b = TGN(tiny_config(members=1)), TGN(tiny_config(members=2))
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
    a = TGN(tiny_config(members=2, input_scale=17.0, covariance_heads=True))
    b = TGN(tiny_config(members=1, input_scale=19.0, covariance_heads=True))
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
        TGN(tiny_config(members=3, input_scale=(1.0, 2.0)))


def test_heads_survive_checkpoints_and_assembly(tmp_path):
    a, b = heads_model(members=1, seed=1), heads_model(members=2, seed=2)
    both = concat_members([a, b])
    x = torch.randn(2, N, 12)
    with torch.no_grad():
        torch.testing.assert_close(both.predict(x)[1][:, :1], a.predict(x)[1])
        torch.testing.assert_close(both.time_factor()[1:], b.time_factor())
    save_ensemble(both, tmp_path / "m.safetensors")
    loaded, _ = load_ensemble(tmp_path / "m.safetensors")
    assert loaded.cfg.covariance_heads
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict(x)[1], both.predict(x)[1])
