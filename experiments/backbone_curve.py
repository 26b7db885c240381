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
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    colors = plt.get_cmap("tab20").colors  # more series than tab10 has colours
    for i, (label, path) in enumerate(runs):
        x, y = curve(Path(path))
        ax.plot(x, y, marker=".", markersize=3, linewidth=1, color=colors[i % len(colors)], label=label)
    ax.set_xlabel("training windows per member (millions)")
    ax.set_ylabel("S11 validation MPJPE (mm, mean over 25 frames)")
    ax.grid(alpha=0.3)
    # below the axes, so that no label hides a curve
    ax.legend(fontsize=7.5, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.14), frameon=False)
    fig.savefig(out, bbox_inches="tight")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
