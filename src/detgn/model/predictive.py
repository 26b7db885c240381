"""The predictive distribution of the ensemble, in torch: its likelihood (training) and its moments and
samples (inference). Shared by :mod:`detgn.train` and :class:`detgn.model.sampling.SamplingGraph`, so the
distribution a member is trained on is the one that is sampled and drawn.

With covariance heads, member ``m`` (or MC-dropout pass) ``k`` predicts for every frame ``t`` and joint
``j`` a Gaussian ``N(mu_ktj, L_ktj L_ktj^T)``, and its whitened errors ``w = L^-1 (x - mu)`` are
correlated over the horizon by ``R_k = C_k C_k^T`` (unit diagonal; :meth:`detgn.model.tgn.TGN.time_factor`),
the same for every joint and axis. A trajectory sample is ``mu_k + L_k (C_k eps)`` with ``eps`` standard
normal ``(T, J, 3)``: smooth in time where ``R`` is close to 1 off the diagonal. The ensemble's predictive
distribution is the equal-weight mixture over the ``K`` components; its moment-matched covariance, the
one the ellipsoids are drawn from, is (Lakshminarayanan et al. 2017)

    Sigma = mean_k L_k L_k^T + mean_k (mu_k - mu)(mu_k - mu)^T,    mu = mean_k mu_k.

With Student-t heads (``TGNConfig.student_t``) component ``k`` instead has ``nu_kt`` degrees of
freedom at frame ``t`` (non-decreasing in ``t``): the same mean, covariance ``L L^T`` per frame and
joint, and temporal correlation, and per trajectory and joint scale mixings ``g_t ~ Gamma(nu_t / 2,
rate nu_t / 2)`` that share their randomness over the horizon (:func:`mixing`): a sample is
``mu_k + L_k (C_k eps) sqrt((nu_kt - 2) / (nu_kt g_t))``. Its per-frame density is the 3D t
(:func:`student_nll`); the mixture's moments above are unchanged (``L L^T`` is the covariance).

Without heads (the paper's DE-TGN) the components are point masses (the MC-dropout samples) and the
covariance is their sample covariance, shrunk toward its mean variance as in
:func:`detgn.uncertainty.ellipsoid.joint_ellipsoids`.

Units: whatever the inputs are in (metres in training, mm in the sampling graph).
"""

from __future__ import annotations

import math

import torch

MM_PER_M = 1000.0  # the network works in metres; the evaluation and the predictor in millimetres

PAPER_SAMPLES = 32
"""MC-dropout samples per member of the paper's DE-TGN."""


def mc_samples(requested: int | None, heads: bool) -> int:
    """MC-dropout passes per member: ``requested``, or by default 0 with covariance heads (their
    Gaussians carry the uncertainty; MC dropout on top changed nothing measurable, docs/RESULTS.md) and
    the paper's 32 without."""
    if requested is not None:
        return requested
    return 0 if heads else PAPER_SAMPLES


def whiten(err: torch.Tensor, tril: torch.Tensor) -> torch.Tensor:
    """``L^-1 err`` by forward substitution: err ``(..., 3)``, tril ``(..., 3, 3)`` lower triangular."""
    l00, l10, l11 = tril[..., 0, 0], tril[..., 1, 0], tril[..., 1, 1]
    l20, l21, l22 = tril[..., 2, 0], tril[..., 2, 1], tril[..., 2, 2]
    w0 = err[..., 0] / l00
    w1 = (err[..., 1] - l10 * w0) / l11
    w2 = (err[..., 2] - l20 * w0 - l21 * w1) / l22
    return torch.stack([w0, w1, w2], dim=-1)


