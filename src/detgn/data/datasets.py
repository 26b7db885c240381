"""The dataset interface: one :class:`Dataset` per format, found by name in one registry.

A dataset reads one *part* at a time into recordings, each a :class:`~detgn.data.groups.GroupedMotion`:

- Human3.6M (``h36m``): a part is a subject (``S11``); one-group recordings (group ``human``).
- CMU (``cmu``): a part is a split folder (``test``); one-group recordings (group ``human``).
- node-group datasets (``handover``, ``icl``, ``npz``; :class:`detgn.data.hrc.NodeGroupDataset`): a
  part is ``train``, ``val`` or ``test`` of a seeded split; recordings hold several groups.

It also says which joints are scored (:class:`~detgn.skeleton.EvalJoints`), which actions its tables
have, what its folder, parts and protocol default to (:class:`DatasetDefaults`), and it lays out the
windows of its test protocols (:class:`~detgn.data.windows.EvalWindows`). Training, evaluation,
calibration and ``detgn viz`` reach the data only through it; ``--dataset`` is one of
:func:`dataset_names`.

Adding a dataset: write its class in one file (e.g. a :class:`~detgn.data.hrc.NodeGroupDataset`
subclass) and add one line to :data:`BUILTIN`, or call :func:`register` from your own code;
docs/OWN_DATA.md ("Adding a dataset") shows one.

This module imports no data code (the classes of :data:`BUILTIN` are imported on first use), so that
:mod:`detgn.config`, and with it ``detgn --help``, can read the names from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable

if TYPE_CHECKING:
    from detgn.data.groups import GroupedMotion
    from detgn.data.hrc import GroupTask
    from detgn.data.motion import SkippedFiles
    from detgn.data.windows import EvalWindows
    from detgn.skeleton import EvalJoints, Skeleton

BlockPart = Literal["all", "train", "heads", "calibration"]
"""Which time blocks of every recording a verb uses (:class:`detgn.data.windows.TimeBlocks`); ``all``: no
blocks."""

BUILTIN: dict[str, str] = {
    "h36m": "detgn.data.h36m:Human36M",
    "cmu": "detgn.data.cmu:CMUMocap",
    "handover": "detgn.data.handover:Handover",
    "icl": "detgn.data.icl:ICLAssembly",
    "npz": "detgn.data.fileformat:OwnRecordings",
}
"""The datasets shipped with detgn, in ``--dataset``'s order: name -> ``module:class``."""


@dataclass(frozen=True)
class DatasetDefaults:
    """What a dataset's data settings default to (:func:`detgn.data.defaults.resolve_data`).

    Attributes:
        folder: the dataset's subfolder of the data folder (:func:`detgn.data.defaults.data_home`:
            ``$DETGN_DATA``, else ``./data``), e.g. ``"h36m"``; None: none, the folder must be given.
        train: training parts: subjects (Human3.6M), split folders (CMU) or split parts.
        val: validation parts (early stopping, model selection, ``detgn calibrate``).
        eval: what ``detgn eval`` evaluates on.
        protocol: the windows of validation and evaluation (:mod:`detgn.data.windows`).
    """

    folder: str | None
    train: tuple[str, ...]
    val: tuple[str, ...]
    eval: tuple[str, ...]
    protocol: str


