"""detgn.cpu: the CPU's bf16 and AVX-512 read from cpuinfo, the ``auto`` backend for each kind of CPU (the
detection mocked), the onnx fallback, and ``detgn train``'s warning on emulated bf16."""

from __future__ import annotations

import pytest

from detgn import cpu
from detgn.config import PredictorConfig
from detgn.cpu import BackendChoice, CpuFeatures, choose_backend, train_speed_warning

SAPPHIRE = CpuFeatures(
    "Intel Xeon Platinum 8480+", ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
)
ZEN2 = CpuFeatures("AMD EPYC 7R32", ("avx2",))


def test_cpuinfo_flags_decide_native_bf16_and_avx512(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text(
        "processor\t: 0\nmodel name\t: AMD EPYC 9R14\nflags\t\t: fpu sse avx2 avx512f avx512_bf16\n\n"
        "processor\t: 1\nmodel name\t: AMD EPYC 9R14\nflags\t\t: fpu sse avx2 avx512f avx512_bf16\n"
    )
    f = cpu._read_cpuinfo(info)
    assert f == CpuFeatures("AMD EPYC 9R14", ("avx2", "avx512f", "avx512_bf16"))
    assert f.native_bf16 and f.avx512
    info.write_text("model name\t: AMD EPYC 7R32\nflags\t\t: fpu sse avx2 fma\n")
    f = cpu._read_cpuinfo(info)
    assert not f.native_bf16 and not f.avx512 and f.flags == ("avx2",)
    assert cpu._read_cpuinfo(tmp_path / "absent") is None


def test_cpu_features_are_read_once(monkeypatch):
    calls = []
    cpu.cpu_features.cache_clear()
    monkeypatch.setattr(cpu, "_read_cpuinfo", lambda: calls.append(1) or ZEN2)
    try:
        assert cpu.cpu_features() is cpu.cpu_features() is ZEN2
        assert calls == [1]
        assert cpu.cpu_description() == {"cpu_model": "AMD EPYC 7R32", "cpu_flags": ["avx2"]}
    finally:
        cpu.cpu_features.cache_clear()


@pytest.mark.parametrize(
    ("features", "backend", "says"),
    [(SAPPHIRE, "torch", "native bf16"), (ZEN2, "torch", "bf16 emulated")],
)
def test_auto_is_fp32_torch_on_both_kinds_of_cpu_and_says_why(features, backend, says):
    choice = choose_backend("cpu", features)
    assert choice.backend == backend and not choice.backend.endswith("bf16")
    assert says in choice.reason and features.model in choice.reason
    assert choice.line().startswith(f"backend {backend} (auto: ")


def test_a_bf16_preference_is_taken_only_where_bf16_is_native(monkeypatch):
    # were bf16 measured faster on native CPUs, auto would pick it there and still never on emulated ones
    monkeypatch.setitem(cpu.PREFERRED_ON_CPU, True, ("torch-bf16",))
    assert choose_backend("cpu", SAPPHIRE).backend == "torch-bf16"
    assert choose_backend("cpu", ZEN2).backend == "torch"


def test_an_onnx_choice_falls_back_to_torch_without_onnxruntime(monkeypatch):
    monkeypatch.setitem(cpu.PREFERRED_ON_CPU, False, ("onnx",))
    assert choose_backend("cpu", ZEN2, have_onnx=True).backend == "onnx"
    choice = choose_backend("cpu", ZEN2, have_onnx=False)
    assert choice.backend == "torch" and "onnxruntime is missing" in choice.reason


def test_cuda_gets_fp32_torch():
    assert choose_backend("cuda:0", ZEN2).backend == "torch"


def test_the_predictor_resolves_auto_once_and_keeps_a_named_backend(monkeypatch):
    from detgn.realtime import backends

    assert PredictorConfig().backend == "auto"
    monkeypatch.setattr(backends, "choose_backend", lambda device: BackendChoice("torch", "mocked"))
    cfg, choice = backends.resolve_backend(PredictorConfig(device="cpu"))
    assert cfg.backend == "torch" and choice.reason == "mocked"
    cfg, choice = backends.resolve_backend(PredictorConfig(backend="torch-bf16", device="cpu"))
    assert cfg.backend == "torch-bf16" and choice is None


def test_train_warns_on_emulated_bf16_only():
    line = train_speed_warning(True, True, "cpu", ZEN2)
    assert line is not None and "--bf16 --compile" in line and "emulated" in line and "\n" not in line
    assert "--bf16 on" in train_speed_warning(True, False, "cpu", ZEN2)
    assert train_speed_warning(True, True, "cpu", SAPPHIRE) is None
    assert train_speed_warning(False, False, "cpu", ZEN2) is None
    assert train_speed_warning(True, False, "cuda", ZEN2) is None
