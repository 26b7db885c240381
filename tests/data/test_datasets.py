"""The dataset interface: every registered dataset implements it, the CLI offers exactly the registry's
names, the loaders agree on what they return and which file they read, and a new dataset (one class, one
registration; docs/OWN_DATA.md, "Adding a dataset") is evaluated and trained on through the public
code path."""

from __future__ import annotations

import gzip
import typing
from pathlib import Path

import numpy as np
import pytest

from detgn.data import datasets, windows
from detgn.data.datasets import (
    BUILTIN,
    Dataset,
    DatasetDefaults,
    GroupTask,
    WindowSpec,
    dataset_names,
    get_dataset,
    register,
)
from detgn.data.defaults import resolve_data
from detgn.data.groups import GroupedMotion, link_skeleton
from detgn.data.hrc import NodeGroupDataset, split_defaults, split_keys
from detgn.data.motion import Motion, SkippedFiles
from detgn.evaluate import evaluate, horizons
from detgn.forecast import ZeroVelocity

ARM = link_skeleton("arm", ("shoulder", "elbow", "wrist"), ((0, 1), (1, 2)))


class ArmTakes(NodeGroupDataset):
    """A folder of ``take_{i}.npy`` files, each ``(T, 3, 3)`` float positions in metres of shoulder,
    elbow and wrist at 25 fps, in a lab frame with z up."""

    name = "arm_takes"
    defaults = split_defaults(None)  # no default folder: --root is required
    default_target = "human"
    split_fractions = (0.6, 0.2, 0.2)
    vertical_axis = 2

    def recordings(self, root: Path, part: str, seed: int) -> tuple[list[GroupedMotion], SkippedFiles]:
        files = split_keys(sorted(root.glob("take_*.npy")), self.split_fractions, seed)[part]
        return [self.load_file(f) for f in files], SkippedFiles()

    def load_file(self, path: Path) -> GroupedMotion:
        positions = np.load(path, allow_pickle=False).astype(np.float32)
        human = Motion(positions, 25.0, "m", ARM, {"source": str(path)})
        return GroupedMotion({"human": human}, "lab, z up", {"source": str(path), "action": "reach"})


STEP_M = 0.004
"""The toy arm moves this far along x every frame (metres)."""


