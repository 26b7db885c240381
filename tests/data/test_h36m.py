"""The Human3.6M loader (:mod:`detgn.data.h36m`): a real file, missing files, and its errors on bad files."""

import gzip

import numpy as np
import pytest
from conftest import shared

from data.conftest import bone_lengths, expmap_rows, write_rows
from detgn.data.cmu import load_cmu, load_cmu_file
from detgn.data.h36m import load_h36m, load_h36m_file
from detgn.data.motion import DataError


def test_h36m_real_file_bones_constant_and_equal_to_offsets():
    root = shared("h36m")
    m = load_h36m_file(root / "S11" / "walking_1.txt.gz")
    assert m.units == "mm" and m.fps == 25.0 and m.positions.dtype == np.float32
    assert m.meta["subject"] == "S11" and m.meta["action"] == "walking" and m.meta["subsequence"] == 1
    lines = len(gzip.decompress((root / "S11" / "walking_1.txt.gz").read_bytes()).splitlines())
    assert m.num_frames == (lines + 1) // 2  # every 2nd frame of 50 fps
    lengths = bone_lengths(m)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths_mm, lengths.shape), atol=2e-3)
    # global motion removed: the root stays at the origin, the hips at their offsets
    np.testing.assert_allclose(m.positions[:, 0], 0.0, atol=1e-6)
    np.testing.assert_allclose(
        m.positions[:, 1], np.broadcast_to(m.skeleton.offsets_mm[1], (m.num_frames, 3)), atol=1e-3
    )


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


def test_plain_txt_and_gz_load_identically(tmp_path):
    rows = expmap_rows()
    a = load_h36m_file(write_rows(tmp_path / "S1" / "walking_1.txt.gz", rows), use_cache=False)
    b = load_h36m_file(write_rows(tmp_path / "S2" / "walking_1.txt", rows, gz=False), use_cache=False)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.num_frames == 3


def test_wrong_column_count_names_file_and_line(tmp_path):
    rows = expmap_rows()
    rows[2] = rows[2][:-1]
    path = write_rows(tmp_path / "S1" / "walking_1.txt.gz", rows)
    with pytest.raises(DataError, match=r"walking_1\.txt\.gz: line 3: 98 values, expected 99"):
        load_h36m_file(path, use_cache=False)


def test_non_number_names_line_and_column(tmp_path):
    rows = expmap_rows()
    rows[4][7] = "abc"
    path = write_rows(tmp_path / "S1" / "walking_1.txt.gz", rows)
    with pytest.raises(DataError, match=r"line 5, column 8: not a number: 'abc'"):
        load_h36m_file(path, use_cache=False)


def test_nan_names_file_line_and_frame(tmp_path):
    rows = expmap_rows()
    rows[3][10] = "nan"
    path = write_rows(tmp_path / "S1" / "walking_1.txt.gz", rows)
    with pytest.raises(
        DataError, match=r"walking_1\.txt\.gz: line 4 \(source frame 3\): non-finite value nan"
    ):
        load_h36m_file(path, use_cache=False)
    rows[3][10] = "inf"
    with pytest.raises(DataError, match="non-finite value inf"):
        load_cmu_file(
            write_rows(
                tmp_path / "cmu" / "train" / "walking" / "walking_1.txt.gz", [r + [0.0] * 18 for r in rows]
            ),
            use_cache=False,
        )


def test_truncated_gzip_is_an_error(tmp_path):
    path = write_rows(tmp_path / "S1" / "walking_1.txt.gz", expmap_rows(50))
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(DataError, match="truncated or corrupt gzip"):
        load_h36m_file(path, use_cache=False)
