"""Training DE-TGN: all members in one batched pass, per-member data order, early stopping on
validation MPJPE, atomic checkpoints every epoch and bit-for-bit resume.

Choices the paper leaves open (documented in ``config.json`` of every run):
- loss: MPJPE (mean non-squared L2 per joint over the T future frames), in metres, summed over
  members so each member follows its own gradient; with covariance heads (``uncertainty="heads"``,
  the default) plus ``nll_weight`` times the Gaussian NLL of the errors under each member's predicted
  covariance and the NLL of their temporal correlation (:mod:`detgn.model.predictive`), a proper
  scoring rule; by default the NLL moves neither the mean nor the network the heads share with it
  (``nll_mean_gradient``), so the mean is trained as in the paper's mode;
- Adam (paper) with learning rate ``lr``, multiplied by ``lr_decay`` after every epoch (LTD's schedule);
- member ``k`` is initialised from seed ``(seed, k)`` and sees the training windows in its own order
  drawn from ``(seed, k, epoch)``, so ``--member k`` alone trains the same member as the batched run
  (up to floating-point reduction order) and members can be spread over machines;
- model selection: each member keeps the weights of its best epoch on the validation protocol
  (S11, ``mao256``); training stops when no member improved for ``patience`` epochs.

Node-group datasets (:class:`detgn.data.hrc.NodeGroupDataset`) train on the ``train`` part
of their seeded split and validate on ``val`` (every window, protocol ``all``); ``target`` is forecast
and the ``context`` groups are extra input nodes (``TGNConfig.context_nodes``), after the target's.
"""

from __future__ import annotations

import csv
import json
import math
import time
from contextlib import nullcontext
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detgn import checks
from detgn.config import TrainConfig  # re-exported: it lives where no torch is needed
from detgn.data.datasets import get_dataset, load_parts
from detgn.data.windows import test_windows, training_starts
from detgn.fileio import atomic_path, write_json
from detgn.model.ensemble import MM_PER_M
from detgn.model.io import atomic_save, read_safetensors, save_ensemble
from detgn.model.predictive import copula_nll, gaussian_nll, student_nll
from detgn.model.tgn import HEAD_PARAMETERS, TGN, TGNConfig, preset

_NOT_COMPARED_ON_RESUME = ("resume", "overwrite", "epochs", "max_steps", "threads", "out")
"""Settings a resumed run may change (a run folder may be moved); all others must match the checkpoint's."""
_IGNORED_BY_GROUPED = ("train_subjects", "val_subjects", "val_protocol")
"""Settings node-group datasets ignore (their split's parts and every window): not compared on resume."""
_BEFORE_THE_SETTING = {"uncertainty": "paper", "horizon_decay": 0.0}
"""Settings whose default changed after they were added: what a checkpoint that lacks them ran with."""


def check_config(cfg: TrainConfig) -> None:
    """Refuse settings no run can use, before any data is read (``ValueError`` naming the flag); the
    data settings left at None are checked at the dataset's defaults (:meth:`TrainConfig.resolved`)."""
    cfg = cfg.resolved()
    for flag, value, low in (
        ("--input-frames", cfg.input_frames, 1), ("--output-frames", cfg.output_frames, 1),
        ("--members", cfg.members, 1), ("--member", cfg.member, 0), ("--batch-size", cfg.batch_size, 1),
        ("--epochs", cfg.epochs, 1), ("--samples-per-epoch", cfg.samples_per_epoch, 0),
        ("--stride", cfg.stride, 1), ("--val-stride", cfg.val_stride, 1), ("--threads", cfg.threads, 0),
        ("--warmup-steps", cfg.warmup_steps, 0), ("--max-steps", cfg.max_steps, 0),
    ):  # fmt: skip
        checks.at_least(flag, value, low)
    if cfg.lr <= 0:
        raise ValueError(f"--lr {cfg.lr}: must be positive")
    if cfg.member is not None and not cfg.heads_from and cfg.member >= cfg.members:
        raise ValueError(f"--member {cfg.member}: the ensemble has --members {cfg.members}")
    checks.dataset_root("--root", cfg.root)
    if not cfg.grouped:
        checks.subjects("--train-subjects", cfg.dataset, cfg.train_subjects, cfg.root)
        checks.subjects("--val-subjects", cfg.dataset, cfg.val_subjects, cfg.root)


RUN_FILES = ("best.safetensors", "last.safetensors", "metrics.csv")
"""What a run folder holds once an epoch has finished."""


