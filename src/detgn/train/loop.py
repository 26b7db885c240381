"""The training loop: all members in one batched pass, per-member data order, early stopping on
validation MPJPE, atomic checkpoints every epoch and bit-for-bit resume (:mod:`detgn.train.checkpoint`).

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

The run trains on ``--device`` (:func:`detgn.config.resolve_device`): the members are initialised on the
CPU and moved there, each batch is drawn and augmented on the CPU and moved there, and validation runs
there. A resume may change the device (``device`` is not compared); bit-for-bit continuation holds on
the device the run was on.

With several processes (``torchrun``, or ``--nproc``: :mod:`detgn.train.distributed`) each trains on its
share of every batch and validates every W-th chunk of the validation windows; rank 0 alone writes the
run folder and prints. One process runs exactly the code path it ran before (no process group).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from detgn import checks
from detgn.config import ResolvedTrainConfig
from detgn.data.datasets import GroupTask
from detgn.model.ensemble import MM_PER_M
from detgn.model.tgn import TGN
from detgn.train import processes
from detgn.train.checkpoint import (
    Checkpoint,
    EpochRow,
    RunFolder,
    TrainState,
    check_resumable,
    read_checkpoint,
    remove_orphans,
    resumes,
    run_info,
)
from detgn.train.losses import MM3_PER_M3_NATS
from detgn.train.members import (
    heads_onto,
    init_members,
    member_ids,
    model_config,
    start_heads_at_errors,
)
from detgn.train.step import TrainStep, learning_rate
from detgn.train.validation import Validation
from detgn.train.windows import Augmentation, TrainingWindows, epoch_order

HEADS_SCALE_WINDOWS = 1024
"""Training windows whose errors set the scale that heads fitted onto trained means start from."""


def check_config(cfg: ResolvedTrainConfig) -> None:
    """Refuse settings no run can use, before any data is read (``ValueError`` naming the flag); the
    data settings left at None are checked at the dataset's defaults (:meth:`TrainConfig.resolve`)."""
    d, m, o, r = cfg.data, cfg.model, cfg.optim, cfg.run
    for flag, value, low in (
        ("--input-frames", m.input_frames, 1), ("--output-frames", m.output_frames, 1),
        ("--members", m.members, 1), ("--member", m.member, 0), ("--batch-size", o.batch_size, 1),
        ("--epochs", o.epochs, 1), ("--samples-per-epoch", o.samples_per_epoch, 0),
        ("--stride", d.stride, 1), ("--val-stride", d.val_stride, 1), ("--threads", r.threads, 0),
        ("--warmup-steps", o.warmup_steps, 0), ("--max-steps", r.max_steps, 0), ("--nproc", r.nproc, 1),
    ):  # fmt: skip
        checks.at_least(flag, value, low)
    for flag, rate in (("--lr", cfg.optim.lr), ("--dof-lr-scale", cfg.optim.dof_lr_scale)):
        if rate <= 0:
            raise ValueError(f"{flag} {rate}: must be positive")
    if cfg.optim.batch_size % cfg.run.nproc:
        raise ValueError(
            f"--batch-size {cfg.optim.batch_size}: must be a multiple of --nproc {cfg.run.nproc}"
        )
    if cfg.model.member is not None and not cfg.model.heads_from and cfg.model.member >= cfg.model.members:
        raise ValueError(f"--member {cfg.model.member}: the ensemble has --members {cfg.model.members}")
    checks.dataset_root("--root", cfg.data.root)
    asked = cfg.requested_task
    fps = None if asked.fps == GroupTask.fps else asked.fps  # its default: not given
    checks.group_flags(cfg.data.dataset, {"--target": asked.target, "--context": asked.context, "--fps": fps})
    checks.subjects("--train-subjects", cfg.data.dataset, cfg.data.train_subjects, cfg.data.root)
    checks.subjects("--val-subjects", cfg.data.dataset, cfg.data.val_subjects, cfg.data.root)


