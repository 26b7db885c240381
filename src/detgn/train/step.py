"""One optimiser step of every member (:class:`TrainStep`) and the learning rate of each step."""

from __future__ import annotations

import math
from contextlib import AbstractContextManager, nullcontext

import torch

from detgn.config import OptimConfig
from detgn.model.predictive import copula_nll
from detgn.model.tgn import TGN
from detgn.train import processes
from detgn.train.losses import forecast_loss, horizon_weights, nll_loss


def learning_rate(optim: OptimConfig, epoch: int, step: int, total_steps: int) -> float:
    """The learning rate of optimiser step ``step`` (counted over the whole run) in ``epoch``."""
    if optim.schedule == "cosine":
        lr = optim.lr * 0.5 * (1.0 + math.cos(math.pi * min(step / max(total_steps, 1), 1.0)))
    else:
        lr = optim.lr * optim.lr_decay**epoch
    return lr * min(1.0, (step + 1) / optim.warmup_steps) if optim.warmup_steps else lr


def autocast(device_type: str, bf16: bool) -> AbstractContextManager:
    """bf16 autocast on ``device_type`` (the tensors' ``device.type``: CPU or CUDA), or nothing."""
    return torch.autocast(device_type, dtype=torch.bfloat16) if bf16 else nullcontext()


class TrainStep:
    """One optimiser step of every member: forward (bf16 autocast optional), per-member loss
    (:func:`forecast_loss` with ``horizon_decay`` and ``velocity_weight``, plus the NLL with covariance
    heads), backward, Adam (fused: one kernel over all parameters).

    ``step(obs, fut)`` takes ``(B, M, N, C)`` observations and ``(B, M, T, C_x)`` futures (metres, on the
    model's device, where the bf16 autocast runs) and returns the ``(M,)`` MPJPE (metres) and, with
    covariance heads, the ``(M,)`` per-frame NLL (nats, densities in m^-3, without the temporal
    correlation's term; else None), detached, on that device. ``nll_weight`` and ``nll_mean_gradient``:
    see :class:`TrainConfig`. ``compile``: run the forward pass and loss through ``torch.compile``, with
    hashed dropout masks (inductor's own ``rand`` costs more than the rest of a dropout layer).
    ``data_parallel``: one of several processes (:mod:`detgn.train.distributed`, the process group
    joined): the forward pass runs through DistributedDataParallel, which averages the gradients over
    the processes, so their equal shares of a batch give the gradients of the whole batch.
    """

    def __init__(
        self,
        model: TGN,
        lr: float,
        bf16: bool,
        compile: bool = False,
        nll_weight: float = 1.0,
        nll_mean_gradient: bool = False,
        horizon_decay: float = 0.0,
        velocity_weight: float = 0.0,
        dof_lr_scale: float = 1.0,
        data_parallel: bool = False,
    ) -> None:
        self.model, self.bf16 = model, bf16
        self._predict = processes.data_parallel(model) if data_parallel else model.predict
        self.nll_weight, self.nll_mean_gradient = nll_weight, nll_mean_gradient
        frames = model.cfg.output_frames
        self.weights = horizon_weights(frames, horizon_decay).to(model.device) if horizon_decay else None
        self.velocity_weight = velocity_weight
        # all parameters, or the fitted heads; the Student-t degrees of freedom at their own rate
        # (each group's "lr_scale" times the scheduled rate, set by the loop on every step)
        named = [(name, p) for name, p in model.named_parameters() if p.requires_grad]
        scaled = [
            ([p for name, p in named if name != "dof_raw"], 1.0),
            ([p for name, p in named if name == "dof_raw"], dof_lr_scale),
        ]
        groups = [{"params": ps, "lr_scale": scale, "lr": lr * scale} for ps, scale in scaled if ps]
        self.opt = torch.optim.Adam(groups, lr=lr, fused=True)
        self._loss = self._eager_loss
        if compile:
            for drop in model.dropouts():
                drop.hashed = True
            self._loss = torch.compile(self._eager_loss)

    def _eager_loss(self, obs: torch.Tensor, fut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        with autocast(obs.device.type, self.bf16):
            pred, tril = self._predict(obs, detach_heads=not self.nll_mean_gradient)
        # (2, M): the loss of the mean and its plain MPJPE (the same tensor by default)
        mean = torch.stack(forecast_loss(pred, fut, self.weights, self.velocity_weight))
        if tril is None:
            return mean, None
        nll, w = nll_loss(pred, tril, fut, self.nll_mean_gradient, self.model.dof())
        return mean, torch.stack([nll, copula_nll(w.detach(), self.model.time_factor())])

    def __call__(self, obs: torch.Tensor, fut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        mean, nll = self._loss(obs, fut)  # nll: (2, M) per-frame NLL and the copula's term
        objective = mean[0] if nll is None else mean[0] + self.nll_weight * nll.sum(dim=0)
        self.opt.zero_grad(set_to_none=True)
        objective.sum().backward()
        self.opt.step()
        return mean[1].detach(), None if nll is None else nll[0].detach()
