"""Wall time of ``detgn eval --uncertainty`` on Human3.6M S11 ``mao256`` (3,840 windows), issue 16's
target: at most 5 minutes on this project's 2-core machine with the S the calibration needs.

Each row evaluates one (model, S) with the whole uncertainty report (coverage, sharpness, NLL,
energy score, cross-fitted recalibration) exactly as ``detgn eval`` does, and prints the seconds it
took next to the hypervisor's steal share during it. Rows run one after another in this process.

    python benchmarks/bench_eval.py --models h36m-10-25 runs/h36m-cpu-heads --samples 32 0
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import torch

from detgn.bench import cpu_times, load_shares
from detgn.data.datasets import WindowSpec, test_windows
from detgn.evaluate import evaluate
from detgn.forecast import make_forecaster

TARGET_S = 300.0


def main() -> None:
    raw = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=raw)
    parser.add_argument("--root", type=Path, default=Path("../shared/data/h36m"))
    parser.add_argument("--models", nargs="+", default=["h36m-10-25"])
    parser.add_argument("--samples", nargs="+", type=int, default=[32], help="S per model (one, or one each)")
    parser.add_argument("--draws", type=int, default=16, help="trajectories per member of heads models")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    samples = args.samples * len(args.models) if len(args.samples) == 1 else args.samples
    if len(samples) != len(args.models):
        parser.error("--samples: give one S, or one per model")
    torch.set_num_threads(args.threads)
    tw = test_windows("h36m", args.root, ("S11",), WindowSpec("mao256", 10, 25))
    windows = sum(tw.counts().values())
    cpu = platform.processor() or platform.machine()
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, torch {torch.__version__}, {args.threads} threads")
    print(f"windows: h36m S11 mao256, {windows}, 10 -> 25 frames")
    head = f"{'model':<28} {'predictive':<11} {'S':>3} {'K':>5} {'seconds':>8} {'steal':>6}"
    print(f"{head}  target <= {TARGET_S:.0f} s")
    for name, s in zip(args.models, samples, strict=True):
        forecaster = make_forecaster(name, args.draws)
        before, c0 = cpu_times(), time.process_time()
        t0 = time.perf_counter()
        result = evaluate(forecaster, tw, samples=s, uncertainty=True)
        seconds = time.perf_counter() - t0
        shares = load_shares(before, cpu_times(), time.process_time() - c0)
        heads = forecaster.heads
        k = forecaster.sampling_graph(s).sample_count
        steal = "-" if shares["steal"] is None else f"{100 * shares['steal']:.0f}%"
        verdict = "met" if seconds <= TARGET_S else "NOT met"
        kind = "heads" if heads else "mc-dropout"
        print(f"{Path(name).name:<28} {kind:<11} {s:>3} {k:>5} {seconds:8.1f} {steal:>6}  {verdict}")
        assert result.uncertainty is not None and result.uncertainty.windows == windows


if __name__ == "__main__":
    main()
