"""The trained deep ensemble as a :class:`detgn.forecast.Forecaster`: point forecasts, members, MC samples."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from detgn.model.io import load_ensemble
from detgn.model.shipped import resolve_model
from detgn.model.tgn import TGN

MM_PER_M = 1000.0  # the network works in metres; the evaluation in millimetres


class EnsembleForecaster:
    """DE-TGN behind the forecaster interface. Inputs and outputs in mm, ``(B, N, J, 3)`` in.

    A model trained with context groups (partner, robot: ``TGNConfig.context_nodes > 0``) takes
    ``(B, N, J + J_context, 3)``, the context joints after the forecast ones (:attr:`context_joints`),
    and still returns the ``J`` forecast joints only.

    - :meth:`forecast`: the ensemble mean with dropout off (the point forecast).
    - :meth:`forecast_members`: each member alone, dropout off.
    - :meth:`sample`: ``S`` MC-dropout samples per member, all in one batched pass.
    """

    def __init__(
        self, model: TGN, name: str = "de-tgn", info: dict | None = None, device: str = "cpu"
    ) -> None:
        self.model = model.eval().to(device)
        self.name = name
        self.info = info or {}
        self.device = device
        self.max_batch = 256  # windows per forward pass (the dense attention is (M, B, heads, C, C))

    @classmethod
    def from_path(cls, path: Path, device: str = "cpu") -> EnsembleForecaster:
        """Load a run folder (its ``best.safetensors``), a weights file or a shipped model name."""
        model, info = load_ensemble(resolve_model(path)[0])
        return cls(model, name=str(path), info=info, device=device)

    @property
    def members(self) -> int:
        return self.model.cfg.members

    @property
    def context_joints(self) -> int:
        """Joints of the context groups the model observes after the forecast joints (0: none)."""
        return self.model.cfg.context_nodes // 3

    def _check(self, observed: np.ndarray, output_frames: int) -> torch.Tensor:
        cfg = self.model.cfg
        b, n, j, _ = observed.shape
        if n != cfg.input_frames or j * 3 != cfg.nodes or output_frames != cfg.output_frames:
            context = f" + {self.context_joints} context" if self.context_joints else ""
            raise ValueError(
                f"{self.name} forecasts {cfg.input_frames} -> {cfg.output_frames} frames of "
                f"{cfg.human_nodes // 3}{context} joints; asked {n} -> {output_frames} frames of {j} joints"
            )
        x = torch.as_tensor(np.asarray(observed, np.float32) / MM_PER_M, device=self.device)
        return x.reshape(b, n, j * 3)

    def _to_mm(self, y: torch.Tensor) -> np.ndarray:
        """``(..., C_x)`` metres -> ``(..., J, 3)`` mm of the forecast joints."""
        return (y.float().cpu().numpy() * MM_PER_M).reshape(*y.shape[:-1], -1, 3)

    @torch.no_grad()
    def forecast_members(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(M, B, T, J, 3)`` deterministic forecast of each member, mm."""
        x = self._check(observed, output_frames)
        y = torch.cat([self.model(c) for c in x.split(self.max_batch)])  # (B, M, T, C_x)
        return self._to_mm(y.transpose(0, 1))

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(B, T, J, 3)`` ensemble mean, mm."""
        return self.forecast_members(observed, output_frames).mean(axis=0)

    @torch.no_grad()
    def sample(self, observed: np.ndarray, output_frames: int, samples: int) -> np.ndarray:
        """``(M * S, B, T, J, 3)`` MC-dropout samples, mm, member-major (``[m * S + s]``).

        The batch is repeated ``S`` times so each copy draws its own dropout masks; one forward pass per
        chunk of at most :attr:`max_batch` copies.
        """
        x = self._check(observed, output_frames)
        parts = []
        with self.model.mc_dropout():
            for c in x.split(max(1, self.max_batch // samples)):
                y = self.model(c.repeat(samples, 1, 1))  # (S * b, M, T, C_x), sample-major
                parts.append(y.reshape(samples, len(c), self.members, *y.shape[2:]))
        y = torch.cat(parts, dim=1).permute(2, 0, 1, 3, 4)  # (M, S, B, T, C_x)
        return self._to_mm(y.reshape(self.members * samples, x.shape[0], *y.shape[3:]))
