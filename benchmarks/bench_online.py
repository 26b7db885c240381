"""What the online calibration adds to ``Predictor.step``: the same model and frames with and without it.

Two predictors of one shipped model (default ``h36m-10-25`` on Human3.6M S11 walking when
``../shared/data`` is there, else ``cmu-demo-10-25`` on its shipped clip) step the same frames in turn, on
one torch thread, at (M, S) = (3, 0) with ``--draws`` trajectories: one with the online update (the
default), one with it switched off (``predictor.online = None``: no scoring, the stored factors). Prints
p50 / p99 wall ms of each and their difference, with the machine, as JSON too::

    python benchmarks/bench_online.py [--model cmu-demo-10-25] [--steps 2000] [--backend torch]
        [--json bench_online.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def clip(model: str, joint_names: tuple[str, ...]) -> tuple[np.ndarray, float]:
    """``(F, J, 3)`` mm frames in the model's joint order and their rate."""
    if model.startswith("h36m") and Path("../shared/data/h36m/S11").is_dir():
        from detgn.data.h36m import load_h36m_file

        m = load_h36m_file(Path("../shared/data/h36m/S11/walking_1.txt.gz"))
    else:
        from detgn.data.cmu import load_cmu_file
        from detgn.demo import demo_clip_path

        m = load_cmu_file(demo_clip_path(), use_cache=False)
    idx = [m.skeleton.joint_names.index(n) for n in joint_names]
    return m.positions[:, idx].astype(np.float64), m.fps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="h36m-10-25")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--draws", type=int, default=8)
    ap.add_argument("--backend", default="torch")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args()
    from detgn.bench import machine
    from detgn.realtime.predictor import Predictor, freeze_gc, set_torch_threads

    set_torch_threads(1)
    on = Predictor.from_run(a.model, draws=a.draws, backend=a.backend)
    off = Predictor.from_run(a.model, draws=a.draws, backend=a.backend)
    off.online = None
    frames, fps = clip(a.model, on.joint_names)
    freeze_gc()
    times = {"online": [], "off": []}
    statuses = {"online": 0, "off": 0}
    for i in range(a.steps):
        frame, t = frames[i % len(frames)], i / fps  # the clip looped, time running on
        for name, pred in (("online", on), ("off", off)) if i % 2 else (("off", off), ("online", on)):
            t0 = time.perf_counter()
            r = pred.step(frame, t)
            times[name].append(time.perf_counter() - t0)
            statuses[name] += r.ok
    skip = 50  # the window fills, the first forecasts wait for their truth
    row = {name: np.percentile(np.asarray(v[skip:]) * 1e3, [50, 99]).tolist() for name, v in times.items()}
    result = {
        "machine": machine(),
        "model": a.model,
        "backend": a.backend,
        "draws": a.draws,
        "steps": a.steps,
        "ok_steps": statuses,
        "p50_p99_ms": row,
        "added_ms": {"p50": row["online"][0] - row["off"][0], "p99": row["online"][1] - row["off"][1]},
        "scored_units": float(on.online.units.sum()),
    }
    m = result["machine"]
    print(f"{m.get('cpu_model', m['cpu'])} ({', '.join(m.get('cpu_flags', []))}), 1 thread, {a.model}, "
          f"{a.backend}, (M, S) = (3, 0), draws {a.draws}, {a.steps} steps")  # fmt: skip
    for name, (p50, p99) in row.items():
        print(f"  {name:<7} p50 {p50:6.2f} ms  p99 {p99:6.2f} ms")
    added = result["added_ms"]
    print(f"  online update adds p50 {added['p50']:+.2f} ms, p99 {added['p99']:+.2f} ms")
    if a.json:
        a.json.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