def train_process(cfg: ResolvedTrainConfig, procs: processes.Processes) -> Path:
    """Train (or resume) the run in ``cfg.out`` in this process, rank ``procs.rank`` of ``procs.world``
    (:func:`detgn.train.processes.start` made them; ``cfg`` resolved, checked and its folder locked);
    returns the path of ``best.safetensors``."""
    if cfg.run.threads:
        torch.set_num_threads(cfg.run.threads)
    out = Path(cfg.out)
    if procs.main:
        out.mkdir(parents=True, exist_ok=True)
        for orphan in remove_orphans(out):
            print(f"removed {orphan} (left by a killed run)")
    with processes.builder_first(procs):  # the training frames' cache entry, built once per machine
        data = TrainingWindows(cfg)
    val = Validation(cfg, data.context_joints)
    resuming = resumes(cfg)
    model, ids = _members(cfg, data, fresh=not resuming)
    model.to(cfg.device)  # initialised on the CPU, so a member's weights do not depend on the device
    train_step = _train_step(cfg, model, procs)
    augment = Augmentation(cfg, data, ids) if cfg.optim.augment else None
    total_steps = (cfg.optim.samples_per_epoch or len(data.starts)) // cfg.optim.batch_size * cfg.optim.epochs
    info = run_info(cfg, data.joint_names, data.segments, data.fps, ids, val.protocol, data.bone_range_mm())
    run = RunFolder(out, info, "val_nll" if cfg.model.heads_from else "val_mpjpe_mm")
    state, best = _start_or_resume(cfg, run, model, train_step.opt, procs, resuming)
    procs.check_same("the steps taken before", state.steps, model.device)
    if procs.main:
        run.write_config(cfg, model)
        _print_start(cfg, data, val, model, ids, procs)

    while (
        state.epoch < cfg.optim.epochs and state.stale < cfg.optim.patience and not _out_of_time(cfg, state)
    ):
        epoch = state.epoch
        order = epoch_order(cfg, len(data.starts), epoch, ids, data.weights)
        draws = augment.draws(len(order), epoch) if augment else {}
        if cfg.run.max_steps:
            order = order[: max(cfg.run.max_steps - state.steps, 0)]
        order, draws = procs.shard(order), {k: procs.shard(v) for k, v in draws.items()}  # this rank's
        t0 = time.perf_counter()
        train_mm, train_nll = _train_epoch(
            cfg, data, train_step, augment, order, draws, state, total_steps, procs
        )
        seconds = time.perf_counter() - t0
        steps = state.steps + len(order)
        members_mm, ensemble_mm, members_nll = val.scores(model, cfg.run.bf16, procs=procs)
        heads = model.cfg.covariance_heads
        row = EpochRow(
            epoch=epoch + 1,
            steps=steps,
            lr=learning_rate(cfg.optim, epoch, max(steps - 1, 0), total_steps),
            train_mpjpe_mm=_floats(train_mm),
            val_mpjpe_mm=_floats(members_mm),
            val_ensemble_mpjpe_mm=float(ensemble_mm),
            val_zero_velocity_mm=val.zero_velocity_mm,
            seconds=seconds,
            samples_per_s=len(order) * cfg.optim.batch_size * len(ids) / max(seconds, 1e-9),
            train_nll=_floats(train_nll) if heads else None,
            val_nll=_floats(members_nll) if heads else None,
        )
        score = members_nll if run.selected_on == "val_nll" else members_mm
        state = _keep_improved(state, score, epoch, model, best)
        state = replace(state, epoch=epoch + 1, steps=steps, history=(*state.history, row))
        ranks_rng = procs.gather_rng(model.device)
        if procs.main:
            run.commit(Checkpoint.capture(state, cfg, model, best, train_step.opt, ranks_rng), model)
            _print_epoch(row)
        if cfg.run.max_steps and state.steps >= cfg.run.max_steps:
            break
    if procs.main:
        print(training_summary(cfg, state, ids, run.selected_on, out))
    return out / "best.safetensors"


def _train_step(cfg: ResolvedTrainConfig, model: TGN, procs: processes.Processes) -> TrainStep:
    """The optimiser step of ``model`` with the run's losses, precision and compilation."""
    return TrainStep(
        model,
        cfg.optim.lr,
        cfg.run.bf16,
        compile=cfg.run.compile,
        nll_weight=cfg.optim.nll_weight,
        nll_mean_gradient=cfg.optim.nll_mean_gradient,
        horizon_decay=cfg.optim.horizon_decay,
        velocity_weight=cfg.optim.velocity_weight,
        dof_lr_scale=cfg.optim.dof_lr_scale,
        data_parallel=procs.parallel,
    )


