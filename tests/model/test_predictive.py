"""The predictive distribution of covariance heads (:mod:`detgn.model.predictive`): the likelihoods
against torch.distributions and scipy, the mixture's moments and the Student-t draws against Monte
Carlo."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from detgn.model.predictive import copula_nll, draw, gaussian_nll, mixture_moments, student_nll
from detgn.uncertainty.ellipsoid import chi2_threshold, student_level_factor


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
