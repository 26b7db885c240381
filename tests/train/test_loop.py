"""Training end to end (:mod:`detgn.train.loop`): a resumed run is bit for bit the straight one, and a
two-step run evaluates."""

import json

import numpy as np
import pytest
import torch
from conftest import shared
from conftest import tiny_train_config as _cfg

from detgn.cli import main
from detgn.train import train

RECIPE = {"augment": ("mirror", "reverse", "rotate"), "schedule": "cosine", "warmup_steps": 3,
          "velocity_weight": 1.0, "horizon_decay": 0.5}  # fmt: skip
"""Every recipe option of issue 17 that draws or counts steps."""


@pytest.mark.parametrize("recipe", [{}, RECIPE], ids=["default", "recipe"])
def test_resume_is_bit_for_bit(tmp_path, recipe):
    root = shared("h36m")
    straight = train(_cfg(root, tmp_path / "a", **recipe))
    _ = train(_cfg(root, tmp_path / "b", max_steps=4, **recipe))  # killed after epoch 1 of 2
    resumed = train(_cfg(root, tmp_path / "b", epochs=2, resume=True, **recipe))
    for name in ("last.safetensors", "best.safetensors"):
        from safetensors.torch import load_file

        a, b = load_file(str(straight.parent / name)), load_file(str(resumed.parent / name))
        assert a.keys() == b.keys()
        for k in a:
            if not k.startswith("rng"):
                torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    rows = (tmp_path / "b" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("epoch,steps,lr")


def test_train_two_steps_then_eval_end_to_end(tmp_path):
    root = shared("h36m")
    best = train(_cfg(root, tmp_path / "run", max_steps=2, epochs=1))
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["model"]["members"] == 2 and config["train"]["max_steps"] == 2
    out = tmp_path / "eval.json"
    args = f"--model {best.parent} --root {root} --subjects S11 --actions walking --protocol srnn8"
    main(["eval", *args.split(), "--output-frames", "10", "--samples", "3", "--json", str(out)])
    result = json.loads(out.read_text())
    assert len(result["members"]) == 2 and result["windows"] == {"walking": 8}
    assert result["apd_mm"]["walking"] > 0 and len(result["apd_members_mm"]) == 2
    assert set(result["mpjpe_mm"]) == {"22", "32"}
    ens, members = result["mpjpe_mm"]["32"]["average"], [m["32"]["average"] for m in result["members"]]
    best = np.min(members, axis=0)  # per horizon, the better member
    gain = result["ensemble_vs_best_member_pct"]["32"]
    np.testing.assert_allclose(gain, 100 * (np.array(ens) / best - 1), rtol=1e-9)


def test_max_minutes_stops_after_the_epoch_that_spends_it_and_a_resume_trains_on(tmp_path, capsys):
    root = shared("h36m")
    run = tmp_path / "run"
    train(_cfg(root, run, epochs=3, max_minutes=1e-6))  # any epoch takes longer than 60 microseconds
    assert len((run / "metrics.csv").read_text().splitlines()) == 2  # header + epoch 1
    summary = capsys.readouterr().out.split("training done: ")[1]
    assert summary.startswith("1 of 3 epochs") and "time budget reached (--max-minutes" in summary
    assert "member 0: epoch 1 (" in summary and "member 1: epoch 1 (" in summary
    assert str(run / "best.safetensors") in summary
    train(_cfg(root, run, epochs=3, resume=True))  # no budget: the other two epochs
    assert len((run / "metrics.csv").read_text().splitlines()) == 4


def test_a_run_folder_restored_from_its_last_checkpoint_alone_resumes_bit_for_bit(tmp_path):
    """Training across sessions: a run folder lost with its machine comes back from its committed
    last.safetensors (and .sha256) alone; best.safetensors and metrics.csv are rebuilt from it."""
    import shutil

    from safetensors.torch import load_file

    root = shared("h36m")
    straight = train(_cfg(root, tmp_path / "a", epochs=2))
    train(_cfg(root, tmp_path / "b", epochs=1))  # session 1: one epoch
    carried = tmp_path / "b2"
    carried.mkdir()
    for name in ("last.safetensors", "last.safetensors.sha256"):
        shutil.copy(tmp_path / "b" / name, carried / name)
    resumed = train(_cfg(root, carried, epochs=2, resume=True))  # session 2, another machine
    a, b = load_file(str(straight)), load_file(str(resumed))
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0, msg=k)
    assert len((carried / "metrics.csv").read_text().splitlines()) == 3  # both epochs
