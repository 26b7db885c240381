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

BlockLayout = Literal["1in10", "1in20"]
"""How the blocks are laid out (:data:`BLOCK_LAYOUTS`); a model's means, heads and calibration use one."""


@dataclass(frozen=True)
class TimeBlocks:
    """Every recording cut into consecutive blocks of ``frames`` frames (from frame 0), numbered ``b``;
    with ``r`` a number of the recording's name (:func:`recording_key`), block ``(b + r) % every == 0``
    holds out errors for fitting the covariance heads, ``== every // 2`` for calibrating them, and the
    rest trains the means (``r`` spreads the held-out blocks over the recordings' beginnings, middles and
    ends). A window belongs to a block only if it lies inside it, so no training window shares a frame
    with a held-out one; with ``train_across_edges`` a means window may also span the edge between two
    train blocks. The default: 16 s blocks at 25 fps, one in ten for the heads and one in ten for the
    calibration."""

    every: int = 10
    frames: int = 400
    train_across_edges: bool = False

    def select(self, starts: np.ndarray, length: int, part: BlockPart, source: object = None) -> np.ndarray:
        """The ``starts`` (window start frames of the recording read from ``source``, its file) whose
        ``length``-frame windows lie in ``part``'s blocks (``all``: every one)."""
        if part == "all":
            return starts
        key = zlib.crc32(recording_key(source).encode())
        first, last = starts // self.frames, (starts + length - 1) // self.frames
        role, role_last = (first + key) % self.every, (last + key) % self.every
        held = {"heads": 0, "calibration": self.every // 2}  # the held-out parts' roles
        if part in held:
            return starts[(first == last) & (role == held[part])]

        def trains(r: np.ndarray) -> np.ndarray:
            return (r != held["heads"]) & (r != held["calibration"])

        return starts[trains(role) & trains(role_last) & ((first == last) | self.train_across_edges)]


def recording_key(source: object) -> str:
    """The name a recording's blocks are numbered by: its file and folder (``S1/walking_1.txt.gz``), the
    same on every machine; ``""`` without a source file."""
    if not source:
        return ""
    path = Path(str(source))
    return f"{path.parent.name}/{path.name}"


DEFAULT_BLOCK_LAYOUT: BlockLayout = "1in10"
"""The layout of ``--block-layout``'s default (the shipped models')."""

BLOCK_LAYOUTS: dict[BlockLayout, TimeBlocks] = {
    "1in10": TimeBlocks(),
    "1in20": TimeBlocks(every=20, train_across_edges=True),
}
"""The layouts ``--block-layout`` names (one rule each, so train, calibrate and eval agree). ``1in10`` (the
default): 1 block in 10 each for the heads and the calibration, means windows inside one block (about 74 %
of the windows train the means); ``1in20``: 1 in 20 each, means windows across train-train edges too
(about 88 %)."""