def training_summary(
    cfg: ResolvedTrainConfig, state: TrainState, ids: list[int], selected_on: str, out: Path
) -> str:
    """What a finished (or stopped) run did, in a few lines: the epochs run and why it stopped, each
    member's kept epoch and its validation score, and the files written."""
    if state.stale >= cfg.optim.patience:
        why = f"early stop: no member improved for {cfg.optim.patience} epochs (--patience)"
    elif _out_of_time(cfg, state):
        why = f"time budget reached (--max-minutes {cfg.run.max_minutes:g})"
    elif cfg.run.max_steps and state.steps >= cfg.run.max_steps:
        why = f"--max-steps {cfg.run.max_steps} reached"
    else:
        why = "every epoch run (--epochs)"
    unit = "nats (validation NLL)" if selected_on == "val_nll" else "mm (validation MPJPE)"
    kept = ", ".join(
        f"member {k}: epoch {e + 1} ({b:.3f})"
        for k, e, b in zip(ids, state.best_epoch, state.best, strict=True)
    )
    files = ", ".join(
        str(out / f) for f in ("best.safetensors", "last.safetensors", "metrics.csv", "config.json")
    )
    return (
        f"training done: {state.epoch} of {cfg.optim.epochs} epochs, {state.steps} steps; {why}\n"
        f"kept (best {unit}): {kept}\nwrote {files}"
    )


def _out_of_time(cfg: ResolvedTrainConfig, state: TrainState) -> bool:
    """Whether the run has spent ``--max-minutes`` of training time (its epochs' seconds)."""
    return cfg.run.max_minutes > 0 and sum(row.seconds for row in state.history) >= cfg.run.max_minutes * 60


def _members(cfg: ResolvedTrainConfig, data: TrainingWindows, fresh: bool) -> tuple[TGN, list[int]]:
    """The ensemble to train, initialised (fresh, or the heads onto ``--heads-from``), and its member ids.
    ``fresh``: the run starts here (a resumed one loads its weights over these, so the heads' starting
    scale is not measured)."""
    if cfg.model.heads_from:
        model, ids = heads_onto(cfg, data.joints, data.context_joints)
        if not fresh:
            return model, ids
        # the members' errors on training windows drawn from the seed alone: the same on every rank
        pick = np.random.default_rng([cfg.run.seed, 7]).permutation(len(data.starts))[:HEADS_SCALE_WINDOWS]
        start_heads_at_errors(model, data.batch(data.starts[np.sort(pick)]))
        return model, ids
    scale = round(data.motion_scale(cfg.model.input_frames), 3)
    ids = member_ids(cfg.model)
    return init_members(model_config(cfg, data.joints, scale, data.context_joints), cfg.run.seed, ids), ids


def _start_or_resume(
    cfg: ResolvedTrainConfig,
    run: RunFolder,
    model: TGN,
    opt: torch.optim.Adam,
    procs: processes.Processes,
    resuming: bool,
) -> tuple[TrainState, dict[str, torch.Tensor]]:
    """The state to start from and each member's best weights: when ``resuming`` (:func:`resumes`), the
    run's ``last.safetensors`` loaded into ``model``, ``opt`` and torch's RNG (this rank's);
    else a fresh state, the initial weights, and the dropout stream seeded from ``cfg.run.seed`` (and the
    rank, :func:`detgn.train.processes.rank_seed`)."""
    if not resuming:
        torch.manual_seed(processes.rank_seed(cfg.run.seed, procs.rank))  # the dropout stream
        initial = {k: v.clone() for k, v in model.state_dict().items()}
        return TrainState.start(len(run.info["members"])), initial
    ckpt = read_checkpoint(run.last)
    check_resumable(run.last, ckpt, cfg)
    if not ckpt.restore(model, opt, procs.rank):  # a rank the run did not have
        torch.manual_seed(processes.rank_seed(cfg.run.seed, procs.rank))
    if procs.main:
        print(f"resumed {run.path} at epoch {ckpt.state.epoch} ({ckpt.state.steps} steps)")
        # a kill after last.safetensors but before best.safetensors or metrics.csv: complete the epoch
        run.write_results(ckpt, model)
    return ckpt.state, ckpt.best


