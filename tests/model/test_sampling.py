"""The one sampling graph (:mod:`detgn.model.sampling`) that evaluation, the Predictor and ONNX run:
coherent trajectory samples, and a batch computed as window by window."""

from __future__ import annotations

import numpy as np
import torch
from conftest import NAMES, N, T, heads_model, pose

from detgn.model.ensemble import EnsembleForecaster
from detgn.model.sampling import SamplingGraph


def observation() -> np.ndarray:
    return np.stack([pose(k / 25.0).reshape(-1) for k in range(N)]).astype(np.float32)  # (N, C) mm


def test_samples_are_smooth_trajectories_with_the_learned_temporal_correlation():
    """Draws are whole trajectories: the lag-1 autocorrelation of their whitened deviations is the
    model's R[t, t + 1], and far above independent per-frame noise (0)."""
    torch.manual_seed(2)
    model = heads_model(members=1)
    graph = SamplingGraph(model, samples=0, draws=4000)
    with torch.inference_mode():
        _mean, center, _cov, samples = graph(torch.from_numpy(observation()))
        _, tril = model.predict(torch.from_numpy(observation())[None] / 1000.0)
    dev = samples - center  # (K, T, J, 3), one component: center is its mean
    w = torch.linalg.solve_triangular(tril[0, 0] * 1000.0, dev.unsqueeze(-1), upper=False).squeeze(-1)
    lag1 = (w[:, :-1] * w[:, 1:]).mean(dim=0).mean(dim=(-1, -2))  # (T - 1,) over joints and axes
    r = (model.time_factor()[0] @ model.time_factor()[0].T).detach()
    torch.testing.assert_close(lag1, torch.diagonal(r, offset=-1), atol=0.03, rtol=0)
    assert float(torch.diagonal(r, offset=-1).mean()) > 0.5
    # the raw deviations too: neighbouring frames move together, unlike independent noise
    d = dev.reshape(len(dev), T, -1)
    raw = torch.stack(
        [torch.corrcoef(torch.stack([d[:, t], d[:, t + 1]]).flatten(1))[0, 1] for t in range(T - 1)]
    )
    assert float(raw.mean()) > 0.5


def test_batched_graph_is_the_single_window_graph():
    """Evaluation runs the Predictor's graph on a batch: the same moments as window by window."""
    model = heads_model()
    f = EnsembleForecaster(model, draws=3)
    windows = np.stack([observation() + 10.0 * k for k in range(3)]).reshape(3, N, -1, 3)
    batch = f.predictive(windows, T, 0)
    assert batch.source == "heads" and batch.samples.shape == (2 * 3, 3, T, len(NAMES), 3)
    graph = SamplingGraph(model, 0, 3)
    for k in range(3):
        with torch.inference_mode():
            mean, _center, cov, _ = graph(torch.from_numpy(windows[k].reshape(N, -1)))
        np.testing.assert_allclose(batch.mean[k], mean.numpy(), rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(batch.covariance[k], cov.numpy(), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(batch.mean, f.forecast(windows, T), rtol=1e-5, atol=1e-3)
    # MC dropout on top of the heads: one component per member and pass
    mc = f.predictive(windows, T, 4)
    assert mc.samples.shape == (2 * 4 * 3, 3, T, len(NAMES), 3)
    assert np.all(np.linalg.eigvalsh(mc.covariance) > 0)
