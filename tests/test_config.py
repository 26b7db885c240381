"""The configs (:mod:`detgn.config`): the training run folder's default."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from detgn.config import ResolvedTrainData, TrainDataConfig
from detgn.train import TrainConfig


def test_train_out_follows_the_dataset_and_frames():
    root = Path("somewhere")  # given, so that resolving needs no data folder
    assert TrainConfig.from_flat(root=root).resolve().out == Path("runs/h36m-10-25")
    cmu50 = TrainConfig.from_flat(dataset="cmu", root=root, output_frames=50)
    assert cmu50.resolve().out == Path("runs/cmu-10-50")
    assert TrainConfig.from_flat(dataset="cmu", root=root, out=Path("x")).resolve().out == Path("x")


def test_resolve_sets_every_data_setting():
    # the resolved data type holds TrainDataConfig's settings, in its order: config.json's keys
    assert [f.name for f in fields(ResolvedTrainData)] == [f.name for f in fields(TrainDataConfig)]
    cfg = TrainConfig.from_flat(dataset="cmu", root=Path("somewhere"), stride=3).resolve()
    d = cfg.data
    assert isinstance(d, ResolvedTrainData)
    assert (d.root, d.train_subjects, d.val_subjects, d.val_protocol) == (
        Path("somewhere"), ("train",), ("test",), "srnn8"
    )  # fmt: skip
    assert (d.dataset, d.stride, d.val_stride, d.blocks) == ("cmu", 3, 1, "all")
    assert TrainConfig.from_flat(**cfg.to_json()).resolve() == cfg  # config.json reads back as it was
