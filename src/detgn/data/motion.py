"""The in-memory motion record every loader returns, and the loaders' error type.

Every bulk loader (:func:`~detgn.data.h36m.load_h36m`, :func:`~detgn.data.cmu.load_cmu`,
:func:`~detgn.data.icl.load_icl`, :func:`~detgn.data.handover.load_handover`,
:meth:`detgn.data.datasets.Dataset.load`) returns ``(records, skipped)``: the records in request order and
the files it left out, a :class:`SkippedFiles`.
"""

from __future__ import annotations

import math
import warnings
import zipfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from detgn.skeleton import Skeleton


class DataError(ValueError):
    """Bad input data. The message names the file and, where it applies, the line, frame or field."""


MM_PER_UNIT = {"mm": 1.0, "m": 1000.0}
"""Millimetres per unit of the length units a recording may state."""

Segments = Sequence[tuple[int, int]] | np.ndarray
"""Segments (bones, links) as ``(a, b)`` joint index pairs, or their ``(S, 2)`` int array."""

PLAUSIBLE_SEGMENT_MM = (5.0, 5000.0)
"""Range of a plausible median segment length per frame, mm. A person's is 50-500 mm (the handover
release: 109-158 mm per frame over 900 files with face and hand segments; ICL arms: 214-281 mm); the
range is about 30 times wider on each side, so that metres read as mm (0.05-0.5 "mm") and mm read as
metres (50-500 "m") fall far outside it while coarse data (robot links, rough synthetic poses of a few
metres) stays inside. The check is for a factor-1000 unit error, not for anatomy."""


