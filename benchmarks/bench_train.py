"""Training throughput of DE-TGN on this machine: batched members and bf16 autocast vs a loop.

Measures optimiser steps (forward, MPJPE loss, backward, Adam) of the ``paper`` preset (22 joints,
10 -> 25 frames, batch 32 per member) on random windows of the real shape, and prints member-samples
per second (each member's batch counts) for:

- one member, fp32;
- M = 3 members in a Python loop (three models, three optimisers), fp32 (the baseline);
- M = 3 members batched in one model, fp32;
- M = 3 members batched, bf16 autocast (AMX);
- M = 3 members batched, bf16, ``torch.compile`` of forward and loss (``detgn train --compile``);
- M = 3 members in a loop, bf16 (to separate the levers).

Every configuration runs :class:`detgn.train.TrainStep`, the step ``detgn train`` runs (fused Adam).

The configurations are measured round-robin over several rounds and the median is reported, so
slow phases of a noisy machine hit all of them alike; the speed-ups are given as the ratio of the
medians and as the median of the ratios within each round. Target: batched bf16 >= 3x the loop, by
both. The compile time is printed, not counted. The last line recommends the fastest batched
configuration measured on this machine (what ``detgn train`` runs: fp32, ``--bf16``, ``--bf16
--compile``), with the CPU and whether its bf16 is native.

    python benchmarks/bench_train.py [--preset paper] [--rounds 5] [--steps 4]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch

from detgn.bench import cpu_times, load_shares
from detgn.cpu import cpu_features
from detgn.model.tgn import TGN, preset
from detgn.train import TrainStep


def run(steps: list[TrainStep], batches: list[tuple[torch.Tensor, torch.Tensor]]) -> None:
    for step, (obs, fut) in zip(steps, batches, strict=True):
        step(obs, fut)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4, help="timed steps per configuration and round")
    parser.add_argument("--batch", type=int, default=32)
    args = parser.parse_args()
    torch.manual_seed(0)
    cfg = preset(args.preset)
    n, t, c, b = cfg.input_frames, cfg.output_frames, cfg.human_nodes, args.batch

    def batches(members: int, models: int):
        return [
            (torch.randn(b, members, n, c) * 0.3, torch.randn(b, members, t, c) * 0.3) for _ in range(models)
        ]

    def loop(bf16: bool) -> list[TrainStep]:
        return [TrainStep(TGN(preset(args.preset, members=1)), 1e-4, bf16) for _ in range(3)]

    batched = TGN(preset(args.preset, members=3))
    compiled = TrainStep(TGN(preset(args.preset, members=3)), 1e-4, bf16=True, compile=True)
    configs = {
        "1 member, fp32": (loop(False)[:1], batches(1, 1), 1),
        "3 members, Python loop, fp32": (loop(False), batches(1, 3), 3),
        "3 members, batched, fp32": ([TrainStep(batched, 1e-4, bf16=False)], batches(3, 1), 3),
        "3 members, batched, bf16": ([TrainStep(batched, 1e-4, bf16=True)], batches(3, 1), 3),
        "3 members, batched, bf16, compiled": ([compiled], batches(3, 1), 3),
        "3 members, Python loop, bf16": (loop(True), batches(1, 3), 3),
    }
    t0 = time.perf_counter()
    run(*configs["3 members, batched, bf16, compiled"][:2])
    compile_s = time.perf_counter() - t0
    rates: dict[str, list[float]] = {k: [] for k in configs}
    before, own0 = cpu_times(), time.process_time()
    for _ in range(args.rounds):
        for name, (steps, data, members) in configs.items():
            run(steps, data)  # warm-up (first call of a shape / dtype)
            t0 = time.perf_counter()
            for _ in range(args.steps):
                run(steps, data)
            rates[name].append(args.steps * b * members / (time.perf_counter() - t0))
    load = load_shares(before, cpu_times(), time.process_time() - own0)
    print(
        f"machine: {cpu_features().name}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads"
    )
    params = batched.parameters_per_member()
    shape = f"{n} -> {t} frames, {c // 3} joints, batch {b}"
    print(f"preset {args.preset}: {params:,} parameters per member, {shape}")
    print(f"median of {args.rounds} rounds x {args.steps} steps; member-samples per second")
    print(f"torch.compile of the compiled configuration (first step, not timed below): {compile_s:.0f} s")
    if load["steal"] is not None:
        print(
            f"during the run: {100 * load['steal']:.0f}% of the machine's CPU time stolen by the "
            f"hypervisor, {100 * load['busy_other']:.0f}% used by other processes"
        )
    loop_rates = rates["3 members, Python loop, fp32"]
    base = statistics.median(loop_rates)
    # the ratio within each round as well: a slow phase of the machine then hits both sides of it
    head = f"{'configuration':<36} {'samples/s':>10} {'min':>8} {'max':>8} {'vs loop fp32':>13}"
    print(f"{head} {'per round':>10}")
    paired = {}
    for name, r in rates.items():
        med = statistics.median(r)
        paired[name] = statistics.median(x / y for x, y in zip(r, loop_rates, strict=True))
        print(f"{name:<36} {med:10.1f} {min(r):8.1f} {max(r):8.1f} {med / base:12.2f}x {paired[name]:9.2f}x")
    for name in ("3 members, batched, bf16", "3 members, batched, bf16, compiled"):
        ratio = statistics.median(rates[name]) / base
        verdict = "met" if min(ratio, paired[name]) >= 3 else "NOT met"
        both = f"{ratio:.2f}x of medians, {paired[name]:.2f}x per round"
        print(f"target {name} >= 3x loop fp32: {verdict} ({both})")
    print(recommendation(rates))


TRAIN_FLAGS = {
    "3 members, batched, fp32": "no flags (fp32)",
    "3 members, batched, bf16": "--bf16",
    "3 members, batched, bf16, compiled": "--bf16 --compile",
}
"""The measured configurations ``detgn train`` can run, and the flags that run them."""


def recommendation(rates: dict[str, list[float]]) -> str:
    """One line: the fastest of :data:`TRAIN_FLAGS` by median member-samples/s, on this CPU."""
    median = {name: statistics.median(rates[name]) for name in TRAIN_FLAGS}
    best = max(median, key=median.__getitem__)
    fp32 = median["3 members, batched, fp32"]
    f = cpu_features()
    native = "native bf16" if f.native_bf16 else "bf16 emulated (no AVX512_BF16/AMX)"
    return (
        f"recommended on {f.model or 'this CPU'} ({native}): detgn train {TRAIN_FLAGS[best]}, "
        f"{median[best]:.1f} member-samples/s, {median[best] / fp32:.2f}x batched fp32"
    )


if __name__ == "__main__":
    main()
