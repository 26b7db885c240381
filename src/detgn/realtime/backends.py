"""What runs the network of a streaming :class:`~detgn.realtime.predictor.Predictor`: one window in,
the sampling graph's outputs out, as numpy.

Every backend runs the one graph the evaluation scores, :class:`detgn.model.sampling.SamplingGraph`
(all ``M`` members over ``1 + S`` rows: row 0 with dropout off, rows ``1..S`` with MC dropout; with
covariance heads the mixture's moments and ``draws`` trajectories per member):

- ``torch`` (fp32) and ``torch-bf16`` (bf16 autocast: AMX on CPUs that have it), eager;
- ``torch-compile`` and ``torch-compile-bf16``: the same, compiled by ``torch.compile`` on the first
  run (the predictor's warm-up);
- ``onnx``: the exported graph in onnxruntime (:class:`detgn.export.OnnxSampler`, the optional
  ``onnx`` extra);
- ``auto`` (the default): one of the above, the fastest expected on this machine
  (:func:`resolve_backend`, :func:`detgn.cpu.choose_backend`).

The torch backends run on :attr:`detgn.config.PredictorConfig.device` (the window goes there, the
outputs come back to the CPU). The ``onnx`` backend always runs on the CPU: its session has
onnxruntime's CPU execution provider only, whatever CUDA the machine has.

The torch backends run on torch's thread pool, which is process-wide: it is set only by the explicit
:func:`detgn.realtime.predictor.set_torch_threads`. The ONNX session takes its own threads
(:attr:`detgn.config.PredictorConfig.threads`).
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import torch

from detgn.config import PredictorConfig, resolve_device
from detgn.cpu import BackendChoice, choose_backend
from detgn.model.sampling import SamplingGraph
from detgn.model.tgn import TGN

if TYPE_CHECKING:
    from detgn.export import OnnxSampler


class NetworkBackend(Protocol):
    """Runs the sampling graph on one window."""

    def run(self, observed_mm: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(N, C)`` mm -> mean ``(T, J, 3)``, center ``(T, J, 3)``, covariance ``(T, J, 3, 3)`` (mm^2)
        and samples ``(K, T, J, 3)``, float32 mm (:class:`detgn.model.sampling.SamplingGraph`)."""
        ...


class TorchBackend:
    """The sampling graph in torch, fp32 or under bf16 autocast, eager or compiled, on ``device`` (a
    torch device, :func:`detgn.config.resolve_device`; the graph's copy of ``model`` is moved there);
    numpy in and out."""

    def __init__(
        self, model: TGN, samples: int, draws: int, bf16: bool, compile: bool = False, device: str = "auto"
    ) -> None:
        self.device = torch.device(resolve_device(device))
        # hashed masks when compiled: inductor's rand is slow
        self.graph = SamplingGraph(model, samples, draws, hashed_masks=compile).to(self.device)
        self.bf16 = bf16
        if compile:  # shapes never change; compiled on the first run (Predictor's warm-up)
            self.graph = torch.compile(self.graph, dynamic=False)  # type: ignore[assignment]  # the same module, compiled

    def run(self, observed_mm: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(N, C)`` mm -> mean, center, covariance, samples (:class:`SamplingGraph`), numpy."""
        x = torch.from_numpy(observed_mm).to(self.device)
        bf16 = torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16)
        with torch.inference_mode(), bf16:
            out = self.graph(x)
        return tuple(o.cpu().numpy() for o in out)


def onnx_backend(model: TGN, info: dict, cfg: PredictorConfig, samples: int, fps: float) -> OnnxSampler:
    """The exported graph ``cfg.onnx_path`` (None: ``model`` exported into a temporary file) in
    onnxruntime with ``cfg.threads`` intra-op threads; checked to have the predictor's ``S`` and draws."""
    from detgn.export import OnnxSampler, export_onnx  # optional dependency: imported on use

    path = cfg.onnx_path
    draws = cfg.draws if model.cfg.covariance_heads else 0
    if path is None:
        path = Path(tempfile.mkdtemp(prefix="detgn-onnx-")) / "model.onnx"
        export_onnx(model, path, samples, info, fps=fps, draws=draws, batch=False)  # one window per step
    sampler = OnnxSampler(path, threads=cfg.threads)
    if sampler.samples != samples or sampler.draws != draws or sampler.cfg != model.cfg:
        raise ValueError(
            f"{path}: exported with S={sampler.samples}, draws={sampler.draws} or another config; the "
            f"predictor has S={samples}, draws={draws} (export it again with --samples {samples} "
            f"--draws {draws})"
        )
    return sampler


def resolve_backend(cfg: PredictorConfig) -> tuple[PredictorConfig, BackendChoice | None]:
    """``cfg`` with ``backend="auto"`` replaced by the backend it stands for on ``cfg.device`` and this
    CPU, and that choice (None: the backend was named)."""
    if cfg.backend != "auto":
        return cfg, None
    choice = choose_backend(resolve_device(cfg.device))
    return replace(cfg, backend=choice.backend), choice


def make_backend(model: TGN, info: dict, cfg: PredictorConfig, samples: int, fps: float) -> NetworkBackend:
    """The backend ``cfg.backend`` (``auto``: :func:`resolve_backend`) running ``model``'s sampling graph
    with ``S = samples`` MC samples per member (``info`` and ``fps`` go into an ONNX export's metadata)."""
    cfg = resolve_backend(cfg)[0]
    if cfg.backend == "onnx":
        return onnx_backend(model, info, cfg, samples, fps)
    b = cfg.backend
    return TorchBackend(
        model, samples, cfg.draws, bf16=b.endswith("bf16"), compile="compile" in b, device=cfg.device
    )
