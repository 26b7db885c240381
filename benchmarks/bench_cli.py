"""Start-up time of the CLI: ``detgn --help`` and ``detgn VERB --help`` as fresh processes (what a user
waits for), and whether they imported torch. Target (issue 19): ``detgn --help`` answers in under 1 s.

    python benchmarks/bench_cli.py [--rounds 7] [--json bench_cli.json]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

from detgn.fileio import write_json

# print whether torch was imported once the help is out (the help exits through SystemExit)
PROBE = (
    "import atexit, sys; atexit.register(lambda: print('torch imported:', 'torch' in sys.modules, "
    "file=sys.stderr)); from detgn.cli import main; main(sys.argv[1:])"
)


def time_help(args: list[str], rounds: int) -> dict:
    """Wall seconds of ``rounds`` fresh ``detgn ARGS --help`` processes (median, min, max)."""
    seconds, torch_seen = [], set()
    for _ in range(rounds):
        t0 = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", PROBE, *args, "--help"], capture_output=True, text=True, check=False
        )
        seconds.append(time.perf_counter() - t0)
        if "torch imported:" not in out.stderr:
            raise RuntimeError(f"detgn {' '.join(args)} --help failed: {out.stderr.strip()[-300:]}")
        torch_seen.add("torch imported: True" in out.stderr)
    return {
        "command": " ".join(["detgn", *args, "--help"]),
        "median_s": statistics.median(seconds),
        "min_s": min(seconds),
        "max_s": max(seconds),
        "torch_imported": any(torch_seen),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    from detgn.cli import VERBS

    rows = [time_help([], args.rounds)] + [time_help([verb], args.rounds) for verb in VERBS]
    cpu = platform.processor() or platform.machine()
    load = os.getloadavg()[0]
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, load {load:.2f}")
    print(f"{'command':<28} {'median s':>9} {'min s':>7} {'max s':>7}  torch")
    for r in rows:
        times = f"{r['median_s']:9.3f} {r['min_s']:7.3f} {r['max_s']:7.3f}"
        print(f"{r['command']:<28} {times}  {r['torch_imported']}")
    top = rows[0]["median_s"]
    print(f"`detgn --help` target < 1 s: {'met' if top < 1.0 else 'NOT met'} ({top:.3f} s median)")
    if args.json is not None:
        write_json(args.json, {"machine": cpu, "cpus": os.cpu_count(), "load": load, "rows": rows})


if __name__ == "__main__":
    main()
