"""One observation in, the point forecast and the predictive distribution (moments and trajectory
samples) out, in one forward pass.

:class:`SamplingGraph` is the inference graph shared by the evaluation and every backend of the
streaming predictor (torch fp32, torch bf16 autocast, and the ONNX export run by onnxruntime), so they
differ only in arithmetic and random numbers, never in what they compute.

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

from detgn.model.layers import MemberDropout, keep_mask
from detgn.model.predictive import MM_PER_M, draw, mixture_moments, shrunk_sample_covariance
from detgn.model.tgn import TGN


class RowDropout(nn.Module):
    """:class:`MemberDropout` with a drop rate per batch row, always on (also in ``eval()``).

    Input ``(M, B, ..., W)`` with ``B`` the number of rates or 1 (one row, broadcast to all ``B``:
    the output always has ``B`` rows), or ``k`` times the number of rates (``k`` windows, sample major:
    row ``r k + i`` has rate ``rates[r]``); row ``b`` is dropped at rate ``rates[b]`` (0 keeps it
    unchanged: ``rand >= 0`` always holds) and rescaled by ``1 / (1 - rate)``. ``spatial`` drops
    whole channels (last axis) for all steps, as :class:`MemberDropout`. ``hashed``: draw the masks
    with :func:`hash_bits` instead of ``torch.rand`` (for compiled graphs; not exportable to ONNX).
    """

    # buffers, registered in __init__ (typed here: nn.Module's __getattr__ says Tensor | Module)
    rate: torch.Tensor
    scale: torch.Tensor
    threshold: torch.Tensor

    def __init__(self, rates: torch.Tensor, spatial: bool, hashed: bool = False) -> None:
        super().__init__()
        self.spatial = spatial
        self.hashed = hashed
        self.register_buffer("rate", rates.view(1, -1, 1, 1), persistent=False)  # (1, B, 1, 1)
        self.register_buffer("scale", 1.0 / (1.0 - self.rate), persistent=False)
        threshold = torch.round(self.rate.double() * 2**32).to(torch.int64)  # drop if bits < it
        self.register_buffer("threshold", threshold, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        rate, threshold, scale = self.rate, self.threshold, self.scale
        rows = rate.shape[1]
        batch = x.shape[1] > rows  # a batch of windows, rows sample major: row r * B + b has rate[r]
        windows = x.shape[1] // rows  # traced, so the export's batch axis stays dynamic
        if batch:  # (M, R B, ...) -> (M, R, B, ...): the rates broadcast over the windows (no repeat)
            x = x.unflatten(1, (rows, windows))
            rate, threshold, scale = (v.unsqueeze(2) for v in (rate, threshold, scale))
        head = (x.shape[0], rows, windows) if batch else (x.shape[0], rows)
        shape = (*head, 1, x.shape[-1]) if self.spatial else (*head, *x.shape[len(head) :])
        keep = keep_mask(
            shape,
            rate,
            threshold,
            hashed=self.hashed,
            spatial=self.spatial,
            dtype=x.dtype,
            device=x.device,
        )
        # the fp32 scale promotes the product: bf16(1 / 0.9) would be 0.16 % low
        out = (x * keep * scale).to(x.dtype)
        return out.flatten(1, 2) if batch else out


def _swap_dropout(module: nn.Module, samples: int, hashed: bool) -> None:
    """Replace every :class:`MemberDropout` below ``module`` by a :class:`RowDropout` over ``1 + S`` rows
    (``S = 0``: by the identity, the deterministic forecast's dropout, so that graph draws no masks)."""
    for name, child in module.named_children():
        if isinstance(child, MemberDropout) and samples == 0:
            setattr(module, name, nn.Identity())  # a rate-0 RowDropout costs a mask draw and two products
        elif isinstance(child, MemberDropout):
            rates = torch.full((1 + samples,), float(child.p))
            rates[0] = 0.0  # row 0: the deterministic forecast
            setattr(module, name, RowDropout(rates, child.spatial, hashed))
        else:
            _swap_dropout(child, samples, hashed)


class SamplingGraph(nn.Module):
    """The ensemble's point forecast and predictive distribution, mm in and out: the one inference graph
    of evaluation (:meth:`detgn.model.ensemble.EnsembleForecaster.predictive`), the streaming predictor
    and the ONNX export.

    ``forward(observed_mm)``: ``(N, C)`` one observed window, oldest first, ``C = C_x + C_y`` node values
    in mm (human joints flattened ``x, y, z`` per joint, then the context nodes), or ``(B, N, C)``
    windows. Returns, with a leading ``B`` axis for batched input (after ``K`` for the samples):

    - ``mean_mm`` ``(T, J, 3)``: all members, dropout off, averaged (the evaluation's point forecast);
    - ``center_mm`` ``(T, J, 3)`` and ``covariance_mm2`` ``(T, J, 3, 3)``: the predictive distribution's
      mean and covariance (:mod:`detgn.model.predictive`): with covariance heads the moments of the
      mixture of the members' Gaussians (one component per member, or per member and MC-dropout pass
      when ``samples > 0``); without, the shrunk sample covariance of the ``M x S`` MC-dropout samples
      (zero when there are fewer than 2);
    - ``samples_mm`` ``(K, T, J, 3)``: whole trajectories, component major: with heads ``draws`` from
      each component's Gaussian, correlated over time (``K = M max(S, 1) draws``); without, the MC-dropout
      samples themselves (``K = M S``, ``[m * S + s]``, as before).

    ``samples`` (``S``): MC-dropout passes per member. ``draws``: trajectories per component (heads only).
    The model is copied; the original is left untouched. ``hashed_masks``: draw the dropout masks with
    :func:`hash_bits` (faster under ``torch.compile``; the ONNX export needs ``False``). Student-t heads:
    ``exact_mixing`` (:func:`detgn.model.predictive.mixing`; the ONNX export needs ``False``).
    """

    def __init__(
        self, model: TGN, samples: int, draws: int = 0, hashed_masks: bool = False, exact_mixing: bool = True
    ) -> None:
        super().__init__()
        if samples < 0 or draws < 0:
            raise ValueError(f"samples and draws must be >= 0, got {samples} and {draws}")
        self.cfg = model.cfg
        self.samples, self.draws = samples, draws if model.cfg.covariance_heads else 0
        self.model = copy.deepcopy(model).eval()
        self.exact_mixing = exact_mixing
        _swap_dropout(self.model, samples, hashed_masks)
        self.to(model.device)  # the new dropout rates join the model's device

    @property
    def sample_count(self) -> int:
        """``K``, the trajectories per window in ``samples_mm``."""
        m, s = self.cfg.members, self.samples
        return m * max(s, 1) * self.draws if self.cfg.covariance_heads else m * s

    def forward(self, observed_mm: torch.Tensor) -> tuple[torch.Tensor, ...]:
        cfg, s = self.cfg, self.samples
        rows, single = 1 + s, observed_mm.dim() == 2
        x = observed_mm.unsqueeze(0) if single else observed_mm  # (B, N, C)
        b = x.shape[0]
        if b > 1 and s > 0:  # one copy per row, sample major (row r * B + b); one window broadcasts
            x = x.repeat(rows, 1, 1)
        y, tril = self.model.predict(x / MM_PER_M)  # (R B, M, T, C_x) metres; one row if no dropout
        shape = (rows, b, cfg.members, cfg.output_frames, cfg.human_nodes // 3, 3)
        with torch.autocast(observed_mm.device.type, enabled=False):  # moments in fp32
            y = (y.float() * MM_PER_M).expand(rows * b, *y.shape[1:]).reshape(shape)
            mean = y[0].mean(dim=1)  # (B, T, J, 3)
            if tril is not None:  # covariance heads
                tril = (tril.float() * MM_PER_M).expand(rows * b, *tril.shape[1:]).reshape(*shape, 3)
                parts = slice(1, None) if s > 0 else slice(0, 1)  # the mixture's components
                means, trils = _components(y[parts]), _components(tril[parts])  # (M R', B, T, J, 3[, 3])
                center, cov = mixture_moments(means, trils)
                factor = self.model.time_factor().float().repeat_interleave(max(s, 1), dim=0)
                dof = self.model.dof()
                dof = None if dof is None else dof.float().repeat_interleave(max(s, 1), dim=0)
                samples = draw(means, trils, factor, self.draws, dof, self.exact_mixing)
            else:
                samples = _components(y[1:])  # (M S, B, T, J, 3)
                if len(samples) >= 2:
                    center, cov = shrunk_sample_covariance(samples)
                else:
                    center, cov = mean, torch.zeros(*mean.shape, 3, dtype=mean.dtype, device=mean.device)
        if single:
            return mean[0], center[0], cov[0], samples[:, 0]
        return mean, center, cov, samples


def _components(x: torch.Tensor) -> torch.Tensor:
    """``(R, B, M, ...)`` rows of every member -> ``(M R, B, ...)``, member major (``[m * R + r]``)."""
    x = x.transpose(0, 2)  # (M, B, R, ...)
    return x.transpose(1, 2).flatten(0, 1)  # not reshape(M R, ...): ONNX reads a 0 there as 'keep'
