"""Time blocks (:class:`detgn.data.blocks.TimeBlocks`): held-out parts of every recording that the means,
the heads and the calibration each have to themselves."""

from __future__ import annotations

import numpy as np
import pytest

from detgn.data.blocks import BLOCK_LAYOUTS, DEFAULT_BLOCK_LAYOUT, TimeBlocks, recording_key
from detgn.data.motion import Motion
from detgn.data.windows import EvalWindows, training_starts
from detgn.skeleton import H36M_EVAL, skeleton

LENGTH = 35
TIME_BLOCKS = BLOCK_LAYOUTS[DEFAULT_BLOCK_LAYOUT]  # the shipped models' layout


def _frames(starts: np.ndarray) -> set[int]:
    return {int(f) for s in starts for f in range(s, s + LENGTH)}


def test_the_parts_share_no_frame_and_no_window_straddles_a_block():
    blocks = TimeBlocks(every=10, frames=250)
    starts = training_starts(5000, LENGTH)
    parts = {p: blocks.select(starts, LENGTH, p) for p in ("train", "heads", "calibration")}
    for p, s in parts.items():
        assert len(s), p
        assert np.all(s // 250 == (s + LENGTH - 1) // 250), p  # inside one block
    assert not _frames(parts["train"]) & _frames(parts["heads"])
    assert not _frames(parts["train"]) & _frames(parts["calibration"])
    assert not _frames(parts["heads"]) & _frames(parts["calibration"])
    assert set((parts["heads"] // 250) % 10) == {0} and set((parts["calibration"] // 250) % 10) == {5}
    # 20 blocks: 2 for the heads, 2 for the calibration, 16 train; each block has 250 - 35 + 1 windows
    assert [len(parts[p]) for p in ("train", "heads", "calibration")] == [16 * 216, 2 * 216, 2 * 216]
    assert blocks.select(starts, LENGTH, "all") is starts


def test_eval_windows_in_blocks_keep_only_that_part_and_say_so():
    motion = Motion(np.zeros((2500, 32, 3), np.float32), 25.0, "mm", skeleton("h36m32"), {})
    tw = EvalWindows("h36m", "all", ("S1",), 10, 25, 25.0, H36M_EVAL)
    tw.starts = {
        "walking": [(motion, training_starts(2500, LENGTH))],
        "eating": [(motion, np.arange(500, 520))],
    }
    cal = tw.in_blocks("calibration")
    assert cal.blocks == "calibration" and tw.blocks == "all"
    assert list(cal.starts) == ["walking"]  # eating's windows all lie in block 1, a training block
    ((m, s),) = cal.starts["walking"]
    wanted = TIME_BLOCKS.select(training_starts(2500, LENGTH), LENGTH, "calibration")
    assert m is motion and np.array_equal(s, wanted)
    assert tw.in_blocks("all") is tw


@pytest.mark.parametrize("part", ["heads", "calibration", "train"])
def test_every_part_has_windows_in_a_long_recording(part):
    assert len(TIME_BLOCKS.select(training_starts(4000, LENGTH), LENGTH, part)) > 0


def test_the_recording_name_shifts_which_blocks_are_held_out_the_same_way_everywhere():
    key = recording_key("/any/machine/S1/walking_1.txt.gz")
    assert key == "S1/walking_1.txt.gz" and recording_key(None) == ""
    starts = training_starts(8000, LENGTH)
    held = {k: TIME_BLOCKS.select(starts, LENGTH, "heads", k) // 400 for k in ("S1/walking_1.txt.gz", "")}
    assert len(set(held[key])) == 2 and set(held[key]) != set(held[""])


def test_the_1in20_layout_trains_across_train_edges_and_never_touches_a_held_out_frame():
    blocks = BLOCK_LAYOUTS["1in20"]
    starts = training_starts(40 * 400, LENGTH)  # 40 blocks: 2 for the heads, 2 for the calibration
    parts = {p: blocks.select(starts, LENGTH, p) for p in ("train", "heads", "calibration")}
    held = _frames(parts["heads"]) | _frames(parts["calibration"])
    assert not _frames(parts["train"]) & held
    assert not _frames(parts["heads"]) & _frames(parts["calibration"])
    assert set((parts["heads"] // 400) % 20) == {0} and set((parts["calibration"] // 400) % 20) == {10}
    straddle = parts["train"] // 400 != (parts["train"] + LENGTH - 1) // 400
    # blocks 0, 10, 20 and 30 are held out: 39 edges, 7 of them next to a held-out block, and each of the
    # other 32 keeps its 34 straddling windows; the default layout keeps none of them
    assert straddle.sum() == 32 * 34
    assert len(parts["train"]) == 36 * 366 + 32 * 34
    assert len(TIME_BLOCKS.select(starts, LENGTH, "train")) == 32 * 366
    assert len(parts["heads"]) == len(parts["calibration"]) == 2 * 366


def test_eval_windows_record_the_layout_they_were_cut_with():
    motion = Motion(np.zeros((16000, 32, 3), np.float32), 25.0, "mm", skeleton("h36m32"), {})
    tw = EvalWindows("h36m", "all", ("S1",), 10, 25, 25.0, H36M_EVAL)
    tw.starts = {"walking": [(motion, training_starts(16000, LENGTH))]}
    cal = tw.in_blocks("calibration", "1in20")
    assert cal.block_layout == "1in20" and tw.in_blocks("calibration").block_layout == "1in10"
    ((_, s),) = cal.starts["walking"]
    assert np.array_equal(
        s, BLOCK_LAYOUTS["1in20"].select(training_starts(16000, LENGTH), LENGTH, "calibration")
    )