@runtime_checkable
class Dataset(Protocol):
    """A dataset format detgn trains and evaluates on.

    Attributes:
        name: the registry name, the value of ``--dataset`` (e.g. ``"h36m"``).
        defaults: folder, parts and protocol when none are given.
        actions: the rows of its tables, in order (Human3.6M's 15 actions ...); ``()``: read from the
            recordings (node-group datasets: e.g. ICL's ``task1`` ...).
        grouped: whether its recordings have node groups chosen by ``--target``/``--context``, its
            parts are split parts and ``--fps``/``--split-seed`` apply (False: one group, the task is
            fixed).
        vertical_axis: the axis (0, 1, 2) of its positions that is vertical, for ``--augment mirror`` and
            ``rotate``; None: unknown.
    """

    name: str
    defaults: DatasetDefaults
    actions: tuple[str, ...]
    grouped: bool
    vertical_axis: int | None

    def task(self, requested: GroupTask | None = None) -> GroupTask:
        """The task its recordings are prepared for: ``requested`` with the dataset's default target
        filled in (one-group datasets: their group, no context, their own rate, whatever is asked)."""
        ...

    def check_parts(self, flag: str, parts: tuple[str, ...], root: Path) -> None:
        """Refuse parts that cannot exist before any file is read (``ValueError`` naming ``flag``)."""
        ...

    def load(
        self,
        root: Path,
        part: str,
        task: GroupTask,
        actions: tuple[str, ...] | None = None,
        min_frames: int = 0,
    ) -> tuple[list[GroupedMotion], SkippedFiles]:
        """The recordings of one part, in the dataset's order, and the files left out.

        Args:
            root: the dataset folder.
            part: a subject, split folder or split part.
            task: the groups, rate and split seed (:meth:`task`).
            actions: one-group datasets read only these actions' files (None: all of :attr:`actions`);
                node-group datasets read every recording (their action is known once read).
            min_frames: node-group datasets leave out (with a warning) recordings with fewer frames
                after resampling, listed as ``too_short``; one-group datasets keep every file.
        Returns:
            ``(recordings, skipped)``: positions in the recording's units (:attr:`GroupedMotion.units`).
        """
        ...

    def load_file(self, path: Path) -> GroupedMotion:
        """One file of the dataset's format, as it is stored (no resampling)."""
        ...

    def eval_joints(self, target: Skeleton) -> EvalJoints:
        """The joints forecast and scored for a target group of skeleton ``target``."""
        ...

    def test_windows(
        self,
        root: Path,
        parts: tuple[str, ...],
        protocol: str,
        input_frames: int,
        output_frames: int,
        actions: tuple[str, ...] | None = None,
        task: GroupTask | None = None,
        stride: int = 1,
    ) -> EvalWindows:
        """The windows of ``protocol`` on ``parts`` (see :func:`detgn.data.windows.test_windows`)."""
        ...


_REGISTERED: dict[str, Dataset] = {}
"""Datasets in use: the built-in ones once imported, and those given to :func:`register`."""


def dataset_names() -> tuple[str, ...]:
    """The names :func:`get_dataset` knows: :data:`BUILTIN`'s, then the registered ones."""
    return (*BUILTIN, *(n for n in _REGISTERED if n not in BUILTIN))


def register(dataset: Dataset) -> Dataset:
    """Make ``dataset`` known by its ``name`` (``ValueError`` if the name is taken); returns it."""
    if not isinstance(dataset, Dataset):
        raise TypeError(f"{dataset!r} does not implement detgn.data.datasets.Dataset")
    if dataset.name in BUILTIN or dataset.name in _REGISTERED:
        raise ValueError(f"a dataset named {dataset.name!r} is already registered")
    _REGISTERED[dataset.name] = dataset
    return dataset


def get_dataset(name: str) -> Dataset:
    """The dataset registered as ``name`` (``ValueError`` naming the known ones)."""
    if name not in _REGISTERED:
        if name not in BUILTIN:
            raise ValueError(f"unknown dataset {name!r}; choose from {', '.join(dataset_names())}")
        module, _, cls = BUILTIN[name].partition(":")
        _REGISTERED[name] = getattr(import_module(module), cls)()
    return _REGISTERED[name]


def load_parts(
    dataset: Dataset,
    root: Path,
    parts: tuple[str, ...],
    task: GroupTask,
    actions: tuple[str, ...] | None = None,
    min_frames: int = 0,
) -> tuple[list[GroupedMotion], SkippedFiles]:
    """:meth:`Dataset.load` of each part in turn: the recordings in part order, and every part's
    skipped files in one :class:`~detgn.data.motion.SkippedFiles`."""
    from detgn.data.motion import SkippedFiles

    recordings: list[GroupedMotion] = []
    skipped = []
    for part in parts:
        recs, left_out = dataset.load(Path(root), part, task, actions, min_frames)
        recordings += recs
        skipped.append(left_out)
    return recordings, SkippedFiles.joined(skipped)
