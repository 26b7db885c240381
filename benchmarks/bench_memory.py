"""Peak resident memory of building the training windows and a few training steps: the memory-mapped
training frames (:func:`detgn.data.cache.cached_frames`) against the frames held in memory.

Each measurement runs in a fresh child process (``python bench_memory.py --child ...``), which reports
its resident set size from ``/proc/self/status``: after importing torch and detgn, its peak (VmHWM,
as ``resource.getrusage``'s ``ru_maxrss``) after building the windows and after the training steps,
the peak of its anonymous memory (sampled every few milliseconds) and what is file-backed at the end
(pages of the map, which the kernel may drop and read again). The paths measured, per dataset:

- ``before``: the code of ``--baseline REV`` (default: the last commit before the map), checked out into
  a temporary git worktree: every recording in memory, then the frames concatenated;
- ``in memory``: this tree with ``TrainingWindows(cfg, use_cache=False)``;
- ``mapped, built``: this tree, the cache entry absent (written one recording at a time);
- ``mapped, cached``: this tree, the entry there.

Every child finds the per-file conversion cache filled (a first child, not reported, fills it), in a
temporary cache folder unless ``--cache-dir`` is given. Linux only (``/proc``).

    python benchmarks/bench_memory.py --json bench_memory.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BASELINE = "4f4a639"
"""The last commit that held the training frames in memory (issue 20 item 4 maps them)."""
CASES = {
    "h36m": ("../shared/data/h36m", ("S1", "S5", "S6", "S7", "S8", "S9")),
    "cmu": ("../shared/data/cmu", ("train",)),
}
"""Dataset -> (default folder, training parts): every Human3.6M training subject (S5, the test subject,
is read where present) and CMU's training split."""
PATHS = ("before", "in memory", "mapped, built", "mapped, cached")
_MB = 1 << 20


def _status() -> dict[str, int]:
    """This process's VmRSS, VmHWM, RssAnon and RssFile, in bytes."""
    out = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM", "RssAnon", "RssFile"):
            out[key] = int(value.split()[0]) * 1024
    return out


class _AnonPeak(threading.Thread):
    """Samples RssAnon every ``interval_s`` and keeps its maximum (bytes)."""

    def __init__(self, interval_s: float = 0.002) -> None:
        super().__init__(daemon=True)
        self.interval_s, self.peak, self.running = interval_s, 0, True

    def run(self) -> None:
        while self.running:
            self.peak = max(self.peak, _status()["RssAnon"])
            time.sleep(self.interval_s)


def child(args: argparse.Namespace) -> None:
    """One measurement: windows, then ``args.steps`` training steps; prints one ``RESULT`` JSON line."""
    import resource

    import torch

    from detgn.config import TrainConfig
    from detgn.train import TrainingWindows, TrainStep, epoch_order, init_members, member_ids, model_config

    torch.set_num_threads(args.threads)
    imported = _status()
    sampler = _AnonPeak()
    sampler.start()
    cfg = TrainConfig.from_flat(
        dataset=args.dataset, root=args.root, train_subjects=tuple(args.parts), device="cpu", members=3,
        batch_size=32, input_frames=10, output_frames=25,
    ).resolve()  # fmt: skip
    t0 = time.perf_counter()
    data = TrainingWindows(cfg, use_cache=False) if args.path == "in memory" else TrainingWindows(cfg)
    scale = round(data.motion_scale(cfg.model.input_frames), 3)  # the pass over every 50th window
    windows_s = time.perf_counter() - t0
    after_windows = _status()
    model = init_members(
        model_config(cfg, data.joints, scale, data.context_joints), cfg.run.seed, member_ids(cfg.model)
    )
    step = TrainStep(
        model,
        cfg.optim.lr,
        cfg.run.bf16,
        nll_weight=cfg.optim.nll_weight,
        horizon_decay=cfg.optim.horizon_decay,
    )
    t0 = time.perf_counter()
    for idx in epoch_order(cfg, len(data.starts), 0)[: args.steps]:
        win = data.batch(data.starts[idx])  # (B, M, L, C)
        step(
            win[:, :, : cfg.model.input_frames], win[:, :, cfg.model.input_frames :, : model.cfg.human_nodes]
        )
    steps_s = time.perf_counter() - t0
    sampler.running = False
    sampler.join()
    end = _status()
    import detgn

    result = {
        "code": str(Path(detgn.__file__).parents[1]),
        "frames": list(data.frames.shape),
        "frames_mb": data.frames.nbytes / _MB,
        "windows": len(data.starts),
        "skipped": data.skipped,
        "mapped": type(data.frames).__name__ == "memmap",
        "rss_after_import_mb": imported["VmRSS"] / _MB,
        "peak_after_windows_mb": after_windows["VmHWM"] / _MB,
        "peak_mb": end["VmHWM"] / _MB,
        "ru_maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / _MB,
        "anon_peak_mb": sampler.peak / _MB,
        "file_backed_at_end_mb": end["RssFile"] / _MB,
        "windows_s": windows_s,
        "steps": args.steps,
        "steps_s": steps_s,
    }
    print("RESULT " + json.dumps(result), flush=True)


