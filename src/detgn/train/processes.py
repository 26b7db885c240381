"""This process's place in a data-parallel run and the process-group steps the training loop takes.

- Each process reads its rank from torchrun's environment (:class:`Processes`). ``--batch-size B`` stays
  the global batch of each member: the epoch's ``(steps, B, M)`` order is drawn as in one process, from
  ``(seed, member, epoch)``, and rank ``r`` takes windows ``r B / W`` to ``(r + 1) B / W`` of every step
  (:meth:`Processes.shard`), so W processes compute the one-process gradients up to floating-point
  reduction order (without dropout, whose masks each rank draws for its own windows).
- :func:`start` joins the process group (gloo on the CPU, NCCL on CUDA) and :func:`stop` leaves it;
  :func:`data_parallel` wraps the model in DistributedDataParallel, which averages the gradients.
- Rank ``r``'s dropout stream is seeded from :func:`rank_seed` and its state is kept in the checkpoint.
- The training frames' cache entry is built by each machine's local rank 0 while the other processes
  there wait (:func:`builder_first`), then memory-mapped by all: the page cache holds one copy.

One process is rank 0 of 1: every step here is then a no-op. Starting the processes is
:mod:`detgn.train.distributed`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from datetime import timedelta
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from detgn.config import ResolvedTrainConfig

if TYPE_CHECKING:
    from detgn.model.tgn import TGN

BUILD_TIMEOUT = timedelta(hours=24)
"""How long processes wait for their machine's local rank 0 to build the training frames' cache entry."""


def rank_seed(seed: int, rank: int) -> int:
    """The seed of rank ``rank``'s dropout stream: ``seed`` itself for rank 0 (as in one process)."""
    return seed if rank == 0 else int(np.random.SeedSequence([seed, rank]).generate_state(1)[0])


@dataclass(frozen=True)
class Processes:
    """This process's place in a data-parallel run (one process: rank 0 of 1)."""

    rank: int = 0
    """Its rank among all processes (0 writes the run folder)."""
    world: int = 1
    """Processes in the run, on every machine (torchrun's ``WORLD_SIZE``)."""
    local_rank: int = 0
    """Its rank on this machine (its CUDA device's index)."""
    local_world: int = 1
    """Processes on this machine."""
    build_group: Any = field(default=None, repr=False, compare=False)
    """A gloo group with a long timeout (:data:`BUILD_TIMEOUT`) for :func:`builder_first`."""
    joined_here: bool = False
    """Whether :func:`start` joined the default process group (then :func:`stop` leaves it); False where
    the caller's program had joined it already."""

    @classmethod
    def from_environment(cls) -> Processes:
        """The ranks torchrun (or :func:`detgn.train.distributed.launch`) put in the environment; none or
        ``WORLD_SIZE=1``: one process."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        if world <= 1:
            return cls()
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
        return cls(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")), local_world)

    @property
    def main(self) -> bool:
        """Whether this process writes the run folder and prints (rank 0)."""
        return self.rank == 0

    @property
    def parallel(self) -> bool:
        """Whether the run has more than one process."""
        return self.world > 1

    def shard(self, steps: np.ndarray) -> np.ndarray:
        """This rank's windows of a ``(steps, B, M)`` array: ``(steps, B / W, M)``, its contiguous share of
        each step's global batch (the whole array in one process)."""
        if not self.parallel:
            return steps
        b = steps.shape[1] // self.world
        return steps[:, self.rank * b : (self.rank + 1) * b]

    def sum(self, values: torch.Tensor) -> torch.Tensor:
        """``values`` summed over the processes (in place; on the model's device); one process: as is."""
        if self.parallel:
            torch.distributed.all_reduce(values)
        return values

    def mean(self, values: torch.Tensor) -> torch.Tensor:
        """``values`` averaged over the processes (in place); one process: as is."""
        return self.sum(values).div_(self.world) if self.parallel else values

    def check_same(self, what: str, value: int, device: torch.device) -> None:
        """Refuse (``RuntimeError``) to go on when the processes disagree on ``value``."""
        if not self.parallel:
            return
        both = torch.tensor([value, -value], dtype=torch.int64, device=device)
        torch.distributed.all_reduce(both, op=torch.distributed.ReduceOp.MAX)
        if int(both[0]) != -int(both[1]):
            raise RuntimeError(
                f"the processes disagree on {what} ({-int(both[1])} to {int(both[0])}): is --out a folder "
                "that every machine sees?"
            )

    def gather_rng(self, device: torch.device) -> tuple[tuple[torch.Tensor, torch.Tensor | None], ...]:
        """Ranks 1 to W - 1's generator states, on every rank: each one's CPU state and, on CUDA, its
        device's (the dropout streams, for rank 0's checkpoint); ``()`` in one process."""
        if not self.parallel:
            return ()
        own = [torch.get_rng_state()]
        if device.type == "cuda":
            own.append(torch.cuda.get_rng_state(device))
        flat = torch.cat(own).to(device)
        every = [torch.empty_like(flat) for _ in range(self.world)]
        torch.distributed.all_gather(every, flat)
        n = len(own[0])
        cuda = device.type == "cuda"
        return tuple((s[:n].cpu(), s[n:].cpu() if cuda else None) for s in every[1:])


