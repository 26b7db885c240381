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


@pytest.fixture
def data_home(tmp_path, monkeypatch) -> Path:
    """``$DETGN_DATA``: a folder with the default subfolders (CMU's with its split folders), and a working
    directory elsewhere."""
    home = tmp_path / "datasets"
    for folder in ("h36m", "handover", "icl_assembly", "cmu/train", "cmu/test"):
        (home / folder).mkdir(parents=True)
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    monkeypatch.setenv("DETGN_DATA", str(home))
    return home


def test_defaults_follow_the_dataset(data_home):
    h36m, cmu = resolve_data("h36m"), resolve_data("cmu")
    assert (h36m.root, h36m.subjects, h36m.protocol) == (data_home / "h36m", ("S11",), "mao256")
    assert (cmu.root, cmu.subjects, cmu.protocol) == (data_home / "cmu", ("test",), "srnn8")
    assert resolve_data("cmu", role="train").subjects == ("train",)
    assert resolve_data("h36m", role="train").subjects == ("S1", "S6", "S7", "S8", "S9")
    hand = resolve_data("handover", role="val")
    assert (hand.root, hand.subjects, hand.protocol) == (data_home / "handover", ("val",), "all")
    assert resolve_data("icl").root == data_home / "icl_assembly"
    with pytest.raises(ValueError, match="--root: the npz dataset has no default folder"):
        resolve_data("npz")
    given = resolve_data("cmu", Path("x"), ("val",), "all")  # explicit values are kept
    assert (given.root, given.subjects, given.protocol) == (Path("x"), ("val",), "all")
    assert resolve_data("h36m", subjects="S5").subjects == ("S5",)
    assert set(dataset_names()) == {"h36m", "cmu", "handover", "icl", "npz"}


def test_without_detgn_data_the_default_is_dot_data(tmp_path, monkeypatch):
    monkeypatch.delenv("DETGN_DATA", raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=r"no h36m data found: DETGN_DATA is not set .*docs/DATA\.md") as err:
        resolve_data("h36m")
    assert "\n" not in str(err.value) and "--root" in str(err.value)
    (tmp_path / "data" / "h36m").mkdir(parents=True)
    assert resolve_data("h36m").root == Path("data/h36m")
    monkeypatch.setenv("DETGN_DATA", str(tmp_path / "elsewhere"))  # the variable wins over ./data
    with pytest.raises(ValueError, match=r"DETGN_DATA=.*elsewhere has no h36m/ folder .*docs/DATA\.md"):
        resolve_data("h36m")


def test_cmu_defaults_reach_eval_calibrate_and_train(data_home):
    data = select_data("cmu", role="eval")
    assert (data.root, data.subjects, data.protocol) == (data_home / "cmu", ("test",), "srnn8")
    assert tyro.cli(CalibrateConfig, args=["--model", "m", "--dataset", "cmu"]).data.select("val") == data
    cfg = TrainConfig.from_flat(dataset="cmu").resolve()
    assert (cfg.data.root, cfg.data.train_subjects, cfg.data.val_subjects) == (
        data_home / "cmu",
        ("train",),
        ("test",),
    )
    assert cfg.data.val_protocol == "srnn8"
    check_config(cfg)  # no Human3.6M subjects asked of CMU
    with pytest.raises(ValueError, match="--subjects S11: no such split folder"):
        select_data("cmu", None, ("S11",), None, "eval")
    (data_home / "h36m").rmdir()
    with pytest.raises(ValueError, match=r"no h36m data found: DETGN_DATA=.* has no h36m/ folder"):
        check_config(TrainConfig().resolve())


def test_eval_runs_from_any_folder_with_detgn_data(tmp_path, monkeypatch, capsys):
    from conftest import shared

    from detgn.cli import main

    monkeypatch.setenv("DETGN_DATA", str(shared("h36m").parent))
    monkeypatch.chdir(tmp_path)
    args = ["--actions", "walking", "--protocol", "srnn8", "--output-frames", "10", "--json", "out.json"]
    main(["eval", "--model", "zero-velocity", *args])
    assert "walking" in capsys.readouterr().out and (tmp_path / "out.json").is_file()
