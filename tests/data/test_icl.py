"""The ICL assembly loader (:mod:`detgn.data.icl`, .txt): real shared files and small malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA

from data.conftest import need
from detgn.data.icl import ASSUMED_FPS, load_icl, load_icl_file
from detgn.data.motion import DataError

ICL = SHARED_DATA / "icl_assembly"


def test_icl_first_file_plausible_metres() -> None:
    need(ICL)
    motion = load_icl_file(ICL / "Task1" / "Human1" / "trial1.txt")
    assert motion.positions.shape == (925, 6, 3)
    assert motion.positions.dtype == np.float32
    assert motion.units == "m"
    assert motion.fps == ASSUMED_FPS
    assert motion.meta["fps_assumed"] is True
    assert (motion.meta["task"], motion.meta["human"], motion.meta["trial"]) == (1, 1, 1)
    assert motion.skeleton.name == "arm6"
    lengths = {
        (a, b): np.median(np.linalg.norm(motion.positions[:, a] - motion.positions[:, b], axis=-1))
        for a, b in motion.skeleton.segments
    }
    ls, le, lw = motion.skeleton.index(["LeftShoulder", "LeftElbow", "LeftWrist"])
    rs, re_, rw = motion.skeleton.index(["RightShoulder", "RightElbow", "RightWrist"])
    for bone in ((ls, le), (le, lw), (rs, re_), (re_, rw)):
        assert 0.15 < lengths[bone] < 0.40, bone  # forearm / upper arm in metres
    assert 0.20 < lengths[(ls, rs)] < 0.50  # shoulder width


def test_icl_explicit_fps_is_not_assumed() -> None:
    need(ICL)
    motion = load_icl_file(ICL / "Task1" / "Human1" / "trial1.txt", fps=15.0)
    assert motion.fps == 15.0
    assert motion.meta["fps_assumed"] is False


def test_icl_release_has_one_invalid_file() -> None:
    need(ICL)
    bad = ICL / "Task3" / "Human2" / "trial2.txt"
    with pytest.raises(DataError, match=r"Task3/Human2/trial2\.txt: line 212, frame 211"):
        load_icl(ICL)
    with pytest.warns(UserWarning, match="trial2.txt"):
        motions, skipped = load_icl(ICL, skip_invalid=True)
    assert skipped == [bad]
    assert len(motions) == 19
    keys = [(m.meta["task"], m.meta["human"], m.meta["trial"]) for m in motions]
    assert keys == sorted(keys)
    assert all(np.isfinite(m.positions).all() for m in motions)


def test_icl_requested_missing_is_listed() -> None:
    need(ICL)
    motions, missing = load_icl(ICL, tasks=[1, 9], humans=[1], trials=[1, 7])
    assert [(m.meta["task"], m.meta["trial"]) for m in motions] == [(1, 1)]
    assert missing == [ICL / "Task1" / "Human1" / "trial7.txt", ICL / "Task9"]


def _icl_lines(T: int = 6) -> list[str]:
    rng = np.random.default_rng(1)
    values = rng.uniform(0.1, 1.0, size=(T, 18))
    return [" ".join(f"{v:.6e}" for v in row) for row in values]


def _icl_write(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "Task2" / "Human1" / "trial1.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_icl_synthetic_valid(tmp_path: Path) -> None:
    motion = load_icl_file(_icl_write(tmp_path, _icl_lines()))
    assert motion.positions.shape == (6, 6, 3)
    assert (motion.meta["task"], motion.meta["human"], motion.meta["trial"]) == (2, 1, 1)


def test_icl_17_columns_names_line(tmp_path: Path) -> None:
    lines = _icl_lines()
    lines[2] = " ".join(lines[2].split()[:17])
    with pytest.raises(DataError, match=r"trial1\.txt: line 3: 17 values, expected 18"):
        load_icl_file(_icl_write(tmp_path, lines))


def test_icl_nan_names_line_and_frame(tmp_path: Path) -> None:
    lines = _icl_lines()
    fields = lines[3].split()
    fields[4] = "nan"  # RightWrist y
    lines[3] = " ".join(fields)
    lines.insert(1, "")  # blank line: line numbers must still be right
    with pytest.raises(DataError, match=r"trial1\.txt: line 5, frame 3: joint RightWrist non-finite"):
        load_icl_file(_icl_write(tmp_path, lines))


def test_icl_joint_at_origin(tmp_path: Path) -> None:
    lines = _icl_lines()
    fields = lines[0].split()
    fields[15:18] = ["-0.0", "0.0", "0.0"]  # RightShoulder
    lines[0] = " ".join(fields)
    with pytest.raises(DataError, match=r"line 1, frame 0: joint RightShoulder at exactly \(0, 0, 0\)"):
        load_icl_file(_icl_write(tmp_path, lines))


def test_icl_load_keeps_only_the_requested_actions() -> None:
    """``--actions`` reaches node-group training: :meth:`NodeGroupDataset.load` keeps only those tasks."""
    from detgn.data.datasets import GroupTask, get_dataset

    need(ICL)
    ds = get_dataset("icl")
    every, _ = ds.load(ICL, "train", GroupTask())
    tasks = sorted({ds.action_of(r) for r in every})
    assert len(tasks) > 1
    kept, _ = ds.load(ICL, "train", GroupTask(), actions=(tasks[0],))
    assert 0 < len(kept) < len(every)
    assert {ds.action_of(r) for r in kept} == {tasks[0]}
