"""The training losses of a member-batched forecast, each ``(M,)``: one value per member, so that every
member follows its own gradient when they are summed. Positions in metres."""

from __future__ import annotations

import math

import torch

from detgn.model.ensemble import MM_PER_M
from detgn.model.predictive import gaussian_nll, student_nll

MM3_PER_M3_NATS = 3.0 * math.log(MM_PER_M)
"""Add to an NLL with densities in m^-3 to get it with densities in mm^-3 (the evaluation's unit)."""


def horizon_weights(frames: int, decay: float) -> torch.Tensor:
    """``(T,)`` weights ``t^-decay`` of the future frames ``t = 1..T``, mean 1."""
    w = torch.arange(1, frames + 1, dtype=torch.float32) ** -decay
    return w / w.mean()


def _errors(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    b, m, t, c = pred.shape
    return (pred.float() - target).reshape(b, m, t, c // 3, 3)


def mpjpe_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(M,)`` mean per-joint L2 error of each member; inputs ``(B, M, T, J * 3)``."""
    return _errors(pred, target).norm(dim=-1).mean(dim=(0, 2, 3))


def forecast_loss(
    pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None, velocity_weight: float = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M,)`` training loss of each member's mean forecast: the MPJPE with the ``(T,)`` frame
    ``weights`` (mean 1; None: uniform), plus ``velocity_weight`` times the same average of the errors
    of the frame-to-frame displacements; and ``(M,)`` the plain MPJPE (:func:`mpjpe_loss`) of the same
    errors. Inputs ``(B, M, T, J * 3)``, metres."""
    err = _errors(pred, target)  # (B, M, T, J, 3)
    per_frame = err.norm(dim=-1).mean(dim=(0, 3))  # (M, T)
    w = torch.ones(err.shape[2], device=err.device) if weights is None else weights.to(err.device)
    loss = (per_frame * w).mean(dim=-1)
    if velocity_weight:
        # the forecast's step out of the last observed frame errs by its first frame's error
        steps = torch.diff(err, dim=2, prepend=torch.zeros_like(err[:, :, :1]))
        loss = loss + velocity_weight * (steps.norm(dim=-1).mean(dim=(0, 3)) * w).mean(dim=-1)
    return loss, per_frame.mean(dim=-1)


def nll_loss(
    pred: torch.Tensor,
    tril: torch.Tensor,
    target: torch.Tensor,
    mean_gradient: bool = False,
    dof: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M,)`` mean NLL per joint and frame (nats, densities in m^-3) of each member's errors under its
    predicted covariance, and the whitened errors ``(B, M, T, J, 3)``.

    Args:
        pred: ``(B, M, T, J * 3)`` means; tril: ``(B, M, T, J, 3, 3)`` Cholesky factors; target: as pred.
        mean_gradient: let the gradient reach ``pred`` (False: only the covariance is fitted).
        dof: ``(M, T)`` Student-t degrees of freedom (:meth:`TGN.dof`; None: Gaussian).
    """
    b, m, t, c = pred.shape
    mean = pred.float() if mean_gradient else pred.float().detach()
    err = (target - mean).reshape(b, m, t, c // 3, 3)
    nll, w = gaussian_nll(err, tril) if dof is None else student_nll(err, tril, dof[None, :, :, None])
    return nll.mean(dim=(0, 2, 3)), w
