"""The in-memory motion record every loader returns, and the loaders' error type."""

from __future__ import annotations

import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from detgn.skeleton import Skeleton


class DataError(ValueError):
    """Bad input data. The message names the file and, where it applies, the line, frame or field."""


@dataclass(frozen=True, eq=False)
class Motion:
    """One recorded motion of one person (or one node group).

    Attributes:
        positions: ``(T, J, 3)`` float32 joint positions, in ``units``.
        fps: frames per second of ``positions`` (after any subsampling the loader applies).
        units: ``"mm"`` or ``"m"``.
        skeleton: the joints of axis 1, in order.
        meta: descriptive fields, e.g. ``subject``, ``action``, ``subsequence``, ``source`` (the file).
    """

    positions: np.ndarray
    fps: float
    units: str
    skeleton: Skeleton
    meta: dict[str, str | int | float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = self.positions
        if p.ndim != 3 or p.shape[1:] != (self.skeleton.num_joints, 3):
            raise DataError(
                f"{self.meta.get('source', '<motion>')}: positions shape {p.shape}, expected "
                f"(T, {self.skeleton.num_joints}, 3) for skeleton {self.skeleton.name}"
            )
        if self.units not in ("mm", "m"):
            raise DataError(f"{self.meta.get('source', '<motion>')}: unknown units {self.units!r}")

    @property
    def num_frames(self) -> int:
        return self.positions.shape[0]

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.skeleton.joint_names


def open_npz(path: Path, expected: str) -> np.lib.npyio.NpzFile:
    """``np.load(path, allow_pickle=False)`` as an archive; an unreadable file or a single ``.npy``
    array is a :class:`DataError` naming the file (``expected`` says what the archive should hold)."""
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise DataError(f"{path}: not a readable .npz file (truncated or corrupt?): {err}") from err
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise DataError(f"{path}: a single .npy array, expected an .npz archive of {expected}")
    return data


def skip_invalid_file(err: DataError, path: Path, skip_invalid: bool, invalid: list[Path], what: str) -> None:
    """In a bulk loader's ``except DataError``: re-raise, or (``skip_invalid``) warn and list ``path``."""
    if not skip_invalid:
        raise err
    warnings.warn(f"skipping invalid {what} file: {err}", stacklevel=3)
    invalid.append(path)
