"""Covariance heads and the predictive distribution: the likelihood against torch.distributions, the
mixture's moments against Monte Carlo, coherent trajectory samples, one sampling graph for evaluation,
the Predictor and ONNX, and one boundaries builder with one recalibration rule."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_predictor import NAMES, N, T, grid, pose, tiny_model

from detgn.config import PredictorConfig
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.io import concat_members, load_ensemble, save_ensemble
from detgn.model.predictive import copula_nll, draw, gaussian_nll, mixture_moments, student_nll
from detgn.model.sampling import SamplingGraph
from detgn.model.tgn import SIGMA_AT_INIT, TGN
from detgn.realtime.predictor import Predictor
from detgn.uncertainty.boundaries import Predictive, boundaries, joint_boundaries
from detgn.uncertainty.calibration import mean_radius_mm, mean_volume_mm3
from detgn.uncertainty.ellipsoid import chi2_threshold, student_level_factor, volume


def heads_model(members: int = 2, seed: int = 0, student_t: bool = False) -> TGN:
    """A small random covariance-heads TGN with non-zero mean and covariance heads."""
    base = tiny_model(members=members, seed=seed)
    torch.manual_seed(seed)
    model = TGN(replace(base.cfg, covariance_heads=True, student_t=student_t))
    model.load_state_dict(base.state_dict(), strict=False)
    with torch.no_grad():
        model.fc_cov_w.normal_(0.0, 0.05)
        model.time_tril.add_(0.2 * torch.randn_like(model.time_tril))
    return model.eval()


def observation() -> np.ndarray:
    return np.stack([pose(k / 25.0).reshape(-1) for k in range(N)]).astype(np.float32)  # (N, C) mm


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


def test_gaussian_nll_and_copula_match_torch_distributions():
    torch.manual_seed(0)
    b, m, t, j = 4, 2, 5, 3
    tril = torch.randn(b, m, t, j, 3, 3).tril()
    tril.diagonal(dim1=-2, dim2=-1).copy_(torch.rand(b, m, t, j, 3) + 0.3)
    err = torch.randn(b, m, t, j, 3)
    nll, w = gaussian_nll(err, tril)
    ref = -torch.distributions.MultivariateNormal(torch.zeros(3), scale_tril=tril).log_prob(err)
    torch.testing.assert_close(nll, ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(tril @ w.unsqueeze(-1), err.unsqueeze(-1), rtol=1e-5, atol=1e-5)
    # copula: the trajectory NLL of each (joint, axis) series of w under N(0, R), minus N(0, I)'s
    c = torch.randn(m, t, t).tril() + 3 * torch.eye(t)
    c = c / c.norm(dim=-1, keepdim=True)
    series = w.permute(1, 0, 3, 4, 2).reshape(m, -1, t)  # (M, B J 3, T)
    mvn = torch.distributions.MultivariateNormal(torch.zeros(t), scale_tril=c[:, None])
    std = torch.distributions.Normal(0.0, 1.0)
    ref = (-mvn.log_prob(series) + std.log_prob(series).sum(-1)).mean(dim=1) / t
    torch.testing.assert_close(copula_nll(w, c), ref, rtol=1e-4, atol=1e-5)


def test_mixture_covariance_is_mean_of_covariances_plus_covariance_of_means():
    torch.manual_seed(1)
    k, t, j = 3, 4, 2
    means = torch.randn(k, t, j, 3) * 20.0
    trils = torch.randn(k, t, j, 3, 3).tril() * 5.0
    trils.diagonal(dim1=-2, dim2=-1).abs_().add_(2.0)
    factor = torch.eye(t).expand(k, t, t)
    center, cov = mixture_moments(means, trils)
    x = draw(means, trils, factor, 40_000).double()  # (K * D, T, J, 3)
    torch.testing.assert_close(x.mean(0), center.double(), atol=0.3, rtol=0)
    dev = x - x.mean(0)
    mc = (dev.unsqueeze(-1) * dev.unsqueeze(-2)).mean(0)
    scale = cov.abs().max().item()
    torch.testing.assert_close(mc, cov.double(), atol=0.03 * scale, rtol=0)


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


def test_predictor_ellipsoids_come_from_the_total_covariance_and_recalibrate_with_the_tubes():
    model = heads_model()
    factor = np.linspace(1.5, 4.0, T)
    calibration = {"scale": {"0.95": factor.tolist()}}
    raw = Predictor(model, {"joints": list(NAMES)}, PredictorConfig(draws=16))
    cal = Predictor(model, {"joints": list(NAMES)}, PredictorConfig(draws=16), calibration=calibration)
    assert raw.samples == 0  # heads: no MC dropout by default
    f = [raw.step(pose(t), t) for t in grid(N)][-1].forecast
    g = [cal.step(pose(t), t) for t in grid(N)][-1].forecast
    assert f.samples.shape == (2 * 16, T, len(NAMES), 3) and g.recalibrated and not f.recalibrated
    ref = joint_boundaries(f.predictive, 0.95)
    np.testing.assert_allclose(f.covariances, ref.covariance)
    # recalibrated: every covariance times c_t (the covariance itself is deterministic without dropout)
    np.testing.assert_allclose(g.covariances, f.covariances * factor[:, None, None, None], rtol=1e-5)
    grown = f.ellipsoids.half_axes * np.sqrt(factor)[:, None, None]
    np.testing.assert_allclose(g.ellipsoids.half_axes, grown, rtol=1e-5)
    # and the proximity tubes grow by the same factor: the samples' deviations times sqrt(c_t) (the
    # sections of sampled segments are close to, not exactly, linear in them)
    segments = [(0, 1), (1, 2), (2, 3)]
    b_raw = boundaries(f.predictive, 0.95, None, segments)
    b_cal = boundaries(f.predictive, 0.95, calibration, segments)
    ratio = np.sqrt(np.linalg.det(b_cal.tubes.covariances) / np.linalg.det(b_raw.tubes.covariances))
    np.testing.assert_allclose(np.median(ratio.reshape(T, -1), axis=1), factor, rtol=0.15)
    far = np.array([[5000.0, 0.0, 0.0], [5000.0, 100.0, 0.0]])
    d_raw = raw.proximity(f, far, [(0, 1)], segments).distance[0]
    d_cal = cal.proximity(g, far, [(0, 1)], segments).distance[0]
    assert d_cal < d_raw  # the recalibrated (larger) tubes come closer to the link


@pytest.mark.parametrize("student_t", [False, True], ids=["gaussian", "student-t"])
def test_onnx_graph_of_a_heads_model_matches_torch(tmp_path, student_t):
    pytest.importorskip("onnxruntime")
    from detgn.export import OnnxSampler, export_onnx

    model = heads_model(student_t=student_t)
    path = export_onnx(model, tmp_path / "h.onnx", 0, {"joints": list(NAMES)}, draws=6)
    sampler = OnnxSampler(path)
    assert sampler.draws == 6 and sampler.cfg.covariance_heads and sampler.cfg.student_t == student_t
    x = observation()
    mean_o, _center_o, cov_o, samples_o = sampler.run(x)
    with torch.inference_mode():
        mean_t, _center_t, cov_t, _ = SamplingGraph(model, 0, 6)(torch.from_numpy(x))
    scale = np.abs(cov_t.numpy()).max()
    np.testing.assert_allclose(mean_o, mean_t.numpy(), atol=1e-4 * np.abs(mean_t.numpy()).max(), rtol=0)
    np.testing.assert_allclose(cov_o, cov_t.numpy(), atol=1e-4 * scale, rtol=0)
    assert samples_o.shape == (2 * 6, T, len(NAMES), 3)
    assert np.abs(samples_o - sampler.run(x)[3]).max() > 1e-3  # new draws every run


def test_equivalent_radius_and_geometric_mean_volume():
    rng = np.random.default_rng(0)
    cov = rng.normal(size=(50, 2, 3, 3, 3))
    cov = cov @ np.swapaxes(cov, -1, -2) * 100.0 + np.eye(3)  # (W, T, J, 3, 3)
    pred = Predictive(
        np.zeros((50, 2, 3, 3)), np.zeros((50, 2, 3, 3)), cov, np.zeros((0, 50, 2, 3, 3)), "heads"
    )
    ell = joint_boundaries(pred, 0.95)
    logdet = np.log(ell.eigenvalues).sum(-1)
    vol = volume(ell)  # (W, T, J) from the half axes
    np.testing.assert_allclose(mean_volume_mm3(logdet, (0.95,))[0.95], vol.mean(axis=(0, 2)), rtol=1e-9)
    geo = mean_volume_mm3(logdet, (0.95,), geometric=True)[0.95]
    np.testing.assert_allclose(geo, np.exp(np.log(vol).mean(axis=(0, 2))), rtol=1e-9)
    radius = mean_radius_mm(logdet, (0.95,))[0.95]
    np.testing.assert_allclose(radius, np.cbrt(3.0 * vol / (4.0 * math.pi)).mean(axis=(0, 2)), rtol=1e-9)
    ball = mean_radius_mm(np.full((1, 1, 1), 3 * math.log(4.0)), (0.5,))[0.5]  # sigma = 2 mm per axis
    assert ball[0] == pytest.approx(2.0 * math.sqrt(chi2_threshold(0.5, 3)))


def test_heads_fitted_onto_a_trained_paper_ensemble_leave_its_means_alone(tmp_path):
    from conftest import shared, tiny_train_config

    from detgn.train import train

    root = shared("h36m")
    paper = train(tiny_train_config(root, tmp_path / "paper", uncertainty="paper", epochs=1))
    fitted = train(
        tiny_train_config(root, tmp_path / "heads", heads_from=str(paper.parent), member=1, epochs=1)
    )
    source, _ = load_ensemble(paper)
    model, info = load_ensemble(fitted)
    assert model.cfg.covariance_heads and model.cfg.members == 1 and info["heads_from"] == str(paper.parent)
    heads = model.state_dict()
    for name, value in source.state_dict().items():  # every non-head weight is member 1's, unchanged
        torch.testing.assert_close(heads[name], value[1:], rtol=0, atol=0, msg=name)
    fresh = TGN(model.cfg).state_dict()
    assert not torch.equal(heads["fc_cov_w"], fresh["fc_cov_w"])  # the heads trained
    with pytest.raises(SystemExit, match="already has covariance heads"):
        train(tiny_train_config(root, tmp_path / "again", heads_from=str(fitted.parent), epochs=1))
    # without --member every member of the ensemble gets heads, whatever --members says
    every = tiny_train_config(root, tmp_path / "every", heads_from=str(paper.parent), members=3, epochs=1)
    assert load_ensemble(train(every))[0].cfg.members == 2


def test_report_compares_the_smoothness_of_samples_with_the_truths():
    """``lag1_correlation`` in the uncertainty report: random-walk samples of random-walk truths agree
    (about sqrt(t / (t + 1))); independent noise per frame is near 0."""
    from detgn.uncertainty.report import UncertaintyCollector

    rng = np.random.default_rng(3)
    w, t, j = 200, 12, 3
    center = rng.normal(scale=100.0, size=(w, t, j, 3))
    walk = center + 5.0 * rng.normal(size=(16, w, t, j, 3)).cumsum(axis=2)
    truth = center + 5.0 * rng.normal(size=(w, t, j, 3)).cumsum(axis=1)
    noise = center + 5.0 * rng.normal(size=(16, w, t, j, 3))
    cov = np.broadcast_to(25.0 * np.arange(1, t + 1)[:, None, None, None] * np.eye(3), (w, t, j, 3, 3))
    fold = np.arange(w) % 2
    reports = []
    for samples in (walk, noise):
        collector = UncertaintyCollector()
        collector.add(Predictive(center, center, cov, samples, "heads"), truth, fold)
        reports.append(collector.report(list(range(t)))["lag1_correlation"])
    expect = np.sqrt(np.arange(1, t) / np.arange(2, t + 1))
    np.testing.assert_allclose(reports[0]["samples"], expect, atol=0.03)
    np.testing.assert_allclose(reports[0]["truth"], expect, atol=0.08)
    assert np.abs(reports[1]["samples"]).max() < 0.05


def test_student_nll_is_the_multivariate_t_with_that_covariance():
    from scipy import stats

    rng = np.random.default_rng(0)
    tril = torch.tensor([[1.0, 0, 0], [0.3, 0.8, 0], [-0.2, 0.1, 0.5]], dtype=torch.float64)
    err = torch.from_numpy(rng.normal(size=(5, 3)))
    for nu in (2.5, 6.0):
        nll, _ = student_nll(err, tril, torch.tensor(nu, dtype=torch.float64))
        shape = (tril @ tril.T).numpy() * (nu - 2.0) / nu  # the t's scale matrix for covariance L L^T
        want = -stats.multivariate_t(np.zeros(3), shape, df=nu).logpdf(err.numpy())
        np.testing.assert_allclose(nll.numpy(), want, rtol=1e-10)
    gauss, _ = gaussian_nll(err, tril)
    far, _ = student_nll(err, tril, torch.tensor(1e7, dtype=torch.float64))
    torch.testing.assert_close(far, gauss, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("exact", [True, False], ids=["gamma", "wilson-hilferty"])
def test_student_draws_have_the_covariance_the_levels_and_shared_mixing(exact):
    """t draws: covariance ``L L^T``; the level-p region of :func:`student_level_factor` holds about p of
    them at every frame (``nu`` grows over the horizon); the scale mixings of a trajectory are coupled,
    so its frames are far out together."""
    k, t = 1, 4
    nus = torch.tensor([[2.5, 3.0, 5.0, 12.0]], dtype=torch.float64)
    mean = torch.zeros(k, t, 1, 3, dtype=torch.float64)
    tril = torch.diag(torch.tensor([2.0, 1.0, 0.5], dtype=torch.float64)).expand(k, t, 1, 3, 3)
    factor = torch.eye(t, dtype=torch.float64)[None]  # independent frames but for the shared scale
    torch.manual_seed(0)
    x = draw(mean, tril, factor, 100_000, nus, exact_mixing=exact)
    d2 = (x[..., 0, :] ** 2 / torch.tensor([4.0, 1.0, 0.25], dtype=torch.float64)).sum(-1)  # (K, T)
    if exact:  # covariance L L^T (the approximation's rarest draws land too far out for a mean)
        np.testing.assert_allclose(d2.mean(dim=0).numpy(), 3.0, rtol=0.15)
    for p in (0.5, 0.9):
        inside = d2 <= torch.from_numpy(student_level_factor(p, nus[0].numpy())) * chi2_threshold(p, 3)
        np.testing.assert_allclose(inside.double().mean(dim=0).numpy(), p, atol=0.02 if exact else 0.04)
    assert float((d2[:, 0] <= chi2_threshold(0.5, 3)).double().mean()) > 0.6  # peaked: not a Gaussian's
    # shared mixing: the frames' radii are correlated although their normals are independent
    assert np.corrcoef(np.log(d2[:, 0].numpy()), np.log(d2[:, 1].numpy()))[0, 1] > 0.2


def test_student_heads_train_and_report_their_own_levels(tmp_path):
    from conftest import shared, tiny_train_config

    from detgn.cli import main
    from detgn.train import train

    root = shared("h36m")
    paper = train(tiny_train_config(root, tmp_path / "paper", uncertainty="paper", epochs=1))
    fitted = train(
        tiny_train_config(root, tmp_path / "t", heads_from=str(paper.parent), tails="student", epochs=1)
    )
    model, _ = load_ensemble(fitted)
    assert model.cfg.student_t and not torch.equal(model.dof(), TGN(model.cfg).dof())  # nu trained
    out = tmp_path / "eval.json"
    args = f"--model {fitted.parent} --root {root} --subjects S11 --actions walking --protocol srnn8"
    main(["eval", *args.split(), "--output-frames", "10", "--uncertainty", "--json", str(out)])
    result = json.loads(out.read_text())
    nu = np.array(result["student_t_dof"])  # at the report's horizons
    assert (nu > 2).all() and (np.diff(nu) >= 0).all()
    pred = EnsembleForecaster(model).predictive(np.zeros((1, 10, 22, 3), np.float32), 10, 0)
    np.testing.assert_allclose(pred.dof, model.dof().detach().mean(dim=0).numpy(), rtol=1e-6)
    plain = boundaries(replace(pred.window(0), dof=None), 0.5).ellipsoids.covariance
    own = boundaries(pred.window(0), 0.5).ellipsoids.covariance
    factor = student_level_factor(0.5, pred.dof)[:, None, None, None]  # (T, 1, 1, 1) against (T, J, 3, 3)
    np.testing.assert_allclose(own, plain * factor, rtol=1e-5)
