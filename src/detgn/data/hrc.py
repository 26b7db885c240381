"""Node-group datasets for human-robot collaboration experiments, with their seeded splits.

:class:`NodeGroupDataset` is what they share as a :class:`~detgn.data.datasets.Dataset`: recordings are
:class:`~detgn.data.groups.GroupedMotion` (a human, a partner or robot, an object, ...), a part is
``train``, ``val`` or ``test`` of a split, and the test windows are every window of every recording. The
shipped ones are subclasses in their own modules (:data:`~detgn.data.datasets.BUILTIN`): ``handover``
(:class:`detgn.data.handover.Handover`), ``icl`` (:class:`detgn.data.icl.ICLAssembly`) and ``npz``, one's
own recordings (:class:`detgn.data.fileformat.OwnRecordings`); each class says its groups, units,
frame and split.

Splits (:func:`split_keys`): the sorted keys are permuted by ``numpy.random.default_rng(seed)`` and cut
in the stated fractions (counts by largest remainder, ties to the earlier part); the split depends only
on the keys and the seed, never on which files turned out to be valid. Recordings are resampled to
``fps`` (linear interpolation on time, all groups together) when ``fps > 0``.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from detgn.data.datasets import Actions, DatasetDefaults, GroupTask, Loaded, WindowSpec
from detgn.data.groups import GroupedMotion
from detgn.data.motion import DataError, SkippedFiles
from detgn.data.windows import EvalWindows, training_starts
from detgn.skeleton import EvalJoints, Skeleton

if TYPE_CHECKING:
    from _typeshed import SupportsRichComparison

Key = TypeVar("Key", bound="SupportsRichComparison")

PARTS = ("train", "val", "test")


def split_counts(n: int, fractions: Sequence[float]) -> list[int]:
    """Items per part for ``n`` items: floor of each share, the rest by largest remainder (ties: the
    earlier part)."""
    shares = np.asarray(fractions, dtype=np.float64) / float(np.sum(fractions)) * n
    counts = np.floor(shares + 1e-9).astype(int)
    order = sorted(range(len(shares)), key=lambda i: (-(shares[i] - counts[i]), i))
    for i in order[: n - int(counts.sum())]:
        counts[i] += 1
    return [int(c) for c in counts]


def fewest_for_every_part(fractions: Sequence[float]) -> int:
    """The fewest items for which :func:`split_counts` gives every part at least one."""
    n = len(fractions)
    while min(split_counts(n, fractions)) < 1:
        n += 1
    return n


def split_key_counts(counts: dict[str, int]) -> str:
    """``"train 8, val 1, test 1"``: the items of each part."""
    return ", ".join(f"{part} {n}" for part, n in counts.items())


def split_keys(keys: Sequence[Key], fractions: Sequence[float], seed: int) -> dict[str, list[Key]]:
    """``{"train": [...], "val": [...], "test": [...]}``: a seeded permutation of the sorted keys, cut
    by :func:`split_counts`; each part sorted."""
    ordered = sorted(keys)
    perm = np.random.default_rng(seed).permutation(len(ordered))
    out, start = {}, 0
    for part, count in zip(PARTS, split_counts(len(ordered), fractions), strict=True):
        out[part] = sorted(ordered[i] for i in perm[start : start + count])
        start += count
    return out


def split_defaults(folder: str | None) -> DatasetDefaults:
    """A node-group dataset's defaults: subfolder ``folder`` of the data folder (None: no default);
    train on ``train``, validate on ``val``, evaluate on ``test``; every window (``all``)."""
    return DatasetDefaults(folder, ("train",), ("val",), ("test",), "all")


class NodeGroupDataset:
    """A :class:`~detgn.data.datasets.Dataset` of node-group recordings whose parts are ``train``,
    ``val`` and ``test`` of a seeded split; evaluated on every window (protocol ``all``).

    A subclass sets ``name``, ``defaults`` (:func:`split_defaults`), :attr:`default_target`,
    :attr:`split_fractions` and :attr:`vertical_axis`, and implements :meth:`recordings` (one part as
    stored) and ``load_file``; it may override :meth:`eval_joints` and :meth:`action_of`.
    """

    name: str
    defaults: DatasetDefaults
    actions: tuple[str, ...] = ()
    grouped = True
    vertical_axis: int | None = None
    default_target: str = "human"
    """The group forecast when none is asked for."""
    split_fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    """Shares of ``train``, ``val`` and ``test`` (:func:`split_keys`)."""

    def recordings(self, root: Path, part: str, seed: int) -> Loaded:
        """The recordings of split part ``part`` (split seed ``seed``) as stored, and the files left out."""
        raise NotImplementedError

    def task(self, requested: GroupTask | None = None) -> GroupTask:
        t = requested or GroupTask()
        return GroupTask(t.target or self.default_target, tuple(t.context), t.fps, t.split_seed)

    def check_parts(self, flag: str, parts: tuple[str, ...], root: Path) -> None:
        """Nothing to check before reading: :meth:`load` refuses an unknown part."""

    def eval_joints(self, target: Skeleton) -> EvalJoints:
        """Every joint of the target group is forecast and scored."""
        return EvalJoints(target, tuple(range(target.num_joints)), (), ())

    def action_of(self, rec: GroupedMotion) -> str:
        """The per-action table row of a recording: its ``meta["action"]``, else the dataset's name."""
        return str(rec.meta.get("action", self.name))

    def load(
        self, root: Path, part: str, task: GroupTask, actions: Actions = None, min_frames: int = 0
    ) -> Loaded:
        """The recordings of one split part, resampled to ``task.fps``.

        Args:
            root: the dataset folder.
            part: ``train``, ``val`` or ``test``.
            task: groups, fps and split seed (target and context are checked here: a recording lacking
                one is a :class:`DataError` naming the file and the group).
            actions: only recordings of these actions (:meth:`action_of`; None: all). Every recording of
                the part is read first: its action is known once read.
            min_frames: recordings with fewer frames after resampling (shorter than one window of
                ``input_frames + output_frames``) are left out with a warning naming the file.
        Returns:
            ``(recordings, skipped)``: ``skipped`` (:class:`SkippedFiles`) lists the part's absent files
            (``skipped.absent``), invalid ones (``skipped.invalid``) and, with ``min_frames``, too short
            ones (``skipped.too_short``), each with the reason.
        """
        if part not in PARTS:
            raise ValueError(f"unknown split part {part!r}; choose from {', '.join(PARTS)}")
        task = self.task(task)
        recs, skipped = self.recordings(Path(root), part, task.split_seed)
        out, too_short = [], {}
        for r in recs:
            if actions and self.action_of(r) not in actions:
                continue
            for name in (task.target, *task.context):
                r.group(name)
            r = r.resampled(task.fps) if task.fps else r
            if r.num_frames < min_frames:
                source = Path(str(r.meta.get("source", root)))
                too_short[source] = (
                    f"{source}: {r.num_frames} frames at {r.fps:g} fps, shorter than a window of "
                    f"{min_frames} (input + output frames)"
                )
                warnings.warn(f"skipping a recording without windows: {too_short[source]}", stacklevel=2)
                continue
            out.append(r)
        rates = {r.fps for r in out}
        if len(rates) > 1:
            raise DataError(
                f"{root}: recordings at different rates {sorted(rates)} fps; "
                "resample them (fps > 0) to use them together"
            )
        return out, SkippedFiles(skipped.absent, skipped.invalid, too_short)

    def test_windows(self, root: Path, parts: tuple[str, ...], spec: WindowSpec) -> EvalWindows:
        """Every ``spec.stride``-th window of the recordings of the split ``parts`` (target group, then
        context, in mm); protocol ``all`` only, reported as ``stride{k}`` for ``stride > 1``."""
        if spec.protocol != "all":
            raise ValueError(
                f"protocol {spec.protocol!r} is not defined for {self.name}; use 'all' (every window)"
            )
        protocol = "all" if spec.stride == 1 else f"stride{spec.stride}"
        task, actions = self.task(spec.task), spec.actions
        input_frames, output_frames = spec.input_frames, spec.output_frames
        length = input_frames + output_frames
        tw: EvalWindows | None = None
        missing_files: list[str] = []
        summaries: list[str] = []  # absent, invalid and too short files, with the reasons, per part
        ordinal = 0
        for part in parts:
            recordings, skipped = self.load(root, part, task, min_frames=length)
            missing_files += [str(p) for p in skipped]
            summaries += [skipped.summary()] if skipped else []
            for rec in recordings:
                target = rec.group(task.target)
                if tw is None:
                    ej = self.eval_joints(target.skeleton)
                    context = sum(rec.group(c).skeleton.num_joints for c in task.context)
                    groups = (task.target, *task.context)
                    tw = EvalWindows(self.name, protocol, tuple(parts), input_frames, output_frames, rec.fps,
                                     ej, context_joints=context, input_groups=groups)  # fmt: skip
                action = self.action_of(rec)
                if actions and action not in actions:
                    continue
                motion = rec.in_units("mm").stacked(task.target, task.context)
                motion.meta["fold"] = ordinal  # cross-fitting folds alternate over the recordings
                ordinal += 1
                starts = training_starts(motion.num_frames, length, spec.stride)
                tw.starts.setdefault(action, []).append((motion, starts))
        if tw is None:
            raise FileNotFoundError(f"{root}: no {self.name} recordings in part(s) {', '.join(parts)}")
        tw.missing = sorted(set(actions or ()) - set(tw.starts))
        tw.missing_files, tw.skipped = missing_files, "; ".join(summaries)
        return tw.in_blocks(spec.blocks, spec.block_layout)
