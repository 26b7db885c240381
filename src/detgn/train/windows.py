"""What the training loop draws from: every training window (:class:`TrainingWindows`), each member's
order of them per epoch (:func:`epoch_order`) and their random transforms (:class:`Augmentation`).

A member's order and transforms depend on ``(seed, member, epoch)`` alone, so ``--member k`` alone
and a resumed run see the same windows as the batched run."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from detgn.config import ResolvedTrainConfig, TrainConfig
from detgn.data.blocks import BLOCK_LAYOUTS
from detgn.data.cache import cached_frames
from detgn.data.datasets import get_dataset
from detgn.data.groups import GroupedMotion
from detgn.data.motion import SkippedFiles
from detgn.data.windows import training_starts
from detgn.train.members import member_ids


class TrainingWindows:
    """All training windows of the predicted joints (then any context joints), in metres, as one array
    plus start indices.

    The array is memory-mapped from its cache entry (:func:`detgn.data.cache.cached_frames`, keyed by
    the recordings' files as the conversion cache is), so a training set larger than memory trains:
    the parts (subjects, split folders) are read one at a time to list their recordings, and on a miss
    read again and written to the entry recording by recording. ``use_cache=False``, or a recording
    with no source file, builds the array in memory instead."""

    def __init__(self, cfg: ResolvedTrainConfig, use_cache: bool = True) -> None:
        dataset, task = get_dataset(cfg.data.dataset), cfg.task
        self.length = cfg.model.input_frames + cfg.model.output_frames
        parts = cfg.data.train_subjects  # node-group datasets: split parts, train by default
        actions = cfg.data.actions or None

        def load(part: str) -> tuple[list[GroupedMotion], SkippedFiles]:
            return dataset.load(cfg.data.root, part, task, actions, self.length)

        first, sources, lengths, skipped, labels = None, [], [], [], []
        for part in parts:  # what the windows come from, one part in memory at a time
            recordings, left_out = load(part)
            first = recordings[0] if first is None and recordings else first
            sources += [rec.meta.get("source") for rec in recordings]
            lengths += [rec.num_frames for rec in recordings]
            labels += [str(rec.meta.get("action", "")) for rec in recordings]
            skipped.append(left_out)
        self.missing = SkippedFiles.joined(skipped)
        # node-group datasets say why each file was left out; Human3.6M and CMU count their gaps
        count = f"{len(self.missing)} absent" if self.missing else ""
        self.skipped = self.missing.summary() if cfg.grouped else count
        if first is None:
            raise SystemExit(
                f"no {cfg.data.dataset} training data under {cfg.data.root} for {', '.join(parts)}"
            )
        ej = dataset.eval_joints(first.group(task.target).skeleton)
        self.joints = len(ej.predicted)
        self.skeleton = ej.predicted_skeleton
        self.joint_names = self.skeleton.joint_names
        self.segments = self.skeleton.segments
        self.fps = first.fps

        def frames(rec: GroupedMotion) -> np.ndarray:  # (frames, J + J_context, 3) metres
            stacked = rec.in_units("m").stacked(task.target, task.context)  # (frames, J_tgt + J_ctx, 3)
            keep = [*ej.predicted, *range(ej.skeleton.num_joints, stacked.skeleton.num_joints)]
            return stacked.positions[:, keep].astype(np.float32)

        self.context_joints = frames(first).shape[1] - self.joints
        files = [Path(str(s)) for s in sources if s is not None and Path(str(s)).is_file()]
        kind = json.dumps(
            {"train-frames": cfg.data.dataset, "task": task.to_dict(), "joints": list(ej.predicted)}
        )
        self.frames = cached_frames(  # (all frames, J + J_context, 3) metres
            files if len(files) == len(sources) else None,
            kind,
            (sum(lengths), self.joints + self.context_joints, 3),
            lambda: (frames(rec) for part in parts for rec in load(part)[0]),
            use_cache,
        )
        offsets = np.cumsum([0, *lengths[:-1]])
        starts = [
            BLOCK_LAYOUTS[cfg.data.block_layout].select(
                training_starts(n, self.length, cfg.data.stride), self.length, cfg.data.blocks, src
            )
            + o
            for n, o, src in zip(lengths, offsets, sources, strict=True)
        ]
        self.starts = np.concatenate(starts)
        self.weights = None if cfg.data.balance == "windows" else action_weights(starts, labels)

    def bone_range_mm(self, sample: int = 10) -> list[list[float]]:
        """``(S, 2)`` the 0.1 and 99.9 percentile length of each predicted-skeleton segment over every
        ``sample``-th training frame, mm: the live path's per-bone plausibility check
        (:class:`detgn.realtime.stream.ObservationStream`)."""
        pairs = np.asarray(self.segments, np.int64).reshape(-1, 2)
        x = np.asarray(self.frames[::sample, : self.joints], np.float64) * 1000.0  # (F, J, 3) mm
        length = np.linalg.norm(x[:, pairs[:, 0]] - x[:, pairs[:, 1]], axis=-1)  # (F, S)
        lo, hi = np.nanpercentile(length, [0.1, 99.9], axis=0)
        return [[round(float(a), 2), round(float(b), 2)] for a, b in zip(lo, hi, strict=True)]

    def motion_scale(self, input_frames: int, sample: int = 50) -> float:
        """``1 / std`` of the observation relative to its last frame, over every ``sample``-th window:
        the network's :attr:`TGNConfig.input_scale` (positions in metres)."""
        idx = self.starts[::sample, None] + np.arange(input_frames)
        obs = np.asarray(self.frames[idx])  # (W, N, J, 3)
        return float(1.0 / (obs - obs[:, -1:]).std())

    def batch(self, starts: np.ndarray) -> torch.Tensor:
        """``(*starts.shape, L, J * 3)`` windows for an index array of window starts."""
        idx = starts[..., None] + np.arange(self.length)
        w = np.asarray(self.frames[idx])  # (..., L, J, 3), a copy (read from the map)
        return torch.from_numpy(w.reshape(*w.shape[:-2], -1))


def action_weights(starts: Sequence[np.ndarray], labels: Sequence[str]) -> np.ndarray:
    """``(W,)`` draw probabilities that give every action label the same share of an epoch (each
    recording's windows ``starts[i]`` carry ``labels[i]``; within an action, every window alike)."""
    per_window = np.repeat(np.asarray(labels, str), [len(s) for s in starts])
    names, inverse, counts = np.unique(per_window, return_inverse=True, return_counts=True)
    w = 1.0 / (len(names) * counts[inverse])
    return w / w.sum()


def epoch_order(
    cfg: TrainConfig | ResolvedTrainConfig,
    n_windows: int,
    epoch: int,
    members: Sequence[int] | None = None,
    weights: np.ndarray | None = None,
) -> np.ndarray:
    """``(steps, B, M)`` window indices of one epoch for ``members`` (default: :func:`member_ids`);
    member ``k``'s order depends on (seed, k, epoch). ``weights`` ``(n_windows,)``: draw with replacement
    at these probabilities (``--balance actions``) instead of a permutation."""
    per_member = cfg.optim.samples_per_epoch or n_windows
    steps = per_member // cfg.optim.batch_size
    cols = []
    for k in member_ids(cfg.model) if members is None else members:
        rng = np.random.default_rng([cfg.run.seed, k, epoch])
        if weights is not None:
            draw = rng.choice(n_windows, steps * cfg.optim.batch_size, p=weights)
            cols.append(draw.reshape(steps, cfg.optim.batch_size))
            continue
        perm = rng.permutation(n_windows)
        if per_member > n_windows:
            perm = np.concatenate([perm, rng.integers(0, n_windows, per_member - n_windows)])
        cols.append(perm[: steps * cfg.optim.batch_size].reshape(steps, cfg.optim.batch_size))
    return np.stack(cols, axis=-1)


class Augmentation:
    """``--augment``'s transforms of training windows, drawn per window and member from
    ``(seed, member, epoch)`` like the data order (so ``--member k`` and resume see the same ones), for
    ``members`` (default: :func:`member_ids`)."""

    def __init__(
        self,
        cfg: TrainConfig | ResolvedTrainConfig,
        data: TrainingWindows,
        members: Sequence[int] | None = None,
    ) -> None:
        self.cfg, self.kinds = cfg, set(cfg.optim.augment)
        self.members = member_ids(cfg.model) if members is None else list(members)
        spatial = sorted(self.kinds & {"mirror", "rotate"})
        up = get_dataset(cfg.data.dataset).vertical_axis
        if spatial and up is None:
            raise SystemExit(f"--augment {spatial[0]}: {cfg.data.dataset} recordings name no vertical axis")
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
        for k in self.members:
            rng = np.random.default_rng([self.cfg.run.seed, k, epoch, 1])
            size = (steps, self.cfg.optim.batch_size)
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
