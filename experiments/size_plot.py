"""Validation error against training wall time per run (docs/results/compute-optimal-size.md): one line per
run folder, the ensemble-mean S11 validation MPJPE (mean over the T frames, 22 joints, mm; the
``val_ensemble_mpjpe_mm`` column of metrics.csv) after each epoch against the cumulative training time
of the epochs (hours; validation excluded). Reading the curves at a budget gives the best preset for it
when the schedule does not depend on the run's length (the exponential per-epoch decay does not; cosine
does). Prints, per run, the best validation error reached within each budget. Usage::

    python experiments/size_plot.py OUT.png LABEL=RUN [LABEL=RUN ...]
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path


def curve(run: Path) -> tuple[list[float], list[float]]:
    """Cumulative training hours and validation MPJPE (mm) after each epoch of ``run``."""
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    hours, total = [], 0.0
    for r in rows:
        total += float(r["seconds"]) / 3600.0
        hours.append(total)
    return hours, [float(r["val_ensemble_mpjpe_mm"]) for r in rows]


BUDGETS_H = (0.5, 1.5, 3.0)


def best_within(hours: list[float], mm: list[float], budget: float) -> float | None:
    """The lowest validation error of the epochs that ended within ``budget`` hours (None: none did, or
    the run has not trained that long yet)."""
    inside = [v for h, v in zip(hours, mm, strict=True) if h <= budget]
    return min(inside) if inside and hours[-1] >= budget else None


def main(argv: list[str]) -> None:
    if len(argv) < 2 or any("=" not in a for a in argv[1:]):
        sys.exit("usage: python experiments/size_plot.py OUT.png LABEL=RUN [LABEL=RUN ...]")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out, pairs = Path(argv[0]), [a.partition("=") for a in argv[1:]]
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    for label, _, run in pairs:
        hours, mm = curve(Path(run))
        ax.plot(hours, mm, marker="o", markersize=3, label=f"{label} (best {min(mm):.1f} mm)")
        cells = [best_within(hours, mm, b) for b in BUDGETS_H]
        text = ", ".join(f"{b * 60:.0f} min: " + ("not reached" if v is None else f"{v:.2f} mm") for b, v in
                         zip(BUDGETS_H, cells, strict=True))  # fmt: skip
        print(f"{label}: {text} ({hours[-1] * 60:.0f} min trained, {len(mm)} epochs)")
    for budget in BUDGETS_H:
        ax.axvline(budget, color="0.85", linewidth=0.8, zorder=0)
    ax.set_xlabel("training wall time on this 2-core CPU, one thread (h)")
    ax.set_ylabel("S11 val. MPJPE, mean over 25 frames (mm)")
    ax.set_title("Human3.6M 10 -> 25, S11 mao256 validation (one training run per line)", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
