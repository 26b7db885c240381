"""A run folder and its checkpoint format: what a training run writes, how it resumes, and the checks
that keep one run from overwriting another.

After every epoch a run folder holds (:data:`RUN_FILES`, besides ``config.json``):

- ``last.safetensors``, the epoch's commit (:class:`Checkpoint`): tensors ``model/<name>`` (the
  weights now), ``best/<name>`` (each member's weights at its best epoch), ``optim/<name>/<key>``
  (Adam's ``step``, ``exp_avg`` and ``exp_avg_sq`` of each trainable parameter), ``rng/torch``
  (the CPU generator: the dropout stream) and, from a run on CUDA, ``rng/cuda`` (its generator: the
  dropout stream there); from a data-parallel run, ``rng/rank<r>/torch`` (and ``rng/rank<r>/cuda``)
  for each rank ``r >= 1`` (:mod:`detgn.train.distributed`; rank 0's are ``rng/torch``); metadata
  ``state``, the JSON object ``{"state": {"epoch", "steps", "best", "best_epoch", "stale"}, "history":
  [one object per epoch], "train_config": {the settings a resume must match}}`` (:class:`TrainState`,
  :class:`EpochRow`);
- ``best.safetensors``: the best weights as an ensemble file (:func:`detgn.model.io.save_ensemble`)
  whose ``info`` describes the run (:func:`run_info`) and each member's best epoch and score;
- ``metrics.csv``: one row per epoch (:func:`write_metrics`).

Both weight files get a SHA-256 sidecar ``NAME.sha256`` (:func:`detgn.model.io.atomic_save`), and
every file is written atomically (:func:`detgn.fileio.atomic_path`). ``last.safetensors`` is written
first: ``best.safetensors`` and ``metrics.csv`` follow from it and a resume rewrites them, so a kill
between the three files loses nothing.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import torch

from detgn.config import ResolvedTrainConfig, TrainConfig, TrainDataConfig
from detgn.fileio import atomic_path, write_json
from detgn.model.io import atomic_save, read_safetensors, save_ensemble
from detgn.model.tgn import TGN

RUN_FILES = ("best.safetensors", "last.safetensors", "metrics.csv")
"""What a run folder holds once an epoch has finished."""

NOT_COMPARED_ON_RESUME = (
    "resume", "overwrite", "epochs", "patience", "max_steps", "max_minutes", "threads", "out", "device",
    "nproc",
)  # fmt: skip
"""Settings a resumed run may change (when to stop; a run folder may be moved, to another device or
number of processes); all others must match the checkpoint's."""
_IGNORED_BY_GROUPED = ("val_protocol",)
"""Settings node-group datasets ignore (they validate on every window): not compared on resume."""
_BEFORE_THE_SETTING = {"uncertainty": "paper", "horizon_decay": 0.0, "dof_lr_scale": 1.0, "tails": "gaussian"}
"""Settings whose default changed after they were added: what a checkpoint that lacks them ran with."""
_ADAM_KEYS = ("step", "exp_avg", "exp_avg_sq")
"""Adam's state per parameter, as ``torch.optim.Adam`` names it."""


