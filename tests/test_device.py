"""Where the network runs (``--device``, ``device=``): the one resolver, the verbs and configs that take
it, no device named as a constant in the package, and (skipped without a CUDA device) CUDA against the
CPU: forward pass, the ensemble forecaster, two training steps, the streaming predictor."""

from __future__ import annotations

import copy
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import J, N, T, heads_model, shared, tiny_model, tiny_train_config

from detgn.cli import VERBS, main
from detgn.config import DeviceOption, PredictorConfig, RunConfig, TrainConfig, resolve_device
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.layers import MemberLayerNorm
from detgn.realtime.predictor import Predictor
from detgn.train import check_config, read_checkpoint, train
from detgn.train.step import autocast

SRC = Path(__file__).resolve().parents[1] / "src" / "detgn"
needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


def walk(windows: int, frames: int = N, seed: int = 0) -> np.ndarray:
    """``(W, frames, J, 3)`` mm: a rest pose plus a random walk."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(0.0, 300.0, (1, 1, J, 3))
    return (rest + rng.normal(0.0, 5.0, (windows, frames, J, 3)).cumsum(axis=1)).astype(np.float32)


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    """Torch finds no CUDA device, whatever the machine has."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


# The resolver and where it is used


def test_auto_is_the_cpu_without_cuda_and_cpu_stays_the_cpu(no_cuda):
    assert resolve_device("auto") == "cpu" and resolve_device("cpu") == "cpu"