def check_run_folder(cfg: TrainConfig) -> None:
    """Refuse to replace a run: ``--out`` holding one needs ``--resume`` (with its ``last.safetensors``)
    or ``--overwrite``."""
    out = Path(cfg.out)
    held = [name for name in RUN_FILES if (out / name).exists()]
    if not held or cfg.overwrite:
        return
    if not cfg.resume:
        raise ValueError(
            f"--out {out}: holds a run ({', '.join(held)}); --resume continues it, --overwrite replaces it"
        )
    if "last.safetensors" not in held:
        raise ValueError(
            f"--resume: {out} has no last.safetensors to resume from but holds {', '.join(held)}; "
            "--overwrite replaces that run"
        )


def remove_orphans(out: Path) -> list[Path]:
    """Delete the temporary files a killed run left in ``out`` (atomic writes not renamed,
    :func:`detgn.fileio.temporary_path`); returns them, each once."""
    orphans = sorted({*Path(out).glob(".*.tmp"), *Path(out).glob("*.tmp")})
    for path in orphans:
        path.unlink(missing_ok=True)
    return orphans


def member_ids(cfg: TrainConfig) -> list[int]:
    return [cfg.member] if cfg.member is not None else list(range(cfg.members))


def model_config(
    cfg: TrainConfig, joints: int, input_scale: float = 1.0, context_joints: int = 0
) -> TGNConfig:
    over: dict = {"input_frames": cfg.input_frames, "output_frames": cfg.output_frames}
    over.update(human_nodes=joints * 3, members=len(member_ids(cfg)), input_scale=input_scale)
    over.update(context_nodes=context_joints * 3, covariance_heads=cfg.uncertainty == "heads")
    over.update(student_t=cfg.uncertainty == "heads" and cfg.tails == "student")
    if cfg.dropout is not None:
        over.update(dropout=cfg.dropout, spatial_dropout=cfg.dropout)
    return preset(cfg.preset, **over)


def heads_onto(cfg: TrainConfig, joints: int, context_joints: int) -> tuple[TGN, list[int]]:
    """``cfg.heads_from``'s members (all, or ``cfg.member``) with covariance heads initialised from
    ``(seed, member)``, every other parameter frozen; and the member ids."""
    from detgn.model.io import load_ensemble, member_state
    from detgn.model.shipped import resolve_model

    trained, _ = load_ensemble(resolve_model(cfg.heads_from)[0])
    if trained.cfg.covariance_heads:
        raise SystemExit(f"--heads-from {cfg.heads_from}: already has covariance heads")
    if (trained.cfg.human_nodes, trained.cfg.context_nodes) != (joints * 3, context_joints * 3):
        raise SystemExit(f"--heads-from {cfg.heads_from}: its joints do not match the training data's")
    if (trained.cfg.input_frames, trained.cfg.output_frames) != (cfg.input_frames, cfg.output_frames):
        frames = f"{trained.cfg.input_frames} -> {trained.cfg.output_frames}"
        raise SystemExit(f"--heads-from {cfg.heads_from}: forecasts {frames} frames, not "
                         f"{cfg.input_frames} -> {cfg.output_frames}")  # fmt: skip
    ids = [cfg.member] if cfg.member is not None else list(range(trained.cfg.members))
    if max(ids) >= trained.cfg.members:
        raise SystemExit(f"--member {cfg.member}: {cfg.heads_from} has {trained.cfg.members} members")
    mcfg = replace(trained.cfg.subset(ids), covariance_heads=True, student_t=cfg.tails == "student")
    if cfg.dropout is not None:
        mcfg = replace(mcfg, dropout=cfg.dropout, spatial_dropout=cfg.dropout)
    model = init_members(mcfg, cfg.seed, ids)
    model.load_state_dict(member_state(trained, ids), strict=False)  # all but the heads
    for name, p in model.named_parameters():
        p.requires_grad_(name in HEAD_PARAMETERS)
    return model, ids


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


