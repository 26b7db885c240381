"""TGN (paper section III): DCT -> GAT-Res blocks -> IDCT -> TCN encoder, decoder -> FC -> + last pose.

Reads top to bottom: the config, the two residual blocks, the network. All members of a deep ensemble
run in one pass (weights carry a leading member axis, see :mod:`detgn.model.layers`).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from typing import Literal, get_args

import torch
from torch import nn

from detgn.model.dct import dct_pair
from detgn.model.layers import MemberConv1d, MemberDropout, MemberGATLayer, MemberLayerNorm
from detgn.model.mlp import MLPTrunk

Backbone = Literal["tgn", "mlp"]
BACKBONES: tuple[str, ...] = get_args(Backbone)
"""Registered trunks (:attr:`TGNConfig.backbone`)."""


@dataclass(frozen=True)
class TGNConfig:
    """Architecture of one TGN and the size of its ensemble. Positions are in metres inside the net."""

    backbone: Backbone = "tgn"
    """The trunk that turns the observation into features (BACKBONES): ``tgn``, the paper's GAT-Res
    blocks and TCN; ``mlp``, siMLPe-style FCs over the DCT coefficients (:mod:`detgn.model.mlp`). The
    output stage and the covariance heads are the same for both."""
    input_frames: int = 10
    """N, observed frames."""
    output_frames: int = 25
    """T, forecast frames."""
    human_nodes: int = 66
    """C_x, scalars per human pose (22 joints x 3); the nodes that are forecast."""
    context_nodes: int = 0
    """C_y, scalars per pose of extra input groups (robot, partner), observed but not forecast."""
    members: int = 3
    """M, deep-ensemble members (different initialisations and data orders)."""
    dct_coefficients: int = 0
    """F, DCT coefficients kept (0: all N + T, lossless). The paper does not state F."""
    gat_blocks: int = 2
    """GAT-Res blocks (paper: 2), each of two GAT layers."""
    gat_heads: int = 4
    """Attention heads averaged into the learned adjacency (Eq. 2). Not stated in the paper."""
    gat_attention_features: int = 32
    """Width of the per-head projection that scores node pairs. Not stated in the paper."""
    tcn_width: int = 256
    """Channels of every TCN convolution. Not stated in the paper; 256 gives its 3.0-3.7 M parameters."""
    tcn_blocks: int = 4
    """TCN blocks per stack (encoder and decoder), dilations 1, 2, 4, 8 (paper: 4)."""
    kernel_size: int = 3
    """TCN kernel (paper: 3)."""
    mlp_blocks: int = 48
    """``mlp`` backbone: temporal blocks (siMLPe: 48); its width is ``tcn_width``."""
    velocity_input: bool = False
    """Feed the trunk each node's frame-to-frame velocity beside its position (``2 C`` trunk nodes; the
    padded frames have zero velocity), an input formulation of the accuracy ablations."""
    short_branch: int = 0
    """A separate short-term branch: a per-member linear map from the last ``short_branch`` observed frames
    (relative to the last, scaled) straight to the ``T`` future displacements of every node, added to the
    trunk's output; zero-initialised, so it starts as the model without it (0: none). An input formulation
    of the accuracy ablations."""
    dropout: float = 0.1
    """Element-wise dropout after each GAT layer; also the MC-dropout rate there. Not stated."""
    spatial_dropout: float = 0.1
    """Channel (spatial) dropout after each TCN convolution; MC-dropout rate there. Not stated."""
    input_scale: float | tuple[float, ...] = 1.0
    """Factor applied to the (relative) observation on entry and undone on the output displacement, so
    the network sees unit-scale motion (set from the training data: 1 / std of the relative
    observation). Without it, metres of motion are swamped by the layers' biases. One factor for all
    members, or one per member: an ensemble assembled from members trained on different data
    (:func:`detgn.model.io.concat_members`)."""
    relative_input: bool = True
    """Feed the observation relative to its last frame (each node minus its last value), so the network
    sees the motion rather than metres of absolute pose that LayerNorm would let dominate; the global
    residual adds the last frame back. False: absolute positions, the paper's literal reading (it
    learns nothing beyond zero velocity: docs/TRAINING.md, "Loss and recipe options")."""
    covariance_heads: bool = False
    """Each member also predicts the covariance of its error (aleatoric uncertainty, beyond the paper):
    per frame and joint a 3x3 Cholesky factor, and one temporal correlation of the whitened errors
    (shared by joints and axes), so samples are whole, smooth trajectories. The ensemble's predictive
    distribution is then the mixture of the members' Gaussians (docs/UNCERTAINTY.md). False: the
    paper's DE-TGN, whose uncertainty is only the spread of the members and of MC dropout."""
    student_t: bool = False
    """With covariance heads: each member's error is a Student-t, not a Gaussian: per frame and joint a
    3D t with the heads' covariance and the member's degrees of freedom ``nu_t`` of that frame (learned,
    > 2, non-decreasing over the horizon), its scale mixings coupled over the whole trajectory (heavy
    tails: a few windows err far more than the rest)."""

    def __post_init__(self) -> None:
        if isinstance(self.input_scale, list):  # read back from JSON
            object.__setattr__(self, "input_scale", tuple(self.input_scale))
        self._check_ranges()
        if isinstance(self.input_scale, tuple) and len(self.input_scale) != self.members:
            raise ValueError(
                f"input_scale has {len(self.input_scale)} values per member for {self.members} members"
            )

    def _check_ranges(self) -> None:
        """Refuse a config no network can be built from (e.g. read from a damaged file) before anything
        is allocated: ``ValueError`` naming the field."""
        sizes = {  # field: (lowest, highest); the highest keep one layer far below a gigabyte
            "input_frames": (1, 1000), "output_frames": (1, 1000), "human_nodes": (3, 3000),
            "context_nodes": (0, 3000), "members": (1, 64), "dct_coefficients": (0, 2000),
            "gat_blocks": (0, 16), "gat_heads": (1, 64), "gat_attention_features": (1, 4096),
            "tcn_width": (1, 4096), "tcn_blocks": (0, 32), "kernel_size": (1, 31), "mlp_blocks": (0, 256),
            "short_branch": (0, self.input_frames),  # input_frames is checked first
        }  # fmt: skip
        for name, (low, high) in sizes.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not low <= v <= high:
                raise ValueError(f"field {name}: {v!r:.40} is not an integer in [{low}, {high}]")
        for name in ("dropout", "spatial_dropout"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 <= v < 1.0:
                raise ValueError(f"field {name}: {v!r:.40} is not a number in [0, 1)")
        if self.backbone not in BACKBONES:
            raise ValueError(f"field backbone: {self.backbone!r:.40} is not one of {', '.join(BACKBONES)}")
        scales = self.input_scale if isinstance(self.input_scale, tuple) else (self.input_scale,)
        for v in scales:
            if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v < float("inf"):
                raise ValueError(f"field input_scale: {v!r:.40} is not a positive finite number")

    def member_scales(self) -> tuple[float, ...]:
        """``(M,)`` the input scale of every member."""
        s = self.input_scale
        return s if isinstance(s, tuple) else (float(s),) * self.members

    def subset(self, positions: list[int]) -> TGNConfig:
        """This config for the members at ``positions`` (0-based, in this config's member order)."""
        s = self.input_scale
        scale = tuple(s[i] for i in positions) if isinstance(s, tuple) else s
        return replace(self, members=len(positions), input_scale=scale)

    @property
    def nodes(self) -> int:
        """C = C_x + C_y graph nodes."""
        return self.human_nodes + self.context_nodes

    @property
    def trunk_nodes(self) -> int:
        """Nodes the trunk reads: ``C``, or ``2 C`` with :attr:`velocity_input`."""
        return self.nodes * (2 if self.velocity_input else 1)

    @property
    def padded_frames(self) -> int:
        return self.input_frames + self.output_frames

    @property
    def receptive_field(self) -> int:
        """Eq. 4 for one TCN stack: ``1 + 2 (k - 1) sum_i 2^i``."""
        return 1 + 2 * (self.kernel_size - 1) * (2**self.tcn_blocks - 1)

    def to_dict(self) -> dict:
        return asdict(self)


PRESETS = {
    "paper": TGNConfig(),
    "cpu": TGNConfig(tcn_width=64, gat_attention_features=16),
    "realtime": TGNConfig(tcn_width=32, gat_attention_features=16, gat_heads=1, gat_blocks=1),
    "mlp": TGNConfig(backbone="mlp", tcn_width=96, mlp_blocks=48),
}
"""``paper``: 3.2 M parameters per member for 22 joints, 10 -> 25 (in the paper's 2.99-3.68 M);
``cpu``: 0.24 M, sized to train on a 2-core CPU; ``realtime``: 0.07 M, one GAT-Res block with one
head and a 32-wide TCN, sized for the streaming predictor's latency target (docs/REALTIME.md); ``mlp``:
the siMLPe-style trunk, 48 blocks 96 features wide."""


SIGMA_AT_INIT = 0.3
"""Standard deviation per axis that an untrained covariance head predicts, in units of the network's
output (``1 / input_scale`` metres: about 17 mm for Human3.6M)."""
_SOFTPLUS_OFFSET = math.log(math.expm1(SIGMA_AT_INIT))  # softplus(0 + offset) = SIGMA_AT_INIT
_SIGMA_MIN_M = 1e-4  # 0.1 mm: keeps the Cholesky diagonal positive whatever the head outputs
DOF_MIN = 2.05
"""Smallest Student-t degrees of freedom: above 2 the covariance exists (it is ``nu / (nu - 2)`` times
the scale matrix), so the mixture's moments and ellipsoids stay defined."""
DOF_AT_INIT = 6.0
_DOF_STEP_AT_INIT = 0.05  # nu_t - nu_(t-1) of an untrained head
HEAD_PARAMETERS = (
    "tcn_cov.weight", "tcn_cov.bias", "fc_cov_w", "fc_cov_b", "sigma_offset", "time_tril", "dof_raw",
)  # fmt: skip
"""The covariance heads' parameters (what ``detgn train --heads-from`` fits)."""


def preset(name: str, **overrides) -> TGNConfig:
    """A preset config with fields overridden, e.g. ``preset("cpu", output_frames=50)``."""
    if name not in PRESETS:
        raise KeyError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
    return replace(PRESETS[name], **overrides)


def _residual(x: torch.Tensor, layers: nn.ModuleList, norms: nn.ModuleList, drop: nn.Module) -> torch.Tensor:
    """``x`` plus ``x`` through each layer in turn, each followed by its norm, ReLU and ``drop``: the skip
    connection of :class:`GATResBlock` and :class:`TCNBlock`."""
    y = x
    for layer, norm in zip(layers, norms, strict=True):
        y = drop(torch.relu(norm(layer(y))))
    return x + y


class GATResBlock(nn.Module):
    """Two GAT layers, each followed by LayerNorm (over nodes x coefficients), ReLU and dropout; plus
    a skip connection (paper Fig. 2b). ``(M, B, C, F) -> (M, B, C, F)``."""

    def __init__(self, cfg: TGNConfig, features: int) -> None:
        super().__init__()
        m = cfg.members
        self.layers = nn.ModuleList(
            [MemberGATLayer(m, features, cfg.gat_heads, cfg.gat_attention_features) for _ in range(2)]
        )
        self.norms = nn.ModuleList([MemberLayerNorm(m, (cfg.trunk_nodes, features)) for _ in range(2)])
        self.drop = MemberDropout(cfg.dropout)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return _residual(h, self.layers, self.norms, self.drop)


class TCNBlock(nn.Module):
    """Two causal dilated convolutions, each followed by LayerNorm (over channels), ReLU and spatial
    dropout; plus a skip connection (paper Fig. 2c). ``(M, B, L, W) -> (M, B, L, W)``."""

    def __init__(self, cfg: TGNConfig, dilation: int) -> None:
        super().__init__()
        m, w = cfg.members, cfg.tcn_width
        self.convs = nn.ModuleList([MemberConv1d(m, w, w, cfg.kernel_size, dilation) for _ in range(2)])
        self.norms = nn.ModuleList([MemberLayerNorm(m, (w,)) for _ in range(2)])
        self.drop = MemberDropout(cfg.spatial_dropout, spatial=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _residual(x, self.convs, self.norms, self.drop)


class TGN(nn.Module):
    """The temporal graph network, ``M`` members at once.

    Input ``(B, N, C)`` (the same observation for every member) or ``(B, M, N, C)`` (one batch per
    member, for training); output ``(B, M, T, C_x)``: the forecast human nodes, in the input's units
    (metres in detgn); activations are member-first inside. Only the ``N`` observed frames are
    used: the sequence is padded with its last frame to ``N + T`` before the DCT (as LTD), so no
    future frame can leak in.
    """

    # buffers, registered in __init__ (typed here: nn.Module's __getattr__ says Tensor | Module)
    dct: torch.Tensor
    idct: torch.Tensor
    member_scale: torch.Tensor

    def __init__(self, cfg: TGNConfig) -> None:
        super().__init__()
        self.cfg = cfg
        m, length = cfg.members, cfg.padded_frames
        features = cfg.dct_coefficients or length
        dct, idct = dct_pair(length, features)
        self.register_buffer("dct", dct, persistent=False)  # (F, L)
        self.register_buffer("idct", idct, persistent=False)  # (L, F)
        # per-member input scales as an (M, 1, 1, 1) factor; one shared scale stays a Python float
        per_member = isinstance(cfg.input_scale, tuple)
        scale = torch.tensor(cfg.member_scales()).view(m, 1, 1, 1) if per_member else torch.ones(0)
        self.register_buffer("member_scale", scale, persistent=False)
        if cfg.backbone == "mlp":
            self.mlp = MLPTrunk(m, features, cfg.trunk_nodes, cfg.tcn_width, cfg.mlp_blocks)
        else:  # the paper's; its modules stay attributes of TGN, the names its weights are saved under
            self.gat = nn.Sequential(*[GATResBlock(cfg, features) for _ in range(cfg.gat_blocks)])
            self.tcn_in = MemberConv1d(m, cfg.trunk_nodes, cfg.tcn_width)  # 1x1: nodes -> channels
            dilations = [2**i for i in range(cfg.tcn_blocks)]
            self.encoder = nn.Sequential(*[TCNBlock(cfg, d) for d in dilations])
            self.decoder = nn.Sequential(*[TCNBlock(cfg, d) for d in dilations])
        self.tcn_out = MemberConv1d(m, cfg.tcn_width, cfg.human_nodes)  # 1x1: channels -> human nodes
        # over time: L steps -> T steps. Zero-initialised, so an untrained member forecasts the last
        # observed pose (zero velocity) instead of metres of noise, and training starts from there.
        self.fc_w = nn.Parameter(torch.zeros(m, length, cfg.output_frames))
        self.fc_b = nn.Parameter(torch.zeros(m, 1, cfg.output_frames))
        if cfg.short_branch:
            self.fc_short = nn.Parameter(torch.zeros(m, cfg.short_branch, cfg.output_frames))
        if cfg.covariance_heads:
            t = cfg.output_frames
            self.tcn_cov = MemberConv1d(m, cfg.tcn_width, 2 * cfg.human_nodes)  # 6 Cholesky entries a joint
            # zero-initialised like fc_w: an untrained head predicts SIGMA_AT_INIT on every axis
            self.fc_cov_w = nn.Parameter(torch.zeros(m, length, t))
            self.fc_cov_b = nn.Parameter(torch.zeros(m, 1, t))
            # per frame, added to the three diagonal entries' pre-activation of every joint: the scale
            # the heads start from (zero: SIGMA_AT_INIT; set_sigma_at_init puts it at a trained mean's
            # errors). Weights saved before it existed load with zeros (_load_from_state_dict).
            self.sigma_offset = nn.Parameter(torch.zeros(m, t))
            # lower-triangular factor of the temporal correlation (rows normalised in time_factor);
            # all ones below the diagonal start it at a random walk's, corr(t, t') = sqrt(t / t')
            self.time_tril = nn.Parameter(torch.ones(m, t, t).tril())
        if cfg.covariance_heads and cfg.student_t:
            # nu_t = DOF_MIN + sum_(s <= t) softplus(dof_raw_s): the first term, then the steps
            steps = torch.full((m, t), math.log(math.expm1(_DOF_STEP_AT_INIT)))
            steps[:, 0] = math.log(math.expm1(DOF_AT_INIT - DOF_MIN))
            self.dof_raw = nn.Parameter(steps)

    def forward(self, observed: torch.Tensor) -> torch.Tensor:
        """``(B, M, T, C_x)`` the members' mean forecasts (see the class docstring)."""
        return self.predict(observed)[0]

    def predict(
        self, observed: torch.Tensor, detach_heads: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Mean forecasts ``(B, M, T, C_x)`` and, with covariance heads, the Cholesky factors
        ``(B, M, T, J, 3, 3)`` (lower triangular, metres, fp32) of each member's error per frame and
        joint (``None`` without heads). ``detach_heads``: the covariance heads read the network's
        features without passing gradients back into it (training: the mean then trains as without
        heads)."""
        cfg = self.cfg
        if observed.dim() == 3:  # (B, N, C): every member sees the same observation
            observed = observed.unsqueeze(1).expand(-1, cfg.members, -1, -1)
        if observed.shape[1:] != (cfg.members, cfg.input_frames, cfg.nodes):
            want = f"(B, {cfg.members}, {cfg.input_frames}, {cfg.nodes})"
            raise ValueError(f"TGN expects {want}, got {tuple(observed.shape)}")
        observed = observed.transpose(0, 1)  # (M, B, N, C): member first inside the network
        last = observed[:, :, -1:, :]  # (M, B, 1, C)
        if cfg.relative_input:
            observed = observed - last
        scale = self.member_scale if isinstance(cfg.input_scale, tuple) else cfg.input_scale
        observed = observed * scale
        padded = torch.cat([observed, observed[:, :, -1:].expand(-1, -1, cfg.output_frames, -1)], dim=2)
        if cfg.velocity_input:
            velocity = torch.diff(padded, dim=2, prepend=padded[:, :, :1])  # (M, B, L, C), zero at t = 0
            padded = torch.cat([padded, velocity], dim=-1)
        feats = self.features(padded)  # (M, B, L, W)
        x = self.tcn_out(feats)  # (M, B, L, C_x)
        y = x.transpose(-1, -2) @ self.fc_w.unsqueeze(1) + self.fc_b.unsqueeze(1)  # (M, B, C_x, T)
        if cfg.short_branch:  # the recent frames straight to the future, beside the trunk
            recent = observed[:, :, -cfg.short_branch :, : cfg.human_nodes].transpose(-1, -2)  # (M,B,C_x,K)
            y = y + recent @ self.fc_short.unsqueeze(1)
        y = y.transpose(-1, -2) / scale  # (M, B, T, C_x) displacement, input units
        y = y + last[..., : cfg.human_nodes]  # global residual: + last observed pose
        if not cfg.covariance_heads:
            return y.transpose(0, 1), None  # (B, M, T, C_x)
        r = self.tcn_cov(feats.detach() if detach_heads else feats).transpose(-1, -2)  # (M, B, 2 C_x, L)
        r = (r @ self.fc_cov_w.unsqueeze(1) + self.fc_cov_b.unsqueeze(1)).transpose(-1, -2).float()
        r = r.reshape(*r.shape[:3], cfg.human_nodes // 3, 6)  # (M, B, T, J, 6)
        scale = scale.unsqueeze(-1) if isinstance(scale, torch.Tensor) else scale  # (M, 1, 1, 1, 1)
        offset = self.sigma_offset[:, None, :, None, None] + _SOFTPLUS_OFFSET  # (M, 1, T, 1, 1)
        diag = nn.functional.softplus(r[..., :3] + offset) / scale + _SIGMA_MIN_M
        off = r[..., 3:] / scale
        zero = torch.zeros_like(off[..., 0])
        tril = torch.stack([diag[..., 0], zero, zero, off[..., 0], diag[..., 1], zero,
                            off[..., 1], off[..., 2], diag[..., 2]], dim=-1)  # fmt: skip
        tril = tril.view(*r.shape[:4], 3, 3)  # (M, B, T, J, 3, 3) metres
        return y.transpose(0, 1), tril.transpose(0, 1)

    def features(self, padded: torch.Tensor) -> torch.Tensor:
        """``(M, B, L, C) -> (M, B, L, W)``: the backbone's features of the padded, scaled trajectory."""
        if self.cfg.backbone == "mlp":
            return self.idct @ self.mlp(self.dct @ padded)
        h = (self.dct @ padded).transpose(-1, -2)  # (M, B, C, F) trajectory coefficients per node
        # the GAT stays fp32 under autocast: in bf16 it moved the mean for little speed (docs/BENCHMARKS.md)
        with torch.autocast(h.device.type, enabled=False):
            h = self.gat(h.float())
        x = self.idct @ h.transpose(-1, -2)  # (M, B, L, C) back to time, nodes as channels
        return self.decoder(self.encoder(self.tcn_in(x)))

    @torch.no_grad()
    def set_sigma_at_init(self, sigma: torch.Tensor) -> None:
        """Make heads whose outputs are zero (untrained) predict ``sigma`` ``(M, T)`` (metres, standard
        deviation per axis, > 0) for every joint of member m at frame t, by setting ``sigma_offset``."""
        scale = torch.tensor(self.cfg.member_scales(), dtype=torch.float64)[:, None]  # (M, 1)
        units = (sigma.double().cpu() - _SIGMA_MIN_M).clamp_min(1e-6) * scale  # network output units
        offset = torch.log(torch.expm1(units)) - _SOFTPLUS_OFFSET  # inverse of the softplus above
        self.sigma_offset.copy_(offset.to(self.sigma_offset))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs) -> None:
        # weights saved before sigma_offset existed: zero, the scale they were trained with
        key = prefix + "sigma_offset"
        if self.cfg.covariance_heads and key not in state_dict:
            state_dict[key] = torch.zeros_like(self.sigma_offset)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def dof(self) -> torch.Tensor | None:
        """``(M, T)`` each member's Student-t degrees of freedom ``nu_t > 2`` per future frame,
        non-decreasing in ``t`` (``None``: Gaussian members)."""
        if not (self.cfg.covariance_heads and self.cfg.student_t):
            return None
        return DOF_MIN + nn.functional.softplus(self.dof_raw).cumsum(dim=-1)

    @torch.no_grad()
    def level_dof(self) -> list[float] | None:
        """``T`` degrees of freedom the ensemble's levels are drawn at: the members' mean ``nu_t`` (None:
        Gaussian members)."""
        dof = self.dof()
        return None if dof is None else dof.mean(dim=0).double().tolist()

    def time_factor(self) -> torch.Tensor:
        """``(M, T, T)`` lower-triangular ``C`` with unit rows: ``C C^T`` is each member's correlation
        of its whitened errors over the horizon (unit diagonal, so the per-frame covariances are the
        heads' own). A sample is ``mean + L_t (C eps)_t`` with ``eps`` standard normal ``(T, J, 3)``."""
        c = self.time_tril.tril()
        return c / c.norm(dim=-1, keepdim=True).clamp_min(1e-6)

    @contextmanager
    def mc_dropout(self, enabled: bool = True):
        """Within the block, dropout stays random even in ``eval()`` mode (MC-dropout sampling)."""
        drops = self.dropouts()
        before = [d.mc for d in drops]
        for d in drops:
            d.mc = enabled
        try:
            yield self
        finally:
            for d, was in zip(drops, before, strict=True):
                d.mc = was

    def dropouts(self) -> list[MemberDropout]:
        """Every dropout layer (GAT element-wise and TCN spatial), in module order."""
        return [mod for mod in self.modules() if isinstance(mod, MemberDropout)]

    def parameters_per_member(self) -> int:
        return sum(p.numel() for p in self.parameters()) // self.cfg.members

    @property
    def device(self) -> torch.device:
        """The device of the weights (all on one: ``.to(device)`` moves every parameter and buffer)."""
        return self.fc_w.device