@pytest.fixture
def arm_takes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``ArmTakes`` registered for this test only, and a folder of 10 takes of 40 + 5 i frames."""
    monkeypatch.setattr(datasets, "_REGISTERED", dict(datasets._REGISTERED))
    register(ArmTakes())
    rest = np.array([[0.0, 0.0, 1.4], [0.0, 0.0, 1.1], [0.0, 0.0, 0.85]])  # (3, 3) m
    for i in range(10):
        frames = 40 + 5 * i
        walk = np.arange(frames)[:, None, None] * np.array([STEP_M, 0.0, 0.0])  # (T, 1, 3)
        np.save(tmp_path / f"take_{i}.npy", (rest + walk + i).astype(np.float32))
    return tmp_path


def test_a_new_dataset_is_evaluated_through_the_public_path(arm_takes: Path) -> None:
    assert dataset_names()[-1] == "arm_takes" and resolve_data("arm_takes", arm_takes).subjects == ("test",)
    n, t = 10, 25
    tw = datasets.test_windows("arm_takes", arm_takes, ("test", "val"), WindowSpec("all", n, t))
    # the split of 10 takes is 6/2/2; every window at stride 1: frames - (N + T) + 1 per take
    parts = split_keys(sorted(arm_takes.glob("take_*.npy")), (0.6, 0.2, 0.2), 0)
    frames = [40 + 5 * int(p.stem.split("_")[1]) for p in parts["test"] + parts["val"]]
    assert tw.counts() == {"reach": sum(f - (n + t) + 1 for f in frames)}
    assert (tw.dataset, tw.protocol, tw.fps) == ("arm_takes", "all", 25.0)
    assert tw.eval_joints.skeleton is ARM and tw.eval_joints.predicted == (0, 1, 2)
    result = evaluate(ZeroVelocity(), tw)
    # the arm moves STEP_M per frame: the last observed pose is (k + 1) steps behind future frame k
    expected = [(k + 1) * STEP_M * 1000.0 for _, k in horizons(t, 25.0)]
    np.testing.assert_allclose(result.mpjpe_mm["3"]["reach"], expected, rtol=1e-5)
    assert result.dataset == "arm_takes" and result.subjects == ["test", "val"]


def test_a_new_dataset_gives_training_windows(arm_takes: Path) -> None:
    from detgn.config import TrainConfig
    from detgn.train import Augmentation, TrainingWindows

    cfg = TrainConfig.from_flat(
        dataset="arm_takes", root=arm_takes, input_frames=10, output_frames=5
    ).resolve()
    data = TrainingWindows(cfg)
    train = split_keys(sorted(arm_takes.glob("take_*.npy")), (0.6, 0.2, 0.2), 0)["train"]
    assert len(data.starts) == sum(40 + 5 * int(p.stem.split("_")[1]) - 15 + 1 for p in train)
    assert (data.joints, data.context_joints, data.fps, data.joint_names) == (3, 0, 25.0, ARM.joint_names)
    assert cfg.grouped and cfg.task == GroupTask("human", (), 25.0, 0)
    rotate = Augmentation(TrainConfig.from_flat(dataset="arm_takes", augment=("rotate",)), data)
    assert rotate.plane == [0, 1]  # about the dataset's vertical axis, z


@pytest.mark.parametrize("name", dataset_names())
def test_every_registered_dataset_implements_the_protocol(name: str) -> None:
    ds = get_dataset(name)
    assert isinstance(ds, Dataset) and ds.name == name and get_dataset(name) is ds
    assert isinstance(ds.defaults, DatasetDefaults) and ds.defaults.protocol in windows.PROTOCOLS
    assert all(isinstance(a, str) for a in ds.actions) and isinstance(ds.grouped, bool)
    assert ds.vertical_axis in (None, 0, 1, 2)
    task = ds.task()
    assert isinstance(task, GroupTask) and task.target
    for method in ("task", "check_parts", "load", "load_file", "eval_joints", "test_windows"):
        assert callable(getattr(ds, method))
    assert ds.grouped == isinstance(ds, NodeGroupDataset)


def test_the_cli_offers_the_registry_names() -> None:
    from detgn.config import CalibrateConfig, DataConfig, DatasetName, EvalConfig, TrainDataConfig

    assert typing.get_args(DatasetName) == tuple(BUILTIN) == dataset_names()
    for config in (DataConfig, TrainDataConfig):  # TrainConfig's --dataset is TrainDataConfig's
        assert typing.get_type_hints(config)["dataset"] == DatasetName
    for config in (EvalConfig, CalibrateConfig):  # their --dataset is DataConfig's
        assert typing.get_type_hints(config)["data"] is DataConfig


def test_the_registry_refuses_unknown_and_taken_names(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(datasets, "_REGISTERED", dict(datasets._REGISTERED))
    with pytest.raises(ValueError, match="unknown dataset 'nope'; choose from h36m, cmu, handover, icl, npz"):
        get_dataset("nope")
    taken = ArmTakes()
    taken.name = "h36m"
    with pytest.raises(ValueError, match="'h36m' is already registered"):
        register(taken)
    with pytest.raises(TypeError, match="does not implement"):
        register(object())


def test_loaders_return_records_and_skipped_files(tmp_path: Path) -> None:
    from detgn.data.cmu import load_cmu
    from detgn.data.h36m import load_h36m
    from detgn.data.handover import load_handover
    from detgn.data.icl import load_icl

    for loaded in (
        load_h36m(tmp_path, ("S1",), ("walking",)),
        load_cmu(tmp_path, ("train",), ("walking",)),
        load_icl(tmp_path),
        load_handover(tmp_path),
    ):
        records, skipped = loaded
        assert isinstance(records, list) and isinstance(skipped, SkippedFiles)
    with pytest.raises(ValueError, match=r"no recordings in the test part: npz split of .*train 0, val 0"):
        get_dataset("npz").load(tmp_path, "test", GroupTask())  # nothing to train or score: said at once
    assert load_h36m(tmp_path, ("S1",), ("walking",))[1].absent == [
        tmp_path / "S1" / "walking_1.txt.gz",
        tmp_path / "S1" / "walking_2.txt.gz",
    ]


def test_every_loader_reads_the_gzip_file_when_both_exist(tmp_path: Path) -> None:
    from detgn.data.h36m import h36m_file
    from detgn.data.icl import icl_file, load_icl_file

    for stem in (tmp_path / "S1" / "walking_1", tmp_path / "Task1" / "Human1" / "trial1"):
        stem.parent.mkdir(parents=True)
        stem.with_name(stem.name + ".txt").write_text("plain\n")
    assert h36m_file(tmp_path, "S1", "walking", 1).name == "walking_1.txt"
    assert icl_file(tmp_path, 1, 1, 1).name == "trial1.txt"
    arms = "0.1 0.2 0.5 -0.1 0.2 0.5 0.1 0.0 0.5 -0.1 0.0 0.5 0.15 -0.2 0.5 -0.15 -0.2 0.5\n"
    (tmp_path / "S1" / "walking_1.txt.gz").write_bytes(gzip.compress(b"gz\n"))
    (tmp_path / "Task1" / "Human1" / "trial1.txt.gz").write_bytes(gzip.compress(arms.encode() * 3))
    assert h36m_file(tmp_path, "S1", "walking", 1).name == "walking_1.txt.gz"
    gz = icl_file(tmp_path, 1, 1, 1)
    assert gz.name == "trial1.txt.gz" and load_icl_file(gz, use_cache=False).num_frames == 3
