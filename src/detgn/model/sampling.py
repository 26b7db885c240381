"""One observation in, the point forecast and ``M x S`` MC-dropout samples out, in one forward pass.

:class:`SamplingGraph` is the inference graph shared by every backend of the streaming predictor
(torch fp32, torch bf16 autocast, and the ONNX export run by onnxruntime), so the backends differ
only in arithmetic and random numbers, never in what they compute.

The observation passes through all ``M`` members at once as ``1 + S`` batch rows: row 0 has
dropout off (the deterministic ensemble forecast, the point forecast of the evaluation contract)
and rows ``1..S`` draw their own MC-dropout masks. The network up to the first dropout is the same
for every row, so it runs on one row: the first mask, of ``1 + S`` rows, broadcasts it out (and
the residual connections broadcast with it). The masks are explicit ``torch.rand`` draws compared
with a per-row rate (``RandomUniformLike`` in ONNX), so dropout stays random after export;
``nn.Dropout`` would export as the identity.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from detgn.model.ensemble import MM_PER_M
from detgn.model.layers import MemberDropout, keep_mask
from detgn.model.tgn import TGN


class RowDropout(nn.Module):
    """:class:`MemberDropout` with a drop rate per batch row, always on (also in ``eval()``).

    Input ``(M, B, ..., W)`` with ``B`` the number of rates or 1 (one row, broadcast to all ``B``:
    the output always has ``B`` rows); row ``b`` is dropped at rate ``rates[b]`` (0 keeps it
    unchanged: ``rand >= 0`` always holds) and rescaled by ``1 / (1 - rate)``. ``spatial`` drops
    whole channels (last axis) for all steps, as :class:`MemberDropout`. ``hashed``: draw the masks
    with :func:`hash_bits` instead of ``torch.rand`` (for compiled graphs; not exportable to ONNX).
    """

    def __init__(self, rates: torch.Tensor, spatial: bool, hashed: bool = False) -> None:
        super().__init__()
        self.spatial = spatial
        self.hashed = hashed
        self.register_buffer("rate", rates.view(1, -1, 1, 1), persistent=False)  # (1, B, 1, 1)
        self.register_buffer("scale", 1.0 / (1.0 - self.rate), persistent=False)
        threshold = torch.round(self.rate.double() * 2**32).to(torch.int64)  # drop if bits < it
        self.register_buffer("threshold", threshold, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rows = self.rate.shape[1]
        shape = (x.shape[0], rows, 1, x.shape[-1]) if self.spatial else (x.shape[0], rows, *x.shape[2:])
        keep = keep_mask(
            shape,
            self.rate,
            self.threshold,
            hashed=self.hashed,
            spatial=self.spatial,
            dtype=x.dtype,
            device=x.device,
        )
        # the fp32 scale promotes the product: bf16(1 / 0.9) would be 0.16 % low
        return (x * keep * self.scale).to(x.dtype)


def _swap_dropout(module: nn.Module, samples: int, hashed: bool) -> None:
    """Replace every :class:`MemberDropout` below ``module`` by a :class:`RowDropout` over ``1 + S`` rows."""
    for name, child in module.named_children():
        if isinstance(child, MemberDropout):
            rates = torch.full((1 + samples,), float(child.p))
            rates[0] = 0.0  # row 0: the deterministic forecast
            setattr(module, name, RowDropout(rates, child.spatial, hashed))
        else:
            _swap_dropout(child, samples, hashed)


class SamplingGraph(nn.Module):
    """The deterministic ensemble forecast and ``S`` MC-dropout samples per member, mm in and out.

    ``forward(observed_mm)``: ``(N, C)`` the observed window, oldest first, ``C = C_x + C_y`` node
    values in mm (human joints flattened ``x, y, z`` per joint, then the context nodes). Returns
    ``mean_mm`` ``(T, J, 3)`` (all members, dropout off, averaged) and ``samples_mm``
    ``(M * S, T, J, 3)`` member-major (``[m * S + s]``, as :meth:`EnsembleForecaster.sample`), mm.
    The model is copied; the original is left untouched. ``hashed_masks``: draw the dropout masks
    with :func:`hash_bits` (faster under ``torch.compile``; the ONNX export needs ``False``).
    """

    def __init__(self, model: TGN, samples: int, hashed_masks: bool = False) -> None:
        super().__init__()
        if samples < 0:
            raise ValueError(f"samples must be >= 0, got {samples}")
        self.cfg = model.cfg
        self.samples = samples
        self.model = copy.deepcopy(model).eval()
        _swap_dropout(self.model, samples, hashed_masks)

    def forward(self, observed_mm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cfg, s = self.cfg, self.samples
        x = (observed_mm / MM_PER_M).unsqueeze(0)  # (1, N, C) metres: one row, see the module doc
        y = self.model(x).float() * MM_PER_M  # (1 + S, M, T, C_x) mm
        if y.shape[0] != 1 + s:  # no dropout layer (all rates 0 configured away): nothing broadcast
            y = y.expand(1 + s, -1, -1, -1)
        y = y.reshape(1 + s, cfg.members, cfg.output_frames, cfg.human_nodes // 3, 3)
        mean = y[0].mean(dim=0)  # (T, J, 3)
        samples = y[1:].transpose(0, 1).reshape(cfg.members * s, *y.shape[2:])  # (M S, T, J, 3)
        return mean, samples
