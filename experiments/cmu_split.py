"""Make a train/validation split of the CMU training files as a folder of symbolic links.

The CMU copy (``$DETGN_DATA/cmu``) holds only the training part of the ConvSeq2Seq/LTD set, so a
model trained on it needs files held out for early stopping and for the demo. This script keeps
the highest-numbered file of every action for validation (``val/``) and links the rest into
``train/``; nothing is copied. Usage::

    python experiments/cmu_split.py "$DETGN_DATA/cmu" runs/cmu-split
    detgn train --dataset cmu --root runs/cmu-split --train-subjects train --val-subjects val ...
"""

from __future__ import annotations

import sys
from pathlib import Path

from detgn.data.cmu import CMU_ACTIONS, cmu_files


def split(root: Path, out: Path) -> dict[str, list[str]]:
    """Link ``root/train/{action}/*`` into ``out/train`` and ``out/val``; returns the validation files."""
    held_out: dict[str, list[str]] = {}
    for action in CMU_ACTIONS:
        present, _ = cmu_files(root, "train", action)
        if len(present) < 2:
            continue  # an action with one file (or none) stays out of both parts
        for part, files in (("train", present[:-1]), ("val", present[-1:])):
            folder = out / part / action
            folder.mkdir(parents=True, exist_ok=True)
            for f in files:
                link = folder / f.name
                if not link.exists():
                    link.symlink_to(f.resolve())
        held_out[action] = [present[-1].name]
    return held_out


if __name__ == "__main__":
    for action, names in split(Path(sys.argv[1]), Path(sys.argv[2])).items():
        print(f"val {action}: {', '.join(names)}")