@dataclass(frozen=True)
class EpochRow:
    """One epoch's results: a row of ``metrics.csv`` and of the history in ``last.safetensors``. Per-member
    tuples are in the order of the run's member ids; every MPJPE is averaged over the T future frames."""

    epoch: int
    """Epochs finished, counting this one (1-based)."""
    steps: int
    """Optimiser steps taken by the end of this epoch, over the whole run."""
    lr: float
    """The learning rate of the epoch's last step."""
    train_mpjpe_mm: tuple[float, ...]
    """Per member: the mean MPJPE (mm) of its training steps in this epoch (augmented windows)."""
    val_mpjpe_mm: tuple[float, ...]
    """Per member: the MPJPE (mm) on the validation windows after the epoch."""
    val_ensemble_mpjpe_mm: float
    """The MPJPE (mm) of the members' mean forecast on the validation windows."""
    val_zero_velocity_mm: float | None
    """The zero-velocity baseline's MPJPE (mm) on the same windows (None: a checkpoint from before
    the column; ``nan`` in the CSV)."""
    seconds: float
    """Wall-clock seconds of the epoch's training steps (validation excluded)."""
    samples_per_s: float
    """Training windows per second, all members counted."""
    train_nll: tuple[float, ...] | None = None
    """With covariance heads, per member: the mean training NLL per joint and frame (nats, densities
    in mm^-3, without the temporal correlation's term); else None."""
    val_nll: tuple[float, ...] | None = None
    """With covariance heads, per member: the validation NLL per joint and frame (nats, densities in
    mm^-3); else None."""

    def to_json(self) -> dict:
        """The row as stored in ``last.safetensors`` (lists for tuples; absent fields left out)."""
        row: dict = {"epoch": self.epoch, "steps": self.steps, "lr": self.lr}
        row.update(train_mpjpe_mm=list(self.train_mpjpe_mm), val_mpjpe_mm=list(self.val_mpjpe_mm))
        if self.train_nll is not None and self.val_nll is not None:
            row.update(train_nll=list(self.train_nll), val_nll=list(self.val_nll))
        row["val_ensemble_mpjpe_mm"] = self.val_ensemble_mpjpe_mm
        if self.val_zero_velocity_mm is not None:
            row["val_zero_velocity_mm"] = self.val_zero_velocity_mm
        row.update(seconds=self.seconds, samples_per_s=self.samples_per_s)
        return row

    @classmethod
    def from_json(cls, row: dict) -> EpochRow:
        """A row as :meth:`to_json` stored it."""
        per_member = {k: tuple(row[k]) for k in ("train_nll", "val_nll") if k in row}
        return cls(
            epoch=row["epoch"],
            steps=row["steps"],
            lr=row["lr"],
            train_mpjpe_mm=tuple(row["train_mpjpe_mm"]),
            val_mpjpe_mm=tuple(row["val_mpjpe_mm"]),
            val_ensemble_mpjpe_mm=row["val_ensemble_mpjpe_mm"],
            val_zero_velocity_mm=row.get("val_zero_velocity_mm"),
            seconds=row["seconds"],
            samples_per_s=row["samples_per_s"],
            **per_member,
        )


@dataclass(frozen=True)
class TrainState:
    """Where a run stands after an epoch: its progress, each member's best score and the epochs'
    rows. Per-member tuples are in the order of the run's member ids."""

    epoch: int
    """Epochs finished (the next epoch's 0-based index)."""
    steps: int
    """Optimiser steps taken over the whole run."""
    best: tuple[float, ...]
    """Per member: its best validation score so far (MPJPE in mm; the NLL with ``--heads-from``, whose
    mean is fixed), ``inf`` before the first epoch."""
    best_epoch: tuple[int, ...]
    """Per member: the 0-based epoch of that score, -1 before the first epoch."""
    stale: int
    """Epochs in a row in which no member improved (training stops at ``--patience``)."""
    history: tuple[EpochRow, ...] = ()
    """Every finished epoch's row, in order."""

    @classmethod
    def start(cls, members: int) -> TrainState:
        """The state of a run of ``members`` members before its first epoch."""
        return cls(epoch=0, steps=0, best=(math.inf,) * members, best_epoch=(-1,) * members, stale=0)

    def state_json(self) -> dict:
        """The progress as stored in ``last.safetensors`` (its ``state`` object, without the history)."""
        return {
            "epoch": self.epoch,
            "steps": self.steps,
            "best": list(self.best),
            "best_epoch": list(self.best_epoch),
            "stale": self.stale,
        }

    @classmethod
    def from_json(cls, state: dict, history: list[dict]) -> TrainState:
        """The state from ``last.safetensors``'s ``state`` and ``history`` objects."""
        return cls(
            epoch=state["epoch"],
            steps=state["steps"],
            best=tuple(state["best"]),
            best_epoch=tuple(state["best_epoch"]),
            stale=state["stale"],
            history=tuple(EpochRow.from_json(row) for row in history),
        )


