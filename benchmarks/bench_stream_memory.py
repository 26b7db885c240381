"""Resident memory of a streaming Predictor under a hostile stream: flat, whatever arrives.

The shipped CMU model on its clip: ``--refused`` steps whose timestamps are 1 us apart (all but one every
0.5 ms refused as duplicates), then ``--forecasts`` steps at 25 Hz (the clip looped, forecasting), one
torch thread. Prints the resident set size (``/proc/self/status`` VmRSS) every tenth of each phase and
the growth over each, as JSON too. Linux only::

    python benchmarks/bench_stream_memory.py [--refused 1000000] [--forecasts 10000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refused", type=int, default=1_000_000)
    ap.add_argument("--forecasts", type=int, default=10_000)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    from detgn.bench import machine
    from detgn.data.cmu import load_cmu_file
    from detgn.demo import MODEL_NAME, demo_clip_path
    from detgn.realtime.predictor import Predictor, set_torch_threads

    set_torch_threads(1)
    pred = Predictor.from_run(MODEL_NAME, draws=8)
    clip = load_cmu_file(demo_clip_path(), use_cache=False)
    frames = clip.positions[:, [clip.skeleton.joint_names.index(n) for n in pred.joint_names]]
    trace, statuses = [], Counter()
    start = rss_mb()
    for i in range(a.refused):
        statuses[pred.step(frames[0], 1e-6 * i).status.value] += 1
        if (i + 1) % max(1, a.refused // 10) == 0:
            trace.append(("refused", i + 1, rss_mb()))
    after_refused = rss_mb()
    t0 = 10.0  # a fresh start after the flood
    for i in range(a.forecasts):
        statuses[pred.step(frames[i % len(frames)], t0 + i / clip.fps).status.value] += 1
        if (i + 1) % max(1, a.forecasts // 10) == 0:
            trace.append(("forecasting", i + 1, rss_mb()))
    end = rss_mb()
    result = {
        "machine": machine(),
        "statuses": dict(statuses),
        "rss_mb": {"start": start, "after_refused": after_refused, "end": end},
        "growth_mb": {"refused": after_refused - start, "forecasting": end - after_refused},
        "trace": trace,
    }
    for phase, step, mb in trace:
        print(f"{phase:<12} {step:>9} steps  RSS {mb:8.1f} MB")
    print(f"statuses {dict(statuses)}")
    print(f"growth: {result['growth_mb']['refused']:+.1f} MB over {a.refused} refused steps, "
          f"{result['growth_mb']['forecasting']:+.1f} MB over {a.forecasts} forecasting steps")  # fmt: skip
    if a.json:
        a.json.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
