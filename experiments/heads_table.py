"""The paper-mode vs covariance-heads tables of docs/results/covariance-heads.md from ``detgn eval
--uncertainty --json`` files: per horizon, each model's MPJPE, NLL, energy score, coverage and
sharpness next to the isotropic baseline fitted on the same model's mean, and the verdict of each
criterion the heads must meet (better NLL, energy score and radius than the ball; coverage). Usage::

    python experiments/heads_table.py runs/results/h36m-cpu-paper-S11-S32.json \
        runs/results/h36m-cpu-heads-S11-S0.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def _row(label: str, values: list[float], fmt: str) -> str:
    return f"| {label} | " + " | ".join(fmt.format(v) for v in values) + " |"


ROWS = (
    ("NLL (nats)", "nll", None, "{:.2f}"),
    ("energy score (mm)", "energy_score_mm", None, "{:.2f}"),
    ("raw coverage p = 0.5", "coverage", "0.5", "{:.3f}"),
    ("raw coverage p = 0.95", "coverage", "0.95", "{:.3f}"),
    ("recalibrated coverage p = 0.95", "coverage_recalibrated", "0.95", "{:.3f}"),
    ("recal. p = 0.95 mean radius (mm)", "radius_mm_recalibrated", "0.95", "{:.1f}"),
    ("recal. p = 0.95 geo-mean volume (mm³)", "volume_mm3_geomean_recalibrated", "0.95", "{:.3g}"),
    ("recal. p = 0.95 mean volume (mm³)", "volume_mm3_recalibrated", "0.95", "{:.3g}"),
)
"""(label, key, level or None, format) of the table's rows, each for the model and the isotropic baseline."""


def _all(op, a: list[float], b: list[float]) -> bool:
    return all(op(x, y) for x, y in zip(a, b, strict=True))


def table(path: Path) -> list[str]:
    r = json.loads(Path(path).read_text())
    hz = r["horizons_ms"]
    joints = next(iter(r["mpjpe_mm"]))  # the predicted joints
    iso = r["isotropic"]
    name = f"{Path(r['model']).name} ({r['predictive']}, S = {r.get('samples_per_member', 0)})"
    lines = [
        f"**{name}**: {r['dataset']} {'/'.join(r['subjects'])} `{r['protocol']}`, "
        f"{r['uncertainty_windows']} windows, {joints} predicted joints, recalibration {r['recalibration']}",
        "",
        "| | " + " | ".join(f"{h} ms" for h in hz) + " |",
        "|---" * (len(hz) + 1) + "|",
        _row(f"MPJPE, ensemble mean ({joints} joints, mm)", r["mpjpe_mm"][joints]["average"], "{:.1f}"),
        *(
            _row(f"{label}, {who}", src[key] if level is None else src[key][level], fmt)
            for label, key, level, fmt in ROWS
            for who, src in (("model", r), ("isotropic", iso))
        ),
    ]
    if "lag1_correlation" in r:  # between the horizon's frame and the one before it
        pairs = [round(ms * r["fps"] / 1000.0) - 2 for ms in hz]
        for who in ("samples", "truth"):
            lag = r["lag1_correlation"][who]
            lines.append(
                _row(f"lag-1 correlation of the deviations, {who}", [lag[k] for k in pairs], "{:.3f}")
            )
    lines.append("")
    radius = "radius_mm_recalibrated"
    checks = {
        "NLL < isotropic at every horizon": _all(float.__lt__, r["nll"], iso["nll"]),
        "energy score < isotropic at every horizon": _all(
            float.__lt__, r["energy_score_mm"], iso["energy_score_mm"]
        ),
        "recalibrated radius <= isotropic at every horizon": _all(
            float.__le__, r[radius]["0.95"], iso[radius]["0.95"]
        ),
        "raw coverage p = 0.95 in [0.90, 0.98]": all(0.90 <= v <= 0.98 for v in r["coverage"]["0.95"]),
        "raw coverage p = 0.5 in [0.40, 0.60]": all(0.40 <= v <= 0.60 for v in r["coverage"]["0.5"]),
        "recalibrated coverage p = 0.95 in 0.95 ± 0.02": all(
            0.93 <= v <= 0.97 for v in r["coverage_recalibrated"]["0.95"]
        ),
    }
    lines += [f"- {k}: **{'yes' if v else 'no'}**" for k, v in checks.items()]
    return [*lines, ""]


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print("\n".join(table(Path(arg))))
