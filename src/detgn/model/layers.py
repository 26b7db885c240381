"""Layers whose weights carry a leading member axis ``M``, so a deep ensemble runs as one model.

Activations are laid out member first, ``(M, B, ...)``. Every parameter has the member axis first and
member ``m`` only ever touches weights ``[m]``, so members are independent networks (and independent
for Adam, which is element-wise) that share one forward pass; slicing or concatenating parameters
along axis 0 splits or assembles ensembles. Convolutions are written as batched matrix products over
the member axis (one GEMM per layer; bf16 autocast sends them to AMX on CPUs that have it).
"""

from __future__ import annotations

import math

import torch
from torch import nn

_MASK32 = 0xFFFFFFFF


def hash_bits(shape: tuple[int, ...], device: torch.device | None = None) -> torch.Tensor:
    """Random 32-bit integers (int64 in ``[0, 2^32)``) of ``shape`` from a counter-based hash.

    Element ``i`` is murmur3's 32-bit finaliser of ``(i * 0x9E3779B1 + seed) mod 2^32``, with one
    seed per call from torch's generator (so ``torch.manual_seed`` still fixes the draws). Under
    ``torch.compile`` this fuses into the kernel that uses the mask, far cheaper than inductor's own
    ``rand`` (docs/BENCHMARKS.md). Two calls' streams overlap (shifted) only
    if their seeds differ by less than the element count in the hash's counter space: about
    ``2 n / 2^32`` (1e-4 for a GAT mask).
    """
    seed = torch.randint(0, 2**32, (1,), dtype=torch.int64, device=device)
    h = torch.arange(math.prod(shape), dtype=torch.int64, device=device).view(shape) * 0x9E3779B1 + seed
    h = h & _MASK32
    h = h ^ (h >> 16)
    h = (h * 0x85EBCA6B) & _MASK32
    h = h ^ (h >> 13)
    h = (h * 0xC2B2AE35) & _MASK32
    return h ^ (h >> 16)


def realized(t: torch.Tensor) -> torch.Tensor:
    """``t`` unchanged; under ``torch.compile``, computed once into its own buffer.

    Inductor inlines small pointwise tensors into every kernel that reads them, so a spatial dropout
    mask ``(M, B, 1, W)`` would be re-hashed for each of the ``L`` time steps it broadcasts over.
    ``as_strided`` is one of the ops inductor must realize its input for.
    """
    return t.as_strided(t.shape, t.stride())


def keep_mask(
    shape: tuple[int, ...],
    rate: float | torch.Tensor,
    threshold: int | torch.Tensor,
    *,
    hashed: bool,
    spatial: bool,
    dtype: torch.dtype,
    device: torch.device,
) -> torch.Tensor:
    """A dropout keep mask of ``shape``, 1 where kept and 0 where dropped, in ``dtype``.

    An element is kept where its uniform draw is ``>= rate``. ``rate`` may broadcast against
    ``shape`` (a tensor of per-row rates). ``hashed``: the draw is :func:`hash_bits` compared with
    ``threshold``, which is ``rate * 2^32`` rounded, from the caller: a Python int for a float
    rate, a buffer the caller holds for a tensor of rates (so no tensor op per call). ``spatial``:
    the mask is one per channel and broadcast over the time steps, so it is :func:`realized` when
    hashed.
    """
    if hashed:
        keep = (hash_bits(shape, device) >= threshold).to(dtype)
        return realized(keep) if spatial else keep
    return (torch.rand(shape, dtype=torch.float32, device=device) >= rate).to(dtype)


def _uniform(shape: tuple[int, ...], fan_in: int) -> nn.Parameter:
    bound = 1.0 / math.sqrt(fan_in)  # PyTorch's default Linear / Conv1d initialisation
    return nn.Parameter(torch.empty(shape).uniform_(-bound, bound))


class MemberDropout(nn.Module):
    """Dropout that is on in training and in MC-sampling mode, and off otherwise.

    ``spatial=True`` drops whole channels (the last axis of ``(M, B, L, W)``) for all time steps,
    the paper's spatial dropout; otherwise elements are dropped independently. ``hashed``: draw the
    masks with :func:`hash_bits` instead of ``torch.rand`` (set by :class:`detgn.train.TrainStep`
    when compiled: inductor's own ``rand`` is slow).
    """

    def __init__(self, p: float, spatial: bool = False) -> None:
        super().__init__()
        self.p = p
        self.spatial = spatial
        self.mc = False  # set by TGN.mc_dropout(): keeps dropout random at inference
        self.hashed = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.p == 0.0 or not (self.training or self.mc):
            return x
        shape = (*x.shape[:2], 1, x.shape[-1]) if self.spatial else x.shape
        threshold = round(self.p * 2**32)
        keep = keep_mask(
            shape, self.p, threshold, hashed=self.hashed, spatial=self.spatial, dtype=x.dtype, device=x.device
        )
        # a Python-float scale, not folded into a bf16 mask: bf16(1 / 0.9) is 0.16 % low
        return x * keep * (1.0 / (1.0 - self.p))


