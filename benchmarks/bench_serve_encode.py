"""What ``detgn serve`` spends encoding one frame's outcome: the JSON line of ``--stdout``
(detgn.realtime.wire.forecast_json: mean, ellipsoid centres and semi-axes, and with a robot its links'
proximity) and the CDR ``detgn_msgs/msg/Forecast`` message of the Zenoh output. Target: under 2 ms a frame.

Real forecasts of a shipped model on its clip (default ``cmu-demo-10-25``, (M, S) = (3, 0), draws 8), one
torch thread; each forecast is encoded ``--reps`` times, timed one by one; prints p50 / p99 ms per frame of
each encoding and the CPU (detgn.bench.cpu_description)::

    python benchmarks/bench_serve_encode.py [--model cmu-demo-10-25] [--frames 200] [--reps 5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="cmu-demo-10-25")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    from bench_online import clip

    from detgn.bench import cpu_description
    from detgn.realtime.predictor import Predictor, set_torch_threads
    from detgn.realtime.wire import Codec, forecast_json

    set_torch_threads(1)
    pred = Predictor.from_run(a.model)
    frames, fps = clip(a.model, pred.joint_names)
    codec = Codec()
    robot = np.array([[600.0, 0.0, 0.0], [600.0, 900.0, 0.0], [300.0, 1200.0, 300.0]])  # a 3-point arm, mm
    times: dict[str, list[float]] = {"json": [], "json + proximity": [], "cdr": []}
    for i in range(a.frames + pred.input_frames):
        f = pred.step(frames[i % len(frames)], i / fps).forecast
        if f is None:
            continue
        row = {
            "seq": i,
            "t": i / fps,
            "status": "ok",
            "message": "ok",
            "latency_ms": 1.0,
            "late": 0,
            "dropped": 0,
        }
        prox = pred.proximity(f, robot, [(0, 1), (1, 2)])
        for _ in range(a.reps):
            t0 = time.perf_counter()
            forecast_json(row, f)
            t1 = time.perf_counter()
            forecast_json(row, f, prox)
            t2 = time.perf_counter()
            codec.forecast(stamp_s=i / fps, frame_id="world", seq=i, status="ok", message="ok",
                           latency_ms=1.0, late=0, dropped=0, p=f.p, joint_names=pred.joint_names,
                           forecast=f)  # fmt: skip
            t3 = time.perf_counter()
            times["json"].append(t1 - t0)
            times["json + proximity"].append(t2 - t1)
            times["cdr"].append(t3 - t2)
    cpu = cpu_description()
    size = len(forecast_json(row, f, prox))
    print(f"{cpu.get('cpu_model', '?')} ({', '.join(cpu.get('cpu_flags', []))}), {a.model}, "
          f"{len(times['json'])} encodings, JSON line {size / 1024:.0f} KiB")  # fmt: skip
    for name, v in times.items():
        p50, p99 = np.percentile(np.asarray(v) * 1e3, [50, 99])
        print(
            f"  {name:<17} p50 {p50:5.2f} ms  p99 {p99:5.2f} ms  ({'met' if p50 < 2 else 'NOT met'}: < 2 ms)"
        )


if __name__ == "__main__":
    main()
