"""Forward kinematics, the Human3.6M / CMU loaders, the cache, and their errors on bad files."""

import gzip
import os

import numpy as np
import pytest
from conftest import shared
from scipy.spatial.transform import Rotation

from detgn.data.cache import cache_dir, cached_arrays
from detgn.data.cmu import load_cmu, load_cmu_file
from detgn.data.expmap import expmap_to_rotmat, forward_kinematics
from detgn.data.h36m import load_h36m, load_h36m_file
from detgn.data.motion import DataError
from detgn.skeleton import skeleton


def test_rodrigues_matches_scipy():
    rng = np.random.default_rng(1)
    r = rng.normal(size=(50, 3)) * 2.0
    np.testing.assert_allclose(expmap_to_rotmat(r), Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    np.testing.assert_array_equal(expmap_to_rotmat(np.zeros((1, 3)))[0], np.eye(3))


def test_fk_hand_computed_case():
    """Rotate RightUpLeg (joint 1) by +90 deg about z: its child RightLeg (offset (0, -442.89, 0))
    moves, in the row-vector convention p = o R, to (-132.95, 0, 0) + (0, -442.89, 0) @ Rz(90)."""
    s = skeleton("h36m32")
    e = np.zeros((1, 32, 3))
    e[0, 1] = [0.0, 0.0, np.pi / 2]
    pos = forward_kinematics(e, s)[0]
    # (0, -a, 0) @ [[0, -1, 0], [1, 0, 0], [0, 0, 1]] = (-a, 0, 0)
    np.testing.assert_allclose(pos[1], [-132.948591, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pos[2], [-132.948591 - 442.894612, 0.0, 0.0], atol=1e-9)
    # the whole chain below follows the rotation; the other leg is untouched
    np.testing.assert_allclose(pos[3], [-132.948591 - 442.894612 - 454.206447, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(pos[7], s.rest_positions_mm()[7], atol=1e-9)


def _bone_lengths(motion):
    p = motion.positions.astype(np.float64)
    segs = motion.skeleton.segments
    return np.stack([np.linalg.norm(p[:, c] - p[:, a], axis=-1) for a, c in segs], axis=1)  # (T, S)


def test_h36m_real_file_bones_constant_and_equal_to_offsets():
    root = shared("h36m")
    m = load_h36m_file(root / "S11" / "walking_1.txt.gz")
    assert m.units == "mm" and m.fps == 25.0 and m.positions.dtype == np.float32
    assert m.meta["subject"] == "S11" and m.meta["action"] == "walking" and m.meta["subsequence"] == 1
    lines = len(gzip.decompress((root / "S11" / "walking_1.txt.gz").read_bytes()).splitlines())
    assert m.num_frames == (lines + 1) // 2  # every 2nd frame of 50 fps
    lengths = _bone_lengths(m)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths_mm, lengths.shape), atol=2e-3)
    # global motion removed: the root stays at the origin, the hips at their offsets
    np.testing.assert_allclose(m.positions[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(
        m.positions[:, 1], np.broadcast_to(m.skeleton.offsets_mm[1], (m.num_frames, 3)), atol=1e-3
    )


def test_cmu_real_file_bones_constant():
    root = shared("cmu")
    m = load_cmu_file(root / "train" / "walking" / "walking_1.txt.gz")
    assert m.positions.shape[1:] == (38, 3) and m.fps == 25.0
    lengths = _bone_lengths(m)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths_mm, lengths.shape), atol=2e-3)


def test_missing_files_are_listed_not_invented():
    root = shared("h36m")
    motions, missing = load_h36m(root, ("S7",), ("discussion", "walking", "phoning"))
    names = sorted(p.name for p in missing)
    assert names == ["discussion_1.txt.gz", "discussion_2.txt.gz", "phoning_1.txt.gz"]
    assert missing.absent == missing and not missing.invalid  # (records, SkippedFiles), as every loader
    assert sorted((m.meta["action"], m.meta["subsequence"]) for m in motions) == [
        ("phoning", 2), ("walking", 1), ("walking", 2),
    ]  # fmt: skip
    motions, missing = load_cmu(shared("cmu"), ("train",), ("directing_traffic", "washwindow"))
    assert sorted(p.name for p in missing) == [
        "directing_traffic_2.txt.gz",
        "directing_traffic_3.txt.gz",
        "washwindow",
    ]
    assert [m.meta["subsequence"] for m in motions] == [1, 4]


# ---- malformed files written by the tests ------------------------------------------------------
def _write(path, rows, gz=True):
    text = "\n".join(",".join(str(v) for v in r) for r in rows) + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    return path


def _frames(n=6):
    rng = np.random.default_rng(0)
    return [list(rng.normal(scale=0.3, size=99).round(6)) for _ in range(n)]


def test_plain_txt_and_gz_load_identically(tmp_path):
    rows = _frames()
    a = load_h36m_file(_write(tmp_path / "S1" / "walking_1.txt.gz", rows), use_cache=False)
    b = load_h36m_file(_write(tmp_path / "S2" / "walking_1.txt", rows, gz=False), use_cache=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.num_frames == 3


def test_wrong_column_count_names_file_and_line(tmp_path):
    rows = _frames()
    rows[2] = rows[2][:-1]
    path = _write(tmp_path / "S1" / "walking_1.txt.gz", rows)
    with pytest.raises(DataError, match=r"walking_1\.txt\.gz: line 3: 98 values, expected 99"):
        load_h36m_file(path, use_cache=False)


def test_non_number_names_line_and_column(tmp_path):
    rows = _frames()
    rows[4][7] = "abc"
    path = _write(tmp_path / "S1" / "walking_1.txt.gz", rows)
    with pytest.raises(DataError, match=r"line 5, column 8: not a number: 'abc'"):
        load_h36m_file(path, use_cache=False)


def test_nan_names_file_line_and_frame(tmp_path):
    rows = _frames()
    rows[3][10] = "nan"
    path = _write(tmp_path / "S1" / "walking_1.txt.gz", rows)
    with pytest.raises(
        DataError, match=r"walking_1\.txt\.gz: line 4 \(source frame 3\): non-finite value nan"
    ):
        load_h36m_file(path, use_cache=False)
    rows[3][10] = "inf"
    with pytest.raises(DataError, match="non-finite value inf"):
        load_cmu_file(
            _write(
                tmp_path / "cmu" / "train" / "walking" / "walking_1.txt.gz", [r + [0.0] * 18 for r in rows]
            ),
            use_cache=False,
        )


def test_truncated_gzip_is_an_error(tmp_path):
    path = _write(tmp_path / "S1" / "walking_1.txt.gz", _frames(50))
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(DataError, match="truncated or corrupt gzip"):
        load_h36m_file(path, use_cache=False)


def test_cache_hit_and_invalidation(tmp_path):
    path = _write(tmp_path / "S1" / "walking_1.txt.gz", _frames())
    first = load_h36m_file(path)
    calls = []
    got = cached_arrays(path, "h36m-fk-sub2", lambda: calls.append(1) or {})
    assert not calls and np.array_equal(got["positions"], first.positions)
    # a changed source (new size and mtime) is converted again
    _write(path, _frames(10))
    os.utime(path, ns=(1, 1))
    assert load_h36m_file(path).num_frames == 5


def test_corrupt_cache_entry_is_rebuilt(tmp_path):
    path = _write(tmp_path / "S1" / "walking_1.txt.gz", _frames())
    load_h36m_file(path)
    entries = list(cache_dir().glob("walking_1.txt.gz.*.npz"))
    assert entries
    for entry in entries:
        entry.write_bytes(b"not a zip")
    assert load_h36m_file(path).num_frames == 3
