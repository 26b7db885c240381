"""What this CPU does fast, read once, and the inference and training defaults that follow from it.

Native bf16 (``avx512_bf16`` or ``amx_bf16`` in ``/proc/cpuinfo``) decides whether the bf16 backends can
pay: without it torch emulates bf16 in fp32 code and a bf16 step is several times slower than an fp32
one. :func:`choose_backend` resolves the predictor's ``backend="auto"``; :func:`train_speed_warning` is the
line ``detgn train`` prints when ``--bf16`` would be emulated. The measurements behind the choices are in
docs/BENCHMARKS.md ("Which backend").

Torch-free: only a CPU without ``/proc/cpuinfo`` asks torch for its vector capability.
"""

from __future__ import annotations

import functools
import importlib.util
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from detgn.config import Backend

WANTED_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
"""The ``/proc/cpuinfo`` flags that decide the fast paths (reported by :func:`cpu_description`)."""


@dataclass(frozen=True)
class CpuFeatures:
    """The CPU's model name and the vector and bf16 features that decide its fast paths."""

    model: str
    """``model name`` of ``/proc/cpuinfo`` (empty where unknown)."""
    flags: tuple[str, ...]
    """The :data:`WANTED_FLAGS` the CPU has."""

    @property
    def native_bf16(self) -> bool:
        """bf16 arithmetic in hardware (AVX512_BF16 or AMX-BF16); else torch emulates it."""
        return "avx512_bf16" in self.flags or "amx_bf16" in self.flags

    @property
    def avx512(self) -> bool:
        """AVX-512 (foundation) vector units."""
        return "avx512f" in self.flags

    @property
    def name(self) -> str:
        """The model name and the flags in one phrase, e.g. ``AMD EPYC (avx2, avx512f, avx512_bf16)``."""
        return f"{self.model or 'unknown CPU'} ({', '.join(self.flags) or 'no AVX2'})"


def _read_cpuinfo(path: Path = Path("/proc/cpuinfo")) -> CpuFeatures | None:
    """The first processor's entry of a Linux ``cpuinfo`` file; None where there is none."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    fields: dict[str, str] = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())  # the first processor's (they are all alike)
    have = set(fields.get("flags", "").split())
    return CpuFeatures(fields.get("model name", ""), tuple(f for f in WANTED_FLAGS if f in have))


def _from_torch() -> CpuFeatures:
    """Where there is no ``/proc/cpuinfo``: torch's vector capability (it does not report bf16)."""
    import platform

    import torch

    capability = torch.backends.cpu.get_cpu_capability()  # "DEFAULT", "AVX2", "AVX512", ...
    avx512 = capability.startswith("AVX512")
    flags = ("avx2", "avx512f") if avx512 else ("avx2",) if capability == "AVX2" else ()
    return CpuFeatures(platform.processor() or platform.machine(), flags)


@functools.cache
def cpu_features() -> CpuFeatures:
    """This machine's :class:`CpuFeatures`, read once per process."""
    return _read_cpuinfo() or _from_torch()


def cpu_description() -> dict:
    """The CPU's model name and its :data:`WANTED_FLAGS` as a JSON-ready dict (``cpu_model``,
    ``cpu_flags``): what a benchmark prints and stores with its numbers."""
    f = cpu_features()
    return {"cpu_model": f.model, "cpu_flags": list(f.flags)}


@dataclass(frozen=True)
class BackendChoice:
    """What ``backend="auto"`` resolved to, and why in one phrase."""

    backend: Backend
    reason: str

    def line(self) -> str:
        """``backend torch (auto: ...)``: the line printed where a predictor is made."""
        return f"backend {self.backend} (auto: {self.reason})"


def onnx_available() -> bool:
    """Whether onnxruntime and onnx (the ``onnx`` extra) can be imported."""
    return all(importlib.util.find_spec(m) is not None for m in ("onnxruntime", "onnx"))


PREFERRED_ON_CPU: dict[bool, tuple[Backend, ...]] = {
    True: ("torch",),
    False: ("torch",),
}
"""Backends for ``auto`` on the CPU by whether bf16 is native, fastest expected first: fp32 ``torch`` on
both (native bf16 does not make the shipped models faster; without it bf16 is emulated, and slow). The
timings behind the choice: docs/BENCHMARKS.md, "Which backend"."""


def choose_backend(
    device: str, features: CpuFeatures | None = None, have_onnx: bool | None = None
) -> BackendChoice:
    """The backend ``auto`` stands for on ``device`` (a resolved torch device: ``cpu``, ``cuda``,
    ``cuda:N``) with ``features`` (default: this CPU's); an ``onnx`` choice falls back to ``torch`` when
    onnxruntime is missing (``have_onnx``, default: whether it imports), with the reason said."""
    if device.startswith("cuda"):
        return BackendChoice("torch", f"{device}: fp32 torch on the GPU (onnx runs on the CPU only)")
    f = features or cpu_features()
    kind = "native bf16" if f.native_bf16 else "bf16 emulated, no AVX512_BF16/AMX"
    first = PREFERRED_ON_CPU[f.native_bf16][0]
    reason = f"{f.model or 'this CPU'}, {kind}: {first} is the fastest expected"
    if first == "onnx" and not (onnx_available() if have_onnx is None else have_onnx):
        return BackendChoice("torch", f"{reason}, but onnxruntime is missing (pip install 'detgn[onnx]')")
    return BackendChoice(first, reason)


def train_speed_warning(
    bf16: bool, compile: bool, device: str, features: CpuFeatures | None = None
) -> str | None:
    """One line when ``--bf16`` (alone or with ``--compile``) is asked for on a CPU without native bf16,
    where it is expected to be slower than fp32; None otherwise (CUDA, native bf16, or fp32)."""
    if not bf16 or device.startswith("cuda"):
        return None
    f = features or cpu_features()
    if f.native_bf16:
        return None
    flags = "--bf16 --compile" if compile else "--bf16"
    return (
        f"warning: {flags} on {f.model or 'this CPU'}: no AVX512_BF16 or AMX, bf16 is emulated and "
        "expected to be several times slower than fp32 (leave out --bf16)"
    )
