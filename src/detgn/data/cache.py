"""Conversion cache: arrays derived from a source file, stored as uncompressed ``.npz``.

The cache lives in ``$DETGN_CACHE_DIR``, else ``$XDG_CACHE_HOME/detgn``, else ``~/.cache/detgn``.
An entry is keyed by the source's absolute path and its ``stat``: size, ``st_mtime_ns``, inode and
``st_ctime_ns``, plus the kind of conversion and :data:`CACHE_VERSION`. The inode changes when the file
is replaced (a new copy, an editor's save-and-rename); the ctime (the inode-change time, which the
kernel sets on every write and every ``utime`` and user space cannot set) changes when it is edited in
place, even with its size and mtime restored. A ``chmod``/``chown`` also changes the ctime: that only
costs one rebuild. (On Windows ``st_ctime`` is the creation time, so there an in-place edit with a
restored mtime goes unseen.) Not a content hash: hashing the sources costs several times a warm load
of them, ``stat`` next to nothing (docs/BENCHMARKS.md, "Data loading").

Entries are written atomically (:func:`detgn.fileio.atomic_path`). An entry that is unreadable, lacks an
expected array, has another shape than expected or holds NaN/inf is rebuilt from the source, never
trusted (see ``expect`` of :func:`cached_arrays`).

Training frames (:func:`cached_frames`): the frames of many sources end to end, one float32 ``.npy``
entry (``frames.<digest>.npy``) keyed by every source's path and ``stat`` as above (in order), the kind
of conversion and :data:`CACHE_VERSION`; memory-mapped read-only, so a training set larger than memory
trains. It is written one piece at a time, and its NaN/inf check reads it in chunks, so neither holds
the whole array in memory. Entries are never deleted: a changed source leaves the old entry behind, as
for the per-file entries (empty the folder to reclaim the space).
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from detgn.fileio import atomic_path

CACHE_VERSION = 2
"""2: keyed on inode and ctime too."""

Shape = tuple[int | None, ...]
"""An expected array shape; ``None`` matches any size on that axis."""


def cache_dir() -> Path:
    """The cache directory (not created)."""
    if os.environ.get("DETGN_CACHE_DIR"):
        return Path(os.environ["DETGN_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "detgn"


def source_key(source: Path) -> str:
    """What an entry's key holds of ``source``: its absolute path, size, mtime, inode and ctime."""
    st = source.stat()
    return f"{source.resolve()}|{st.st_size}|{st.st_mtime_ns}|{st.st_ino}|{st.st_ctime_ns}"


def _entry(source: Path, kind: str) -> Path:
    key = f"{source_key(source)}|{kind}|{CACHE_VERSION}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:32]
    return cache_dir() / f"{source.name}.{digest}.npz"


def valid_arrays(arrays: Mapping[str, np.ndarray], expect: Mapping[str, Shape] | None) -> bool:
    """Whether ``arrays`` holds every array named in ``expect``, floating point, finite and of that
    shape (``None`` in a shape: any size); ``expect=None`` accepts anything."""
    for name, shape in (expect or {}).items():
        a = arrays.get(name)
        if a is None or not np.issubdtype(a.dtype, np.floating) or a.ndim != len(shape):
            return False
        if any(want is not None and got != want for got, want in zip(a.shape, shape, strict=True)):
            return False
        if not np.isfinite(a).all():
            return False
    return True


def cached_arrays(
    source: Path,
    kind: str,
    build: Callable[[], dict[str, np.ndarray]],
    use_cache: bool = True,
    expect: Mapping[str, Shape] | None = None,
) -> dict[str, np.ndarray]:
    """``build()``'s arrays for ``source``, from the cache when a valid entry exists.

    Args:
        source: the file the arrays are derived from (must exist).
        kind: names the conversion and its parameters, e.g. ``"h36m-fk-sub2"``.
        build: computes the arrays; called on a cache miss or an invalid entry.
        use_cache: ``False`` always builds and writes nothing.
        expect: arrays an entry must hold, by name, with their shapes, e.g.
            ``{"positions": (None, 32, 3)}``; an entry without one of them, of another shape, not
            floating point or with NaN/inf is rebuilt (:func:`valid_arrays`). Built arrays that fail it
            are returned but not stored.
    """
    if not use_cache:
        return build()
    entry = _entry(source, kind)
    if entry.exists():
        try:
            with np.load(entry, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            if valid_arrays(arrays, expect):
                return arrays
        except (OSError, ValueError, zipfile.BadZipFile, EOFError):
            pass  # corrupt entry (e.g. a crash of another writer's filesystem): rebuild it
    arrays = build()
    if not valid_arrays(arrays, expect):
        return arrays  # the loader's own checks judge these; a bad entry would only be rebuilt each time
    try:
        with atomic_path(entry) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)  # type: ignore[arg-type]  # numpy's stub matches **arrays to allow_pickle
    except OSError:
        pass  # a read-only or full cache directory only costs speed
    return arrays


