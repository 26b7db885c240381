"""Cold and warm load time of Human3.6M training subjects (exp-map text -> 25 fps positions).

Cold: empty conversion cache (parse + forward kinematics + cache write). Warm: the same call again,
served from the cache. Target (issue 2): warm load of all training subjects under 5 s.

    python benchmarks/bench_load.py --root ../shared/data/h36m
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from detgn.data.h36m import H36M_TRAIN_SUBJECTS, load_h36m


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--root", type=Path, default=Path("../shared/data/h36m"))
    parser.add_argument("--subjects", nargs="+", default=list(H36M_TRAIN_SUBJECTS))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        os.environ["DETGN_CACHE_DIR"] = cache
        rows = []
        for label in ("cold (empty cache)", "warm (cached)"):
            t0 = time.perf_counter()
            got = load_h36m(args.root, tuple(args.subjects))
            rows.append((label, time.perf_counter() - t0, got))
    motions, absent = rows[0][2]
    frames = sum(m.num_frames for m in motions)
    cpu = platform.processor() or platform.machine()
    print(f"machine: {cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"subjects {' '.join(args.subjects)}: {len(motions)} files, {frames} frames at 25 fps, "
          f"{len(absent)} requested files absent")  # fmt: skip
    print(f"{'load':<20} {'seconds':>8}")
    for label, seconds, _ in rows:
        print(f"{label:<20} {seconds:8.2f}")
    warm = rows[1][1]
    print(f"warm-load target < 5 s: {'met' if warm < 5 else 'NOT met'} ({warm:.2f} s)")


if __name__ == "__main__":
    main()
