"""Data-parallel training on ``torch.distributed``: several processes train one run, each on its share of
every batch, with DistributedDataParallel averaging their gradients (gloo on the CPU, NCCL on CUDA).

- Start: ``torchrun --nproc_per_node N -m detgn train ...`` (on several machines: torchrun's rendezvous
  flags, docs/TRAINING.md), or ``detgn train --nproc N``, which starts the same N processes on this
  machine (:func:`launch`, torch's elastic launcher, as ``torchrun --standalone``).
- :func:`train` is the entry point of a run: it starts the processes, or trains in this one (one of
  one, or one of several that torchrun started) with the loop of :mod:`detgn.train.loop`. Each
  process's rank, its share of every batch and its dropout stream: :mod:`detgn.train.processes`.
- Rank 0 alone writes the run folder (atomic checkpoints, ``metrics.csv``); every rank reads
  ``last.safetensors`` on ``--resume``, so the folder must be one every machine sees.
"""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

import torch

from detgn.config import ResolvedTrainConfig, TrainConfig
from detgn.train.checkpoint import check_run_folder, run_lock
from detgn.train.loop import check_config, train_process
from detgn.train.processes import Processes, launched, rank_seed, start, stop

__all__ = ["Processes", "launch", "launched", "rank_seed", "train"]


def train(cfg: TrainConfig) -> Path:
    """Train (or resume) the run in ``cfg.out``; returns the path of ``best.safetensors``. The data
    settings left at None take the dataset's defaults, and the run stores them resolved (config.json,
    last.safetensors), so a resume with or without the same explicit flags compares equal. With
    ``cfg.run.nproc > 1`` outside torchrun, starts that many processes here that train the run together
    (:func:`launch`); inside one of several, trains its share."""
    return train_resolved(cfg.resolve())


def train_resolved(cfg: ResolvedTrainConfig) -> Path:
    """:func:`train` of a config resolved at the entry (each launched process gets it so)."""
    check_config(cfg)
    # one writer per run folder: this process, or the launcher of its ranks (which are one writer)
    with contextlib.nullcontext() if launched() else run_lock(cfg.out):
        check_run_folder(cfg)
        if cfg.run.nproc > 1 and not launched():
            return launch(cfg)
        cfg, procs = start(cfg)
        try:
            return train_process(cfg, procs)
        finally:
            stop(procs)


def launch(cfg: ResolvedTrainConfig) -> Path:
    """Train ``cfg`` on ``cfg.run.nproc`` processes on this machine, started by torch's elastic launcher as
    ``torchrun --standalone --nproc_per_node`` starts them (a free local port, no restarts); each runs
    :func:`train_resolved`. Returns rank 0's result, the run's ``best.safetensors``."""
    from torch.distributed.launcher.api import LaunchConfig, elastic_launch

    if cfg.device.startswith("cuda") and cfg.run.nproc > torch.cuda.device_count():
        raise ValueError(
            f"--nproc {cfg.run.nproc}: one CUDA device a process, torch finds {torch.cuda.device_count()}"
        )
    config = LaunchConfig(
        min_nodes=1,
        max_nodes=1,
        nproc_per_node=cfg.run.nproc,
        run_id=f"detgn-{uuid.uuid4().hex}",
        rdzv_backend="c10d",
        rdzv_endpoint="localhost:0",
        max_restarts=0,
        start_method="spawn",
    )
    return elastic_launch(config, _worker)(cfg)[0]


def _worker(cfg: ResolvedTrainConfig) -> Path:
    """What each launched process runs (a module-level function: the spawned processes import it)."""
    return train_resolved(cfg)
