"""ICL human arm motion in LEGO assembly (intelligent-control-lab/Human_Assembly_Data, MIT).

``Task{k}/Human{h}/trial{t}.txt`` (5 tasks x 2 people x 2 trials): one frame per line, 18
whitespace-separated values, ``[LWrist, RWrist, LElbow, RElbow, LShoulder, RShoulder]`` xyz in the
camera frame of an Intel RealSense D415 (OpenPose keypoints). Skeleton ``arm6``, same joint order.

Units are metres: checked on the release, not stated upstream. Depth z is 0.33-1.25 m, x and y within
+-0.37 m; forearms (wrist-elbow) measure 0.195-0.224 m and upper arms (elbow-shoulder) 0.21-0.28 m,
shoulder width 0.27-0.36 m (per-trial values), plausible adult arm segments in metres and impossible in
any other unit. The camera frame follows the RealSense convention (x right, y down, z away from the
camera): shoulders have smaller y than wrists, and the person's left arm is at +x (facing the camera).

The release is post-processed, not raw OpenPose: in every trial the shoulders never move and the bone
lengths are constant (to 1e-16) and equal left and right, i.e. the arms were fitted to a fixed-length
model with fixed shoulders.

Frame rate: not stated upstream (README, repository files). :data:`ASSUMED_FPS` = 30 is the RealSense
D415's default stream rate; it is consistent with the data (median wrist displacement 4.5 mm per frame,
95th percentile 18 mm, i.e. 0.14 m/s and 0.54 m/s at 30 fps, and trials of 15-55 s) but that does not
rule out other rates. Motions loaded with the assumed rate carry ``meta["fps_assumed"] = True``.

Known invalid file: ``Task3/Human2/trial2.txt`` has NaN right wrist and elbow on lines 212-213 and its
right shoulder is exactly (0, 0, 0) on every line; it is a :class:`DataError` (or skipped with
``skip_invalid=True``), never repaired.

The dataset ``icl`` is :class:`ICLAssembly`.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from detgn.data.cache import cached_arrays
from detgn.data.datasets import Loaded
from detgn.data.groups import GroupedMotion
from detgn.data.hrc import NodeGroupDataset, split_defaults, split_keys
from detgn.data.motion import DataError, Motion, SkippedFiles, skip_invalid_file, units_problem
from detgn.data.textio import line_numbers, read_float_table, text_file
from detgn.skeleton import ARM6_EVAL, EvalJoints, Skeleton, skeleton

ASSUMED_FPS = 30.0
"""Frame rate used when none is given (RealSense D415 default; the release does not state one)."""

COLUMNS = 18
_CACHE_KIND = "icl-arm6-v1"


def _validate(path: Path, values: np.ndarray, skel: Skeleton) -> np.ndarray:
    """``(T, 18)`` table to ``(T, 6, 3)`` float32; NaN/inf or a joint at exactly (0, 0, 0) is a DataError."""
    positions = values.reshape(len(values), skel.num_joints, 3)
    bad = ~np.isfinite(positions).all(axis=-1)
    at_origin = np.all(positions == 0, axis=-1)
    for mask, what in (
        (bad, "non-finite value"),
        (at_origin, "at exactly (0, 0, 0), a tracking-loss placeholder"),
    ):
        if mask.any():
            frame, joint = (int(i) for i in np.argwhere(mask)[0])
            line = line_numbers(path)[frame]
            raise DataError(
                f"{path}: line {line}, frame {frame}: joint {skel.joint_names[joint]} {what}; "
                f"{int(mask.any(axis=1).sum())} frame(s) affected"
            )
    return positions.astype(np.float32)


def _number(name: str, prefix: str) -> int | str:
    match = re.fullmatch(rf"{prefix}(\d+)", name)
    return int(match.group(1)) if match else name


def load_icl_file(path: Path, fps: float | None = None, use_cache: bool = True) -> Motion:
    """One trial as ``(T, 6, 3)`` float32 positions in metres, skeleton ``arm6``.

    Args:
        path: ``.../Task{k}/Human{h}/trial{t}.txt`` (or ``.txt.gz``); task, human and trial are read
            from it.
        fps: the frame rate; ``None`` takes :data:`ASSUMED_FPS` and sets ``meta["fps_assumed"]``.
        use_cache: use the conversion cache (:mod:`detgn.data.cache`) for the parsed table.
    Returns:
        :class:`Motion` with meta ``dataset``, ``task``, ``human``, ``trial``, ``source``, ``fps_assumed``.
    Raises:
        DataError: naming the file and line: a line without 18 numbers, NaN/inf, a joint at (0, 0, 0),
            a frame not in metres (median segment length outside
            :data:`~detgn.data.motion.PLAUSIBLE_SEGMENT_MM`, e.g. millimetres), truncated gzip, no data.
    """
    path = Path(path)
    rate = ASSUMED_FPS if fps is None else float(fps)
    if not np.isfinite(rate) or rate <= 0:
        raise ValueError(f"fps must be a positive number, got {fps}")
    skel = skeleton("arm6")
    arrays = cached_arrays(
        path,
        _CACHE_KIND,
        lambda: {"positions": _validate(path, read_float_table(path, None, COLUMNS), skel)},
        use_cache,
        expect={"positions": (None, skel.num_joints, 3)},
    )
    problem = units_problem(arrays["positions"], skel.segments, "m")  # outside the cache: checked every load
    if problem is not None:
        frame, why = problem
        raise DataError(f"{path}: line {line_numbers(path)[frame]}, frame {frame}: {why}")
    return Motion(
        positions=arrays["positions"],
        fps=rate,
        units="m",
        skeleton=skel,
        meta={
            "dataset": "icl_assembly",
            "task": _number(path.parent.parent.name, "Task"),
            "human": _number(path.parent.name, "Human"),
            "trial": _number(path.name.split(".")[0], "trial"),
            "source": str(path),
            "fps_assumed": fps is None,
        },
    )


def _ids(folder: Path, prefix: str, requested: Iterable[int] | None, suffix: str = "") -> list[int]:
    if requested is not None:
        return sorted({int(i) for i in requested})
    if not folder.is_dir():
        return []
    pattern = re.compile(rf"{prefix}(\d+){re.escape(suffix)}(\.gz)?")
    return sorted({int(m.group(1)) for p in folder.iterdir() if (m := pattern.fullmatch(p.name))})


def icl_file(root: Path, task: int, human: int, trial: int) -> Path | None:
    """The file of one trial (:func:`~detgn.data.textio.text_file`), or ``None`` if absent."""
    return text_file(Path(root) / f"Task{task}" / f"Human{human}" / f"trial{trial}")


def icl_trials(root: Path) -> list[tuple[int, int, int]]:
    """``(task, human, trial)`` of every trial file under ``root`` (valid or not), sorted.

    Raises:
        FileNotFoundError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such ICL assembly data folder")
    out = []
    for task in _ids(root, "Task", None):
        for human in _ids(root / f"Task{task}", "Human", None):
            trials = _ids(root / f"Task{task}" / f"Human{human}", "trial", None, ".txt")
            out += [(task, human, t) for t in trials]
    return out


