"""The conversion cache (:mod:`detgn.data.cache`): hits, invalidation, corrupt entries; the memory-mapped
training frames."""

import os

import numpy as np
import pytest

from data.conftest import expmap_rows, write_rows
from detgn.data.cache import cache_dir, cached_arrays, cached_frames, frames_entry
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


def _pieces(sources):
    """``(rows, 2, 3)`` float32 pieces, one per source, each the source's size in rows."""
    return [np.full((s.stat().st_size, 2, 3), i, np.float32) for i, s in enumerate(sources)]


def _sources(tmp_path, sizes=(3, 5)):
    paths = [tmp_path / f"rec{i}.txt" for i in range(len(sizes))]
    for path, size in zip(paths, sizes, strict=True):
        path.write_bytes(b"x" * size)
    return paths


def test_frames_are_memory_mapped_from_one_entry_and_rebuilt_when_a_source_changes(tmp_path):
    sources = _sources(tmp_path)
    calls = []

    def build():
        calls.append(1)
        return iter(_pieces(sources))

    first = cached_frames(sources, "test", (8, 2, 3), build)
    assert isinstance(first, np.memmap) and not first.flags.writeable
    np.testing.assert_array_equal(first, np.concatenate(_pieces(sources)))
    assert frames_entry(sources, "test").is_file() and len(calls) == 1
    again = cached_frames(sources, "test", (8, 2, 3), build)
    assert len(calls) == 1 and np.array_equal(again, first)  # a hit: nothing built
    assert frames_entry(sources, "other kind") != frames_entry(sources, "test")
    assert frames_entry(sources[::-1], "test") != frames_entry(sources, "test")  # the order counts
    sources[1].write_bytes(b"y" * 4)  # a changed source: a new entry
    changed = cached_frames(sources, "test", (7, 2, 3), build)
    assert len(calls) == 2 and changed.shape == (7, 2, 3)


def test_a_bad_frames_entry_is_rebuilt(tmp_path):
    sources = _sources(tmp_path)
    entry = frames_entry(sources, "test")
    good = np.concatenate(_pieces(sources))
    for bad in (b"not an npy", None, np.zeros((7, 2, 3), np.float32), good.astype(np.float64)):
        if bad is None:  # NaN inside: found by the chunked check
            bad = good.copy()
            bad[-1, 1, 2] = np.nan
        if isinstance(bad, bytes):
            entry.write_bytes(bad)
        else:
            np.save(entry, bad)
        got = cached_frames(sources, "test", (8, 2, 3), lambda: iter(_pieces(sources)))
        assert got.dtype == np.float32 and np.array_equal(got, good)


def test_frames_not_cached_are_built_in_memory(tmp_path):
    sources = _sources(tmp_path)
    for given, use_cache in ((sources, False), (None, True)):
        got = cached_frames(given, "test", (8, 2, 3), lambda: iter(_pieces(sources)), use_cache)
        assert type(got) is np.ndarray and np.array_equal(got, np.concatenate(_pieces(sources)))
    assert not frames_entry(sources, "test").exists()
    nan = [np.full((8, 2, 3), np.nan, np.float32)]  # stored NaN would only be rebuilt: kept in memory
    assert np.isnan(cached_frames(sources, "test", (8, 2, 3), lambda: iter(nan))).all()
    assert not frames_entry(sources, "test").exists()


def test_pieces_that_do_not_make_the_shape_are_refused(tmp_path):
    sources = _sources(tmp_path)
    with pytest.raises(ValueError, match="7 frames, expected 8"):
        cached_frames(sources, "test", (8, 2, 3), lambda: iter([*_pieces(sources)[:1], np.zeros((4, 2, 3))]))
    with pytest.raises(ValueError, match="expected"):
        cached_frames(sources, "test", (8, 2, 3), lambda: iter([np.zeros((8, 3, 3))]))
    assert not frames_entry(sources, "test").exists() and not list(cache_dir().glob(".*.tmp"))
