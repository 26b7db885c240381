"""Latency of the uncertainty boundaries for one forecast: joint ellipsoids + segment tubes.

Workload (issue 4 item 7, target < 2 ms per forecast): ellipsoids for 22 joints x 25 horizons from
96 samples (M x S), plus tubes for every bone of ``skeleton("h36m22").segments`` at 8 stations,
on random sample data of that shape (the cost does not depend on the values); float64 throughout.

For each backend (compiled numba kernels, the numpy reference) and tube method (``"plane"``, the
paper's, the default; ``"point"``), it times the ellipsoids and the tubes alone, the two separate
calls, and :func:`detgn.uncertainty.segment.forecast_boundaries` (both at once, the moments computed
once; what the streaming predictor should call). It reports the wall-clock median and p99 over the
repetitions after a warm-up, and the median process CPU time (which leaves out time spent waiting
for a core on a loaded machine: compare CPU times there, wall times only on a quiet machine), and
the first call's latency of the compiled kernels (loading them from numba's disk cache, or compiling
them on a fresh machine).

    python benchmarks/bench_uncertainty.py [--reps 500] [--backend both|numba|numpy]
        [--method both|plane|point] [--samples 96] [--no-trim]
"""

from __future__ import annotations

import argparse
import ctypes
import os
import platform
import time
from collections.abc import Callable

import numpy as np

from detgn.skeleton import skeleton
from detgn.uncertainty.ellipsoid import compiled_kernels, joint_ellipsoids
from detgn.uncertainty.segment import forecast_boundaries, skeleton_tubes

TARGET_MS = 2.0


def _times(fn: Callable[[], object], reps: int, warmup: int) -> tuple[np.ndarray, np.ndarray]:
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
    parser.add_argument("--method", choices=("both", "plane", "point"), default="both")
    parser.add_argument("--backend", choices=("both", "numba", "numpy"), default="both")
    parser.add_argument("--solver", choices=("analytic", "lapack"), default="analytic")
    parser.add_argument(
        "--no-trim",
        action="store_true",
        help="glibc only: stop malloc returning freed memory to the OS (mallopt), which removes the "
        "page faults on the numpy path's megabyte-sized temporaries",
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
    methods = ("plane", "point") if args.method == "both" else (args.method,)
    backends = ("numba", "numpy") if args.backend == "both" else (args.backend,)
    if "numba" in backends and compiled_kernels("auto") is None:
        print("numba is not installed: timing the numpy backend only")
        backends = tuple(b for b in backends if b != "numba")

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpu_name = platform.processor() or platform.machine()
    print(
        f"machine: {cpu_name}, {os.cpu_count()} CPUs, load average {load:.2f}, "
        f"Python {platform.python_version()}, NumPy {np.__version__}"
    )
    trim = "off" if args.no_trim else "on"
    print(
        f"workload: {args.samples} samples x {args.horizons} horizons x {sk.num_joints} joints; "
        f"{len(sk.segments)} bones x {args.stations} stations; solver={args.solver}; "
        f"{args.reps} reps after {args.warmup} warm-up; malloc trimming {trim}"
    )
    if "numba" in backends:
        t0 = time.perf_counter()
        for method in methods:
            forecast_boundaries(x, sk.segments, 0.95, args.stations, method=method, backend="numba")
        print(f"numba first call (kernel cache load, or compilation): {time.perf_counter() - t0:.2f} s")
    print(
        f"{'backend':<8} {'method':<7} {'part':<22} {'wall median ms':>15} {'wall p99 ms':>12} "
        f"{'CPU median ms':>14}"
    )
    verdicts = []
    for backend in backends:
        for method in methods:

            def ellipsoids(backend: str = backend) -> object:
                return joint_ellipsoids(x, 0.95, solver=args.solver, backend=backend)

            def tubes(backend: str = backend, method: str = method) -> object:
                return skeleton_tubes(x, sk.segments, 0.95, args.stations, method=method, backend=backend)

            def separate() -> None:
                ellipsoids()
                tubes()

            def combined(backend: str = backend, method: str = method) -> object:
                return forecast_boundaries(
                    x, sk.segments, 0.95, args.stations, method=method, solver=args.solver, backend=backend
                )

            parts = (
                ("ellipsoids", ellipsoids),
                ("tubes", tubes),
                ("ellipsoids + tubes", separate),
                ("forecast_boundaries", combined),
            )
            for label, fn in parts:
                wall, cpu = _times(fn, args.reps, args.warmup)
                med, p99, cpu_med = np.median(wall), np.percentile(wall, 99), np.median(cpu)
                print(f"{backend:<8} {method:<7} {label:<22} {med:15.3f} {p99:12.3f} {cpu_med:14.3f}")
            verdicts.append((backend, method, med, p99, cpu_med))
    print(
        f"target < {TARGET_MS:g} ms per forecast (forecast_boundaries, wall median; only a quiet "
        "machine's wall time counts):"
    )
    for backend, method, med, p99, cpu_med in verdicts:
        verdict = "met" if med < TARGET_MS else "NOT met"
        print(
            f"  {backend:<6} {method:<6} {verdict:<8} wall median {med:.3f} ms, p99 {p99:.3f} ms, "
            f"CPU {cpu_med:.3f} ms"
        )


if __name__ == "__main__":
    main()
