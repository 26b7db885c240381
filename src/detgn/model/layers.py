"""Layers whose weights carry a leading member axis ``M``, so a deep ensemble runs as one model.

Activations are laid out ``(B, M, ...)``: batch first, then member. Every parameter has the member
axis first, and member ``m`` only ever touches weights ``[m]``, so members are independent networks
(and independent for Adam, which is element-wise) that share one forward pass; slicing or
concatenating parameters along axis 0 splits or assembles ensembles.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def _uniform(shape: tuple[int, ...], fan_in: int) -> nn.Parameter:
    bound = 1.0 / math.sqrt(fan_in)  # PyTorch's default Linear / Conv1d initialisation
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


class MemberDropout(nn.Module):
    """Dropout that is on in training and in MC-sampling mode, and off otherwise.

    ``spatial=True`` drops whole channels (axis 2 of ``(B, M, W, L)``) for all time steps, the
    paper's spatial dropout; otherwise elements are dropped independently.
    """

    def __init__(self, p: float, spatial: bool = False) -> None:
        super().__init__()
        self.p = p
        self.spatial = spatial
        self.mc = False  # set by TGN.mc_dropout(): keeps dropout random at inference

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not (self.training or self.mc):
            return x
        shape = (*x.shape[:3], 1) if self.spatial else x.shape
        keep = (torch.rand(shape, device=x.device) >= self.p).to(x.dtype)
        return x * keep / (1.0 - self.p)


class MemberLayerNorm(nn.Module):
    """Layer normalisation over the trailing ``dims`` axes with per-member affine parameters.

    ``shape`` is the normalised shape; the parameters are ``(M, *shape)`` and broadcast over the
    batch. ``channel_axis_first=True`` normalises axis 2 of ``(B, M, W, L)`` (per time step).
    """

    def __init__(self, members: int, shape: tuple[int, ...], channel_axis_first: bool = False) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(members, *shape))
        self.bias = nn.Parameter(torch.zeros(members, *shape))
        self.channel_axis_first = channel_axis_first
        self.dims = (2,) if channel_axis_first else tuple(range(-len(shape), 0))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x32 = x.float()
        mean = x32.mean(dim=self.dims, keepdim=True)
        var = x32.var(dim=self.dims, keepdim=True, unbiased=False)
        y = ((x32 - mean) * torch.rsqrt(var + 1e-5)).to(x.dtype)
        w, b = self.weight, self.bias
        if self.channel_axis_first:  # (M, W) -> (M, W, 1) against (B, M, W, L)
            w, b = w[..., None], b[..., None]
        return y * w + b


class MemberConv1d(nn.Module):
    """Causal dilated 1D convolution per member (Eq. 3), as one grouped convolution.

    ``(B, M, C_in, L) -> (B, M, C_out, L)``; the input is left-padded with ``(k - 1) d`` zeros, so
    output step ``t`` sees input steps ``t, t - d, ..., t - (k - 1) d`` only.
    """

    def __init__(self, members: int, c_in: int, c_out: int, kernel: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.members, self.c_out, self.kernel, self.dilation = members, c_out, kernel, dilation
        self.weight = _uniform((members, c_out, c_in, kernel), c_in * kernel)
        self.bias = _uniform((members, c_out), c_in * kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, m, c, length = x.shape
        x = x.reshape(b, m * c, length)
        x = nn.functional.pad(x, ((self.kernel - 1) * self.dilation, 0))
        w = self.weight.reshape(m * self.c_out, c, self.kernel)
        y = nn.functional.conv1d(x, w, self.bias.reshape(-1), dilation=self.dilation, groups=m)
        return y.reshape(b, m, self.c_out, length)


class MemberGATLayer(nn.Module):
    """Dense multi-head graph attention over all ``C`` nodes, heads averaged into one adjacency.

    For node features ``H`` (``C x F``): per head ``h``, ``z = H U_h``,
    ``e_ij = LeakyReLU(a_h . z_i + b_h . z_j)``, ``alpha_h = softmax_j(e)``. The learned adjacency is
    ``A* = alpha . A`` (Eq. 2) with ``A`` all ones (fully connected graph), ``alpha`` the mean of the
    heads; the layer returns ``A* H W + b`` (Eq. 1, activation applied by the block).
    ``(B, M, C, F) -> (B, M, C, F)``.
    """

    def __init__(self, members: int, features: int, heads: int, attention_features: int) -> None:
        super().__init__()
        self.u = _uniform((members, heads, features, attention_features), features)
        self.a_src = _uniform((members, heads, attention_features), attention_features)
        self.a_dst = _uniform((members, heads, attention_features), attention_features)
        self.w = _uniform((members, features, features), features)
        self.b = _uniform((members, 1, features), features)

    def adjacency(self, h: torch.Tensor) -> torch.Tensor:
        """``(B, M, C, C)`` learned adjacency ``A*`` (rows sum to 1)."""
        z = h.unsqueeze(2) @ self.u  # (B, M, heads, C, G)
        src = (z * self.a_src[:, :, None, :]).sum(-1)  # (B, M, heads, C)
        dst = (z * self.a_dst[:, :, None, :]).sum(-1)
        e = nn.functional.leaky_relu(src[..., :, None] + dst[..., None, :], 0.2)  # (B, M, heads, C, C)
        return torch.softmax(e.float(), dim=-1).to(h.dtype).mean(dim=2)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.adjacency(h) @ h @ self.w + self.b
