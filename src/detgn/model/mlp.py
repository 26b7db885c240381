"""An siMLPe-style trunk (Guo et al., WACV 2023): fully connected layers over the DCT coefficients.

Spatial FC (nodes -> width) on the trajectory's DCT coefficients, then blocks of a temporal FC (over the
coefficients) followed by LayerNorm over the features, with a skip connection; the IDCT takes the features
back to time. The shared output stage of :class:`detgn.model.tgn.TGN` (1x1 -> nodes, FC over time, + the
last pose) and its covariance heads read these features as they read the TCN's. No attention and no
convolution: a few small matrix products per block, which a CPU runs fast.
"""

from __future__ import annotations

import torch
from torch import nn

from detgn.model.layers import MemberConv1d, MemberLayerNorm

INIT_GAIN = 1e-8
"""Xavier gain of the blocks' temporal FC (siMLPe's): a new block's output is far below LayerNorm's eps,
so an untrained trunk passes its input through and training starts from the identity."""


class TemporalBlock(nn.Module):
    """``x + LN(W x)``, ``W`` a per-member FC over the ``F`` coefficients, LayerNorm over the ``W``
    features (siMLPe's spatial normalisation). ``(M, B, F, W) -> (M, B, F, W)``."""

    def __init__(self, members: int, coefficients: int, width: int) -> None:
        super().__init__()
        bound = INIT_GAIN * (6.0 / (2 * coefficients)) ** 0.5
        self.weight = nn.Parameter(torch.empty(members, coefficients, coefficients).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.zeros(members, 1, coefficients, 1))
        self.norm = MemberLayerNorm(members, (width,))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.weight.unsqueeze(1) @ x + self.bias  # (M, B, F, W): every feature's coefficients mixed
        return x + self.norm(y)


class MLPTrunk(nn.Module):
    """``(M, B, F, C) -> (M, B, F, W)``: features of the trajectory's ``F`` DCT coefficients of ``C``
    nodes, through ``blocks`` temporal blocks of width ``W``."""

    def __init__(self, members: int, coefficients: int, nodes: int, width: int, blocks: int) -> None:
        super().__init__()
        self.fc_in = MemberConv1d(members, nodes, width)  # 1x1 over each coefficient: nodes -> features
        self.blocks = nn.Sequential(*[TemporalBlock(members, coefficients, width) for _ in range(blocks)])
        self.fc_out = MemberConv1d(members, width, width)

    def forward(self, coefficients: torch.Tensor) -> torch.Tensor:
        return self.fc_out(self.blocks(self.fc_in(coefficients)))
