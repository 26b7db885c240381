"""Data settings left unset take the dataset's defaults (:mod:`detgn.data.defaults`): one resolver for
eval, train, calibrate and viz."""

from __future__ import annotations

from pathlib import Path

import pytest
import tyro

from detgn.cli import CalibrateConfig
from detgn.data.datasets import dataset_names
from detgn.data.defaults import resolve_data, select_data
from detgn.train import TrainConfig, check_config


def test_defaults_follow_the_dataset():
    h36m, cmu = resolve_data("h36m"), resolve_data("cmu")
    assert (h36m.root, h36m.subjects, h36m.protocol) == (Path("../shared/data/h36m"), ("S11",), "mao256")
    assert (cmu.root, cmu.subjects, cmu.protocol) == (Path("../shared/data/cmu"), ("test",), "srnn8")
    assert resolve_data("cmu", role="train").subjects == ("train",)
    assert resolve_data("h36m", role="train").subjects == ("S1", "S6", "S7", "S8", "S9")
    hand = resolve_data("handover", role="val")
    assert (hand.root, hand.subjects, hand.protocol) == (Path("../shared/data/handover"), ("val",), "all")
    assert resolve_data("icl").root == Path("../shared/data/icl_assembly")
    with pytest.raises(ValueError, match="--root: the npz dataset has no default folder"):
        resolve_data("npz")
    given = resolve_data("cmu", Path("x"), ("val",), "all")  # explicit values are kept
    assert (given.root, given.subjects, given.protocol) == (Path("x"), ("val",), "all")
    assert resolve_data("h36m", subjects="S5").subjects == ("S5",)
    assert set(dataset_names()) == {"h36m", "cmu", "handover", "icl", "npz"}


@pytest.fixture
def workspace(tmp_path, monkeypatch) -> Path:
    """A working directory whose ``../shared/data/cmu`` has the split folders ``train/`` and ``test/``."""
    for split in ("train", "test"):
        (tmp_path / "shared" / "data" / "cmu" / split).mkdir(parents=True)
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    return tmp_path


def test_cmu_defaults_reach_eval_calibrate_and_train(workspace):
    data = select_data("cmu", role="eval")
    assert (data.root, data.subjects, data.protocol) == (Path("../shared/data/cmu"), ("test",), "srnn8")
    assert tyro.cli(CalibrateConfig, args=["--model", "m", "--dataset", "cmu"]).data.select("val") == data
    cfg = TrainConfig(dataset="cmu").resolved()
    assert (cfg.root, cfg.train_subjects, cfg.val_subjects) == (
        Path("../shared/data/cmu"),
        ("train",),
        ("test",),
    )
    assert cfg.val_protocol == "srnn8" and cfg.resolved() == cfg
    check_config(TrainConfig(dataset="cmu"))  # no Human3.6M subjects asked of CMU
    with pytest.raises(ValueError, match="--subjects S11: no such split folder"):
        select_data("cmu", None, ("S11",), None, "eval")
    with pytest.raises(ValueError, match=r"--root \.\./shared/data/h36m: no such folder"):
        check_config(TrainConfig())
