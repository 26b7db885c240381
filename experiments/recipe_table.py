"""The recipe-ablation table (docs/results/recipe-ablations.md) from the rows of
experiments/recipe_ablations.sh: per row, the ensemble-mean MPJPE on S11 `mao256` (32 joints, per horizon)
from ``detgn eval --json``,
its change against the baseline row, the members' mean, and the row's training wall time from its
metrics.csv. Usage::

    python experiments/recipe_table.py collect   # copy the finished rows from runs/ into docs/results/recipe/
    python experiments/recipe_table.py           # print the table from docs/results/recipe/
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

HORIZONS_MS = (80, 160, 320, 400, 560, 1000)


def _row(run: Path, result: Path) -> dict:
    r = json.loads(result.read_text())
    idx = [r["horizons_ms"].index(h) for h in HORIZONS_MS]
    ens = [r["mpjpe_mm"]["32"]["average"][i] for i in idx]
    members = [[m["32"]["average"][i] for i in idx] for m in r["members"]]
    with (run / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    seconds = sum(float(x["seconds"]) for x in rows)
    samples = sum(float(x["seconds"]) * float(x["samples_per_s"]) for x in rows)
    train = json.loads((run / "config.json").read_text())["train"]
    return {
        "ensemble": ens,
        "members": [sum(col) / len(col) for col in zip(*members, strict=True)],
        "minutes": seconds / 60.0,
        "samples": samples,
        "epochs": len(rows),
        "val_mm": min(float(x["val_ensemble_mpjpe_mm"]) for x in rows),
        "train": train,
    }


def table(rows: dict[str, dict]) -> list[str]:
    base = rows["baseline"]["ensemble"]
    hz = " | ".join(f"{h} ms" for h in HORIZONS_MS)
    lines = [
        "| row | " + hz + " | vs baseline 80 / 400 / 1000 ms | members' mean 80 / 400 / 1000 ms "
        "| best val, 22 joints, mean over frames | training |",
        "|---|" + "---|" * (len(HORIZONS_MS) + 4),
    ]
    for name, r in rows.items():
        e = r["ensemble"]
        change = " / ".join(f"{100.0 * (e[i] - base[i]) / base[i]:+.1f} %" for i in (0, 3, 5))
        members = " / ".join(f"{r['members'][i]:.1f}" for i in (0, 3, 5))
        cells = " | ".join(f"{v:.1f}" for v in e)
        lines.append(
            f"| {name} | {cells} | {change} | {members} | {r['val_mm']:.2f} mm | "
            f"{r['minutes']:.0f} min, {r['samples'] / 1e3:.0f} k member-windows |"
        )
    return lines


ORDER = (
    "baseline",
    "velocity",
    "horizon",
    "cosine",
    "batch64",
    "mirror",
    "reverse",
    "rotate",
    "stride10",
    "dropout0",
    "combined",
)


def collect(root: Path) -> None:
    """Copy every finished row of experiments/recipe_ablations.sh (runs/recipe-NAME and its S11 JSON) and the
    baseline (runs/h36m-cpu-heads) into ``root``/NAME/ (metrics.csv, config.json, S11.json)."""
    sources = {
        "baseline": (Path("runs/h36m-cpu-heads"), Path("docs/results/heads/h36m-cpu-heads-S11-S0.json"))
    }
    for run in sorted(Path("runs").glob("recipe-*")):
        sources[run.name[len("recipe-") :]] = (run, Path(f"runs/results/{run.name}-S11.json"))
    for name, (run, result) in sources.items():
        if result.is_file() and (run / "metrics.csv").is_file():
            dest = root / name
            dest.mkdir(parents=True, exist_ok=True)
            for src, to in (
                (run / "metrics.csv", "metrics.csv"),
                (run / "config.json", "config.json"),
                (result, "S11.json"),
            ):
                (dest / to).write_bytes(src.read_bytes())


def main(argv: list[str]) -> None:
    root = Path(argv[1] if len(argv) > 1 else "docs/results/recipe")
    if argv[:1] == ["collect"]:
        collect(root)
    names = sorted((d.name for d in root.iterdir() if (d / "S11.json").is_file()),
                   key=lambda n: ORDER.index(n) if n in ORDER else len(ORDER))  # fmt: skip
    rows = {name: _row(root / name, root / name / "S11.json") for name in names}
    print("\n".join(table(rows)))


if __name__ == "__main__":
    main(sys.argv[1:])