def load_icl(
    root: Path,
    tasks: Iterable[int] | None = None,
    humans: Iterable[int] | None = None,
    trials: Iterable[int] | None = None,
    fps: float | None = None,
    use_cache: bool = True,
    skip_invalid: bool = False,
) -> tuple[list[Motion], SkippedFiles]:
    """Load the requested trials, ordered by (task, human, trial).

    Args:
        root: the dataset folder (holding ``Task1`` ... ``Task5``).
        tasks, humans, trials: numbers to load (e.g. ``tasks=(1, 2)``); ``None`` takes all present.
        fps: passed to :func:`load_icl_file`.
        use_cache: use the conversion cache.
        skip_invalid: ``False`` (default) raises on the first invalid file (the release has one:
            ``Task3/Human2/trial2.txt``); ``True`` skips invalid files with a warning and lists them.
    Returns:
        ``(motions, skipped)``: ``skipped`` (:class:`SkippedFiles`) lists what was explicitly requested
        but absent (``skipped.absent``; a missing ``Task``/``Human`` folder is listed as the folder), then,
        with ``skip_invalid``, invalid files (``skipped.invalid``: path to the error).
    Raises:
        FileNotFoundError: ``tasks`` is ``None`` and ``root`` is not a folder.
        DataError: an invalid file (unless ``skip_invalid``).
    """
    root = Path(root)
    if tasks is None and not root.is_dir():
        raise FileNotFoundError(f"{root}: no such ICL assembly data folder")
    motions: list[Motion] = []
    missing: list[Path] = []
    invalid: dict[Path, str] = {}
    for task in _ids(root, "Task", tasks):
        task_dir = root / f"Task{task}"
        if not task_dir.is_dir():
            missing.append(task_dir)
            continue
        for human in _ids(task_dir, "Human", humans):
            human_dir = task_dir / f"Human{human}"
            if not human_dir.is_dir():
                missing.append(human_dir)
                continue
            for trial in _ids(human_dir, "trial", trials, ".txt"):
                path = icl_file(root, task, human, trial)
                if path is None:
                    missing.append(human_dir / f"trial{trial}.txt")
                    continue
                try:
                    motions.append(load_icl_file(path, fps, use_cache))
                except DataError as err:
                    skip_invalid_file(err, path, skip_invalid, invalid, "ICL assembly")
    return motions, SkippedFiles(missing, invalid)


class ICLAssembly(NodeGroupDataset):
    """The ICL assembly dataset (``icl``) as node groups: one group ``human`` (``arm6``), metres,
    RealSense camera frame (x right, y down, z away from the camera), 30 fps assumed. Split:
    75/12.5/12.5 of the trials (task, human, trial) present (20 in the release: 15/3/2); invalid files are
    skipped and listed. The shoulders are fixed in the release, so only wrists and elbows are forecast
    (:data:`~detgn.skeleton.ARM6_EVAL`); the table rows are the tasks (``task1`` ...)."""

    name = "icl"
    defaults = split_defaults("icl_assembly")
    default_target = "human"
    split_fractions = (0.75, 0.125, 0.125)
    vertical_axis = 1

    def recordings(self, root: Path, part: str, seed: int) -> Loaded:
        out: list[GroupedMotion] = []
        missing: list[Path] = []
        invalid: dict[Path, str] = {}
        for task, human, trial in split_keys(icl_trials(root), self.split_fractions, seed)[part]:
            path = icl_file(root, task, human, trial)
            if path is None:  # listed by icl_trials, gone since
                missing.append(Path(root) / f"Task{task}" / f"Human{human}" / f"trial{trial}.txt")
                continue
            try:
                out.append(self.load_file(path))
            except DataError as err:
                skip_invalid_file(err, path, True, invalid, "ICL assembly")
        return out, SkippedFiles(missing, invalid)

    def load_file(self, path: Path) -> GroupedMotion:
        m = load_icl_file(path)
        return GroupedMotion({"human": m}, "RealSense camera (x right, y down, z forward)", dict(m.meta))

    def eval_joints(self, target: Skeleton) -> EvalJoints:
        return ARM6_EVAL

    def action_of(self, rec: GroupedMotion) -> str:
        return f"task{rec.meta.get('task')}"