def _train_epoch(
    cfg: ResolvedTrainConfig,
    data: TrainingWindows,
    train_step: TrainStep,
    augment: Augmentation | None,
    order: np.ndarray,
    draws: dict[str, np.ndarray],
    state: TrainState,
    total_steps: int,
    procs: processes.Processes,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run the ``(steps, B, M)`` window indices ``order`` of epoch ``state.epoch`` (with the step's
    augmentation ``draws``, drawn on the CPU; the windows then go to the model's device; with several
    processes this rank's share of each batch); returns the ``(M,)`` mean training MPJPE (mm) and, with
    covariance heads, NLL (nats, densities in mm^-3) of its steps (over all processes), on that
    device."""
    model, members = train_step.model, order.shape[-1]
    model.train()
    loss_sum, nll_sum = (torch.zeros(members, device=model.device) for _ in range(2))
    total, desc = len(order) * cfg.optim.batch_size * members, f"epoch {state.epoch + 1}/{cfg.optim.epochs}"
    bar = tqdm(
        total=total, unit="sample", unit_scale=True, leave=False, desc=desc, mininterval=1.0,
        disable=not procs.main,
    )  # fmt: skip
    for i, step_idx in enumerate(order):
        lr = learning_rate(cfg.optim, state.epoch, state.steps + i, total_steps)
        for group in train_step.opt.param_groups:
            group["lr"] = lr * group["lr_scale"]
        win = data.batch(data.starts[step_idx])  # (B, M, L, C)
        if augment:
            win = augment(win, {k: v[i] for k, v in draws.items()})
        win = win.to(model.device)
        obs, fut = (
            win[:, :, : cfg.model.input_frames],
            win[:, :, cfg.model.input_frames :, : model.cfg.human_nodes],
        )
        losses, nll = train_step(obs, fut)
        loss_sum += losses
        if nll is not None:
            nll_sum += nll
        bar.update(cfg.optim.batch_size * members)
        bar.set_postfix(mpjpe_mm=f"{float(losses.mean()) * MM_PER_M:.1f}", refresh=False)
    bar.close()
    steps = max(len(order), 1)
    loss_sum, nll_sum = procs.mean(loss_sum), procs.mean(nll_sum)
    return loss_sum / steps * MM_PER_M, nll_sum / steps + MM3_PER_M3_NATS


def _keep_improved(
    state: TrainState, score: np.ndarray, epoch: int, model: TGN, best: dict[str, torch.Tensor]
) -> TrainState:
    """Copy the weights of each member whose ``(M,)`` validation ``score`` beats its best into ``best``,
    and return the state with the new best scores, their ``epoch`` and the count of stale epochs."""
    scores, epochs = list(state.best), list(state.best_epoch)
    improved = [i for i in range(len(scores)) if score[i] < scores[i]]
    for i in improved:
        scores[i], epochs[i] = float(score[i]), epoch
        for name, v in model.state_dict().items():
            best[name][i] = v[i]
    stale = 0 if improved else state.stale + 1
    return replace(state, best=tuple(scores), best_epoch=tuple(epochs), stale=stale)


def _floats(values: np.ndarray | torch.Tensor) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _print_start(
    cfg: ResolvedTrainConfig,
    data: TrainingWindows,
    val: Validation,
    model: TGN,
    ids: list[int],
    procs: processes.Processes,
) -> None:
    print(f"{len(data.starts)} training windows (files skipped: {data.skipped or 'none'})")
    print(
        f"validation: {val.protocol}; zero velocity there: {val.zero_velocity_mm:.2f} mm (mean over T frames)"
    )
    size = f"{model.parameters_per_member():,} parameters each"
    flags = f"bf16 {cfg.run.bf16}, compile {cfg.run.compile}, device {cfg.device}"
    if procs.parallel:
        flags += (
            f", {procs.world} processes of {cfg.optim.batch_size // procs.world} windows a member and step"
        )
    print(f"members {ids}, {size}, preset {cfg.model.preset}, {flags}")


def _print_epoch(row: EpochRow) -> None:
    val_nll = "" if row.val_nll is None else f", val NLL {' '.join(f'{v:.2f}' for v in row.val_nll)}"
    print(
        f"epoch {row.epoch}: train {np.mean(row.train_mpjpe_mm):.1f} mm, val members "
        f"{' '.join(f'{v:.1f}' for v in row.val_mpjpe_mm)} mm, ensemble {row.val_ensemble_mpjpe_mm:.1f} mm"
        f"{val_nll}, {row.samples_per_s:.0f} samples/s, {row.seconds:.0f} s"
    )