class TrainingWindows:
    """All training windows of the predicted joints (then any context joints), in metres, as one array
    plus start indices."""

    def __init__(self, cfg: TrainConfig) -> None:
        cfg = cfg.resolved()
        dataset, task = get_dataset(cfg.dataset), cfg.task
        self.length = cfg.input_frames + cfg.output_frames
        parts = ("train",) if cfg.grouped else cfg.train_subjects
        actions = cfg.actions or None
        recordings, self.missing = load_parts(dataset, cfg.root, parts, task, actions, self.length)
        # node-group datasets say why each file was left out; Human3.6M and CMU count their gaps
        count = f"{len(self.missing)} absent" if self.missing else ""
        self.skipped = self.missing.summary() if cfg.grouped else count
        if not recordings:
            raise SystemExit(f"no {cfg.dataset} training data under {cfg.root} for {', '.join(parts)}")
        ej = dataset.eval_joints(recordings[0].group(task.target).skeleton)
        self.joints = len(ej.predicted)
        self.skeleton = ej.predicted_skeleton
        self.joint_names = self.skeleton.joint_names
        self.segments = self.skeleton.segments
        self.fps = recordings[0].fps
        frames, starts, offset = [], [], 0
        for rec in recordings:
            stacked = rec.in_units("m").stacked(task.target, task.context)  # (frames, J_tgt + J_ctx, 3)
            keep = [*ej.predicted, *range(ej.skeleton.num_joints, stacked.skeleton.num_joints)]
            frames.append(stacked.positions[:, keep])
            starts.append(training_starts(stacked.num_frames, self.length, cfg.stride) + offset)
            offset += stacked.num_frames
        self.context_joints = frames[0].shape[1] - self.joints
        self.frames = np.concatenate(frames).astype(np.float32)  # (all frames, J + J_context, 3) metres
        self.starts = np.concatenate(starts)

    def motion_scale(self, input_frames: int, sample: int = 50) -> float:
        """``1 / std`` of the observation relative to its last frame, over every ``sample``-th window:
        the network's :attr:`TGNConfig.input_scale` (positions in metres)."""
        idx = self.starts[::sample, None] + np.arange(input_frames)
        obs = self.frames[idx]  # (W, N, J, 3)
        return float(1.0 / (obs - obs[:, -1:]).std())

    def batch(self, starts: np.ndarray) -> torch.Tensor:
        """``(*starts.shape, L, J * 3)`` windows for an index array of window starts."""
        idx = starts[..., None] + np.arange(self.length)
        w = self.frames[idx]  # (..., L, J, 3)
        return torch.from_numpy(w.reshape(*w.shape[:-2], -1))


def epoch_order(cfg: TrainConfig, n_windows: int, epoch: int) -> np.ndarray:
    """``(steps, B, M)`` window indices of one epoch; member ``k``'s order depends on (seed, k, epoch)."""
    per_member = cfg.samples_per_epoch or n_windows
    steps = per_member // cfg.batch_size
    cols = []
    for k in member_ids(cfg):
        rng = np.random.default_rng([cfg.seed, k, epoch])
        perm = rng.permutation(n_windows)
        if per_member > n_windows:
            perm = np.concatenate([perm, rng.integers(0, n_windows, per_member - n_windows)])
        cols.append(perm[: steps * cfg.batch_size].reshape(steps, cfg.batch_size))
    return np.stack(cols, axis=-1)


