"""Training throughput of DE-TGN on this machine: batched members and bf16 autocast vs a loop.

Measures optimiser steps (forward, MPJPE loss, backward, Adam) of the ``paper`` preset (22 joints,
10 -> 25 frames, batch 32 per member) on random windows of the real shape, and prints member-samples
per second (each member's batch counts) for:

- one member, fp32;
- M = 3 members in a Python loop (three models, three optimisers), fp32 (the baseline);
- M = 3 members batched in one model, fp32;
- M = 3 members batched, bf16 autocast (AMX);
- M = 3 members in a loop, bf16 (to separate the two levers).

The configurations are measured round-robin over several rounds and the median is reported, so
slow phases of a noisy machine hit all of them alike. Target (issue 3): batched bf16 >= 3x the loop.

    python benchmarks/bench_train.py [--preset paper] [--rounds 5] [--steps 4]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from contextlib import nullcontext

import torch

from detgn.bench import cpu_times, load_shares
from detgn.model.tgn import TGN, preset
from detgn.train import mpjpe_loss


def step(models, opts, batches, bf16: bool) -> None:
    for model, opt, (obs, fut) in zip(models, opts, batches, strict=True):
        with torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else nullcontext():
            pred = model(obs)
        loss = mpjpe_loss(pred, fut).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()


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

    single = [TGN(preset(args.preset, members=1)) for _ in range(3)]
    single_opt = [torch.optim.Adam(m.parameters(), lr=1e-4) for m in single]
    batched = TGN(preset(args.preset, members=3))
    batched_opt = torch.optim.Adam(batched.parameters(), lr=1e-4)
    configs = {
        "1 member, fp32": (single[:1], single_opt[:1], batches(1, 1), False, 1),
        "3 members, Python loop, fp32": (single, single_opt, batches(1, 3), False, 3),
        "3 members, batched, fp32": ([batched], [batched_opt], batches(3, 1), False, 3),
        "3 members, batched, bf16": ([batched], [batched_opt], batches(3, 1), True, 3),
        "3 members, Python loop, bf16": (single, single_opt, batches(1, 3), True, 3),
    }
    rates: dict[str, list[float]] = {k: [] for k in configs}
    before, own0 = cpu_times(), time.process_time()
    for _ in range(args.rounds):
        for name, (models, opts, data, bf16, members) in configs.items():
            step(models, opts, data, bf16)  # warm-up (first call of a shape / dtype)
            t0 = time.perf_counter()
            for _ in range(args.steps):
                step(models, opts, data, bf16)
            rates[name].append(args.steps * b * members / (time.perf_counter() - t0))
    load = load_shares(before, cpu_times(), time.process_time() - own0)
    cpu = platform.processor() or platform.machine()
    print(
        f"machine: {cpu}, {os.cpu_count()} CPUs, torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    params = batched.parameters_per_member()
    shape = f"{n} -> {t} frames, {c // 3} joints, batch {b}"
    print(f"preset {args.preset}: {params:,} parameters per member, {shape}")
    print(f"median of {args.rounds} rounds x {args.steps} steps; member-samples per second")
    if load["steal"] is not None:
        print(
            f"during the run: {100 * load['steal']:.0f}% of the machine's CPU time stolen by the "
            f"hypervisor, {100 * load['busy_other']:.0f}% used by other processes"
        )
    base = statistics.median(rates["3 members, Python loop, fp32"])
    print(f"{'configuration':<32} {'samples/s':>10} {'min':>8} {'max':>8} {'vs loop fp32':>13}")
    for name, r in rates.items():
        med = statistics.median(r)
        print(f"{name:<32} {med:10.1f} {min(r):8.1f} {max(r):8.1f} {med / base:12.2f}x")
    ratio = statistics.median(rates["3 members, batched, bf16"]) / base
    print(f"target batched bf16 >= 3x loop fp32: {'met' if ratio >= 3 else 'NOT met'} ({ratio:.2f}x)")


if __name__ == "__main__":
    main()
