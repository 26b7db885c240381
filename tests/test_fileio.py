"""Every file detgn writes for later reading goes through one atomic writer (``detgn.fileio.atomic_path``):
a temporary ``.NAME.PID.tmp`` beside the file, then a rename; an error leaves the old file and no
temporary; what a killed writer leaves in a run folder is what ``detgn.train.remove_orphans`` deletes."""

from __future__ import annotations

import json
import os
from fnmatch import fnmatch
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import recording

from detgn import fileio
from detgn.data.cache import cached_arrays
from detgn.data.fileformat import read_recording, write_recording
from detgn.model.io import atomic_save
from detgn.train import EpochRow, remove_orphans
from detgn.train.checkpoint import write_metrics


def test_atomic_write_replaces_the_file_or_leaves_it(tmp_path):
    path = tmp_path / "new" / "a.txt"
    assert fileio.atomic_write_text(path, "first\n") == path and path.read_text() == "first\n"
    fileio.atomic_write_bytes(path, b"second\n")
    assert path.read_bytes() == b"second\n"

    class Boom(Exception):
        pass

    with pytest.raises(Boom), fileio.atomic_path(path) as tmp:
        tmp.write_text("half")
        raise Boom
    assert path.read_bytes() == b"second\n"
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.txt"]


def _metrics(path: Path) -> None:
    mm = dict(
        train_mpjpe_mm=(50.0,), val_mpjpe_mm=(60.0,), val_ensemble_mpjpe_mm=59.0, val_zero_velocity_mm=None
    )
    row = EpochRow(epoch=1, steps=4, lr=1e-3, **mm, seconds=1.0, samples_per_s=32.0)
    write_metrics(path, [row], [0])


WRITERS = {
    "write_json": ("eval.json", lambda p: fileio.write_json(p, {"a": float("nan")})),
    "atomic_save": ("best.safetensors", lambda p: atomic_save({"x": torch.zeros(3)}, p, {"format": "x"})),
    "metrics.csv": ("metrics.csv", _metrics),
    "recording.npz": ("take.npz", lambda p: write_recording(p, recording())),
    "recording.csv": ("take.csv", lambda p: write_recording(p, recording())),
}


@pytest.fixture
def renames(monkeypatch) -> list[tuple[Path, Path]]:
    """Every ``(temporary, file)`` rename of the atomic writer, as it happens."""
    done, real = [], os.replace

    def recorded(src, dst):
        done.append((Path(src), Path(dst)))
        real(src, dst)

    monkeypatch.setattr(fileio.os, "replace", recorded)
    return done


@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_every_writer_renames_a_temporary_that_remove_orphans_deletes(tmp_path, renames, writer):
    name, write = WRITERS[writer]
    write(tmp_path / name)
    assert renames and (tmp_path / name) in [dst for _, dst in renames]
    for src, dst in renames:
        assert src == dst.with_name(f".{dst.name}.{os.getpid()}.tmp") and fnmatch(src.name, ".*.tmp")
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*.tmp"))


def test_recordings_written_atomically_read_back(tmp_path):
    rec = recording()
    for suffix in (".npz", ".csv"):
        back = read_recording(write_recording(tmp_path / f"take{suffix}", rec))
        np.testing.assert_allclose(back.groups["human"].positions, rec.groups["human"].positions, rtol=1e-6)


def test_cache_entries_are_written_through_atomic_path(tmp_path, renames):
    source = tmp_path / "source.bin"
    source.write_bytes(b"\x01" * 16)
    arrays = cached_arrays(source, "atomic-test", lambda: {"positions": np.ones((1, 4, 4), np.float32)})
    ((src, dst),) = renames
    assert src == fileio.temporary_path(dst) and dst.suffix == ".npz"
    with np.load(dst, allow_pickle=False) as data:
        np.testing.assert_array_equal(data["positions"], arrays["positions"])


def test_a_killed_metrics_write_leaves_an_orphan_that_remove_orphans_deletes(tmp_path, monkeypatch):
    class Killed(Exception):
        pass

    def die(src, dst):
        raise Killed

    _metrics(tmp_path / "metrics.csv")
    before = (tmp_path / "metrics.csv").read_text()
    monkeypatch.setattr(fileio.os, "replace", die)
    with pytest.raises(Killed):  # a failed rename cleans up after itself ...
        _metrics(tmp_path / "metrics.csv")
    monkeypatch.undo()
    assert (tmp_path / "metrics.csv").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv"]
    orphan = fileio.temporary_path(tmp_path / "metrics.csv")
    orphan.write_text("half a file")  # ... a process killed before its rename cannot: the next run can
    assert remove_orphans(tmp_path) == [orphan]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv"]


def test_json_to_stdout_moves_every_other_message_to_stderr(capsys, tmp_path):
    with fileio.json_to_stdout("-"):
        print("a table")
        assert fileio.write_json(
            Path(fileio.STDOUT), {"mpjpe_mm": [1.5, float("nan"), float("inf")]}
        ) == Path("-")
    out, err = capsys.readouterr()
    assert json.loads(out) == {"mpjpe_mm": [1.5, None, None]} and err == "a table\n"
    assert not (tmp_path / "-").exists() and not Path("-").exists()
    with fileio.json_to_stdout(tmp_path / "r.json"):  # a file: nothing moves
        print("a table")
        fileio.write_json(tmp_path / "r.json", {"a": 1})
    assert capsys.readouterr() == ("a table\n", "")
    assert json.loads((tmp_path / "r.json").read_text()) == {"a": 1}
