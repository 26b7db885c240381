"""Convert the handover authors' pickles into the npz files detgn reads (run once, deliberately).

The dynamic handover dataset (Kim et al.; github.com/hyeonseong-kim98/dynamic_handover_dataset) is
published as Python pickles, ``data/whole_motions/motion_{normal,variation}_{i}.pkl``, each a dict with
``pose_giver`` and ``pose_receiver`` ``(T, 34, 3)``, ``pose_object`` ``(T, 3)`` and ``quat_object``
``(T, 4)``, metres, 30 fps. detgn never unpickles: unpickling a file can run any code it names. This
script is the one place that does, on files you downloaded from the authors yourself, and it only lets
the pickle build numpy arrays and plain Python containers (anything else is refused, naming the class).
Values are kept as they are, stored as float32 (from float64), with ``fps`` (30 unless the pickle has
one). Each written file is read back with detgn's loader, which checks shapes, units and NaNs.

    python experiments/handover_pickles_to_npz.py dynamic_handover_dataset/data/whole_motions \\
        "$DETGN_DATA/handover"

Then ``detgn data check "$DETGN_DATA/handover"`` compares the result with the manifest shipped with
detgn (docs/DATA.md).
"""

from __future__ import annotations

import argparse
import pickle
import re
import sys
from pathlib import Path

import numpy as np

from detgn.data.handover import load_handover_file
from detgn.data.motion import DataError
from detgn.fileio import atomic_path

FIELDS = ("pose_giver", "pose_receiver", "pose_object", "quat_object")
NAME = re.compile(r"^motion_([a-z]+)_(\d+)\.pkl$")
FPS = 30.0
"""The capture rate the authors state (30 Hz), used when a pickle has no ``fps``."""

ALLOWED = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
    ("builtins", "list"), ("builtins", "dict"), ("builtins", "tuple"), ("builtins", "float"),
    ("builtins", "int"), ("collections", "OrderedDict"),
}  # fmt: skip
"""The only classes the pickles may construct: numpy arrays and scalars, plain containers."""


class ArraysOnly(pickle.Unpickler):
    """An unpickler that refuses every class but :data:`ALLOWED`."""

    def find_class(self, module: str, name: str) -> object:
        if (module, name) not in ALLOWED:
            raise pickle.UnpicklingError(f"refusing to construct {module}.{name}: not a numpy array")
        return super().find_class(module, name)


def convert(src: Path, out: Path) -> Path:
    """One pickle to ``out`` (``.npz``): the four fields as float32 and ``fps``."""
    with open(src, "rb") as f:
        motion = ArraysOnly(f).load()
    if not isinstance(motion, dict):
        raise DataError(f"{src}: a {type(motion).__name__}, expected a dict of {', '.join(FIELDS)}")
    missing = [k for k in FIELDS if k not in motion]
    if missing:
        raise DataError(f"{src}: missing field(s) {', '.join(missing)} (has {', '.join(map(str, motion))})")
    arrays = {k: np.asarray(motion[k], dtype=np.float32) for k in FIELDS}
    arrays["fps"] = np.asarray(float(motion.get("fps", FPS)))
    with atomic_path(out) as tmp, open(tmp, "wb") as f:  # a file object: numpy adds no ".npz"
        np.savez_compressed(f, **arrays)
    load_handover_file(out)  # the reader detgn uses: shapes, NaN/inf, units, quaternion norms
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("src", type=Path, help="folder of the authors' motion_*_*.pkl files")
    parser.add_argument("out", type=Path, help="folder for the motion_*_*.npz files (detgn's handover/)")
    args = parser.parse_args(argv)
    sources = sorted(p for p in args.src.iterdir() if NAME.match(p.name)) if args.src.is_dir() else []
    if not sources:
        print(f"{args.src}: no motion_{{variant}}_{{i}}.pkl files", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    failed = 0
    for src in sources:
        try:
            convert(src, args.out / f"{src.stem}.npz")
        except (DataError, pickle.UnpicklingError, ValueError, OSError, EOFError) as err:
            failed += 1
            print(f"{src}: not converted: {err}", file=sys.stderr)
    print(f"wrote {len(sources) - failed} of {len(sources)} files to {args.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
