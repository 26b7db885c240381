"""The public API and the CLI's seams: ``import detgn`` and ``detgn --help`` (and every verb's) load no
torch, names resolve lazily, ``load_model`` takes a shipped name, run folder or weights file, one window
``(N, J, 3)`` is forecast as the batch's window 0, and data settings left unset take the dataset's
defaults (one resolver for eval, train, calibrate and viz; resumed runs compare resolved values)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import tyro

import detgn
from detgn.cli import VERBS, CalibrateConfig, EvalConfig, VizConfig
from detgn.config import DataConfig
from detgn.data.datasets import dataset_names
from detgn.data.defaults import resolve_data, select_data
from detgn.train import TrainConfig, check_config, resume_changes
from detgn.train.checkpoint import jsonable
from detgn.viz.options import VizOptions


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_cli_and_package_import_without_torch():
    done = _python("import detgn.cli, sys; assert 'torch' not in sys.modules")
    assert done.returncode == 0, done.stderr
    done = _python(
        "import detgn, detgn.config, sys; assert 'torch' not in sys.modules and 'numpy' not in sys.modules"
    )
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("args", [["--help"], *([verb, "--help"] for verb in VERBS)])
def test_help_loads_no_torch(args):
    code = f"""
import sys
from detgn.cli import main
try:
    main({args!r})
except SystemExit as e:
    assert e.code == 0, e.code
assert "torch" not in sys.modules, "torch imported"
"""
    done = _python(code)
    assert done.returncode == 0, done.stderr
    assert "usage: detgn" in done.stdout


def test_public_names_resolve_lazily():
    from detgn import EnsembleForecaster, Predictor, PredictorConfig, load_model  # noqa: F401

    assert set(detgn.__all__) == {*detgn._EXPORTS, "__version__"}
    for name in detgn.__all__:
        assert getattr(detgn, name) is not None
    assert detgn.PredictorConfig is detgn.realtime.predictor.PredictorConfig  # re-exported, not copied
    assert detgn.Status is detgn.realtime.predictor.Status
    assert detgn.TrainConfig is detgn.train.TrainConfig
    with pytest.raises(AttributeError, match="no_such_name"):
        detgn.no_such_name  # noqa: B018


def test_py_typed_ships():
    assert (Path(detgn.__file__).parent / "py.typed").is_file()
    assert '"py.typed"' in (Path(__file__).parents[1] / "pyproject.toml").read_text()


def test_load_model_shipped_run_folder_and_file(tmp_path):
    import shutil

    from detgn.model import shipped

    by_name = detgn.load_model("cmu-demo-10-25")
    assert isinstance(by_name, detgn.EnsembleForecaster) and by_name.info["joints"]
    shutil.copy(shipped.resolve_model("cmu-demo-10-25")[0], tmp_path / "best.safetensors")
    obs = np.full((1, by_name.model.cfg.input_frames, by_name.model.cfg.human_nodes // 3, 3), 100.0)
    for where in (tmp_path, tmp_path / "best.safetensors"):
        np.testing.assert_allclose(detgn.load_model(where).forecast(obs, 25), by_name.forecast(obs, 25))
    with pytest.raises(FileNotFoundError, match="cmu-demo-10-25"):
        detgn.load_model(tmp_path / "absent")


def _one_window(f, seed: int = 0) -> np.ndarray:
    cfg = f.model.cfg
    rng = np.random.default_rng(seed)
    return rng.normal(scale=200.0, size=(cfg.input_frames, cfg.nodes // 3, 3)).astype(np.float32)


def test_one_window_is_the_batch_s_window_0():
    from test_predictive import heads_model

    f = detgn.EnsembleForecaster(heads_model(), draws=3)
    obs, t = _one_window(f), f.model.cfg.output_frames
    np.testing.assert_array_equal(f.forecast(obs, t), f.forecast(obs[None], t)[0])
    np.testing.assert_array_equal(f.forecast_members(obs, t), f.forecast_members(obs[None], t)[:, 0])
    torch.manual_seed(3)
    one = f.predictive(obs, t, samples=0)
    torch.manual_seed(3)
    batch = f.predictive(obs[None], t, samples=0)
    assert one.mean.shape == (t, obs.shape[1], 3) and one.covariance.shape == (t, obs.shape[1], 3, 3)
    for got, want in (
        (one.mean, batch.mean[0]),
        (one.center, batch.center[0]),
        (one.covariance, batch.covariance[0]),
        (one.samples, batch.samples[:, 0]),
    ):
        np.testing.assert_array_equal(got, want)
    torch.manual_seed(4)
    drawn = f.sample(obs, t, samples=2)
    torch.manual_seed(4)
    np.testing.assert_array_equal(drawn, f.sample(obs[None], t, samples=2)[:, 0])
    with pytest.raises(ValueError, match=r"\(N, J, 3\) or \(B, N, J, 3\)"):
        f.forecast(obs[..., :2], t)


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


@pytest.mark.parametrize("config", [EvalConfig, CalibrateConfig])
def test_cli_leaves_data_settings_to_the_dataset(config):
    extra = ["--model", "run"] if config is CalibrateConfig else []
    data = tyro.cli(config, args=["--dataset", "cmu", *extra]).data
    assert (data.dataset, data.root, data.subjects, data.protocol) == ("cmu", None, None, None)
    args = ["--root", "r", "--subjects", "S5", "S11", "--protocol", "srnn8", "--actions", "walking"]
    data = tyro.cli(config, args=[*args, *extra]).data
    assert data == DataConfig("h36m", Path("r"), ("S5", "S11"), "srnn8", ("walking",))
    viz = tyro.cli(VizConfig, args=["--model", "run", "--dataset", "cmu"])
    assert (viz.root, viz.subject) == (None, None)


def test_viz_flags_fill_its_viz_options():
    args = ["--model", "run", "--p", "0.9", "--no-gif", "--samples", "4", "--elev", "30"]
    viz = tyro.cli(VizConfig, args=args)
    assert viz.draw == VizOptions(p=0.9, gif=False, samples=4, elev=30.0)


def test_train_out_follows_the_dataset_and_frames():
    assert TrainConfig().resolved().out == Path("runs/h36m-10-25")
    assert TrainConfig(dataset="cmu", output_frames=50).resolved().out == Path("runs/cmu-10-50")
    assert TrainConfig(dataset="cmu", out=Path("x")).resolved().out == Path("x")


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


def test_resume_compares_resolved_settings():
    explicit = TrainConfig(
        root=Path("../shared/data/h36m"),
        train_subjects=("S1", "S6", "S7", "S8", "S9"),
        val_subjects=("S11",),
        val_protocol="mao256",
    )
    saved = jsonable(explicit)  # what a checkpoint stores
    assert resume_changes(saved, explicit) == []
    assert resume_changes(saved, TrainConfig()) == []  # the same run, its settings left to the defaults
    assert resume_changes(saved, TrainConfig(val_protocol="srnn8")) == [("val_protocol", "mao256", "srnn8")]
    old = {k: v for k, v in saved.items() if k != "tails"}  # a setting added after the checkpoint
    assert resume_changes(old, TrainConfig()) == []
    assert resume_changes(old, TrainConfig(tails="student"))[0][0] == "tails"
    # node-group runs ignore subjects and protocol: older checkpoints stored Human3.6M's there
    handover = {**jsonable(TrainConfig(dataset="handover").resolved()), "train_subjects": ["S1"]}
    assert handover["val_subjects"] == ["val"] and handover["val_protocol"] == "all"
    assert resume_changes(handover, TrainConfig(dataset="handover")) == []