def gaussian_nll(err: torch.Tensor, tril: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Negative log-density (nats) of ``err`` ``(..., 3)`` under ``N(0, L L^T)`` per joint, and the
    whitened errors ``(..., 3)``: ``0.5 |L^-1 err|^2 + log det L + 1.5 log 2 pi`` (density in the
    inputs' units^-3)."""
    w = whiten(err, tril)
    logdet = torch.log(torch.diagonal(tril, dim1=-2, dim2=-1)).sum(dim=-1)
    return 0.5 * (w * w).sum(dim=-1) + logdet + 1.5 * math.log(2.0 * math.pi), w


def student_nll(
    err: torch.Tensor, tril: torch.Tensor, dof: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """As :func:`gaussian_nll` under the 3D Student-t with covariance ``L L^T`` and ``dof`` degrees of
    freedom (``> 2``, broadcast against ``err``'s leading axes): with ``q = |L^-1 err|^2``,
    ``lgamma(nu / 2) - lgamma((nu + 3) / 2) + 1.5 log((nu - 2) pi) + log det L
    + (nu + 3) / 2 log(1 + q / (nu - 2))`` (the t's scale matrix is ``(nu - 2) / nu L L^T``)."""
    w = whiten(err, tril)
    logdet = torch.log(torch.diagonal(tril, dim1=-2, dim2=-1)).sum(dim=-1)
    half = 0.5 * dof
    q = (w * w).sum(dim=-1)
    nll = torch.lgamma(half) - torch.lgamma(half + 1.5) + 1.5 * torch.log((dof - 2.0) * math.pi)
    return nll + logdet + (half + 1.5) * torch.log1p(q / (dof - 2.0)), w


def copula_nll(w: torch.Tensor, factor: torch.Tensor) -> torch.Tensor:
    """``(M,)`` mean negative log-likelihood, per frame, of the temporal correlation of whitened errors.

    The trajectory's NLL is the per-frame NLLs plus this term: for each series ``w`` over the horizon
    (one joint and axis), ``0.5 (w^T R^-1 w - w^T w) + 0.5 log det R`` with ``R = C C^T``.

    Args:
        w: ``(B, M, T, J, 3)`` whitened errors (detach them to train only the correlation).
        factor: ``(M, T, T)`` lower triangular ``C`` with unit rows.
    """
    m, t = w.shape[1:3]
    series = w.permute(1, 2, 0, 3, 4).reshape(m, t, -1)  # (M, T, B J 3)
    u = torch.linalg.solve_triangular(factor, series, upper=False)
    quad = 0.5 * ((u * u).sum(dim=1) - (series * series).sum(dim=1)).mean(dim=1)  # (M,)
    logdet = torch.log(torch.diagonal(factor, dim1=-2, dim2=-1).abs()).sum(dim=-1)
    return (quad + logdet) / t


def mixture_moments(means: torch.Tensor, trils: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(..., 3)`` and moment-matched covariance ``(..., 3, 3)`` of the equal-weight mixture of
    ``K`` Gaussians ``N(means[k], trils[k] trils[k]^T)`` (``means (K, ..., 3)``; ``trils=None``: point
    masses, whose covariance is the population one, divisor ``K``)."""
    center = means.mean(dim=0)
    dev = means - center
    cov = (dev.unsqueeze(-1) * dev.unsqueeze(-2)).mean(dim=0)  # covariance of the means
    if trils is not None:
        cov = cov + (trils @ trils.transpose(-1, -2)).mean(dim=0)  # + mean of the covariances
    return center, cov


def shrunk_sample_covariance(samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(..., 3)`` and covariance ``(..., 3, 3)`` of ``K`` samples ``(K, ..., 3)``: unbiased, shrunk
    toward ``tr / 3 I`` with weight ``3 / (K + 2)`` (:func:`detgn.uncertainty.ellipsoid.shrinkage_weight`)."""
    k = samples.shape[0]
    center, cov = mixture_moments(samples, None)
    cov = cov * (k / max(k - 1, 1))
    weight = 3.0 / (k - 1 + 3)
    tau = torch.diagonal(cov, dim1=-2, dim2=-1).mean(dim=-1)[..., None, None]
    eye = torch.eye(3, dtype=cov.dtype, device=cov.device)
    return center, (1.0 - weight) * cov + weight * tau * eye


def mixing(dof: torch.Tensor, shape: tuple[int, ...], exact: bool = True, time_dim: int = -3) -> torch.Tensor:
    """Draws ``g_t ~ Gamma(nu_t / 2, rate nu_t / 2)`` (mean 1) of the given shape, ``dof`` broadcast to
    it, coupled along ``time_dim`` (``shape[time_dim]`` is 1 or ``T``; ``nu`` non-decreasing along it):
    ``G_t = G_(t-1) + Gamma((nu_t - nu_(t-1)) / 2)`` (gamma variates add their shapes), so every frame's
    ``g_t = 2 G_t / nu_t`` has its exact law and the frames of a trajectory are far out together.
    ``exact=False``: the Wilson-Hilferty approximation ``(1 - 2 / 9 nu + z sqrt(2 / 9 nu))^3`` of
    ``chi2_nu / nu`` from one standard normal ``z`` shared along ``time_dim`` (for graphs without a gamma
    sampler, e.g. ONNX; its lowest percent of draws is too small near ``nu = 2``, so the rarest samples
    land further out)."""
    nu = dof.expand(shape)
    if exact:
        half = 0.5 * nu
        steps = torch.cat(
            [half.narrow(time_dim, 0, 1), half.diff(dim=time_dim).clamp_min(1e-6)], dim=time_dim
        )
        return torch._standard_gamma(steps).cumsum(dim=time_dim) / half
    shared = list(shape)
    shared[time_dim] = 1
    a = 2.0 / (9.0 * nu)
    base = 1.0 - a + torch.randn(shared, dtype=nu.dtype, device=nu.device) * a.sqrt()
    return base.clamp_min(0.05) ** 3


def draw(
    means: torch.Tensor,
    trils: torch.Tensor,
    factor: torch.Tensor,
    draws: int,
    dof: torch.Tensor | None = None,
    exact_mixing: bool = True,
) -> torch.Tensor:
    """``draws`` trajectory samples of each of ``K`` components: ``(K * draws, ..., T, J, 3)``, component
    major (``[k * draws + d]``).

    Args:
        means: ``(K, ..., T, J, 3)``; trils: ``(K, ..., T, J, 3, 3)``; factor: ``(K, T, T)`` the temporal
            correlation factor of each component (:meth:`detgn.model.tgn.TGN.time_factor`).
        dof: ``(K, T)`` Student-t degrees of freedom of each component per frame (None: Gaussian).
        exact_mixing: see :func:`mixing`.
    """
    k = means.shape[0]
    eps = torch.randn((k, draws, *means.shape[1:]), dtype=means.dtype, device=means.device)
    # correlate over time: z[..., t, j, a] = sum_s C[t, s] eps[..., s, j, a]
    z = torch.einsum("kts,kd...sja->kd...tja", factor.to(means.dtype), eps)
    if dof is not None:  # one scale per trajectory, frame and joint, coupled over the frames
        t = means.shape[-3]
        shape = (k, draws, *means.shape[1:-3], t, means.shape[-2], 1)
        nu = dof.to(means.dtype).view(k, *[1] * (len(shape) - 4), t, 1, 1)
        z = z * torch.sqrt((nu - 2.0) / nu / mixing(nu, shape, exact_mixing))
    x = means.unsqueeze(1) + (trils.unsqueeze(1) @ z.unsqueeze(-1)).squeeze(-1)
    return x.flatten(0, 1)  # not reshape(k * draws, ...): ONNX reads a 0 there as 'keep'
