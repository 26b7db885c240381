"""Run folders written before the nested config tree (tests/fixtures/run-before-config-tree: a two-step
run of the mlp preset, 2 members, 10 -> 5 frames, with config.json, metrics.csv and both weight files)
still load: ``detgn train --resume`` continues one, and its model and config read back."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

from conftest import shared

from detgn.cli import main
from detgn.forecast import make_forecaster
from detgn.train import read_checkpoint
from detgn.train.checkpoint import write_checkpoint

OLD_RUN = Path(__file__).resolve().parents[1] / "fixtures" / "run-before-config-tree"
"""The run folder as the flat TrainConfig wrote it."""


def _old_run(tmp_path: Path, root: Path) -> Path:
    """A copy of the old run whose stored data folder is ``root`` (the fixture stored the folder of the
    machine that made it; a resume compares it)."""
    run = tmp_path / "old"
    shutil.copytree(OLD_RUN, run)
    ckpt = read_checkpoint(run / "last.safetensors")
    write_checkpoint(
        run / "last.safetensors", replace(ckpt, train_config={**ckpt.train_config, "root": str(root)})
    )
    return run


def test_an_old_run_folder_resumes_with_todays_flags(tmp_path):
    root = shared("h36m")
    run = _old_run(tmp_path, root)
    saved = json.loads((OLD_RUN / "config.json").read_text())["train"]
    args = (
        f"train --root {root} --train-subjects S1 --val-subjects S11 --actions walking --val-protocol srnn8 "
        "--input-frames 10 --output-frames 5 --preset mlp --width 8 --mlp-blocks 1 --members 2 "
        f"--batch-size 8 --samples-per-epoch 32 --epochs 2 --device cpu --out {run} --resume"
    )
    main(args.split())
    rows = (run / "metrics.csv").read_text().splitlines()
    old_rows = (OLD_RUN / "metrics.csv").read_text().splitlines()
    assert rows[:2] == old_rows and len(rows) == 3 and rows[2].startswith("2,6,")  # epoch 2: 4 more steps
    config = json.loads((run / "config.json").read_text())
    assert config["model"]["backbone"] == "mlp" and config["model"]["members"] == 2
    # config.json keeps its flat "train" object; flags added since only add keys, at their defaults
    added = set(config["train"]) - set(saved)
    assert set(saved) <= set(config["train"]) and added == {"balance", "short_branch", "block_layout"}
    assert config["train"]["balance"] == "windows" and config["train"]["short_branch"] == 0
    assert config["train"]["block_layout"] == "1in10"
    assert read_checkpoint(run / "last.safetensors").state.epoch == 2


def test_an_old_run_folders_model_loads():
    forecaster = make_forecaster(str(OLD_RUN), 4, "cpu")
    assert forecaster.info["dataset"] == "h36m" and forecaster.info["members"] == [0, 1]
    assert forecaster.model.cfg.backbone == "mlp" and forecaster.model.cfg.output_frames == 5
