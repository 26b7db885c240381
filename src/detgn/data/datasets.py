"""The dataset interface: one :class:`Dataset` per format, found by name in one registry.

A dataset reads one *part* at a time into recordings, each a :class:`~detgn.data.groups.GroupedMotion`:

- Human3.6M (``h36m``): a part is a subject (``S11``); one-group recordings (group ``human``).
- CMU (``cmu``): a part is a split folder (``test``); one-group recordings (group ``human``).
- node-group datasets (``handover``, ``icl``, ``npz``; :class:`detgn.data.hrc.NodeGroupDataset`): a
  part is ``train``, ``val`` or ``test`` of a seeded split; recordings hold several groups.

It also says which joints are scored (:class:`~detgn.skeleton.EvalJoints`), which actions its tables
have, what its folder, parts and protocol default to (:class:`DatasetDefaults`), and it lays out the
windows of a :class:`WindowSpec` (:class:`~detgn.data.windows.EvalWindows`, :func:`test_windows`).
Training, evaluation, calibration and ``detgn viz`` reach the data only through it; ``--dataset`` is one
of :func:`dataset_names`. A node-group recording is prepared for a :class:`GroupTask`.

Adding a dataset: write its class in one file (e.g. a :class:`~detgn.data.hrc.NodeGroupDataset`
subclass) and add one line to :data:`BUILTIN`, or call :func:`register` from your own code;
docs/OWN_DATA.md ("Adding a dataset") shows one.

This module imports no data code (the classes of :data:`BUILTIN` are imported on first use) and no
numpy, so that :mod:`detgn.config`, and with it ``detgn --help``, can read the names and types from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, TypeAlias, runtime_checkable

from detgn.data.blocks import DEFAULT_BLOCK_LAYOUT, BlockLayout, BlockPart

if TYPE_CHECKING:
    from detgn.data.groups import GroupedMotion
    from detgn.data.motion import SkippedFiles
    from detgn.data.windows import EvalWindows
    from detgn.skeleton import EvalJoints, Skeleton

BUILTIN: dict[str, str] = {
    "h36m": "detgn.data.h36m:Human36M",
    "cmu": "detgn.data.cmu:CMUMocap",
    "handover": "detgn.data.handover:Handover",
    "icl": "detgn.data.icl:ICLAssembly",
    "npz": "detgn.data.fileformat:OwnRecordings",
}
"""The datasets shipped with detgn, in ``--dataset``'s order: name -> ``module:class``."""

Loaded: TypeAlias = "tuple[list[GroupedMotion], SkippedFiles]"
"""What a load returns: the recordings, in the dataset's order, and the files left out."""
Actions: TypeAlias = tuple[str, ...] | None
"""The actions a load or a window layout reads (None: all)."""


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


@dataclass(frozen=True)
class GroupTask:
    """Which groups a model forecasts and observes, and how the recordings are prepared.

    Attributes:
        target: the forecast group (``""``: the dataset's default,
            :attr:`detgn.data.hrc.NodeGroupDataset.default_target`).
        context: groups observed as extra input nodes, not forecast.
        fps: resample every recording to this rate (linear interpolation on time); 0 keeps its own.
        split_seed: seed of the train/val/test split.
    """

    target: str = ""
    context: tuple[str, ...] = ()
    fps: float = 25.0
    split_seed: int = 0

    def to_dict(self) -> dict:
        return {"target": self.target, "context": list(self.context), "fps": self.fps,
                "split_seed": self.split_seed}  # fmt: skip


def task_for_model(
    info: dict | None,
    target: str = "",
    context: tuple[str, ...] | None = None,
    fps: float | None = None,
    split_seed: int | None = None,
) -> GroupTask:
    """The task of a trained model (``info["groups"]`` of its weights file), with any given field
    overriding it; without stored groups (baselines, old runs), the given fields over the defaults."""
    stored = GroupTask(**{**(info or {}).get("groups", {})})
    return GroupTask(
        target or stored.target,
        tuple(stored.context if context is None else context),
        stored.fps if fps is None else fps,
        stored.split_seed if split_seed is None else split_seed,
    )


@dataclass(frozen=True)
class WindowSpec:
    """Which test windows to lay out (:meth:`Dataset.test_windows`, :func:`test_windows`).

    Attributes:
        protocol: ``srnn8``, ``mao256`` or ``all`` (:mod:`detgn.data.windows`); node-group datasets:
            ``all`` only.
        input_frames: ``N``, observed frames; output_frames: ``T``, forecast frames (25 fps; node-group
            datasets: ``task.fps``).
        actions: only these actions (None: all of the dataset's).
        task: node-group datasets: target and context groups, fps, split seed (None: :class:`GroupTask`'s
            defaults, the dataset's default target); one-group datasets ignore it.
        stride: node-group datasets: step between windows (1: every window, protocol ``all``; ``k > 1``
            is reported as protocol ``stride{k}``); one-group datasets ignore it.
        blocks: only the windows inside these time blocks of every recording
            (:class:`detgn.data.blocks.TimeBlocks`; ``all``: every window).
        block_layout: the blocks' layout (:data:`detgn.data.blocks.BLOCK_LAYOUTS`).
    """

    protocol: str
    input_frames: int
    output_frames: int
    actions: tuple[str, ...] | None = None
    task: GroupTask | None = None
    stride: int = 1
    blocks: BlockPart = "all"
    block_layout: BlockLayout = DEFAULT_BLOCK_LAYOUT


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
        self, root: Path, part: str, task: GroupTask, actions: Actions = None, min_frames: int = 0
    ) -> Loaded:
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

    def test_windows(self, root: Path, parts: tuple[str, ...], spec: WindowSpec) -> EvalWindows:
        """The windows of ``spec`` on ``parts`` of the dataset folder ``root``, restricted to
        ``spec.blocks`` (see :func:`test_windows`)."""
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
    actions: Actions = None,
    min_frames: int = 0,
) -> Loaded:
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


def test_windows(dataset: str, root: Path, parts: tuple[str, ...], spec: WindowSpec) -> EvalWindows:
    """Load the data of ``parts`` and lay out the windows of ``spec``
    (:meth:`Dataset.test_windows` of the registered ``dataset``).

    Args:
        dataset: a name of :func:`dataset_names`: ``h36m`` (parts are subjects ``S5``, ``S11``, ...),
            ``cmu`` (split folders, e.g. ``test``), or a node-group dataset such as ``handover``,
            ``icl``, ``npz`` (split parts ``train``, ``val``, ``test``; see :mod:`detgn.data.hrc`).
        root: the dataset folder.
        parts: subjects (H3.6M), splits (CMU) or split parts (node-group datasets).
        spec: the protocol, ``N`` and ``T``, actions, task, stride and time blocks.
    Returns:
        The windows (positions in mm) grouped by action, in the protocol's order.
    """
    return get_dataset(dataset).test_windows(Path(root), tuple(parts), spec)
