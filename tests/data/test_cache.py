"""The conversion cache (:mod:`detgn.data.cache`): hits, invalidation, corrupt entries."""

import os

import numpy as np

from data.conftest import expmap_rows, write_rows
from detgn.data.cache import cache_dir, cached_arrays
from detgn.data.h36m import load_h36m_file


def test_cache_hit_and_invalidation(tmp_path):
    path = write_rows(tmp_path / "S1" / "walking_1.txt.gz", expmap_rows())
    first = load_h36m_file(path)
    calls = []
    got = cached_arrays(path, "h36m-fk-sub2", lambda: calls.append(1) or {})
    assert not calls and np.array_equal(got["positions"], first.positions)
    # a changed source (new size and mtime) is converted again
    write_rows(path, expmap_rows(10))
    os.utime(path, ns=(1, 1))
    assert load_h36m_file(path).num_frames == 5


def test_corrupt_cache_entry_is_rebuilt(tmp_path):
    path = write_rows(tmp_path / "S1" / "walking_1.txt.gz", expmap_rows())
    load_h36m_file(path)
    entries = list(cache_dir().glob("walking_1.txt.gz.*.npz"))
    assert entries
    for entry in entries:
        entry.write_bytes(b"not a zip")
    assert load_h36m_file(path).num_frames == 3
