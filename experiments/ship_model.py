"""Copy a trained run into the package as shipped model NAME: fp16 weights, SHA-256 sum, recalibration.

Usage::

    python experiments/ship_model.py runs/h36m-10-25-heads h36m-10-25

writes ``src/detgn/assets/models/NAME.safetensors`` (the run's ``best.safetensors`` with its
floating-point tensors stored as float16, widened back to float32 on loading), its ``.sha256`` and
``NAME.calibration.json`` (the run's ``calibration.json``), and prints how far the fp16 weights'
mean forecast and predictive covariance are from the fp32 ones on 64 synthetic observations (a rest
pose plus a random walk, mm). ``experiments/ship_demo_model.py`` does the same for the demo model and
compares on the demo clip.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from detgn.model.ensemble import EnsembleForecaster
from detgn.model.shipped import sha256, ship


def compare(run: Path, dest: Path) -> None:
    a, b = EnsembleForecaster.from_path(run), EnsembleForecaster.from_path(dest)
    cfg = a.model.cfg
    rng = np.random.default_rng(0)
    rest = rng.normal(0.0, 300.0, (1, 1, cfg.nodes // 3, 3))
    walk = rng.normal(0.0, 10.0, (64, cfg.input_frames, cfg.nodes // 3, 3)).cumsum(axis=1)
    obs = (rest + walk).astype(np.float32)
    pa, pb = (f.predictive(obs, cfg.output_frames, 0 if cfg.covariance_heads else 4) for f in (a, b))
    mean = np.abs(pa.mean - pb.mean).max()
    cov = np.abs(pa.covariance - pb.covariance).max() / np.abs(pa.covariance).max()
    size = dest.stat().st_size / 1e6
    print(
        f"max |fp32 - fp16| mean {mean:.4f} mm; covariance {cov:.2e} of its scale"
        " (MC-dropout covariances also differ by draw)"
    )
    print(f"{dest} {size:.2f} MB sha256 {sha256(dest)}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    torch.manual_seed(0)
    source, name = Path(sys.argv[1]), sys.argv[2]
    compare(source, ship(source, name))