@dataclass(frozen=True)
class Checkpoint:
    """Everything ``last.safetensors`` holds: a resume from it continues the run bit for bit."""

    state: TrainState
    """The run's progress after the epoch."""
    train_config: dict
    """The settings the run was trained with, as JSON values, without :data:`NOT_COMPARED_ON_RESUME`."""
    model: dict[str, torch.Tensor]
    """The weights after the epoch (``TGN.state_dict`` names)."""
    best: dict[str, torch.Tensor]
    """Each member's weights at its best epoch (the same names and shapes)."""
    optimizer: dict[str, torch.Tensor]
    """Adam's state: ``<parameter name>/<key>`` for the keys of :data:`_ADAM_KEYS`, per trainable
    parameter that has taken a step."""
    rng: torch.Tensor
    """torch's CPU generator state (``torch.get_rng_state``): the dropout stream."""
    cuda_rng: torch.Tensor | None = None
    """A run on CUDA: its device's generator state (``torch.cuda.get_rng_state``), the dropout stream
    there; None on the CPU."""
    ranks_rng: tuple[tuple[torch.Tensor, torch.Tensor | None], ...] = ()
    """A data-parallel run: ranks 1, 2, ...'s generator states, each the CPU's and (on CUDA) its
    device's, as ``rng`` and ``cuda_rng`` are rank 0's; ``()`` for one process."""

    @classmethod
    def capture(
        cls,
        state: TrainState,
        cfg: ResolvedTrainConfig,
        model: TGN,
        best: dict[str, torch.Tensor],
        opt: torch.optim.Adam,
        ranks_rng: tuple[tuple[torch.Tensor, torch.Tensor | None], ...] = (),
    ) -> Checkpoint:
        """The checkpoint of a run now: ``model`` and ``best`` as they are (not copied), Adam's state
        and the RNG's (the CPU's, and the model's CUDA device's) copied; ``ranks_rng``: the other
        ranks' (:meth:`detgn.train.processes.Processes.gather_rng`)."""
        optimizer = {}
        for name, p in model.named_parameters():
            held = opt.state.get(p, {})
            for key in _ADAM_KEYS:
                if key in held:
                    optimizer[f"{name}/{key}"] = torch.as_tensor(held[key]).clone()
        train_config = jsonable(cfg, exclude=NOT_COMPARED_ON_RESUME)
        device = model.device
        cuda_rng = torch.cuda.get_rng_state(device) if device.type == "cuda" else None
        rng = torch.get_rng_state()
        return cls(state, train_config, model.state_dict(), best, optimizer, rng, cuda_rng, ranks_rng)

    def restore(self, model: TGN, opt: torch.optim.Adam, rank: int = 0) -> bool:
        """Load the weights into ``model``, Adam's state into ``opt`` (on the model's device) and set
        torch's RNG state to rank ``rank``'s (and, on CUDA, the device's generator, if the run was on
        CUDA). Returns whether the checkpoint held that rank's state (False: a rank the run did not
        have, e.g. resumed on more processes; its RNG is left as it was)."""
        model.load_state_dict(self.model)
        device, saved = model.device, self.optimizer
        for name, p in model.named_parameters():
            if f"{name}/step" in saved:
                opt.state[p] = {key: saved[f"{name}/{key}"].to(device, copy=True) for key in _ADAM_KEYS}
        if rank > len(self.ranks_rng):
            return False
        rng, cuda_rng = (self.rng, self.cuda_rng) if rank == 0 else self.ranks_rng[rank - 1]
        torch.set_rng_state(rng)
        if cuda_rng is not None and device.type == "cuda":
            torch.cuda.set_rng_state(cuda_rng, device)
        return True


def read_checkpoint(path: Path) -> Checkpoint:
    """The :class:`Checkpoint` in ``path`` (a ``last.safetensors``), after its SHA-256 check
    (:func:`detgn.model.io.read_safetensors`: a damaged file is a ``CheckpointError``)."""
    tensors, meta = read_safetensors(path)
    saved = json.loads(meta["state"])

    def prefixed(prefix: str) -> dict[str, torch.Tensor]:
        return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}

    state = TrainState.from_json(saved["state"], saved["history"])
    weights = prefixed("model/"), prefixed("best/"), prefixed("optim/")
    ranks, r = [], 1
    while f"rng/rank{r}/torch" in tensors:
        ranks.append((tensors[f"rng/rank{r}/torch"], tensors.get(f"rng/rank{r}/cuda")))
        r += 1
    rng = tensors["rng/torch"], tensors.get("rng/cuda"), tuple(ranks)
    return Checkpoint(state, saved["train_config"], *weights, *rng)


def write_checkpoint(path: Path, ckpt: Checkpoint) -> None:
    """Write ``ckpt`` to ``path`` (a ``last.safetensors``) and its sidecar, atomically."""
    tensors = {f"model/{k}": v for k, v in ckpt.model.items()}
    tensors.update({f"best/{k}": v for k, v in ckpt.best.items()})
    tensors.update({f"optim/{k}": v for k, v in ckpt.optimizer.items()})
    tensors["rng/torch"] = ckpt.rng
    if ckpt.cuda_rng is not None:
        tensors["rng/cuda"] = ckpt.cuda_rng
    for r, (rng, cuda_rng) in enumerate(ckpt.ranks_rng, start=1):
        tensors[f"rng/rank{r}/torch"] = rng
        if cuda_rng is not None:
            tensors[f"rng/rank{r}/cuda"] = cuda_rng
    history = [row.to_json() for row in ckpt.state.history]
    saved = {"state": ckpt.state.state_json(), "history": history, "train_config": ckpt.train_config}
    atomic_save(tensors, path, {"state": json.dumps(saved)})


