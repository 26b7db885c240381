"""Handover (.npz) and ICL assembly (.txt) loaders: real shared files and small malformed files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED_DATA, shared

from detgn.data.handover import load_handover, load_handover_file
from detgn.data.icl import ASSUMED_FPS, load_icl, load_icl_file
from detgn.data.motion import DataError

HANDOVER = SHARED_DATA / "handover"
ICL = SHARED_DATA / "icl_assembly"


def _need(folder: Path) -> None:
    shared(folder.name)


# -------------------------------------------------------------------------------------------------
# Real handover files


def test_handover_first_file() -> None:
    _need(HANDOVER)
    rec = load_handover_file(HANDOVER / "motion_normal_0.npz")
    T = rec.num_frames
    assert T > 0
    for person in (rec.giver, rec.receiver):
        assert person.positions.shape == (T, 34, 3)
        assert person.positions.dtype == np.float32
        assert person.units == "m"
        assert person.fps == 30.0
        assert person.skeleton.name == "zed34"
    assert rec.object_position.shape == (T, 3)
    assert rec.object_quaternion.shape == (T, 4)
    np.testing.assert_allclose(np.linalg.norm(rec.object_quaternion, axis=1), 1.0, atol=1e-5)
    assert rec.meta["motion_index"] == 0
    assert rec.meta["source"].endswith("motion_normal_0.npz")
    # Metres: upper arm (LeftShoulder-LeftElbow) of an adult.
    skel = rec.giver.skeleton
    sh, el = skel.index(["LeftShoulder", "LeftElbow"])
    upper = np.linalg.norm(rec.giver.positions[:, sh] - rec.giver.positions[:, el], axis=-1)
    assert 0.15 < np.median(upper) < 0.45


def test_handover_all_files_sorted() -> None:
    _need(HANDOVER)
    recordings, missing = load_handover(HANDOVER)
    indices = [r.meta["motion_index"] for r in recordings]
    assert indices == sorted(indices)
    assert len(recordings) == len(list(HANDOVER.glob("motion_normal_*.npz")))
    assert missing == [
        HANDOVER / f"motion_normal_{i}.npz" for i in range(indices[-1]) if i not in set(indices)
    ]
    assert {r.fps for r in recordings} == {30.0}


def test_handover_requested_missing_is_listed() -> None:
    _need(HANDOVER)
    recordings, missing = load_handover(HANDOVER, indices=[2, 1, 999_999])
    assert [r.meta["motion_index"] for r in recordings] == [1, 2]
    assert missing == [HANDOVER / "motion_normal_999999.npz"]


# -------------------------------------------------------------------------------------------------
# Real ICL files


def test_icl_first_file_plausible_metres() -> None:
    _need(ICL)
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
    _need(ICL)
    motion = load_icl_file(ICL / "Task1" / "Human1" / "trial1.txt", fps=15.0)
    assert motion.fps == 15.0
    assert motion.meta["fps_assumed"] is False


def test_icl_release_has_one_invalid_file() -> None:
    _need(ICL)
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
    _need(ICL)
    motions, missing = load_icl(ICL, tasks=[1, 9], humans=[1], trials=[1, 7])
    assert [(m.meta["task"], m.meta["trial"]) for m in motions] == [(1, 1)]
    assert missing == [ICL / "Task1" / "Human1" / "trial7.txt", ICL / "Task9"]


# -------------------------------------------------------------------------------------------------
# Malformed handover files


def _fields(T: int = 6) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(T, 4))
    return {
        "pose_giver": (rng.normal(size=(T, 34, 3)) + 1.0).astype(np.float32),
        "pose_receiver": (rng.normal(size=(T, 34, 3)) + 1.0).astype(np.float32),
        "pose_object": (rng.normal(size=(T, 3)) + 1.0).astype(np.float32),
        "quat_object": (quat / np.linalg.norm(quat, axis=1, keepdims=True)).astype(np.float32),
        "fps": np.array(30, dtype=np.int32),
    }


def _write(tmp_path: Path, fields: dict[str, np.ndarray], index: int = 7) -> Path:
    path = tmp_path / f"motion_normal_{index}.npz"
    np.savez(path, **fields)
    return path


def test_handover_synthetic_valid(tmp_path: Path) -> None:
    rec = load_handover_file(_write(tmp_path, _fields()))
    assert rec.num_frames == 6
    assert rec.meta["motion_index"] == 7
    assert rec.giver.meta["role"] == "giver"


def test_handover_missing_field(tmp_path: Path) -> None:
    fields = _fields()
    del fields["quat_object"]
    with pytest.raises(DataError, match=r"motion_normal_7\.npz.*quat_object"):
        load_handover_file(_write(tmp_path, fields))


def test_handover_wrong_shape(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_giver"] = fields["pose_giver"][:, :25]
    with pytest.raises(DataError, match=r"motion_normal_7\.npz: field pose_giver: shape \(6, 25, 3\)"):
        load_handover_file(_write(tmp_path, fields))


def test_handover_mismatched_frame_counts(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_object"] = fields["pose_object"][:-1]
    with pytest.raises(DataError, match=r"different frame counts.*pose_object 5"):
        load_handover_file(_write(tmp_path, fields))


def test_handover_nan_names_field_and_frame(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_receiver"][3, 10, 1] = np.nan
    with pytest.raises(DataError) as err:
        load_handover_file(_write(tmp_path, fields))
    message = str(err.value)
    assert "motion_normal_7.npz" in message
    assert "pose_receiver" in message
    assert "frame 3" in message


def test_handover_truncated_npz(tmp_path: Path) -> None:
    path = _write(tmp_path, _fields())
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"motion_normal_7\.npz.*truncated or corrupt"):
        load_handover_file(path)


def test_handover_point_at_origin_and_bad_quaternion(tmp_path: Path) -> None:
    fields = _fields()
    fields["pose_giver"][2, 5] = 0.0
    with pytest.raises(DataError, match=r"pose_giver: frame 2, joint 5 \(LeftShoulder\).*\(0, 0, 0\)"):
        load_handover_file(_write(tmp_path, fields))
    fields = _fields()
    fields["quat_object"][4] = 0.0
    with pytest.raises(DataError, match="quat_object: frame 4"):
        load_handover_file(_write(tmp_path, fields))


def test_load_handover_skip_invalid(tmp_path: Path) -> None:
    _write(tmp_path, _fields(), index=0)
    broken = _fields()
    broken["pose_giver"][1, 0, 0] = np.inf
    bad = _write(tmp_path, broken, index=2)
    with pytest.raises(DataError, match="pose_giver: frame 1"):
        load_handover(tmp_path)
    with pytest.warns(UserWarning, match="motion_normal_2"):
        recordings, skipped = load_handover(tmp_path, skip_invalid=True)
    assert [r.meta["motion_index"] for r in recordings] == [0]
    assert skipped == [tmp_path / "motion_normal_1.npz", bad]  # gap in the numbering, then invalid


# -------------------------------------------------------------------------------------------------
# Malformed ICL files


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