_CHECK_BYTES = 1 << 26
"""Bytes of a frames entry its NaN/inf check reads at a time."""


def frames_entry(sources: Sequence[Path], kind: str) -> Path:
    """The cache file of :func:`cached_frames` for ``sources`` (in order) and ``kind``."""
    key = "\n".join([*(source_key(Path(s)) for s in sources), kind, str(CACHE_VERSION)])
    return cache_dir() / f"frames.{hashlib.sha256(key.encode()).hexdigest()[:32]}.npy"


def cached_frames(
    sources: Sequence[Path] | None,
    kind: str,
    shape: tuple[int, ...],
    build: Callable[[], Iterable[np.ndarray]],
    use_cache: bool = True,
) -> np.ndarray:
    """The float32 array of ``shape`` that ``build()``'s pieces make end to end (along the first axis),
    memory-mapped read-only from its cache entry (:func:`frames_entry`), built on a miss.

    Args:
        sources: the files the pieces derive from, in order (each must exist); None: not cached (a
            piece without a file), the pieces are concatenated in memory.
        kind: names the conversion and its parameters.
        shape: ``(rows, ...)``: the rows of all pieces together, then the shape of a row.
        build: yields the pieces in order, each ``(rows_i, *shape[1:])``; called on a miss, once (again
            only if a piece holds NaN/inf or the folder cannot be written: then the array is built in
            memory and not stored), its pieces written to the entry one at a time.
        use_cache: ``False`` concatenates the pieces in memory and writes nothing.
    Returns:
        ``np.memmap`` (read-only) of the entry, or an in-memory array when not cached.
    Raises:
        ValueError: the pieces do not make ``shape`` (e.g. a source changed between the caller's look at
            it and ``build``); nothing is stored.
    """
    if not use_cache or sources is None or not shape[0]:
        return _concatenated(build(), shape)
    entry = frames_entry(sources, kind)
    frames = _valid_frames(entry, shape)
    if frames is not None:
        return frames
    try:
        with atomic_path(entry) as tmp, open(tmp, "wb") as f:
            _write_frames(f, build(), shape)
    except (OSError, _NotFinite):
        return _concatenated(build(), shape)  # a read-only or full cache folder only costs memory
    return np.load(entry, mmap_mode="r", allow_pickle=False)


class _NotFinite(Exception):
    """A piece holds NaN/inf: the loader's checks judge it; a bad entry would only be rebuilt each time."""


def _pieces(pieces: Iterable[np.ndarray], shape: tuple[int, ...]) -> Iterable[np.ndarray]:
    """Each piece as float32, checked against ``shape``; ``ValueError`` when they do not make it."""
    rows = 0
    for piece in pieces:
        if piece.shape[1:] != shape[1:]:
            raise ValueError(f"frames of shape {piece.shape[1:]}, expected {shape[1:]}")
        rows += len(piece)
        yield np.ascontiguousarray(piece, dtype=np.float32)
    if rows != shape[0]:
        raise ValueError(f"{rows} frames, expected {shape[0]}: did a source change while it was read?")


def _concatenated(pieces: Iterable[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    out = list(_pieces(pieces, shape))
    return np.concatenate(out) if out else np.zeros(shape, np.float32)


def _write_frames(f, pieces: Iterable[np.ndarray], shape: tuple[int, ...]) -> None:
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float32)), "fortran_order": False}
    np.lib.format.write_array_header_1_0(f, {**header, "shape": shape})
    for piece in _pieces(pieces, shape):
        if not np.isfinite(piece).all():
            raise _NotFinite
        f.write(piece.data)


def _valid_frames(entry: Path, shape: tuple[int, ...]) -> np.ndarray | None:
    """The entry memory-mapped, if it is a float32 array of ``shape`` with no NaN/inf (read in chunks, not
    through the map, so that the check leaves no pages resident); else None."""
    try:
        frames = np.load(entry, mmap_mode="r", allow_pickle=False)
        if frames.dtype != np.float32 or frames.shape != shape or not frames.flags.c_contiguous:
            return None
        with open(entry, "rb") as f:
            f.seek(frames.offset)
            while chunk := f.read(_CHECK_BYTES):
                if len(chunk) % 4 or not np.isfinite(np.frombuffer(chunk, np.float32)).all():
                    return None
        return frames
    except (OSError, ValueError):
        return None  # absent, or a corrupt entry: rebuild it
