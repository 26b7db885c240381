"""Latency of the streaming predictor's ``step`` (forward pass + level-p ellipsoids) per backend and
ensemble size: the same code as ``detgn bench`` (:mod:`detgn.bench`), with its options.

For each model (presets ``paper`` and ``cpu`` with random weights, or run folders), backend (torch
fp32, torch bf16 autocast, either compiled by torch.compile, onnxruntime) and (M, S) in
{(1, 1), (3, 1), (3, 32)}: p50 / p99 / max wall-clock ms per step over ``--steps`` steps after a
warm-up, the p50 and p99 process CPU time per step, the peak RSS of the case's own process, and the
share of CPU time stolen by the hypervisor or used by other processes meanwhile; JSON with the
machine description.

    python benchmarks/bench_predictor.py [--presets paper cpu]
        [--backends torch torch-bf16 torch-compile torch-compile-bf16 onnx]
        [--ensembles 1x1 3x1 3x32] [--steps 500] [--threads 0] [--json bench_predictor.json]
"""

from __future__ import annotations

import sys

from detgn.cli import main

if __name__ == "__main__":
    main(["bench", *sys.argv[1:]])