class MemberLayerNorm(nn.Module):
    """Layer normalisation over the trailing ``len(shape)`` axes with per-member affine parameters
    ``(M, *shape)``; input ``(M, B, ..., *shape)``."""

    def __init__(self, members: int, shape: tuple[int, ...]) -> None:
        super().__init__()
        self.shape = shape
        self.weight = nn.Parameter(torch.ones(members, *shape))
        self.bias = nn.Parameter(torch.zeros(members, *shape))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = nn.functional.layer_norm(x, self.shape, eps=1e-5)
        expand = (x.shape[0],) + (1,) * (x.dim() - 1 - len(self.shape)) + self.shape
        w, b = self.weight.view(expand), self.bias.view(expand)
        if torch.is_autocast_enabled(x.device.type):
            # keep activations in the autocast dtype between layers: the next matrix product would
            # cast them anyway, and bf16 element-wise ops move half the bytes
            dtype = torch.get_autocast_dtype(x.device.type)
            y, w, b = y.to(dtype), w.to(dtype), b.to(dtype)
        return torch.addcmul(b, y, w)


class MemberConv1d(nn.Module):
    """Causal dilated 1D convolution per member (Eq. 3), channels last.

    ``(M, B, L, C_in) -> (M, B, L, C_out)``: output step ``t`` is ``b + sum_i x[t - d i] K_i`` over the
    ``k`` taps, with zeros before the first step, so it sees steps ``<= t`` only. One batched matrix
    product over the members does the work, in one of two equivalent forms:

    - eager (and the compiled inference graph): the taps' shifted inputs are stacked along the
      channels, ``(B L, k C_in) @ (k C_in, C_out)``;
    - compiled for training (``torch.compile`` with gradients on): every tap's output is computed
      from the unshifted input, ``(B L, C_in) @ (C_in, k C_out)``, and the shifted sum fuses into the
      kernel that reads the result (the next LayerNorm), so the stacked input is never written nor
      saved for the backward pass.

    Each form is used where it is the faster one (docs/BENCHMARKS.md, "Training throughput").
    """

    def __init__(self, members: int, c_in: int, c_out: int, kernel: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.kernel, self.dilation = kernel, dilation
        self.weight = _uniform((members, kernel * c_in, c_out), c_in * kernel)  # rows of tap i: i*C_in...
        self.bias = _uniform((members, 1, c_out), c_in * kernel)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m, b, length, c_in = x.shape
        k, d = self.kernel, self.dilation
        if k > 1 and torch.compiler.is_compiling() and torch.is_grad_enabled():
            c_out = self.bias.shape[-1]
            w = self.weight.view(m, k, c_in, c_out).transpose(1, 2).reshape(m, c_in, k * c_out)
            z = torch.bmm(x.reshape(m, b * length, c_in), w).view(m, b, length, k, c_out)
            y = z[:, :, :, 0] + self.bias.unsqueeze(1)
            for i in range(1, k):  # tap i's output at step t - d i lands on step t
                if i * d < length:  # else it only ever sees the zeros before t = 0
                    y = y + nn.functional.pad(z[:, :, : length - i * d, i], (0, 0, i * d, 0))
            return y
        if k > 1:
            pad = (k - 1) * d
            xp = nn.functional.pad(x, (0, 0, pad, 0))  # (M, B, pad + L, C): zeros before t = 0
            taps = [xp[:, :, pad - i * d : pad - i * d + length] for i in range(k)]  # tap i: i d steps back
            x = torch.cat(taps, dim=-1)  # (M, B, L, k C)
        y = torch.baddbmm(self.bias, x.reshape(m, b * length, -1), self.weight)  # (M, B L, C_out)
        return y.reshape(m, b, length, -1)


class MemberGATLayer(nn.Module):
    """Dense multi-head graph attention over all ``C`` nodes, heads averaged into one adjacency.

    For node features ``H`` (``C x F``): per head ``h``, ``z = H U_h``,
    ``e_ij = LeakyReLU(a_h . z_i + b_h . z_j)``, ``alpha_h = softmax_j(e)``. The learned adjacency is
    ``A* = alpha . A`` (Eq. 2) with ``A`` all ones (fully connected graph), ``alpha`` the mean of the
    heads; the layer returns ``A* H W + b`` (Eq. 1, activation applied by the block).
    ``(M, B, C, F) -> (M, B, C, F)``.
    """

    def __init__(self, members: int, features: int, heads: int, attention_features: int) -> None:
        super().__init__()
        self.u = _uniform((members, heads, features, attention_features), features)
        # scoring vectors a_h (source) and b_h (target), stacked as the columns of one matrix
        self.a = _uniform((members, heads, attention_features, 2), attention_features)
        self.w = _uniform((members, features, features), features)
        self.b = _uniform((members, 1, features), features)

    def adjacency(self, h: torch.Tensor) -> torch.Tensor:
        """``(M, B, C, C)`` learned adjacency ``A*`` (rows sum to 1)."""
        m, b, c, f = h.shape
        heads = self.u.shape[1]
        # the scores are linear in H: a_h . (H U_h)_i = (H (U_h a_h))_i, so fold the scoring vectors
        # into the projection and never form z = H U_h; rows 2 h, 2 h + 1: source, target of head h
        v = (self.u @ self.a).transpose(-1, -2).reshape(m, 1, heads * 2, f)  # (M, 1, 2 heads, F)
        s = (v @ h.transpose(-1, -2)).view(m, b, heads, 2, c)  # (M, B, heads, 2, C), contiguous
        e = nn.functional.leaky_relu(s[:, :, :, 0, :, None] + s[:, :, :, 1, None, :], 0.2)  # (.., C, C)
        return torch.softmax(e.float(), dim=-1).to(h.dtype).mean(dim=2)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        m, b, c, f = h.shape
        y = self.adjacency(h) @ h  # (M, B, C, F)
        # one GEMM per member over all rows (a broadcast matmul would copy W for every row)
        return torch.baddbmm(self.b, y.reshape(m, b * c, f), self.w).view(m, b, c, f)