def test_auto_is_cuda_where_torch_finds_a_cuda_device(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == "cuda" and resolve_device("cuda") == "cuda"


@pytest.mark.parametrize("name", ["cuda", "cuda:0"])
def test_cuda_asked_for_without_one_is_a_one_line_error_naming_the_flag(no_cuda, name):
    with pytest.raises(ValueError, match=rf"^--device {name}: torch finds no CUDA device here") as err:
        resolve_device(name)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("name", ["gpu", "CPU", "cpu:0", "cuda:x", ""])
def test_an_unknown_device_name_is_refused(name):
    with pytest.raises(ValueError, match="not a device"):
        resolve_device(name)


def test_every_verb_that_runs_the_network_takes_device():
    for verb in ("train", "eval", "calibrate", "viz", "bench", "demo"):
        config = RunConfig if verb == "train" else VERBS[verb][0]  # train's: in its run group
        assert issubclass(config, DeviceOption), verb
        assert config.__dataclass_fields__["device"].default == "auto", verb
    assert issubclass(PredictorConfig, DeviceOption)


def test_train_resolves_the_device_and_refuses_cuda_without_one(no_cuda, tmp_path):
    # --root given, so that resolving needs no data folder
    assert TrainConfig.from_flat(out=tmp_path, root=tmp_path).resolve().device == "cpu"
    with pytest.raises(ValueError, match="--device cuda"):
        check_config(TrainConfig.from_flat(out=tmp_path, root=tmp_path, device="cuda").resolve())


def test_the_cli_prints_the_device_error_in_one_line_and_exits_2(no_cuda, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["train", "--device", "cuda", "--root", str(tmp_path), "--out", str(tmp_path / "run")])
    assert done.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("detgn train: error: --device cuda: torch finds no CUDA device") and "\n" not in err


def test_the_onnx_backend_refuses_cuda_and_bench_checks_before_any_case_runs():
    PredictorConfig(backend="onnx", device="auto")  # auto: the CPU, onnxruntime's only provider here
    with pytest.raises(ValueError, match="onnx backend runs on the CPU"):
        PredictorConfig(backend="onnx", device="cuda")
    from detgn.bench import benchmark

    with pytest.raises(ValueError, match="onnx backend runs on the CPU"):
        benchmark(("realtime",), ("torch", "onnx"), ((1, 1),), isolate=False, device="cuda")


def test_layer_norm_keeps_the_autocast_dtype_of_its_input_device():
    norm, x = MemberLayerNorm(2, (8,)), torch.randn(2, 3, 8)
    assert norm(x).dtype == torch.float32
    with autocast(x.device.type, bf16=True):
        assert norm(x).dtype == torch.bfloat16


# No device named as a constant in the package

DEVICE_CONSTANT = re.compile(
    r"""(autocast|is_autocast_enabled|get_autocast_dtype|torch\.device|\.to)\(\s*(device(_type)?\s*=\s*)?["'](cpu|cuda)"""
    r"""|device\s*(:[^=\n]*)?=\s*["'](cpu|cuda)"""  # device="cpu", device: str = "cuda"
    r"""|map_location\s*=\s*["'](cpu|cuda)"""
    r"""|\.cuda\("""  # a tensor or module sent to a fixed device
)
"""A device spelled out where one is used. Not matched, and allowed: ``.cpu()`` before ``.numpy()`` (numpy
lives on the CPU), comparisons of ``device.type``, the names inside :func:`detgn.config.resolve_device`
and the ``cpu`` model preset."""


@pytest.mark.parametrize(
    "line",
    ['torch.autocast("cpu", enabled=False)', "torch.is_autocast_enabled('cpu')", 'x.to("cuda")',
     'device: str = "cpu",', 'torch.zeros(3, device="cuda")', "model.cuda()", 'torch.device("cpu")'],
)  # fmt: skip
def test_the_constant_pattern_catches_a_device_used_as_a_constant(line):
    assert DEVICE_CONSTANT.search(line)


@pytest.mark.parametrize(
    "line",
    ["y.float().cpu().numpy()", 'if device.type == "cuda":', 'preset("cpu", members=2)',
     "torch.autocast(x.device.type, enabled=False)", 'device: Device = field(default="auto")'],
)  # fmt: skip
def test_the_constant_pattern_allows_what_is_no_device_constant(line):
    assert not DEVICE_CONSTANT.search(line)


def test_no_source_file_names_a_device_as_a_constant():
    found = [
        f"{path.relative_to(SRC)}:{k}: {line.strip()}"
        for path in sorted(SRC.rglob("*.py"))
        for k, line in enumerate(path.read_text().splitlines(), 1)
        if DEVICE_CONSTANT.search(line)
    ]
    assert not found, "a device is a parameter (detgn.config.resolve_device):\n" + "\n".join(found)


# CUDA against the CPU (skipped without a CUDA device)


@needs_cuda
@pytest.mark.parametrize("heads", [False, True])
def test_the_forward_pass_on_cuda_matches_the_cpu(heads):
    model = heads_model() if heads else tiny_model()
    on_gpu = copy.deepcopy(model).to(torch.device("cuda"))
    x = torch.from_numpy(walk(3)).reshape(3, N, -1) / 1000.0  # (B, N, C) metres
    with torch.no_grad():
        y_cpu, tril_cpu = model.predict(x)
        y_gpu, tril_gpu = on_gpu.predict(x.to(on_gpu.device))
    torch.testing.assert_close(y_gpu.cpu(), y_cpu, rtol=1e-4, atol=1e-5)
    if heads:
        torch.testing.assert_close(tril_gpu.cpu(), tril_cpu, rtol=1e-4, atol=1e-6)


@needs_cuda
def test_the_ensemble_forecaster_on_cuda_matches_the_cpu_and_returns_numpy():
    obs = walk(4)
    cpu = EnsembleForecaster(heads_model(), device="cpu", draws=3)
    gpu = EnsembleForecaster(heads_model(), device="cuda", draws=3)
    assert gpu.model.device.type == "cuda" and gpu.device == "cuda"
    np.testing.assert_allclose(gpu.forecast(obs, T), cpu.forecast(obs, T), rtol=1e-4, atol=1e-2)
    a, b = cpu.predictive(obs, T, 0), gpu.predictive(obs, T, 2)  # S = 2: the dropout rates go along
    assert isinstance(b.covariance, np.ndarray) and b.samples.shape == (2 * 2 * 3, 4, T, J, 3)
    c = gpu.predictive(obs, T, 0)
    np.testing.assert_allclose(c.mean, a.mean, rtol=1e-4, atol=1e-2)
    np.testing.assert_allclose(c.covariance, a.covariance, rtol=1e-3, atol=1e-2)
    assert np.isfinite(b.covariance).all()


@needs_cuda
@pytest.mark.parametrize("backend", ["torch", "torch-bf16"])
def test_a_predictor_steps_on_cuda_like_on_the_cpu(backend):
    cfg = dict(backend=backend, samples=0, draws=4)
    cpu = Predictor(heads_model(), {}, PredictorConfig(**cfg, device="cpu"))
    gpu = Predictor(heads_model(), {}, PredictorConfig(**cfg, device="cuda"))
    frames = walk(1, N + 2)[0]
    for k, frame in enumerate(frames):
        a, b = cpu.step(frame, k / 25.0), gpu.step(frame, k / 25.0)
        assert a.status is b.status
    assert b.ok and isinstance(b.forecast.mean, np.ndarray) and b.forecast.ellipsoids is not None
    tol = 1e-2 if backend == "torch" else 0.05 * float(np.abs(frames).max())  # bf16: ~3 digits
    np.testing.assert_allclose(b.forecast.mean, a.forecast.mean, atol=tol)


@needs_cuda
def test_a_compiled_predictor_steps_on_cuda():
    pytest.importorskip("triton", reason="torch.compile on CUDA needs triton")
    cfg = PredictorConfig(backend="torch-compile", samples=2, draws=2, device="cuda")
    gpu = Predictor(heads_model(), {}, cfg)
    frames = walk(1, N)[0]
    results = [gpu.step(frame, k / 25.0) for k, frame in enumerate(frames)]
    assert results[-1].ok and np.isfinite(results[-1].forecast.samples).all()


@needs_cuda
def test_two_training_steps_on_cuda_then_a_resume_on_the_cpu(tmp_path):
    root, out = shared("h36m"), tmp_path / "run"
    train(tiny_train_config(root, out, device="cuda", max_steps=2, epochs=1))
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["device"] == "cuda"
    ckpt = read_checkpoint(out / "last.safetensors")
    assert ckpt.cuda_rng is not None and ckpt.state.steps == 2
    assert all(np.isfinite(ckpt.state.history[-1].val_mpjpe_mm))
    train(tiny_train_config(root, out, device="cpu", max_steps=4, epochs=2, resume=True))  # another device
    assert read_checkpoint(out / "last.safetensors").state.steps == 4
