"""The validation protocol that selects each member's best epoch and stops training."""

from __future__ import annotations

import numpy as np
import torch
from tqdm import tqdm

from detgn.config import ResolvedTrainConfig
from detgn.data.datasets import WindowSpec, test_windows
from detgn.model.ensemble import MM_PER_M
from detgn.model.tgn import TGN
from detgn.train.losses import MM3_PER_M3_NATS, mpjpe_loss, nll_loss
from detgn.train.processes import Processes
from detgn.train.step import autocast


class Validation:
    """The validation protocol's windows (predicted joints, metres) and per-member MPJPE on them."""

    def __init__(self, cfg: ResolvedTrainConfig, context_joints: int = 0) -> None:
        spec = WindowSpec(
            "all" if cfg.grouped else cfg.data.val_protocol,
            cfg.model.input_frames,
            cfg.model.output_frames,
            cfg.data.actions or None,
            cfg.task if cfg.grouped else None,
            cfg.data.val_stride,
        )
        tw = test_windows(cfg.data.dataset, cfg.data.root, cfg.data.val_subjects, spec)
        pred = list(tw.eval_joints.predicted)
        splits = [tw.split(tw.windows(a), context_joints) for a in tw.starts]

        def nodes(x: np.ndarray) -> torch.Tensor:  # (W, frames, J, 3) mm -> (W, frames, 3 J) metres
            return torch.from_numpy((x.reshape(*x.shape[:2], -1) / MM_PER_M).astype(np.float32))

        self.observed = nodes(np.concatenate([o for o, _ in splits]))  # (W, N, C)
        self.future = nodes(np.concatenate([f[:, :, pred] for _, f in splits]))  # (W, T, C_x)
        self.protocol = (
            f"{cfg.data.dataset} {'/'.join(tw.subjects)} {tw.protocol}, {len(self.observed)} windows"
        )
        # the zero-velocity baseline on the same windows and metric, for the curve in metrics.csv
        last = self.observed[:, None, -1:, : self.future.shape[-1]].expand(-1, 1, cfg.model.output_frames, -1)
        self.zero_velocity_mm = float(mpjpe_loss(last, self.future[:, None])[0]) * MM_PER_M

    @torch.no_grad()
    def scores(
        self, model: TGN, bf16: bool, chunk: int = 128, procs: Processes | None = None
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """Per-member and ensemble-mean MPJPE (mm) averaged over all future frames and windows, and with
        covariance heads the per-member NLL (:func:`nll_loss`, densities in mm^-3; else NaN). The windows
        run on the model's device, ``chunk`` at a time; with several processes (``procs``) each runs
        every W-th chunk and all get the sums over all."""
        model.eval()
        procs = procs or Processes()
        device, members = model.device, model.cfg.members
        sums, ens, nll = torch.zeros(members, device=device), 0.0, torch.zeros(members, device=device)
        starts = range(0, len(self.observed), chunk)[procs.rank :: procs.world]
        bar = tqdm(
            starts, desc="validation", unit="chunk", leave=False, mininterval=1.0, disable=not procs.main
        )
        for i in bar:
            obs, fut = self.observed[i : i + chunk].to(device), self.future[i : i + chunk].to(device)
            with autocast(device.type, bf16):
                y, tril = model.predict(obs)
            y = y.float()  # (B, M, T, C)
            sums += mpjpe_loss(y, fut[:, None]) * len(obs)
            ens += float(mpjpe_loss(y.mean(dim=1, keepdim=True), fut[:, None])[0]) * len(obs)
            if tril is not None:
                nll += nll_loss(y, tril, fut[:, None], dof=model.dof())[0] * len(obs)
        if procs.parallel:
            total = procs.sum(torch.cat([sums, nll, torch.tensor([ens], device=device)]))
            sums, nll, ens = total[:members], total[members:-1], float(total[-1])
        n = len(self.observed)
        heads = model.cfg.covariance_heads
        nll_mm = (nll / n).cpu().numpy() + MM3_PER_M3_NATS if heads else np.full(members, np.nan)
        return (sums / n).cpu().numpy() * MM_PER_M, ens / n * MM_PER_M, nll_mm
