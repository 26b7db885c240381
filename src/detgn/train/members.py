"""Which members a run trains and their initial weights: fresh from ``(seed, member)``, or covariance
heads fitted onto a trained paper-mode ensemble (``--heads-from``)."""

from __future__ import annotations

from dataclasses import replace

import torch

from detgn.config import ModelOptions, ResolvedTrainConfig
from detgn.model.tgn import HEAD_PARAMETERS, TGN, TGNConfig, preset


def member_ids(model: ModelOptions) -> list[int]:
    """The members a run of ``model`` trains: ``[model.member]``, or all ``model.members`` (with
    ``--heads-from``, :func:`heads_onto` says which)."""
    return [model.member] if model.member is not None else list(range(model.members))


def model_config(
    cfg: ResolvedTrainConfig, joints: int, input_scale: float = 1.0, context_joints: int = 0
) -> TGNConfig:
    """The network ``cfg`` trains from scratch for ``joints`` predicted (and ``context_joints`` extra
    input) joints, positions in metres scaled by ``input_scale``."""
    over: dict = {"input_frames": cfg.model.input_frames, "output_frames": cfg.model.output_frames}
    over.update(human_nodes=joints * 3, members=len(member_ids(cfg.model)), input_scale=input_scale)
    over.update(context_nodes=context_joints * 3, covariance_heads=cfg.model.uncertainty == "heads")
    over.update(student_t=cfg.model.uncertainty == "heads" and cfg.model.tails == "student")
    if cfg.model.dropout is not None:
        over.update(dropout=cfg.model.dropout, spatial_dropout=cfg.model.dropout)
    over.update(velocity_input=cfg.model.velocity_input, short_branch=cfg.model.short_branch)
    over.update(
        {k: v for k, v in (("tcn_width", cfg.model.width), ("mlp_blocks", cfg.model.mlp_blocks)) if v}
    )
    return preset(cfg.model.preset, **over)


def heads_onto(cfg: ResolvedTrainConfig, joints: int, context_joints: int) -> tuple[TGN, list[int]]:
    """``--heads-from``'s members (all, or ``--member``) with covariance heads initialised from
    ``(seed, member)``, every other parameter frozen; and the member ids."""
    from detgn.model.io import load_ensemble, member_state
    from detgn.model.shipped import resolve_model

    trained, _ = load_ensemble(resolve_model(cfg.model.heads_from)[0])
    if trained.cfg.covariance_heads:
        raise SystemExit(f"--heads-from {cfg.model.heads_from}: already has covariance heads")
    if (trained.cfg.human_nodes, trained.cfg.context_nodes) != (joints * 3, context_joints * 3):
        raise SystemExit(f"--heads-from {cfg.model.heads_from}: its joints do not match the training data's")
    if (trained.cfg.input_frames, trained.cfg.output_frames) != (
        cfg.model.input_frames,
        cfg.model.output_frames,
    ):
        frames = f"{trained.cfg.input_frames} -> {trained.cfg.output_frames}"
        wanted = f"{cfg.model.input_frames} -> {cfg.model.output_frames}"
        raise SystemExit(f"--heads-from {cfg.model.heads_from}: forecasts {frames} frames, not {wanted}")
    ids = [cfg.model.member] if cfg.model.member is not None else list(range(trained.cfg.members))
    if max(ids) >= trained.cfg.members:
        raise SystemExit(
            f"--member {cfg.model.member}: {cfg.model.heads_from} has {trained.cfg.members} members"
        )
    mcfg = replace(trained.cfg.subset(ids), covariance_heads=True, student_t=cfg.model.tails == "student")
    if cfg.model.dropout is not None:
        mcfg = replace(mcfg, dropout=cfg.model.dropout, spatial_dropout=cfg.model.dropout)
    model = init_members(mcfg, cfg.run.seed, ids)
    model.load_state_dict(member_state(trained, ids), strict=False)  # all but the heads
    for name, p in model.named_parameters():
        p.requires_grad_(name in HEAD_PARAMETERS)
    return model, ids


@torch.no_grad()
def start_heads_at_errors(model: TGN, windows: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """Start the untrained heads of ``model`` at the size of its trained means' errors on ``windows``
    ``(B, N + T, C)`` (metres): per member and future frame, the root-mean-square error per axis over
    windows and joints (:meth:`TGN.set_sigma_at_init`); returns it, ``(M, T)`` metres. Without this
    the heads start at ``SIGMA_AT_INIT`` on every frame, several times the short horizons' errors, and
    a heads fit of a few thousand steps at ``--lr`` ends with covariances still too large there
    (docs/TRAINING.md)."""
    cfg, was_training = model.cfg, model.training
    model.eval()
    total = torch.zeros(cfg.members, cfg.output_frames, dtype=torch.float64)
    for part in windows.split(chunk):
        part = part.to(model.device, torch.float32)
        obs, fut = part[:, : cfg.input_frames], part[:, cfg.input_frames :, : cfg.human_nodes]
        err = model(obs) - fut[:, None]  # (B, M, T, C_x)
        total += (err.double() ** 2).sum(dim=(0, 3)).cpu()
    model.train(was_training)
    sigma = (total / (len(windows) * cfg.human_nodes)).sqrt()  # per axis: C_x = 3 J scalars
    model.set_sigma_at_init(sigma)
    return sigma


def init_members(mcfg: TGNConfig, seed: int, members: list[int]) -> TGN:
    """An ensemble whose member ``i`` is initialised from ``(seed, members[i])`` alone."""
    single = mcfg.subset([0])  # the state does not depend on the per-member input scales
    states = []
    for k in members:
        torch.manual_seed(seed * 100_003 + k)
        states.append(TGN(single).state_dict())
    model = TGN(mcfg)
    model.load_state_dict({name: torch.cat([s[name] for s in states]) for name in states[0]})
    return model
