"""The configs (:mod:`detgn.config`): the training run folder's default."""

from __future__ import annotations

from pathlib import Path

from detgn.train import TrainConfig


def test_train_out_follows_the_dataset_and_frames():
    assert TrainConfig().resolve().out == Path("runs/h36m-10-25")
    assert TrainConfig.from_flat(dataset="cmu", output_frames=50).resolve().out == Path("runs/cmu-10-50")
    assert TrainConfig.from_flat(dataset="cmu", out=Path("x")).resolve().out == Path("x")
