"""Validation error against training windows per backbone (docs/backbone_curve.png).

Usage::

    python experiments/backbone_curve.py OUT.png LABEL=METRICS.csv [LABEL=METRICS.csv ...]

Each run's S11 validation MPJPE (22 joints, mean over the 25 frames) after every epoch, against the windows
its member had seen by then (epochs x windows per epoch, from the run's config.json beside metrics.csv).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def curve(metrics: Path) -> tuple[list[float], list[float]]:
    config = json.loads((metrics.parent / "config.json").read_text())
    per_epoch = config["train"]["samples_per_epoch"]
    with metrics.open() as f:
        rows = list(csv.DictReader(f))
    windows = [int(r["epoch"]) * per_epoch / 1e6 for r in rows]
    return windows, [float(r["val_ensemble_mpjpe_mm"]) for r in rows]


def main() -> None:
    out, runs = Path(sys.argv[1]), [a.split("=", 1) for a in sys.argv[2:]]
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=110)
    for label, path in runs:
        x, y = curve(Path(path))
        ax.plot(x, y, marker=".", label=label)
    ax.set_xlabel("training windows per member (millions)")
    ax.set_ylabel("S11 validation MPJPE (mm, mean over 25 frames)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
