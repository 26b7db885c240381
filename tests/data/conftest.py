"""Helpers of the dataset tests: bone lengths of a loaded motion, exp-map text files written by the
tests, the real shared folders."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
from conftest import shared


def need(folder: Path) -> None:
    """Skip the test unless the shared data folder ``folder`` is present."""
    shared(folder.name)


def bone_lengths(motion):
    """``(T, S)`` mm, the length of every segment in every frame of a loaded motion."""
    p = motion.positions.astype(np.float64)
    segs = motion.skeleton.segments
    return np.stack([np.linalg.norm(p[:, c] - p[:, a], axis=-1) for a, c in segs], axis=1)  # (T, S)


def write_rows(path, rows, gz=True):
    """``rows`` as the comma-separated lines of an exp-map release file, gzip-compressed unless ``gz``
    is False."""
    text = "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    return path


def expmap_rows(n=6):
    """``n`` rows of 99 Human3.6M exp-map values (33 x 3), random about 0.3 rad."""
    rng = np.random.default_rng(0)
    return [list(rng.normal(scale=0.3, size=99).round(6)) for _ in range(n)]
