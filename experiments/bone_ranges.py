"""Store the training data's bone-length ranges in a run trained before ``detgn train`` stored them.

The live path checks every bone against ``info["bone_range_mm"]`` (docs/REALTIME.md, statuses); a run
without it falls back to a generic range. This computes the ranges the way training does
(:meth:`detgn.train.windows.TrainingWindows.bone_range_mm`, on the run's own training data and segments)
and rewrites ``RUN/best.safetensors`` with them in its info (weights unchanged)::

    python experiments/bone_ranges.py RUN --dataset h36m
    python experiments/bone_ranges.py RUN --dataset cmu --root runs/cmu-split --train-subjects train
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from detgn.config import TrainConfig
from detgn.model.io import atomic_save, read_safetensors
from detgn.train.windows import TrainingWindows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--root", type=Path)
    ap.add_argument("--train-subjects", nargs="+")
    a = ap.parse_args()
    weights = a.run / "best.safetensors"
    tensors, metadata = read_safetensors(weights)
    info = json.loads(metadata.get("info", "{}"))
    subjects = tuple(a.train_subjects) if a.train_subjects else None
    cfg = TrainConfig.from_flat(dataset=a.dataset, root=a.root, train_subjects=subjects).resolve()
    data = TrainingWindows(cfg)
    if [list(s) for s in data.segments] != info.get("segments"):
        raise SystemExit(f"{weights}: its segments differ from the {a.dataset} training data's")
    info["bone_range_mm"] = data.bone_range_mm()
    atomic_save(tensors, weights, {**metadata, "info": json.dumps(info)})
    print(f"wrote {weights}: bone_range_mm for {len(data.segments)} segments")


if __name__ == "__main__":
    main()
