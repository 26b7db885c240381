"""Choose the online calibration's step (and margin) on validation data: every recording replayed once per
step and margin.

The forecasts are computed once (no trajectory samples: no energy score) and replayed through
:func:`detgn.uncertainty.replay.replay` for each step; prints, per step, the long-run coverage range over
the horizons at p = 0.9 / 0.95 / 0.99, the lowest per-recording 10th percentile at 0.95 and the largest
ratio of the model's p = 0.95 radius to the isotropic ball's, and writes every block as JSON, with the
step and margin it chooses (``chosen``, ``chosen_margin``, :func:`choose`)::

    python experiments/online_step.py MODEL OUT.json DATASET-FLAGS... --steps 0.05 0.1 [--margins 0 0.004]
    e.g. python experiments/online_step.py h36m-10-25 docs/results/online/h36m-S11-steps.json \\
        --dataset h36m --root "$DETGN_DATA/h36m" --subjects S11
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from detgn.data.datasets import WindowSpec, task_for_model, test_windows
from detgn.fileio import write_json
from detgn.forecast import make_forecaster
from detgn.model.shipped import model_calibration
from detgn.uncertainty.replay import prepare, replay

P10_TARGET = 0.90
"""The per-recording 10th percentile at p = 0.95 the streaming criteria ask for."""


def choose(summary: dict[tuple[float, float], tuple[bool, float, float]]) -> tuple[float, float]:
    """The ``(step, margin)`` to ship from ``{(step, margin): (coverage within p +- 0.01 everywhere, lowest
    recording p10 at 0.95, largest radius ratio to the ball at 0.95)}``: of those that keep the coverage and
    the radius at or below the ball's at every horizon (the streaming criteria), the one with the highest
    per-recording 10th percentile up to 0.90, then the smallest margin (no more over-coverage than the
    10th percentile needs), then the highest 10th percentile, then the smaller radius; if none keeps both,
    the one with the smallest ratio."""
    ok = [k for k, (covered, _, ratio) in summary.items() if covered and ratio <= 1.0]
    if ok:

        def rank(k: tuple[float, float]) -> tuple:
            p10 = round(summary[k][1], 3)
            return min(p10, P10_TARGET), -k[1], p10, -summary[k][2]

        return max(ok, key=rank)
    return min(summary, key=lambda k: summary[k][2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("out", type=Path)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--root", required=True, type=Path)
    ap.add_argument("--subjects", nargs="+", required=True)
    ap.add_argument("--steps", nargs="+", type=float, default=[0.02, 0.05, 0.1, 0.2])
    ap.add_argument("--margins", nargs="+", type=float, default=[0.0], help="margins on the miss rate")
    ap.add_argument("--cold", action="store_true", help="start from the own levels")
    a = ap.parse_args()
    forecaster = make_forecaster(a.model, 1, "cpu")
    task = task_for_model(forecaster.info, "", None, None, None)
    n, t = forecaster.frames  # the model's own
    tw = test_windows(a.dataset, a.root, tuple(a.subjects), WindowSpec("all", n, t, task=task))
    stored = None if a.cold else model_calibration(a.model, a.subjects, t)
    recordings = list(prepare(forecaster, tw, keep_samples=False))
    out = {"model": a.model, "dataset": a.dataset, "subjects": a.subjects, "steps": {}}
    print(f"{a.model} on {a.dataset} {'/'.join(a.subjects)}: {len(recordings)} recordings, "
          f"start {'stored' if stored else 'own levels'}")  # fmt: skip
    summary = {}
    for step, margin in ((s, m) for m in a.margins for s in a.steps):
        block = replay(recordings, n, t, tw.fps, step, stored, margin=margin)
        out["steps"][str(step) if not margin else f"{step} margin {margin}"] = block
        cov = {p: np.asarray(block["coverage"][p]) for p in ("0.9", "0.95", "0.99")}
        ratio = np.asarray(block["radius_mm"]["0.95"]) / np.asarray(block["isotropic"]["radius_mm"]["0.95"])
        covered = all(bool(np.all(np.abs(c - float(p)) <= 0.01)) for p, c in cov.items())
        p10, worst = min(block["recording_coverage_p10"]["0.95"]), float(ratio.max())
        summary[step, margin] = (covered, p10, worst)
        print(
            f"step {step:<5g} margin {margin:<6g} coverage "
            + " ".join(f"{p}: {c.min():.3f}-{c.max():.3f}" for p, c in cov.items())
            + f" | recording p10 at 0.95 >= {p10:.3f} | radius / ball at 0.95 <= {worst:.3f}"
        )
    out["chosen"], out["chosen_margin"] = choose(summary)
    write_json(a.out, out)
    print(f"chosen step {out['chosen']:g}, margin {out['chosen_margin']:g}; wrote {a.out}")


if __name__ == "__main__":
    main()
