"""Conversion cache: arrays derived from a source file, stored as uncompressed ``.npz``.

The cache lives in ``$DETGN_CACHE_DIR``, else ``$XDG_CACHE_HOME/detgn``, else ``~/.cache/detgn``.
An entry is keyed by the source's absolute path, size and modification time, the kind of conversion
and :data:`CACHE_VERSION`; editing or replacing the source file invalidates it. Entries are written
atomically (temporary file, then rename) and an unreadable entry is rebuilt, never trusted.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

CACHE_VERSION = 1


def cache_dir() -> Path:
    """The cache directory (not created)."""
    if os.environ.get("DETGN_CACHE_DIR"):
        return Path(os.environ["DETGN_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "detgn"


def _entry(source: Path, kind: str) -> Path:
    st = source.stat()
    key = f"{source.resolve()}|{st.st_size}|{st.st_mtime_ns}|{kind}|{CACHE_VERSION}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:32]
    return cache_dir() / f"{source.name}.{digest}.npz"


def cached_arrays(
    source: Path, kind: str, build: Callable[[], dict[str, np.ndarray]], use_cache: bool = True
) -> dict[str, np.ndarray]:
    """``build()``'s arrays for ``source``, from the cache when a valid entry exists.

    Args:
        source: the file the arrays are derived from (must exist).
        kind: names the conversion and its parameters, e.g. ``"h36m-fk-sub2"``.
        build: computes the arrays; called on a cache miss.
        use_cache: ``False`` always builds and writes nothing.
    """
    if not use_cache:
        return build()
    entry = _entry(source, kind)
    if entry.exists():
        try:
            with np.load(entry, allow_pickle=False) as data:
                return {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile, EOFError):
            pass  # corrupt entry (e.g. a crash of another writer's filesystem): rebuild it
    arrays = build()
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=entry.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, entry)
    except OSError:
        pass  # a read-only or full cache directory only costs speed
    return arrays