class Augmentation:
    """``TrainConfig.augment``'s transforms of training windows, drawn per window and member from
    ``(seed, member, epoch)`` like the data order (so ``--member k`` and resume see the same ones)."""

    def __init__(self, cfg: TrainConfig, data: TrainingWindows) -> None:
        self.cfg, self.kinds = cfg, set(cfg.augment)
        spatial = sorted(self.kinds & {"mirror", "rotate"})
        up = get_dataset(cfg.dataset).vertical_axis
        if spatial and up is None:
            raise SystemExit(f"--augment {spatial[0]}: {cfg.dataset} recordings name no vertical axis")
        self.perm = None
        if "mirror" in self.kinds:
            if data.context_joints:
                raise SystemExit("--augment mirror: not with context groups (their sides are unknown)")
            try:
                self.perm = torch.from_numpy(data.skeleton.mirror_permutation())
            except ValueError as e:
                raise SystemExit(f"--augment mirror: {e}") from None
        # the horizontal axes; mirror flips the first
        self.plane = [a for a in range(3) if a != (1 if up is None else up)]

    def draws(self, steps: int, epoch: int) -> dict[str, np.ndarray]:
        """``(steps, B, M)`` arrays: ``mirror`` and ``reverse`` flags, ``angle`` (radians)."""
        cols = []
        for k in member_ids(self.cfg):
            rng = np.random.default_rng([self.cfg.seed, k, epoch, 1])
            size = (steps, self.cfg.batch_size)
            cols.append((rng.random(size) < 0.5, rng.random(size) < 0.5, rng.uniform(0, 2 * math.pi, size)))
        mirror, reverse, angle = (np.stack(c, axis=-1) for c in zip(*cols, strict=True))
        return {
            "mirror": mirror & ("mirror" in self.kinds),
            "reverse": reverse & ("reverse" in self.kinds),
            "angle": angle * ("rotate" in self.kinds),
        }

    def __call__(self, win: torch.Tensor, draw: dict[str, np.ndarray]) -> torch.Tensor:
        """``(B, M, L, C)`` windows (metres) transformed by one step's ``(B, M)`` draws."""
        b, m, length, c = win.shape
        x = win.reshape(b, m, length, c // 3, 3)
        if "reverse" in self.kinds:
            x = torch.where(torch.from_numpy(draw["reverse"])[..., None, None, None], x.flip(2), x)
        if self.kinds & {"mirror", "rotate"}:
            flip = torch.from_numpy(draw["mirror"])
            if self.perm is not None:
                x = torch.where(flip[..., None, None, None], x[..., self.perm, :], x)
            angle = torch.from_numpy(draw["angle"]).float()
            cos, sin, sign = angle.cos(), angle.sin(), 1.0 - 2.0 * flip.float()
            rot = torch.eye(3).repeat(b, m, 1, 1)  # (B, M, 3, 3): rotation about the vertical after the flip
            (a0, a1) = self.plane
            rot[..., a0, a0], rot[..., a0, a1] = cos * sign, -sin
            rot[..., a1, a0], rot[..., a1, a1] = sin * sign, cos
            x = torch.einsum("bmljc,bmdc->bmljd", x, rot)
        return x.reshape(b, m, length, c)


def learning_rate(cfg: TrainConfig, epoch: int, step: int, total_steps: int) -> float:
    """The learning rate of optimiser step ``step`` (counted over the whole run) in ``epoch``."""
    if cfg.schedule == "cosine":
        lr = cfg.lr * 0.5 * (1.0 + math.cos(math.pi * min(step / max(total_steps, 1), 1.0)))
    else:
        lr = cfg.lr * cfg.lr_decay**epoch
    return lr * min(1.0, (step + 1) / cfg.warmup_steps) if cfg.warmup_steps else lr


def horizon_weights(frames: int, decay: float) -> torch.Tensor:
    """``(T,)`` weights ``t^-decay`` of the future frames ``t = 1..T``, mean 1."""
    w = torch.arange(1, frames + 1, dtype=torch.float32) ** -decay
    return w / w.mean()


def _errors(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    b, m, t, c = pred.shape
    return (pred.float() - target).reshape(b, m, t, c // 3, 3)


def mpjpe_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(M,)`` mean per-joint L2 error of each member; inputs ``(B, M, T, J * 3)``."""
    return _errors(pred, target).norm(dim=-1).mean(dim=(0, 2, 3))


def forecast_loss(
    pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None, velocity_weight: float = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M,)`` training loss of each member's mean forecast: the MPJPE with the ``(T,)`` frame
    ``weights`` (mean 1; None: uniform), plus ``velocity_weight`` times the same average of the errors
    of the frame-to-frame displacements; and ``(M,)`` the plain MPJPE (:func:`mpjpe_loss`) of the same
    errors. Inputs ``(B, M, T, J * 3)``, metres."""
    err = _errors(pred, target)  # (B, M, T, J, 3)
    per_frame = err.norm(dim=-1).mean(dim=(0, 3))  # (M, T)
    w = torch.ones(err.shape[2]) if weights is None else weights
    loss = (per_frame * w).mean(dim=-1)
    if velocity_weight:
        # the forecast's step out of the last observed frame errs by its first frame's error
        steps = torch.diff(err, dim=2, prepend=torch.zeros_like(err[:, :, :1]))
        loss = loss + velocity_weight * (steps.norm(dim=-1).mean(dim=(0, 3)) * w).mean(dim=-1)
    return loss, per_frame.mean(dim=-1)


def nll_loss(
    pred: torch.Tensor,
    tril: torch.Tensor,
    target: torch.Tensor,
    mean_gradient: bool = False,
    dof: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(M,)`` mean NLL per joint and frame (nats, densities in m^-3) of each member's errors under its
    predicted covariance, and the whitened errors ``(B, M, T, J, 3)``.

    Args:
        pred: ``(B, M, T, J * 3)`` means; tril: ``(B, M, T, J, 3, 3)`` Cholesky factors; target: as pred.
        mean_gradient: let the gradient reach ``pred`` (False: only the covariance is fitted).
        dof: ``(M, T)`` Student-t degrees of freedom (:meth:`TGN.dof`; None: Gaussian).
    """
    b, m, t, c = pred.shape
    mean = pred.float() if mean_gradient else pred.float().detach()
    err = (target - mean).reshape(b, m, t, c // 3, 3)
    nll, w = gaussian_nll(err, tril) if dof is None else student_nll(err, tril, dof[None, :, :, None])
    return nll.mean(dim=(0, 2, 3)), w


MM3_PER_M3_NATS = 3.0 * math.log(MM_PER_M)
"""Add to an NLL with densities in m^-3 to get it with densities in mm^-3 (the evaluation's unit)."""


class Validation:
    """The validation protocol's windows (predicted joints, metres) and per-member MPJPE on them."""

    def __init__(self, cfg: TrainConfig, context_joints: int = 0) -> None:
        cfg = cfg.resolved()
        tw = test_windows(
            cfg.dataset,
            cfg.root,
            ("val",) if cfg.grouped else cfg.val_subjects,
            "all" if cfg.grouped else cfg.val_protocol,
            cfg.input_frames,
            cfg.output_frames,
            cfg.actions or None,
            cfg.task if cfg.grouped else None,
            cfg.val_stride,
        )
        pred = list(tw.eval_joints.predicted)
        splits = [tw.split(tw.windows(a), context_joints) for a in tw.starts]

        def nodes(x: np.ndarray) -> torch.Tensor:  # (W, frames, J, 3) mm -> (W, frames, 3 J) metres
            return torch.from_numpy((x.reshape(*x.shape[:2], -1) / MM_PER_M).astype(np.float32))

        self.observed = nodes(np.concatenate([o for o, _ in splits]))  # (W, N, C)
        self.future = nodes(np.concatenate([f[:, :, pred] for _, f in splits]))  # (W, T, C_x)
        self.protocol = f"{cfg.dataset} {'/'.join(tw.subjects)} {tw.protocol}, {len(self.observed)} windows"
        # the zero-velocity baseline on the same windows and metric, for the curve in metrics.csv
        last = self.observed[:, None, -1:, : self.future.shape[-1]].expand(-1, 1, cfg.output_frames, -1)
        self.zero_velocity_mm = float(mpjpe_loss(last, self.future[:, None])[0]) * MM_PER_M

    @torch.no_grad()
    def scores(self, model: TGN, bf16: bool, chunk: int = 128) -> tuple[np.ndarray, float, np.ndarray]:
        """Per-member and ensemble-mean MPJPE (mm) averaged over all future frames and windows, and with
        covariance heads the per-member NLL (:func:`nll_loss`, densities in mm^-3; else NaN)."""
        model.eval()
        sums, ens, nll = torch.zeros(model.cfg.members), 0.0, torch.zeros(model.cfg.members)
        for i in range(0, len(self.observed), chunk):
            obs, fut = self.observed[i : i + chunk], self.future[i : i + chunk]
            with _autocast(bf16):
                y, tril = model.predict(obs)
            y = y.float()  # (B, M, T, C)
            sums += mpjpe_loss(y, fut[:, None]) * len(obs)
            ens += float(mpjpe_loss(y.mean(dim=1, keepdim=True), fut[:, None])[0]) * len(obs)
            if tril is not None:
                nll += nll_loss(y, tril, fut[:, None], dof=model.dof())[0] * len(obs)
        n = len(self.observed)
        nll_mm = (
            (nll / n).numpy() + MM3_PER_M3_NATS if model.cfg.covariance_heads else np.full(len(sums), np.nan)
        )
        return (sums / n).numpy() * MM_PER_M, ens / n * MM_PER_M, nll_mm


class TrainStep:
    """One optimiser step of every member: forward (bf16 autocast optional), per-member loss
    (:func:`forecast_loss` with ``horizon_decay`` and ``velocity_weight``, plus the NLL with covariance
    heads), backward, Adam (fused: one kernel over all parameters).

    ``step(obs, fut)`` takes ``(B, M, N, C)`` observations and ``(B, M, T, C_x)`` futures (metres) and
    returns the ``(M,)`` MPJPE (metres) and, with covariance heads, the ``(M,)`` per-frame NLL (nats,
    densities in m^-3, without the temporal correlation's term; else None), detached. ``nll_weight``
    and ``nll_mean_gradient``: see :class:`TrainConfig`. ``compile``: run the forward pass and loss
    through ``torch.compile``, with hashed dropout masks (inductor's own ``rand`` costs about 39 ns an
    element here, more than the rest of a dropout layer).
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
    ) -> None:
        self.model, self.bf16 = model, bf16
        self.nll_weight, self.nll_mean_gradient = nll_weight, nll_mean_gradient
        self.weights = horizon_weights(model.cfg.output_frames, horizon_decay) if horizon_decay else None
        self.velocity_weight = velocity_weight
        trainable = [p for p in model.parameters() if p.requires_grad]  # all, or the fitted heads
        self.opt = torch.optim.Adam(trainable, lr=lr, fused=True)
        self._loss = self._eager_loss
        if compile:
            for drop in model.dropouts():
                drop.hashed = True
            self._loss = torch.compile(self._eager_loss)

    def _eager_loss(self, obs: torch.Tensor, fut: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        with _autocast(self.bf16):
            pred, tril = self.model.predict(obs, detach_heads=not self.nll_mean_gradient)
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


def _autocast(bf16: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext()


def _optimizer_tensors(opt: torch.optim.Adam, model: TGN) -> dict[str, torch.Tensor]:
    out = {}
    for name, p in model.named_parameters():
        state = opt.state.get(p, {})
        for key in ("exp_avg", "exp_avg_sq", "step"):
            if key in state:
                out[f"optim/{name}/{key}"] = torch.as_tensor(state[key]).clone()
    return out


def _load_optimizer(opt: torch.optim.Adam, model: TGN, tensors: dict[str, torch.Tensor]) -> None:
    for name, p in model.named_parameters():
        if f"optim/{name}/step" in tensors:
            opt.state[p] = {
                k: tensors[f"optim/{name}/{k}"].clone() for k in ("step", "exp_avg", "exp_avg_sq")
            }


def train(cfg: TrainConfig) -> Path:
    """Train (or resume) the run in ``cfg.out``; returns the path of ``best.safetensors``. The data
    settings left at None take the dataset's defaults, and the run stores them resolved (config.json,
    last.safetensors), so a resume with or without the same explicit flags compares equal."""
    cfg = cfg.resolved()
    check_config(cfg)
    check_run_folder(cfg)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for orphan in remove_orphans(out):
        print(f"removed {orphan} (left by a killed run)")
    data = TrainingWindows(cfg)
    val = Validation(cfg, data.context_joints)
    if cfg.heads_from:
        model, ids = heads_onto(cfg, data.joints, data.context_joints)
        mcfg = model.cfg
    else:
        scale = round(data.motion_scale(cfg.input_frames), 3)
        mcfg = model_config(cfg, data.joints, scale, data.context_joints)
        ids = member_ids(cfg)
        model = init_members(mcfg, cfg.seed, ids)
    train_step = TrainStep(model, cfg.lr, cfg.bf16, cfg.compile, cfg.nll_weight, cfg.nll_mean_gradient,
                           cfg.horizon_decay, cfg.velocity_weight)  # fmt: skip
    opt = train_step.opt
    augment = Augmentation(cfg, data) if cfg.augment else None
    total_steps = (cfg.samples_per_epoch or len(data.starts)) // cfg.batch_size * cfg.epochs
    state = {"epoch": 0, "steps": 0, "best": [math.inf] * len(ids), "best_epoch": [-1] * len(ids), "stale": 0}
    history: list[dict] = []
    best = {k: v.clone() for k, v in model.state_dict().items()}
    info = {
        "dataset": cfg.dataset,
        "joints": list(data.joint_names),
        "segments": [list(pair) for pair in data.segments],
        "fps": data.fps,
        "members": ids,
        "units_inside": "m",
        "validation": val.protocol,
        **({"groups": cfg.task.to_dict()} if cfg.grouped else {}),
        **({"heads_from": cfg.heads_from} if cfg.heads_from else {}),
    }
    last_path, best_path = out / "last.safetensors", out / "best.safetensors"
    if cfg.resume and last_path.exists():
        tensors, meta = read_safetensors(last_path)
        saved = json.loads(meta["state"])
        changed = resume_changes(saved["train_config"], cfg)
        if changed:
            k, then, now = changed[0]
            raise ValueError(
                f"--resume: {last_path} was trained with {k} = {json.dumps(then)}, now "
                f"{json.dumps(now)}; resume with the same settings (or train into a new --out)"
            )
        model.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("model/")})
        best = {k[5:]: v for k, v in tensors.items() if k.startswith("best/")}
        _load_optimizer(opt, model, tensors)
        torch.set_rng_state(tensors["rng/torch"])
        state, history = saved["state"], saved["history"]
        print(f"resumed {out} at epoch {state['epoch']} ({state['steps']} steps)")
        # a kill after last.safetensors but before best.safetensors or metrics.csv: complete the epoch
        _save_best(out, cfg, model, best, state, info)
        _write_metrics(out / "metrics.csv", history, ids)
    else:
        torch.manual_seed(cfg.seed)  # the dropout stream
    resolved = {
        "train": _jsonable(cfg),
        "model": mcfg.to_dict(),
        "parameters_per_member": model.parameters_per_member(),
    }
    write_json(out / "config.json", resolved)
    print(f"{len(data.starts)} training windows (files skipped: {data.skipped or 'none'})")
    print(
        f"validation: {val.protocol}; zero velocity there: {val.zero_velocity_mm:.2f} mm (mean over T frames)"
    )
    size = f"{model.parameters_per_member():,} parameters each"
    print(f"members {ids}, {size}, preset {cfg.preset}, bf16 {cfg.bf16}, compile {cfg.compile}")

    while state["epoch"] < cfg.epochs and state["stale"] < cfg.patience:
        epoch = state["epoch"]
        order = epoch_order(cfg, len(data.starts), epoch)
        draws = augment.draws(len(order), epoch) if augment else {}
        if cfg.max_steps:
            order = order[: max(cfg.max_steps - state["steps"], 0)]
        model.train()
        t0, loss_sum, nll_sum = time.perf_counter(), torch.zeros(len(ids)), torch.zeros(len(ids))
        bar = tqdm(total=len(order) * cfg.batch_size * len(ids), unit="sample", unit_scale=True, leave=False,
                   desc=f"epoch {epoch + 1}/{cfg.epochs}", mininterval=1.0)  # fmt: skip
        for i, step_idx in enumerate(order):
            lr = learning_rate(cfg, epoch, state["steps"], total_steps)
            for group in opt.param_groups:
                group["lr"] = lr
            win = data.batch(data.starts[step_idx])  # (B, M, L, C)
            if augment:
                win = augment(win, {k: v[i] for k, v in draws.items()})
            obs, fut = win[:, :, : cfg.input_frames], win[:, :, cfg.input_frames :, : mcfg.human_nodes]
            losses, nll = train_step(obs, fut)
            loss_sum += losses
            if nll is not None:
                nll_sum += nll
            state["steps"] += 1
            bar.update(cfg.batch_size * len(ids))
            bar.set_postfix(mpjpe_mm=f"{float(losses.mean()) * MM_PER_M:.1f}", refresh=False)
        bar.close()
        seconds = time.perf_counter() - t0
        members_mm, ensemble_mm, members_nll = val.scores(model, cfg.bf16)
        improved = False
        score = members_nll if cfg.heads_from else members_mm  # fitted heads: the mean is fixed
        for i in range(len(ids)):
            if score[i] < state["best"][i]:
                state["best"][i], state["best_epoch"][i], improved = float(score[i]), epoch, True
                for name, v in model.state_dict().items():
                    best[name][i] = v[i]
        state["stale"] = 0 if improved else state["stale"] + 1
        state["epoch"] = epoch + 1
        row = {
            "epoch": epoch + 1,
            "steps": state["steps"],
            "lr": learning_rate(cfg, epoch, max(state["steps"] - 1, 0), total_steps),
            "train_mpjpe_mm": [float(v) for v in loss_sum / max(len(order), 1) * MM_PER_M],
            "val_mpjpe_mm": [float(v) for v in members_mm],
            **(
                {
                    "train_nll": [float(v) for v in nll_sum / max(len(order), 1) + MM3_PER_M3_NATS],
                    "val_nll": [float(v) for v in members_nll],
                }
                if mcfg.covariance_heads
                else {}
            ),
            "val_ensemble_mpjpe_mm": float(ensemble_mm),
            "val_zero_velocity_mm": val.zero_velocity_mm,
            "seconds": seconds,
            "samples_per_s": len(order) * cfg.batch_size * len(ids) / max(seconds, 1e-9),
        }
        history.append(row)
        _save_checkpoint(out, cfg, model, best, opt, state, history, info)
        _write_metrics(out / "metrics.csv", history, ids)
        nll_text = f", val NLL {' '.join(f'{v:.2f}' for v in members_nll)}" if mcfg.covariance_heads else ""
        print(
            f"epoch {epoch + 1}: train {np.mean(row['train_mpjpe_mm']):.1f} mm, val members "
            f"{' '.join(f'{v:.1f}' for v in members_mm)} mm, ensemble {ensemble_mm:.1f} mm{nll_text}, "
            f"{row['samples_per_s']:.0f} samples/s, {seconds:.0f} s"
        )
        if cfg.max_steps and state["steps"] >= cfg.max_steps:
            break
    return best_path


def resume_changes(saved: dict, cfg: TrainConfig) -> list[tuple[str, object, object]]:
    """``(setting, checkpoint's value, now)`` for each compared setting of ``cfg`` (resolved: data
    settings left at None are the dataset's defaults) that differs from a checkpoint's ``train_config``
    (JSON values). Settings the checkpoint lacks (added later) count at their defaults
    (:data:`_BEFORE_THE_SETTING`); :data:`_NOT_COMPARED_ON_RESUME` and, for node-group datasets, the
    settings they ignore are not compared."""
    cfg = cfg.resolved()
    skip = _NOT_COMPARED_ON_RESUME + (_IGNORED_BY_GROUPED if cfg.grouped else ())
    compared = {k: v for k, v in saved.items() if k not in skip}
    default = TrainConfig(dataset=cfg.dataset, root=cfg.root).resolved()
    defaults = {**_jsonable(default, exclude=skip), **_BEFORE_THE_SETTING}
    compared = {**{k: v for k, v in defaults.items() if k not in compared}, **compared}
    now = _jsonable(cfg, exclude=skip)
    return [(k, compared.get(k), now[k]) for k in now if compared.get(k) != now[k]]


def _jsonable(cfg: TrainConfig, exclude: tuple[str, ...] = ()) -> dict:
    """The config as it reads back from JSON (paths as strings, tuples as lists)."""
    out = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(cfg).items() if k not in exclude}
    return json.loads(json.dumps(out))


def _save_checkpoint(out, cfg, model, best, opt, state, history, info) -> None:
    tensors = {f"model/{k}": v for k, v in model.state_dict().items()}
    tensors.update({f"best/{k}": v for k, v in best.items()})
    tensors.update(_optimizer_tensors(opt, model))
    tensors["rng/torch"] = torch.get_rng_state()
    meta = {
        "state": json.dumps(
            {
                "state": state,
                "history": history,
                "train_config": _jsonable(cfg, exclude=_NOT_COMPARED_ON_RESUME),
            }
        )
    }
    # last.safetensors commits the epoch: best.safetensors and metrics.csv follow from it, and a
    # resume rewrites them (a kill between the three files loses nothing)
    atomic_save(tensors, out / "last.safetensors", meta)
    _save_best(out, cfg, model, best, state, info)


def _save_best(out, cfg, model, best, state, info) -> None:
    # the best weights go out under the model's config; building a new TGN here would draw from
    # the RNG and break bit-for-bit resume
    selected_on = "val_nll" if cfg.heads_from else "val_mpjpe_mm"
    best_info = {**info, "best_epoch": state["best_epoch"], selected_on: state["best"]}
    save_ensemble(model, out / "best.safetensors", best_info, state=best)


def _write_metrics(path: Path, history: list[dict], ids: list[int]) -> None:
    heads = bool(history) and "val_nll" in history[0]
    head = ["epoch", "steps", "lr"]
    head += [f"train_mpjpe_mm_m{k}" for k in ids] + [f"val_mpjpe_mm_m{k}" for k in ids]
    head += ["val_ensemble_mpjpe_mm", "val_zero_velocity_mm", "seconds", "samples_per_s"]
    if heads:  # NLL per joint and frame, nats, densities in mm^-3
        head += [f"train_nll_m{k}" for k in ids] + [f"val_nll_m{k}" for k in ids]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in history:
            w.writerow([r["epoch"], r["steps"], f"{r['lr']:.6g}", *(f"{v:.3f}" for v in r["train_mpjpe_mm"]),
                        *(f"{v:.3f}" for v in r["val_mpjpe_mm"]), f"{r['val_ensemble_mpjpe_mm']:.3f}",
                        f"{r.get('val_zero_velocity_mm', float('nan')):.3f}",
                        f"{r['seconds']:.1f}", f"{r['samples_per_s']:.1f}",
                        *(f"{v:.3f}" for v in (r["train_nll"] + r["val_nll"] if heads else []))])  # fmt: skip