def _run_child(
    src: Path,
    path: str,
    dataset: str,
    root: Path,
    parts: tuple[str, ...],
    steps: int,
    threads: int,
    cache: Path,
) -> dict:
    cmd = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--child",
        "--dataset",
        dataset,
        "--root",
        str(root),
    ]
    cmd += ["--parts", *parts, "--path", path, "--steps", str(steps), "--threads", str(threads)]
    env = {**os.environ, "PYTHONPATH": str(src), "DETGN_CACHE_DIR": str(cache)}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False, cwd=REPO)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")]
    if done.returncode or not lines:
        raise SystemExit(f"{dataset} {path}: the child failed\n{done.stderr[-3000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


def _machine() -> dict:
    import numpy
    import torch

    cpu = next(
        (
            ln.split(":", 1)[1].strip()
            for ln in Path("/proc/cpuinfo").read_text().splitlines()
            if "model name" in ln
        ),
        platform.processor() or platform.machine(),
    )
    mem = next(ln for ln in Path("/proc/meminfo").read_text().splitlines() if ln.startswith("MemTotal"))
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "memory_gb": int(mem.split()[1]) * 1024 / 1e9,
        "os": platform.platform(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": numpy.__version__,
        "load_average": os.getloadavg(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--datasets", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--h36m-root", type=Path, default=Path(CASES["h36m"][0]))
    parser.add_argument("--cmu-root", type=Path, default=Path(CASES["cmu"][0]))
    parser.add_argument("--baseline", default=BASELINE, help="commit whose windows are measured as 'before'")
    parser.add_argument("--steps", type=int, default=20, help="training steps after the windows")
    parser.add_argument("--repeat", type=int, default=8, help="also Human3.6M's subjects this many times")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument(
        "--cache-dir", type=Path, default=None, help="conversion cache (default: a temporary one)"
    )
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--dataset", help=argparse.SUPPRESS)
    parser.add_argument("--root", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--parts", nargs="+", help=argparse.SUPPRESS)
    parser.add_argument("--path", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return

    cases = [(name, name, CASES[name][1]) for name in args.datasets]
    if args.repeat > 1 and "h36m" in args.datasets:  # a larger training set: every subject K times
        cases.append((f"h36m x{args.repeat}", "h36m", CASES["h36m"][1] * args.repeat))
    roots = {"h36m": args.h36m_root.resolve(), "cmu": args.cmu_root.resolve()}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache, worktree = args.cache_dir or Path(tmp) / "cache", Path(tmp) / "baseline"
        git = ["git", "-C", str(REPO), "worktree"]
        subprocess.run(
            [*git, "add", "--detach", str(worktree), args.baseline], check=True, capture_output=True
        )
        try:
            for label, dataset, parts in cases:
                common = (dataset, roots[dataset], parts, args.steps, args.threads, cache)
                _run_child(REPO / "src", "in memory", *common)  # fills the conversion cache
                for path in PATHS:
                    if path == "mapped, built":
                        for entry in cache.glob("frames.*.npy"):
                            entry.unlink()
                    src = worktree / "src" if path == "before" else REPO / "src"
                    rows.append({"case": label, "dataset": dataset, "parts": list(parts), "path": path,
                                 **_run_child(src, path, *common)})  # fmt: skip
                    print(f"measured {label}, {path}", file=sys.stderr)
        finally:
            subprocess.run([*git, "remove", "--force", str(worktree)], check=False)
    machine = _machine()
    _print(rows, machine, args)
    if args.json:
        from detgn.fileio import write_json

        payload = {"machine": machine, "baseline": args.baseline, "steps": args.steps, "rows": rows}
        write_json(args.json, payload)
        print(f"wrote {args.json}")


def _print(rows: list[dict], machine: dict, args: argparse.Namespace) -> None:
    m = machine
    print(f"machine: {m['cpu']}, {m['cores']} cores, {m['memory_gb']:.1f} GB, {m['os']}")
    print(f"python {m['python']}, torch {m['torch']}, numpy {m['numpy']}; before = {args.baseline}")
    print(f"training windows, then {args.steps} steps (cpu preset, 3 members, batch 32, 10 -> 25 frames, "
          f"{args.threads} thread); resident memory in MB (2^20 bytes)")  # fmt: skip
    cols = {"frames_mb": "frames", "rss_after_import_mb": "after import", "peak_after_windows_mb":
            "peak windows", "peak_mb": "peak", "anon_peak_mb": "anon peak", "file_backed_at_end_mb":
            "file at end", "windows_s": "windows s"}  # fmt: skip
    print(f"{'case':<10} {'path':<15}" + "".join(f" {h:>12}" for h in cols.values()))
    for r in rows:
        cells = "".join(f" {r[c]:12.1f}" if c == "windows_s" else f" {r[c]:12.0f}" for c in cols)
        print(f"{r['case']:<10} {r['path']:<15}{cells}")
    for case in dict.fromkeys(r["case"] for r in rows):
        got = {r["path"]: r for r in rows if r["case"] == case}
        before, mapped = got["before"], got["mapped, cached"]
        peak = before["peak_mb"] - mapped["peak_mb"]
        windows = before["peak_after_windows_mb"] - mapped["peak_after_windows_mb"]
        print(f"{case}: {before['windows']} windows, files skipped: {before['skipped'] or 'none'}; mapped "
              f"(cached): peak {peak:.0f} MB lower, after the windows {windows:.0f} MB lower")  # fmt: skip


if __name__ == "__main__":
    main()
