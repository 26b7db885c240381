"""Training DE-TGN (``detgn train``): :func:`train` (:mod:`detgn.train.distributed`: in this process or on
several) runs the loop (:mod:`detgn.train.loop`) over the
training windows (:mod:`detgn.train.windows`), one :class:`TrainStep` at a time (:mod:`detgn.train.step`,
losses in :mod:`detgn.train.losses`), validates every epoch (:mod:`detgn.train.validation`) and commits
a typed :class:`TrainState` to the run folder (:mod:`detgn.train.checkpoint`); the members' initial
weights come from :mod:`detgn.train.members`."""

from detgn.config import ResolvedTrainConfig, TrainConfig  # re-exported: they need no torch
from detgn.train.checkpoint import (
    RUN_FILES,
    Checkpoint,
    EpochRow,
    RunFolder,
    TrainState,
    check_run_folder,
    read_checkpoint,
    remove_orphans,
    resume_changes,
)
from detgn.train.distributed import train
from detgn.train.loop import check_config
from detgn.train.losses import MM3_PER_M3_NATS, forecast_loss, horizon_weights, mpjpe_loss, nll_loss
from detgn.train.members import heads_onto, init_members, member_ids, model_config
from detgn.train.step import TrainStep, learning_rate
from detgn.train.validation import Validation
from detgn.train.windows import Augmentation, TrainingWindows, epoch_order

__all__ = [
    "MM3_PER_M3_NATS",
    "RUN_FILES",
    "Augmentation",
    "Checkpoint",
    "EpochRow",
    "ResolvedTrainConfig",
    "RunFolder",
    "TrainConfig",
    "TrainState",
    "TrainStep",
    "TrainingWindows",
    "Validation",
    "check_config",
    "check_run_folder",
    "epoch_order",
    "forecast_loss",
    "heads_onto",
    "horizon_weights",
    "init_members",
    "learning_rate",
    "member_ids",
    "model_config",
    "mpjpe_loss",
    "nll_loss",
    "read_checkpoint",
    "remove_orphans",
    "resume_changes",
    "train",
]