def check_resumable(path: Path, ckpt: Checkpoint, cfg: ResolvedTrainConfig) -> None:
    """Refuse (``ValueError`` naming the first setting) to resume ``ckpt``, read from ``path``, with
    settings other than it was trained with (:func:`resume_changes`)."""
    changed = resume_changes(ckpt.train_config, cfg)
    if changed:
        k, then, now = changed[0]
        raise ValueError(
            f"--resume: {path} was trained with {k} = {json.dumps(then)}, now "
            f"{json.dumps(now)}; resume with the same settings (or train into a new --out)"
        )


def resume_changes(saved: dict, cfg: ResolvedTrainConfig) -> list[tuple[str, object, object]]:
    """``(setting, checkpoint's value, now)`` for each compared setting of ``cfg`` (data settings left
    at None are the dataset's defaults) that differs from a checkpoint's ``train_config``
    (JSON values). Settings the checkpoint lacks (added later) count at their defaults
    (:data:`_BEFORE_THE_SETTING`); :data:`NOT_COMPARED_ON_RESUME` and, for node-group datasets, the
    settings they ignore are not compared."""
    if cfg.grouped:  # runs from before node-group datasets took parts stored Human3.6M's subjects here
        parts = {"train", "val", "test"}
        for key, default in (("train_subjects", ["train"]), ("val_subjects", ["val"])):
            if not set(saved.get(key) or ()) <= parts:
                saved = {**saved, key: default}
    skip = NOT_COMPARED_ON_RESUME + (_IGNORED_BY_GROUPED if cfg.grouped else ())
    compared = {k: v for k, v in saved.items() if k not in skip}
    # a default run on the same data: what a setting the checkpoint lacks ran at
    base = TrainConfig(data=TrainDataConfig(cfg.data.dataset, cfg.data.root)).resolve()
    defaults = {**jsonable(base, exclude=skip), **_BEFORE_THE_SETTING}
    compared = {**{k: v for k, v in defaults.items() if k not in compared}, **compared}
    now = jsonable(cfg, exclude=skip)
    return [(k, compared.get(k), now[k]) for k in now if compared.get(k) != now[k]]


def jsonable(cfg: ResolvedTrainConfig, exclude: tuple[str, ...] = ()) -> dict:
    """The config's flat settings as they read back from JSON (:meth:`ResolvedTrainConfig.to_json`),
    without ``exclude``."""
    return {k: v for k, v in cfg.to_json().items() if k not in exclude}


LOCK_FILE = ".lock"
"""The run folder's writer lock (``fcntl.flock``), holding the writer's process id."""


