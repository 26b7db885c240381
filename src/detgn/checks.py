"""Argument checks that run before any work starts: each failure is a ``ValueError`` whose one-line
message names the flag and the value (the CLI prints it without a traceback)."""

from __future__ import annotations

from pathlib import Path

from detgn.data.datasets import get_dataset


def at_least(flag: str, value: int | float | None, low: int | float) -> None:
    """``value`` (None: not given, accepted) must be ``>= low``."""
    if value is not None and value < low:
        raise ValueError(f"{flag} {value}: must be at least {low}")


def dataset_root(flag: str, root: Path) -> None:
    """The dataset folder must exist."""
    if not Path(root).is_dir():
        raise ValueError(f"{flag} {root}: no such folder")


def subjects(flag: str, dataset: str, names: tuple[str, ...], root: Path) -> None:
    """At least one subject (split folder, split part), each one ``dataset`` can have
    (:meth:`detgn.data.datasets.Dataset.check_parts`: e.g. Human3.6M subjects with released motion,
    CMU split folders that exist under ``root``)."""
    if not names:
        raise ValueError(f"{flag}: give at least one")
    get_dataset(dataset).check_parts(flag, tuple(names), Path(root))


def group_flags(dataset: str, given: dict[str, object]) -> None:
    """Flags that only node-group datasets read (``--target``, ``--context``, ``--fps``, ...; ``given``:
    flag -> value, None or empty: not given) must not be given for a one-group dataset (Human3.6M, CMU),
    which would silently ignore them."""
    if get_dataset(dataset).grouped:
        return
    for flag, value in given.items():
        if value not in (None, "", ()):
            raise ValueError(f"{flag} {value}: applies to node-group datasets only, not --dataset {dataset}")


def output_file(flag: str, path: Path | None) -> None:
    """Refuse an output file path that cannot be written, before any work: a folder, or a file inside a
    path that is not a folder (``ValueError`` naming ``flag``). None and ``-`` (stdout) pass."""
    if path is None or str(path) == "-":
        return
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {path}: a folder; give a file name")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise ValueError(f"{flag} {path}: {parent} is a file, not a folder")
