"""The backbone ablation's table (docs/results/backbones.md) from its rows' runs.

Usage::

    python experiments/backbone_table.py collect   # copy runs/abl/ROW-m0/{metrics.csv,config.json,eval} here
    python experiments/backbone_table.py           # print the Markdown table from docs/results/backbones/

Per row: S11 ``mao256`` MPJPE at the horizon frame (32-joint average) of the kept epoch, the change
against the ``cpu`` TGN row, parameters, the best validation value and the training time (the epochs'
own seconds summed; the machine was shared, so the time measures the load too).
"""

from __future__ import annotations

import csv
import json
import shutil
import sys
from pathlib import Path

HERE = Path("docs/results/backbones")
ROWS = (
    "cpu", "cpu-vel", "mlp", "mlp-vel", "mlp-w192", "mlp-n50", "mlp-cos", "mlp-b128", "mlp-cos-short",
    "mlp-cos-blocks", "mlp-cos-mirror",
)  # fmt: skip
SHOWN_MS = (80, 160, 320, 400, 560, 1000)


def collect() -> None:
    for row in ROWS:
        run = Path(f"runs/abl/{row}-m0")
        if not (run / "eval-S11-mao256.json").is_file():
            continue
        (HERE / row).mkdir(parents=True, exist_ok=True)
        for name in ("metrics.csv", "config.json", "eval-S11-mao256.json"):
            shutil.copy2(run / name, HERE / row / name)


def table() -> str:
    lines = [
        "| row | " + " | ".join(f"{ms} ms" for ms in SHOWN_MS) + " | vs cpu 80 / 400 / 1000 ms | best val | "
        "epochs | training |",
        "|---" * (len(SHOWN_MS) + 5) + "|",
    ]
    base = None
    for row in ROWS:
        folder = HERE / row
        if not (folder / "eval-S11-mao256.json").is_file():
            continue
        result = json.loads((folder / "eval-S11-mao256.json").read_text())
        at = dict(zip(result["horizons_ms"], result["mpjpe_mm"]["32"]["average"], strict=True))
        base = base or at
        with (folder / "metrics.csv").open() as f:
            epochs = list(csv.DictReader(f))
        best = min(float(e["val_ensemble_mpjpe_mm"]) for e in epochs)
        minutes = sum(float(e["seconds"]) for e in epochs) / 60
        change = " / ".join(f"{100 * (at[ms] / base[ms] - 1):+.1f} %" for ms in (80, 400, 1000))
        cells = " | ".join(f"{at[ms]:.1f}" for ms in SHOWN_MS)
        lines.append(f"| {row} | {cells} | {change} | {best:.2f} mm | {len(epochs)} | {minutes:.0f} min |")
    return "\n".join(lines)


if __name__ == "__main__":
    if sys.argv[1:] == ["collect"]:
        collect()
    else:
        print(table())
