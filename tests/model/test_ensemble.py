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


def _h36m_forecaster() -> EnsembleForecaster:
    """A small random model of Human3.6M's 22 predicted joints, its info as a trained run's."""
    from detgn.skeleton import H36M_EVAL

    ej = H36M_EVAL
    names = [ej.skeleton.joint_names[i] for i in ej.predicted]
    torch.manual_seed(0)
    model = TGN(tiny_config(human_nodes=3 * len(names), output_frames=10))
    return EnsembleForecaster(model, info={"dataset": "h36m", "joints": names}, device="cpu")


def _h36m_window(frames: int = 10) -> np.ndarray:
    """``(frames, 32, 3)`` mm: Human3.6M's rest pose moving along x."""
    from detgn.skeleton import H36M_EVAL

    rest = H36M_EVAL.skeleton.rest_positions_mm()
    return (rest[None] + np.arange(frames)[:, None, None] * np.array([5.0, 0.0, 0.0])).astype(np.float32)


def test_the_full_skeleton_is_cut_to_the_predicted_joints():
    from detgn.skeleton import H36M_EVAL

    f = _h36m_forecaster()
    full = _h36m_window()
    picked = full[:, list(H36M_EVAL.predicted)]  # the 22 joints, the shape that always worked
    assert f.full_skeleton_joints(32) == H36M_EVAL.predicted and f.full_skeleton_joints(22) is None
    np.testing.assert_array_equal(f.forecast(full, 10), f.forecast(picked, 10))
    assert f.forecast(full[None].repeat(3, 0), 10).shape == (3, 10, 22, 3)
    with pytest.raises(ValueError, match="asked 10 -> 10 frames of 31 joints"):
        f.forecast(full[:, :31], 10)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_forecast_refuses_nan_and_inf(value):
    f = _h36m_forecaster()
    obs = _h36m_window()[None].repeat(2, 0)
    obs[1, 4, 14] = value  # full skeleton's joint 14 is the predicted Head (index 10)
    for call in (lambda: f.forecast(obs, 10), lambda: f.predictive(obs, 10, 0)):
        with pytest.raises(ValueError, match=r"^observed poses: window 1, frame 4, joint Head: NaN or inf"):
            call()


def test_forecast_refuses_metres_given_as_mm():
    f = _h36m_forecaster()
    with pytest.raises(ValueError, match=r"window 0, frame 0: median segment .* look like metres, not mm"):
        f.forecast(_h36m_window() / 1000.0, 10)
    with pytest.raises(ValueError, match="must hold real numbers"):
        f.forecast(_h36m_window().astype(complex), 10)
