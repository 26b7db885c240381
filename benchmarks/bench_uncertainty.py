"""Latency of the uncertainty boundaries for one forecast: joint ellipsoids + segment tubes.

Workload (issue 4 item 7, target < 2 ms per forecast): ellipsoids for 22 joints x 25 horizons from
96 samples (M x S), plus tubes for every bone of ``skeleton("h36m22").segments`` at 8 stations,
on random sample data of that shape (the cost does not depend on the values). Reports the wall-clock
median and p99 over the repetitions after a warm-up, and the median process CPU time (which leaves
out time spent waiting for a core on a loaded machine); float64 throughout.

    python benchmarks/bench_uncertainty.py [--reps 500] [--samples 96] [--method plane|point] [--no-trim]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import time

import numpy as np

from detgn.skeleton import skeleton
from detgn.uncertainty.ellipsoid import joint_ellipsoids
from detgn.uncertainty.segment import skeleton_tubes


def _times(fn, reps: int, warmup: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall-clock and process CPU times in ms per call."""
    for _ in range(warmup):
        fn()
    wall, cpu = np.empty(reps), np.empty(reps)
    for i in range(reps):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall[i], cpu[i] = time.perf_counter() - t0, time.process_time() - c0
    return wall * 1e3, cpu * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--reps", type=int, default=500)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--samples", type=int, default=96)
    parser.add_argument("--horizons", type=int, default=25)
    parser.add_argument("--stations", type=int, default=8)
    parser.add_argument("--method", choices=("plane", "point"), default="plane")
    parser.add_argument("--solver", choices=("analytic", "lapack"), default="analytic")
    parser.add_argument(
        "--no-trim",
        action="store_true",
        help="glibc only: stop malloc returning freed memory to the OS (mallopt), which removes the "
        "page faults on the tubes' megabyte-sized temporaries",
    )
    args = parser.parse_args()
    if args.no_trim:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_trim_threshold, 1 << 30)
        libc.mallopt(m_mmap_threshold, 1 << 28)
    sk = skeleton("h36m22")
    rng = np.random.default_rng(0)
    rest = rng.normal(size=(sk.num_joints, 3)) * 300.0
    x = rest + rng.normal(size=(args.samples, args.horizons, sk.num_joints, 3)) * 20.0  # (K, T, J, 3) mm

    def ellipsoids() -> object:
        return joint_ellipsoids(x, 0.95, solver=args.solver)

    def tubes() -> object:
        return skeleton_tubes(x, sk.segments, 0.95, args.stations, method=args.method)

    def both() -> None:
        ellipsoids()
        tubes()

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu_name = platform.processor() or platform.machine()
    print(
        f"machine: {cpu_name}, {os.cpu_count()} CPUs, load average {load:.2f}, "
        f"Python {platform.python_version()}, NumPy {np.__version__}"
    )
    trim = "off" if args.no_trim else "on"
    print(
        f"workload: {args.samples} samples x {args.horizons} horizons x {sk.num_joints} joints; "
        f"{len(sk.segments)} bones x {args.stations} stations; method={args.method}, "
        f"solver={args.solver}; {args.reps} reps after {args.warmup} warm-up; malloc trimming {trim}"
    )
    print(f"{'part':<22} {'wall median ms':>15} {'wall p99 ms':>12} {'CPU median ms':>14}")
    wall = cpu = np.zeros(1)
    for label, fn in (("ellipsoids", ellipsoids), ("tubes", tubes), ("ellipsoids + tubes", both)):
        wall, cpu = _times(fn, args.reps, args.warmup)
        print(f"{label:<22} {np.median(wall):15.3f} {np.percentile(wall, 99):12.3f} {np.median(cpu):14.3f}")
    med = float(np.median(wall))
    verdict = "met" if med < 2.0 else "NOT met"
    print(
        f"target < 2 ms (wall median, ellipsoids + tubes): {verdict} ({med:.3f} ms; CPU time "
        f"{np.median(cpu):.3f} ms, which excludes waiting for a busy core)"
    )


if __name__ == "__main__":
    main()
