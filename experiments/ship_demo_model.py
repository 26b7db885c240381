"""Copy a trained run into the package as the demo model: fp16 weights, SHA-256 sum, recalibration.

Usage::

    python experiments/ship_demo_model.py runs/cmu-demo-10-25

writes ``src/detgn/assets/models/cmu-demo-10-25.safetensors`` (the run's ``best.safetensors`` with
its floating-point tensors stored as float16; they are widened back to float32 on loading), its
``.sha256`` and ``cmu-demo-10-25.calibration.json`` (the run's ``calibration.json``), and prints
the MPJPE of the fp32 and fp16 weights on the demo clip (they must agree).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from detgn.data.cmu import load_cmu_file
from detgn.data.windows import motion_windows
from detgn.demo import MODEL_NAME, demo_clip_path
from detgn.evaluate import evaluate
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.shipped import sha256, ship
from detgn.skeleton import CMU_EVAL


def check(run: Path, dest: Path) -> None:
    clip = load_cmu_file(demo_clip_path(), use_cache=False)
    tw = motion_windows(clip, CMU_EVAL, 10, 25, "walking")
    res = [evaluate(EnsembleForecaster.from_path(p), tw).mpjpe_mm["25"]["average"] for p in (run, dest)]
    diff = np.abs(np.subtract(*res)).max()
    print("fp32:", " ".join(f"{v:.3f}" for v in res[0]))
    print("fp16:", " ".join(f"{v:.3f}" for v in res[1]))
    size = dest.stat().st_size / 1e6
    print(f"max |fp32 - fp16| = {diff:.4f} mm; {dest} {size:.2f} MB sha256 {sha256(dest)}")


if __name__ == "__main__":
    torch.set_num_threads(1)
    source = Path(sys.argv[1])
    check(source, ship(source, MODEL_NAME))
