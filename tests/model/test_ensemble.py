"""The ensemble forecaster (:mod:`detgn.model.ensemble`): MC dropout, the deterministic mean, and one
window ``(N, J, 3)`` forecast as the batch's window 0."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import tiny_config

import detgn
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.tgn import TGN


def test_mc_dropout_random_and_deterministic_mean_repeatable():
    torch.manual_seed(0)
    model = TGN(tiny_config(dropout=0.3, spatial_dropout=0.3))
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


def _one_window(f, seed: int = 0) -> np.ndarray:
    cfg = f.model.cfg
    rng = np.random.default_rng(seed)
    return rng.normal(scale=200.0, size=(cfg.input_frames, cfg.nodes // 3, 3)).astype(np.float32)


def test_one_window_is_the_batch_s_window_0():
    from conftest import heads_model

    f = detgn.EnsembleForecaster(heads_model(), draws=3)
    obs, t = _one_window(f), f.model.cfg.output_frames
    np.testing.assert_array_equal(f.forecast(obs, t), f.forecast(obs[None], t)[0])
    np.testing.assert_array_equal(f.forecast_members(obs, t), f.forecast_members(obs[None], t)[:, 0])
    torch.manual_seed(3)
    one = f.predictive(obs, t, samples=0)
    torch.manual_seed(3)
    batch = f.predictive(obs[None], t, samples=0)
    assert one.mean.shape == (t, obs.shape[1], 3) and one.covariance.shape == (t, obs.shape[1], 3, 3)
    for got, want in (
        (one.mean, batch.mean[0]),
        (one.center, batch.center[0]),
        (one.covariance, batch.covariance[0]),
        (one.samples, batch.samples[:, 0]),
    ):
        np.testing.assert_array_equal(got, want)
    torch.manual_seed(4)
    drawn = f.sample(obs, t, samples=2)
    torch.manual_seed(4)
    np.testing.assert_array_equal(drawn, f.sample(obs[None], t, samples=2)[:, 0])
    with pytest.raises(ValueError, match=r"\(N, J, 3\) or \(B, N, J, 3\)"):
        f.forecast(obs[..., :2], t)
