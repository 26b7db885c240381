"""Does ``detgn serve`` keep up with a live 25 Hz stream? A paced writer feeds the shipped model's clip.

Spawns ``detgn serve --input stdin --no-zenoh --no-foxglove --stdout`` with default settings otherwise (the
``auto`` backend, the default deadline of one model frame), writes the clip's frames (looped, the time
running on) to its stdin at ``--hz``, each at its own wall-clock slot, reads the JSON lines back, and prints
the server's final ``late`` count (frames whose forecast was ready more than the deadline after receipt),
the p50 / p99 of its ``latency_ms``, the backend line and the CPU. Target: late under 5 % of the frames::

    python benchmarks/bench_serve_pace.py [--model cmu-demo-10-25] [--frames 1500] [--hz 25] [-- SERVE FLAGS]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="cmu-demo-10-25")
    ap.add_argument("--frames", type=int, default=1500)
    ap.add_argument("--hz", type=float, default=25.0)
    ap.add_argument("serve_args", nargs="*", help="more detgn serve flags, after --")
    a = ap.parse_args()
    from bench_online import clip

    from detgn.bench import cpu_description
    from detgn.model.io import load_ensemble
    from detgn.model.shipped import resolve_model
    from detgn.realtime.wire import pose_json

    _, info = load_ensemble(resolve_model(a.model)[0])
    frames, fps = clip(a.model, tuple(info["joints"]))
    cmd = [sys.executable, "-m", "detgn", "serve", "--model", a.model, "--input", "stdin", "--no-zenoh",
           "--no-foxglove", "--stdout", "--report-every-s", "0", *a.serve_args]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    rows: list[dict] = []
    reader = threading.Thread(
        target=lambda: rows.extend(json.loads(line) for line in proc.stdout), daemon=True
    )
    reader.start()
    err: list[str] = []
    errs = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)
    errs.start()
    while not any("input: stdin" in line for line in err):  # the model is loaded and warmed up
        if proc.poll() is not None:
            raise SystemExit("detgn serve ended before it was ready:\n" + "".join(err))
        time.sleep(0.05)
    start, behind = time.perf_counter(), 0
    for i in range(a.frames):
        slot = start + i / a.hz
        wait = slot - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        else:
            behind += wait < -0.5 / a.hz  # the writer itself missed its slot by half a period
        proc.stdin.write(pose_json(i / fps, frames[i % len(frames)], seq=i) + "\n")
        proc.stdin.flush()
    proc.stdin.close()
    proc.wait(timeout=120)
    reader.join(10)
    errs.join(10)
    if proc.returncode:
        raise SystemExit(f"detgn serve exited {proc.returncode}:\n" + "".join(err))
    lat = np.asarray([r["latency_ms"] for r in rows])
    late = rows[-1]["late"] if rows else 0
    ok = sum(r["status"] == "ok" for r in rows)
    cpu = cpu_description()
    backend = next((line.split(": ", 1)[1].strip() for line in err if "backend" in line), "?")
    print(f"{cpu.get('cpu_model', '?')} ({', '.join(cpu.get('cpu_flags', []))}), {a.model}, {backend}")
    print(
        f"{len(rows)} of {a.frames} frames answered at {a.hz:g} Hz ({ok} forecasts; writer behind {behind})"
    )
    p50, p99 = np.percentile(lat, [50, 99]) if len(lat) else (float("nan"),) * 2
    share = late / max(len(rows), 1)
    print(f"late {late} ({100 * share:.1f} %: {'met' if share < 0.05 else 'NOT met'}, < 5 %); "
          f"latency p50 {p50:.2f} ms, p99 {p99:.2f} ms")  # fmt: skip
    print(next((line.strip() for line in err if "done:" in line), ""))


if __name__ == "__main__":
    main()