def launched() -> bool:
    """Whether this process is one of several that torchrun (or :func:`detgn.train.distributed.launch`)
    started."""
    return Processes.from_environment().parallel


def start(cfg: ResolvedTrainConfig) -> tuple[ResolvedTrainConfig, Processes]:
    """Join the run's process group (several processes: gloo on the CPU, NCCL on CUDA; unless the
    program has joined one already) and return the config this process trains with and its place.
    Several processes: ``device`` becomes this machine's CUDA device ``LOCAL_RANK`` (cuda runs),
    ``nproc`` the run's processes on every machine, and with ``--threads 0`` on the CPU (and no
    ``OMP_NUM_THREADS`` set, as torchrun sets it) each process takes its share of this machine's cores.
    One process: ``cfg`` unchanged and no group.

    Raises:
        ValueError: ``--batch-size`` not a multiple of the processes; ``--nproc`` other than torchrun's
            processes on this machine; ``--device cuda:N`` with several processes.
    """
    procs = Processes.from_environment()
    if not procs.parallel:
        return cfg, procs
    if cfg.run.nproc > 1 and cfg.run.nproc != procs.local_world:
        raise ValueError(
            f"--nproc {cfg.run.nproc}: torchrun started {procs.local_world} processes on this machine"
        )
    if cfg.optim.batch_size % procs.world:
        raise ValueError(
            f"--batch-size {cfg.optim.batch_size}: must be a multiple of the {procs.world} processes (each "
            "takes an equal share of every batch)"
        )
    cuda = cfg.device.startswith("cuda")
    if cuda and ":" in cfg.device:
        raise ValueError(
            f"--device {cfg.device}: with several processes each takes cuda:LOCAL_RANK; use cuda"
        )
    device = f"cuda:{procs.local_rank}" if cuda else cfg.device
    if cuda:
        if procs.local_rank >= torch.cuda.device_count():
            raise ValueError(
                f"{procs.local_world} processes on this machine, {torch.cuda.device_count()} CUDA devices"
            )
        torch.cuda.set_device(device)
    elif not cfg.run.threads and "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(max(1, len(os.sched_getaffinity(0)) // procs.local_world))
    joined_here = not torch.distributed.is_initialized()
    if joined_here:
        backend = "nccl" if cuda else "gloo"
        torch.distributed.init_process_group(backend, device_id=torch.device(device) if cuda else None)
    build_group = torch.distributed.new_group(backend="gloo", timeout=BUILD_TIMEOUT)
    procs = replace(procs, build_group=build_group, joined_here=joined_here)
    return cfg.replace_run(device=device, nproc=procs.world), procs


def stop(procs: Processes) -> None:
    """Leave the process group if :func:`start` joined it (one process: nothing)."""
    if procs.joined_here and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


@contextmanager
def builder_first(procs: Processes) -> Iterator[None]:
    """Run the block on each machine's local rank 0 first, then on its other processes (so that they
    find the cache entry it wrote); one process: just the block."""
    if procs.parallel and procs.local_rank:
        torch.distributed.barrier(group=procs.build_group)
    yield
    if procs.parallel and not procs.local_rank:
        torch.distributed.barrier(group=procs.build_group)


class _Predict(torch.nn.Module):
    """``TGN.predict`` as a module's forward: DistributedDataParallel averages the gradients of what its
    forward runs."""

    def __init__(self, model: TGN) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, observed: torch.Tensor, detach_heads: bool = False
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        return self.model.predict(observed, detach_heads=detach_heads)


def data_parallel(model: TGN) -> torch.nn.Module:
    """``model.predict`` (all members batched) wrapped in DistributedDataParallel: called like it, and
    its backward pass averages every trainable parameter's gradient over the processes. The buffers
    (DCT matrices, input scales) are constants: made equal once, not on every step."""
    cuda = model.device.type == "cuda"
    ids = [model.device] if cuda else None
    return torch.nn.parallel.DistributedDataParallel(
        _Predict(model), device_ids=ids, forward_sync_buffers=False
    )
