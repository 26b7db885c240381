"""Data-parallel training (:mod:`detgn.train.distributed`, issue 20): two gloo processes on this machine
train what one process trains with the same global batch, each rank takes its own share of every
batch, and one process is left alone."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import shared
from conftest import tiny_train_config as _cfg
from safetensors.torch import load_file

from detgn.train import check_config, epoch_order, train
from detgn.train.distributed import Processes, launched, rank_seed


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_two_gloo_processes_train_what_one_process_does(tmp_path):
    # dropout 0: the masks are the one thing each rank draws for itself (for its own windows)
    root, over = shared("h36m"), {"dropout": 0.0, "threads": 1, "device": "cpu"}
    one = train(_cfg(root, tmp_path / "one", **over))
    _ = train(_cfg(root, tmp_path / "two", max_steps=4, **over))  # epoch 1 of 2 in one process ...
    two = train(_cfg(root, tmp_path / "two", nproc=2, resume=True, **over))  # ... epoch 2 in two
    a, b = load_file(str(one.parent / "last.safetensors")), load_file(str(two.parent / "last.safetensors"))
    assert b.keys() - a.keys() == {"rng/rank1/torch"}  # rank 1's dropout stream, kept by rank 0
    for k in a.keys() - {"rng/torch"}:
        torch.testing.assert_close(b[k], a[k], rtol=1e-4, atol=1e-5, msg=k)
    assert a["model/fc_w"].abs().sum() > 0  # trained (zero-initialised)
    rows = [(tmp_path / r / "metrics.csv").read_text().splitlines() for r in ("one", "two")]
    assert len(rows[1]) == 3 and rows[0][1].split(",")[:9] == rows[1][1].split(",")[:9]
    got, want = (np.array(r[2].split(",")[3:9], dtype=float) for r in reversed(rows))  # epoch 2's MPJPE
    np.testing.assert_allclose(got, want, atol=2e-3)  # mm, as written (3 decimals)
    got, want = (np.array(r[2].split(",")[11:], dtype=float) for r in reversed(rows))  # and its NLL
    np.testing.assert_allclose(got, want, atol=2e-3)
    assert not list((tmp_path / "two").glob("*.tmp"))  # rank 0 alone wrote, atomically


def test_each_rank_takes_its_share_of_every_batch():
    order = epoch_order(_cfg("", "", members=3, batch_size=8, samples_per_epoch=32), 100, epoch=1)
    shares = [Processes(rank=r, world=4).shard(order) for r in range(4)]
    assert all(s.shape == (4, 2, 3) for s in shares)
    np.testing.assert_array_equal(np.concatenate(shares, axis=1), order)
    assert Processes().shard(order) is order  # one process: the whole batch


def test_one_process_has_no_process_group(monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert Processes.from_environment() == Processes() and not launched()
    monkeypatch.setenv("WORLD_SIZE", "1")  # torchrun --nproc_per_node 1: one process as well
    assert not launched() and not torch.distributed.is_initialized()
    assert rank_seed(7, 0) == 7 and len({rank_seed(7, r) for r in range(4)}) == 4


def test_nproc_must_divide_the_batch(tmp_path):
    root = shared("h36m")
    with pytest.raises(ValueError, match="--batch-size 8: must be a multiple of --nproc 3"):
        check_config(_cfg(root, tmp_path, nproc=3))
    with pytest.raises(ValueError, match="--nproc"):
        check_config(_cfg(root, tmp_path, nproc=0))


def test_python_m_detgn_runs_the_cli():  # what torchrun -m detgn starts in every process
    done = subprocess.run([sys.executable, "-m", "detgn", "train", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "--nproc" in done.stdout
