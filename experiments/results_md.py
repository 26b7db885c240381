"""Render ``detgn eval --json`` results as the Markdown tables of the ``docs/results/*.md`` pages.

Reads every ``*.json`` in a folder written by ``detgn eval`` (one file per forecaster and
protocol, e.g. ``ensemble-mao256.json``, ``zero-velocity-mao256.json``) and prints, per protocol:
the action-averaged MPJPE of the ensemble, each member and the baselines (22 and 32 joints), the
per-action tables, APD, and the uncertainty metrics where the file has them. Usage::

    python experiments/results_md.py docs/results/h36m-10-25 > /tmp/tables.md
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

LEVELS = ("0.5", "0.9", "0.95", "0.99")


def _row(label: str, values: list[float], fmt: str = "{:.1f}") -> str:
    return f"| {label} | " + " | ".join(fmt.format(v) for v in values) + " |"


def _head(first: str, horizons: list[int]) -> list[str]:
    cells = " | ".join(f"{h} ms" for h in horizons)
    return [f"| {first} | {cells} |", "|---" * (len(horizons) + 1) + "|"]


def _name(result: dict) -> str:
    return "DE-TGN ensemble" if "members" in result else result["model"]


def averages(results: list[dict]) -> list[str]:
    """Action-averaged MPJPE (mm) of every forecaster, its members, for 22 and 32 joints."""
    hz = results[0]["horizons_ms"]
    lines = _head("average over actions (mm)", hz)
    for joints in results[0]["mpjpe_mm"]:
        for r in results:
            lines.append(_row(f"{_name(r)}, {joints} joints", r["mpjpe_mm"][joints]["average"]))
            for k, member in enumerate(r.get("members", [])):
                lines.append(_row(f"member {k}, {joints} joints", member[joints]["average"]))
    return lines


def per_action(result: dict, joints: str) -> list[str]:
    """One forecaster's MPJPE (mm) per action and horizon."""
    rows = result["mpjpe_mm"][joints]
    lines = _head(f"{_name(result)}, {joints} joints: action (windows)", result["horizons_ms"])
    for action, values in rows.items():
        count = result["windows"].get(action, "")
        lines.append(_row(f"{action} ({count})" if count else action, values))
    return lines


def apd(result: dict) -> list[str]:
    """APD (mm) of the ensemble's ``M x S`` samples and of each member's ``S``."""
    s = result["samples_per_member"]
    members = result["apd_members_mm"]
    lines = ["| | APD (mm), average over actions |", "|---|---|"]
    lines.append(f"| ensemble ({len(members)} x {s} samples) | {result['apd_mm']['average']:.1f} |")
    for k, m in enumerate(members):
        lines.append(f"| member {k} ({s} samples) | {m['average']:.1f} |")
    return lines


def uncertainty(result: dict) -> list[str]:
    """Coverage (raw, recalibrated), volume, NLL and energy score per horizon, model vs isotropic."""
    lines = _head("per horizon", result["horizons_ms"])
    for name, block in (("model", result), ("isotropic", result["isotropic"])):
        for p in LEVELS:
            lines.append(_row(f"{name} coverage p={p}, raw", block["coverage"][p], "{:.3f}"))
            lines.append(
                _row(f"{name} coverage p={p}, recalibrated", block["coverage_recalibrated"][p], "{:.3f}")
            )
        lines.append(_row(f"{name} volume p=0.95, raw (mm³)", block["volume_mm3"]["0.95"], "{:,.0f}"))
        if "volume_mm3_recalibrated" in block:
            recal = block["volume_mm3_recalibrated"]["0.95"]
            lines.append(_row(f"{name} volume p=0.95, recalibrated (mm³)", recal, "{:,.0f}"))
        lines.append(_row(f"{name} NLL (nats)", block["nll"]))
        lines.append(_row(f"{name} energy score (mm)", block["energy_score_mm"]))
    return lines


def render(folder: Path) -> str:
    """All tables for the JSON files in ``folder``, grouped by protocol."""
    results = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
    results = [r for r in results if "mpjpe_mm" in r]  # other JSON beside the tables (e.g. ensemble size)
    if not results:
        raise SystemExit(f"no *.json in {folder}")
    out: list[str] = []
    order = {"srnn8": 0, "mao256": 1, "all": 2}
    keys = {(r["protocol"], tuple(r["subjects"])) for r in results}
    keys = sorted(keys, key=lambda k: (order.get(k[0], 3), k))
    for protocol, subjects in keys:
        group = sorted(
            (r for r in results if (r["protocol"], tuple(r["subjects"])) == (protocol, subjects)),
            key=lambda r: "members" not in r,
        )
        first = group[0]
        windows = sum(first["windows"].values())
        context = f", input groups {' + '.join(first['input_groups'])}" if "input_groups" in first else ""
        out += [
            f"#### {first['dataset']} {'/'.join(subjects)}, `{protocol}` ({windows} windows), "
            f"{first['input_frames']} -> {first['output_frames']} frames{context}, MPJPE at the frame",
            "",
            *averages(group),
            "",
        ]
        for r in group:
            if "members" not in r:
                continue
            if len(next(iter(r["mpjpe_mm"].values()))) > 2:  # more than one action besides the average
                out += ["<details><summary>per action</summary>", ""]
                for joints in r["mpjpe_mm"]:
                    out += [*per_action(r, joints), ""]
                out += ["</details>", ""]
            if "apd_mm" in r:
                out += [*apd(r), ""]
            if "coverage" in r:
                out += [
                    f"Uncertainty ({r['uncertainty_windows']} windows, recalibration: {r['recalibration']}):",
                    "",
                    *uncertainty(r),
                    "",
                ]
    return "\n".join(out)


if __name__ == "__main__":
    print(render(Path(sys.argv[1])))