def segment_scale_mm(positions: np.ndarray, segments: Segments, units: str) -> np.ndarray:
    """Median segment length per frame, in mm.

    Args:
        positions: ``(..., J, 3)`` joint positions in ``units``; non-finite joints are left out.
        segments: the bones or links (:data:`Segments`).
        units: ``"mm"`` or ``"m"``, the unit the positions claim to be in.
    Returns:
        ``(...)`` float64 mm; NaN for a frame with no segment whose ends are both finite.
    """
    pairs = np.asarray(segments, dtype=np.int64).reshape(-1, 2)
    x = np.asarray(positions, dtype=np.float64) * MM_PER_UNIT[units]
    lengths = np.linalg.norm(x[..., pairs[:, 0], :] - x[..., pairs[:, 1], :], axis=-1)  # (..., S)
    if not len(pairs):
        return np.full(lengths.shape[:-1], np.nan)
    srt = np.sort(np.where(np.isfinite(lengths), lengths, np.nan), axis=-1).reshape(-1, len(pairs))
    n = np.isfinite(srt).sum(axis=-1)  # (F,) measurable segments per frame; NaN sorts last
    rows = np.arange(len(srt))
    median = 0.5 * (srt[rows, np.maximum((n - 1) // 2, 0)] + srt[rows, np.minimum(n // 2, len(pairs) - 1)])
    return np.where(n > 0, median, np.nan).reshape(lengths.shape[:-1])  # np.median: far slower per frame


def units_problem(positions: np.ndarray, segments: Segments, units: str) -> tuple[int | None, str] | None:
    """Whether ``positions`` can be a body (or robot) in ``units``, judged by the median segment length
    per frame (:data:`PLAUSIBLE_SEGMENT_MM`).

    Args:
        positions: ``(T, J, 3)`` frames, or one ``(J, 3)`` frame, in ``units``.
        segments: ``(a, b)`` joint index pairs; none: no verdict.
        units: ``"mm"`` or ``"m"``.
    Returns:
        None when every measurable frame is plausible (or nothing is measurable); else ``(frame, why)``:
        the first implausible frame (None for a single ``(J, 3)`` frame) and a one-line reason with the
        median in the claimed unit and the unit the values look like, e.g. ``"median segment length
        0.087 mm, implausible (5 mm to 5 m): the values look like metres, not mm; 6 of 6 frame(s)"``.
    """
    x = np.asarray(positions)
    scale = segment_scale_mm(x, segments, units)  # (T,) or ()
    lo, hi = PLAUSIBLE_SEGMENT_MM
    bad = np.atleast_1d((scale < lo) | (scale > hi))  # NaN: not measurable, not bad
    if not bad.any():
        return None
    first = int(np.argmax(bad))
    mm = float(np.atleast_1d(scale)[first])
    other = {"mm": "m", "m": "mm"}[units]
    if lo <= mm * MM_PER_UNIT[other] / MM_PER_UNIT[units] <= hi:
        guess = f"the values look like {'metres' if other == 'm' else 'millimetres'}, not {units}"
    else:
        guess = "not a body in m or mm"
    why = (
        f"median segment length {mm / MM_PER_UNIT[units]:.3g} {units}, implausible ({lo:g} mm to "
        f"{hi / 1000.0:g} m): {guess}"
    )
    if x.ndim == 2:
        return None, why
    return first, f"{why}; {int(bad.sum())} of {len(bad)} frame(s)"


def require_plausible_units(positions: np.ndarray, segments: Segments, units: str, where: str) -> None:
    """Raise ``DataError("{where}: frame {f}: {why}")`` if :func:`units_problem` finds one; ``where`` names
    the file and field, e.g. ``"take.npz: group human"``."""
    problem = units_problem(positions, segments, units)
    if problem is not None:
        frame, why = problem
        raise DataError(f"{where}: {why}" if frame is None else f"{where}: frame {frame}: {why}")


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


MAX_ARRAY_BYTES = 4 << 30
"""The largest array an .npz recording may claim in its header, bytes (refused before allocating)."""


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
    try:
        _check_headers(path, data)
    except DataError:
        data.close()
        raise
    return data


def _check_headers(path: Path, data: np.lib.npyio.NpzFile) -> None:
    """Refuse an archive whose arrays claim over :data:`MAX_ARRAY_BYTES` or hold complex values, from their
    headers alone (nothing is allocated)."""
    archive = data.zip
    if archive is None:  # np.load of a file always opens the zip
        raise DataError(f"{path}: not a readable .npz file")
    for name in data.files:
        try:
            with archive.open(f"{name}.npy") as member:
                major, _ = np.lib.format.read_magic(member)
                fmt = np.lib.format
                read_header = fmt.read_array_header_1_0 if major == 1 else fmt.read_array_header_2_0
                shape, _, dtype = read_header(member)
        except (KeyError, ValueError, OSError, zipfile.BadZipFile) as err:
            raise DataError(f"{path}: field {name}: unreadable array header: {err}") from err
        size = math.prod(shape) * dtype.itemsize
        if size > MAX_ARRAY_BYTES:
            raise DataError(
                f"{path}: field {name}: claims shape {shape} ({size / 2**30:.3g} GiB), over the "
                f"{MAX_ARRAY_BYTES >> 30} GiB a recording may hold"
            )
        if dtype.kind == "c":
            raise DataError(f"{path}: field {name}: complex values ({dtype}); positions are real numbers")


def skip_invalid_file(
    err: DataError, path: Path, skip_invalid: bool, invalid: dict[Path, str], what: str
) -> None:
    """In a bulk loader's ``except DataError``: re-raise, or (``skip_invalid``) warn and record
    ``invalid[path] = str(err)``."""
    if not skip_invalid:
        raise err
    warnings.warn(f"skipping invalid {what} file: {err}", stacklevel=3)
    invalid[path] = str(err)


class SkippedFiles(list[Path]):
    """The files a bulk loader left out: a list of paths (absent ones, then invalid ones, then too short
    ones; what the loaders always returned), which keeps the kinds apart (read it, do not append to it).

    Attributes:
        absent: requested files that do not exist.
        invalid: ``{path: the DataError message}`` of files that exist but could not be used.
        too_short: ``{path: why}`` of valid recordings with fewer frames than one window.
    """

    def __init__(
        self,
        absent: Iterable[Path] = (),
        invalid: Mapping[Path, str] | None = None,
        too_short: Mapping[Path, str] | None = None,
    ) -> None:
        self.absent = list(absent)
        self.invalid = dict(invalid or {})
        self.too_short = dict(too_short or {})
        super().__init__([*self.absent, *self.invalid, *self.too_short])

    @classmethod
    def joined(cls, parts: Iterable[SkippedFiles]) -> SkippedFiles:
        """The files several loads left out, in load order, the kinds still apart."""
        parts = list(parts)
        return cls(
            [p for s in parts for p in s.absent],
            {p: why for s in parts for p, why in s.invalid.items()},
            {p: why for s in parts for p, why in s.too_short.items()},
        )

    def summary(self) -> str:
        """One line, e.g. ``"1 absent: a.npz; 1 invalid: b.npz: field pose_giver: ..."``; ``""`` if none."""
        parts = []
        if self.absent:
            parts.append(f"{len(self.absent)} absent: {', '.join(map(str, self.absent))}")
        for label, reasons in (("invalid", self.invalid), ("too short for a window", self.too_short)):
            if reasons:
                parts.append(f"{len(reasons)} {label}: {'; '.join(reasons.values())}")
        return "; ".join(parts)
