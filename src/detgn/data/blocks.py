"""Time blocks: held-out parts of every recording that the means, the covariance heads and the
calibration each see alone (:class:`TimeBlocks`, ``--blocks``).

This module imports no numpy (the start frames it filters are the caller's arrays), so that
:mod:`detgn.config` can take :data:`BlockPart` for its flags.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

if TYPE_CHECKING:
    import numpy as np

BlockPart = Literal["all", "train", "heads", "calibration"]
"""Which time blocks of every recording a verb uses (:class:`TimeBlocks`); ``all``: no blocks."""


@dataclass(frozen=True)
class TimeBlocks:
    """Every recording cut into consecutive blocks of ``frames`` frames (from frame 0), numbered ``b``;
    with ``r`` a number of the recording's name (:func:`recording_key`), block ``(b + r) % every == 0``
    holds out errors for fitting the covariance heads, ``== every // 2`` for calibrating them, and the
    rest trains the means (``r`` spreads the held-out blocks over the recordings' beginnings, middles and
    ends). A window belongs to a block only if it lies inside it, so no training window shares a frame
    with a held-out one. The default: 16 s blocks at 25 fps, one in ten for the heads and one in ten for
    the calibration."""

    every: int = 10
    frames: int = 400

    def select(self, starts: np.ndarray, length: int, part: BlockPart, source: object = None) -> np.ndarray:
        """The ``starts`` (window start frames of the recording read from ``source``, its file) whose
        ``length``-frame windows lie in ``part``'s blocks (``all``: every one)."""
        if part == "all":
            return starts
        block = starts // self.frames
        inside = block == (starts + length - 1) // self.frames
        role = (block + zlib.crc32(recording_key(source).encode())) % self.every
        wanted = {"heads": role == 0, "calibration": role == self.every // 2}.get(
            part, (role != 0) & (role != self.every // 2)
        )
        return starts[inside & wanted]


def recording_key(source: object) -> str:
    """The name a recording's blocks are numbered by: its file and folder (``S1/walking_1.txt.gz``), the
    same on every machine; ``""`` without a source file."""
    if not source:
        return ""
    path = Path(str(source))
    return f"{path.parent.name}/{path.name}"


TIME_BLOCKS = TimeBlocks()
"""The blocks every verb's ``--blocks`` refers to (one rule, so train, calibrate and eval agree)."""
