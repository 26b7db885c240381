"""Golden outputs: the JSON that ``detgn eval``, ``calibrate``, ``viz`` and ``demo`` write, byte for byte,
on the shipped models and small selections of real data (and of the shipped clip, which needs none).

Each case runs the CLI in a fresh process with torch seeded and one thread (the covariance heads' draws
come from torch's generator) and compares every JSON file it writes, and what it prints (``stdout.txt``,
the run's folders written as ``{out}`` and ``{assets}``), with ``tests/golden/<case>/``. A change of the
JSON is a change of the product's output: it needs a version bump of the format, not a refactor.
``DETGN_UPDATE_GOLDEN=1`` rewrites the files (after a deliberate change only). The bytes hold for one
platform and library build; floating-point sums may differ elsewhere in the last digits.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import SHARED_DATA

from detgn.model.shipped import assets, shipped_model_path

GOLDEN = Path(__file__).resolve().parent
CLIP_ROOT = "{assets}/cmu"
RUNNER = (
    "import sys, torch; torch.manual_seed(0); torch.set_num_threads(1); "
    "from detgn.cli import main; main(sys.argv[1:])"
)


@dataclass(frozen=True)
class Case:
    """One CLI run: its arguments (``{out}``: its output folder, ``{assets}``: the package's assets),
    the real data it needs (None: none), and the JSON files it writes, relative to ``{out}``."""

    name: str
    args: tuple[str, ...]
    writes: tuple[str, ...]
    data: str | None = None
    run_folder: bool = False  # a copy of the shipped demo model as a run folder, {out}/run


VIZ_JSON = ("de-tgn.json", "zero-velocity.json", "constant-velocity.json")
CASES = (
    Case("eval-h36m-S11-walking",
         ("eval", "--model", "h36m-10-25", "--dataset", "h36m", "--subjects", "S11", "--protocol", "srnn8",
          "--actions", "walking", "--uncertainty", "--json", "{out}/eval.json"), ("eval.json",), "h36m"),
    Case("eval-cmu-demo-clip",
         ("eval", "--model", "cmu-demo-10-25", "--dataset", "cmu", "--root", CLIP_ROOT, "--subjects", "val",
          "--protocol", "srnn8", "--uncertainty", "--volume", "--online", "--json", "{out}/eval.json"),
         ("eval.json",)),
    Case("eval-handover-test",
         ("eval", "--model", "handover-giver-receiver-10-25", "--dataset", "handover", "--stride", "400",
          "--uncertainty", "--json", "{out}/eval.json"), ("eval.json",), "handover"),
    Case("calibrate-run-clip",
         ("calibrate", "--model", "{out}/run", "--dataset", "cmu", "--root", CLIP_ROOT, "--subjects", "val",
          "--protocol", "all"), ("run/calibration.json",), run_folder=True),
    Case("demo", ("demo", "--out", "{out}/demo", "--no-gif"), tuple(f"demo/{f}" for f in VIZ_JSON)),
    Case("viz-h36m-S11-walking",
         ("viz", "--model", "h36m-10-25", "--dataset", "h36m", "--subjects", "S11", "--protocol", "srnn8",
          "--actions", "walking", "--out", "{out}/viz", "--no-gif"), tuple(f"viz/{f}" for f in VIZ_JSON),
         "h36m"),
    Case("viz-cmu-clip-crossfit",
         ("viz", "--model", "cmu-demo-10-25", "--dataset", "cmu", "--file",
          "{assets}/cmu/val/walking/walking_5.txt.gz", "--max-windows", "48", "--no-calibrated", "--out",
          "{out}/viz", "--no-gif"), tuple(f"viz/{f}" for f in VIZ_JSON)),
)  # fmt: skip


def run_case(case: Case, out: Path) -> str:
    """Run ``case``'s command in a fresh, seeded, single-threaded process writing under ``out``; returns
    what it printed, its folders written as ``{out}`` and ``{assets}``."""
    if case.run_folder:
        (out / "run").mkdir(parents=True)
        shutil.copyfile(shipped_model_path("cmu-demo-10-25"), out / "run" / "best.safetensors")
    args = [a.format(out=out, assets=assets()) for a in case.args]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "DETGN_DATA": str(SHARED_DATA)}
    done = subprocess.run([sys.executable, "-c", RUNNER, *args], cwd=out, env=env, capture_output=True,
                          text=True, timeout=600)  # fmt: skip
    assert done.returncode == 0, f"detgn {' '.join(args)}\n{done.stderr[-3000:]}"
    return done.stdout.replace(str(out), "{out}").replace(str(assets()), "{assets}")


@pytest.mark.slow  # a CLI process per case, several seconds each
@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_json_is_byte_for_byte_the_golden(case: Case, tmp_path: Path) -> None:
    if case.data is not None and not (SHARED_DATA / case.data).is_dir():
        pytest.skip(f"real data not available: {SHARED_DATA / case.data} is absent (it is present in CI)")
    (tmp_path / "stdout.txt").write_text(run_case(case, tmp_path), encoding="utf-8")
    update = os.environ.get("DETGN_UPDATE_GOLDEN") == "1"
    for name in (*case.writes, "stdout.txt"):
        written, golden = tmp_path / name, GOLDEN / case.name / Path(name).name
        assert written.is_file(), f"{case.name}: {name} not written"
        assert str(tmp_path) not in written.read_text(encoding="utf-8"), f"{name} names the temporary folder"
        data = _portable(written.read_bytes())
        if update:
            golden.parent.mkdir(exist_ok=True)
            golden.write_bytes(data)
        assert golden.is_file(), f"{golden} absent: DETGN_UPDATE_GOLDEN=1 writes it"
        assert data == golden.read_bytes(), f"{case.name}: {name} differs from {golden}"


def _portable(data: bytes) -> bytes:
    """``data`` with the package's asset folder (an absolute path that differs between checkouts, e.g. in
    ``missing_files``) written as ``{assets}``, as the printed output already is."""
    return data.replace(str(assets()).encode(), b"{assets}")