@contextlib.contextmanager
def run_lock(out: Path) -> Iterator[None]:
    """Hold the run folder ``out``'s writer lock while the body runs (the folder is made if needed); a second
    writer is refused with a ``ValueError`` naming the process that holds it. The kernel drops the lock
    with its holder, so a killed run leaves no stale lock."""
    import fcntl

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "another process"
            raise ValueError(
                f"--out {out}: another training writes this run folder (process {holder}); wait for it, "
                "or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def check_run_folder(cfg: ResolvedTrainConfig) -> None:
    """Refuse to replace a run: ``--out`` holding one needs ``--resume`` (with its ``last.safetensors``)
    or ``--overwrite``."""
    out = Path(cfg.out)
    held = [name for name in RUN_FILES if (out / name).exists()]
    if not held or cfg.run.overwrite:
        return
    if not cfg.run.resume:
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


def run_info(
    cfg: ResolvedTrainConfig,
    joint_names: Sequence[str],
    segments: Sequence[tuple[int, int]],
    fps: float,
    members: Sequence[int],
    validation: str,
    bone_range_mm: Sequence[Sequence[float]] | None = None,
) -> dict:
    """What ``best.safetensors`` says about a run besides the scores: the dataset, the predicted joints
    and their segments, the frame rate (Hz), the member ids, the unit of positions inside the network,
    the validation protocol, and where given each segment's length range in the training data (mm), the
    node groups and the ensemble the heads were fitted onto."""
    return {
        "dataset": cfg.data.dataset,
        "joints": list(joint_names),
        "segments": [list(pair) for pair in segments],
        "fps": fps,
        "members": list(members),
        "units_inside": "m",
        "validation": validation,
        **({"bone_range_mm": [list(r) for r in bone_range_mm]} if bone_range_mm is not None else {}),
        **({"groups": cfg.task.to_dict()} if cfg.grouped else {}),
        **({"heads_from": cfg.model.heads_from} if cfg.model.heads_from else {}),
    }


def last_checkpoint(out: Path) -> Path:
    """The ``last.safetensors`` of run folder ``out``: the checkpoint a resume reads."""
    return Path(out) / "last.safetensors"


def resumes(cfg: ResolvedTrainConfig) -> bool:
    """Whether ``detgn train`` with ``cfg`` continues a run: ``--resume`` and a checkpoint in ``--out``
    (``--resume`` on a folder without one starts fresh)."""
    return cfg.run.resume and last_checkpoint(cfg.out).exists()


@dataclass(frozen=True)
class RunFolder:
    """A run's folder (``--out``) and what its ``best.safetensors`` says about the run."""

    path: Path
    """The folder."""
    info: dict
    """The run's description (:func:`run_info`); its ``members`` name the per-member columns."""
    selected_on: str
    """The score that selects each member's best epoch, an :class:`EpochRow` field: ``val_mpjpe_mm``,
    or ``val_nll`` when fitting heads onto a fixed mean (``--heads-from``)."""

    @property
    def last(self) -> Path:
        """``last.safetensors``, the checkpoint a resume reads."""
        return last_checkpoint(self.path)

    def write_config(self, cfg: ResolvedTrainConfig, model: TGN) -> None:
        """``config.json``: the resolved training settings, the network's config and its size."""
        resolved = {
            "train": jsonable(cfg),
            "model": model.cfg.to_dict(),
            "parameters_per_member": model.parameters_per_member(),
        }
        write_json(self.path / "config.json", resolved)

    def commit(self, ckpt: Checkpoint, model: TGN) -> None:
        """Commit an epoch: ``last.safetensors``, then :meth:`write_results`."""
        write_checkpoint(self.last, ckpt)
        self.write_results(ckpt, model)

    def write_results(self, ckpt: Checkpoint, model: TGN) -> None:
        """What follows from ``last.safetensors``: ``best.safetensors`` (``ckpt``'s best weights under
        ``model``'s config; the info with each member's best epoch and score) and ``metrics.csv``."""
        state = ckpt.state
        info = {**self.info, "best_epoch": list(state.best_epoch), self.selected_on: list(state.best)}
        save_ensemble(model, self.path / "best.safetensors", info, state=ckpt.best)
        write_metrics(self.path / "metrics.csv", state.history, self.info["members"])


def write_metrics(path: Path, history: Sequence[EpochRow], members: Sequence[int]) -> None:
    """``metrics.csv``: a header, then one row per epoch; per-member columns end in ``_m<id>``. With
    covariance heads the NLL columns (per joint and frame, nats, densities in mm^-3) come last."""
    heads = bool(history) and history[0].val_nll is not None
    head = ["epoch", "steps", "lr"]
    head += [f"train_mpjpe_mm_m{k}" for k in members] + [f"val_mpjpe_mm_m{k}" for k in members]
    head += ["val_ensemble_mpjpe_mm", "val_zero_velocity_mm", "seconds", "samples_per_s"]
    if heads:
        head += [f"train_nll_m{k}" for k in members] + [f"val_nll_m{k}" for k in members]
    with atomic_path(path) as tmp, tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in history:
            zero_velocity = math.nan if r.val_zero_velocity_mm is None else r.val_zero_velocity_mm
            mm = [*r.train_mpjpe_mm, *r.val_mpjpe_mm, r.val_ensemble_mpjpe_mm, zero_velocity]
            nll = [*r.train_nll, *r.val_nll] if heads and r.train_nll and r.val_nll else []
            cells = [r.epoch, r.steps, f"{r.lr:.6g}", *(f"{v:.3f}" for v in mm)]
            cells += [f"{r.seconds:.1f}", f"{r.samples_per_s:.1f}", *(f"{v:.3f}" for v in nll)]
            w.writerow(cells)
