"""The run folder's checkpoint format (:mod:`detgn.train.checkpoint`): the typed state reads and writes
the JSON that ``last.safetensors`` has always held, a checkpoint restores weights, Adam and the RNG,
and a resumed run compares resolved settings."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from detgn.model.io import read_safetensors
from detgn.model.tgn import TGN, preset
from detgn.train import (
    Checkpoint,
    EpochRow,
    ResolvedTrainConfig,
    RunFolder,
    TrainConfig,
    TrainState,
    read_checkpoint,
    resume_changes,
)
from detgn.train.checkpoint import jsonable, write_checkpoint

HEADS_ROW = {
    "epoch": 1, "steps": 4, "lr": 0.001, "train_mpjpe_mm": [90.5, 91.25], "val_mpjpe_mm": [97.0, 96.5],
    "train_nll": [17.0, 17.5], "val_nll": [16.75, 17.25], "val_ensemble_mpjpe_mm": 96.0,
    "val_zero_velocity_mm": 97.125, "seconds": 1.5, "samples_per_s": 42.0,
}  # fmt: skip
"""A row as training with covariance heads stores it, keys in the stored order."""


OLD_ROW = {
    "epoch": 2, "steps": 8, "lr": 0.00096, "train_mpjpe_mm": [88.0, 89.0], "val_mpjpe_mm": [95.0, 96.0],
    "val_ensemble_mpjpe_mm": 95.5, "seconds": 1.25, "samples_per_s": 40.0,
}  # fmt: skip
"""A paper-mode row from before the zero-velocity column."""


def _resolved(**settings) -> ResolvedTrainConfig:
    """A resolved default config (its data folder need not exist) with flat ``settings``."""
    return TrainConfig.from_flat(**{"root": Path("data/h36m"), **settings}).resolve()


def test_state_reads_and_writes_the_stored_json():
    state = {"epoch": 2, "steps": 8, "best": [96.5, math.inf], "best_epoch": [1, -1], "stale": 1}
    typed = TrainState.from_json(state, [HEADS_ROW, OLD_ROW])
    assert typed.best == (96.5, math.inf) and typed.history[0].val_nll == (16.75, 17.25)
    assert typed.history[1].val_zero_velocity_mm is None and typed.history[1].train_nll is None
    assert typed.state_json() == state
    assert json.dumps([row.to_json() for row in typed.history]) == json.dumps([HEADS_ROW, OLD_ROW])


def test_a_fresh_state_has_no_best_epoch():
    state = TrainState.start(3)
    assert (state.epoch, state.steps, state.stale, state.history) == (0, 0, 0, ())
    assert state.best == (math.inf,) * 3 and state.best_epoch == (-1,) * 3


def _model() -> TGN:
    cfg = preset("realtime", input_frames=4, output_frames=3, human_nodes=9, members=2, covariance_heads=True)
    return TGN(cfg)


def test_checkpoint_restores_weights_adam_and_the_rng(tmp_path):
    torch.manual_seed(0)
    model = _model()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    pred, tril = model.predict(torch.randn(5, 2, 4, 9))
    (pred.square().mean() + tril.square().mean()).backward()
    opt.step()
    state = TrainState.start(2)
    best = {k: v.clone() for k, v in model.state_dict().items()}
    ckpt = Checkpoint.capture(state, _resolved(), model, best, opt)
    write_checkpoint(tmp_path / "last.safetensors", ckpt)
    expected_draw = torch.rand(4)

    back = read_checkpoint(tmp_path / "last.safetensors")
    assert back.state == state and back.train_config == ckpt.train_config
    assert "out" not in back.train_config and back.train_config["lr"] == 1e-3
    fresh = _model()
    fresh_opt = torch.optim.Adam(fresh.parameters(), lr=1e-3)
    back.restore(fresh, fresh_opt)
    for name, value in model.state_dict().items():
        assert torch.equal(fresh.state_dict()[name], value), name
    for p, q in zip(model.parameters(), fresh.parameters(), strict=True):
        assert (p in opt.state) == (q in fresh_opt.state)
        for key, value in opt.state.get(p, {}).items():
            assert torch.equal(torch.as_tensor(value), torch.as_tensor(fresh_opt.state[q][key]))
    assert torch.equal(torch.rand(4), expected_draw)  # the dropout stream continues where it was saved

    tensors, meta = read_safetensors(tmp_path / "last.safetensors")  # the format every run folder holds
    assert {k.split("/")[0] for k in tensors} == {"model", "best", "optim", "rng"}
    assert set(json.loads(meta["state"])) == {"state", "history", "train_config"}


def test_the_run_folder_writes_best_and_metrics_from_the_checkpoint(tmp_path):
    model = _model()
    opt = torch.optim.Adam(model.parameters())
    best = {k: torch.zeros_like(v) for k, v in model.state_dict().items()}
    row = EpochRow.from_json(HEADS_ROW)
    state = TrainState(epoch=1, steps=4, best=(16.75, 17.25), best_epoch=(0, 0), stale=0, history=(row,))
    run = RunFolder(tmp_path, {"dataset": "h36m", "members": [0, 1]}, "val_nll")
    run.commit(Checkpoint.capture(state, _resolved(), model, best, opt), model)
    weights = ("best.safetensors", "best.safetensors.sha256", "last.safetensors", "last.safetensors.sha256")
    assert sorted(p.name for p in tmp_path.iterdir()) == [*weights, "metrics.csv"]  # each with its sum
    tensors, meta = read_safetensors(tmp_path / "best.safetensors")
    assert all(not v.any() for v in tensors.values())  # the best weights, not the model's
    scores = {"best_epoch": [0, 0], "val_nll": [16.75, 17.25]}
    assert json.loads(meta["info"]) == {"dataset": "h36m", "members": [0, 1], **scores}
    head, line = (tmp_path / "metrics.csv").read_text().splitlines()
    assert head.split(",")[-4:] == ["train_nll_m0", "train_nll_m1", "val_nll_m0", "val_nll_m1"]
    assert line == "1,4,0.001,90.500,91.250,97.000,96.500,96.000,97.125,1.5,42.0,17.000,17.500,16.750,17.250"


def test_a_row_without_the_zero_velocity_column_writes_nan(tmp_path):
    from detgn.train.checkpoint import write_metrics

    write_metrics(tmp_path / "metrics.csv", [EpochRow.from_json(OLD_ROW)], [0, 1])
    head, line = (tmp_path / "metrics.csv").read_text().splitlines()
    assert "nll" not in head and line.split(",")[8] == "nan"


def test_resume_compares_resolved_settings(tmp_path, monkeypatch):
    for folder in ("h36m", "handover"):  # the default folders, under $DETGN_DATA
        (tmp_path / folder).mkdir()
    monkeypatch.setenv("DETGN_DATA", str(tmp_path))
    explicit = TrainConfig.from_flat(
        root=tmp_path / "h36m",
        train_subjects=("S1", "S6", "S7", "S8", "S9"),
        val_subjects=("S11",),
        val_protocol="mao256",
    ).resolve()
    saved = jsonable(explicit)  # what a checkpoint stores
    assert resume_changes(saved, explicit) == []

    def now(**settings) -> ResolvedTrainConfig:
        return TrainConfig.from_flat(**settings).resolve()

    assert resume_changes(saved, now()) == []  # the same run, its settings left to the defaults
    assert resume_changes(saved, now(val_protocol="srnn8")) == [("val_protocol", "mao256", "srnn8")]
    assert resume_changes(saved, now(patience=1000, epochs=72)) == []  # when to stop, not how to step
    old = {k: v for k, v in saved.items() if k != "tails"}  # a setting added after the checkpoint
    assert resume_changes(old, now(tails="gaussian")) == []  # what runs before it used
    assert resume_changes(old, now()) == [("tails", "gaussian", "student")]  # its default since
    # node-group runs ignore subjects and protocol: older checkpoints stored Human3.6M's there
    handover = {**jsonable(now(dataset="handover")), "train_subjects": ["S1"]}
    assert handover["val_subjects"] == ["val"] and handover["val_protocol"] == "all"
    assert resume_changes(handover, now(dataset="handover")) == []


def test_a_data_parallel_checkpoint_keeps_every_ranks_dropout_stream(tmp_path):
    model = _model()
    opt = torch.optim.Adam(model.parameters())
    streams = []
    for seed in (1, 2):  # ranks 1 and 2, as Processes.gather_rng hands them to rank 0
        torch.manual_seed(seed)
        streams.append((torch.get_rng_state(), None))
    torch.manual_seed(0)
    best = {k: v.clone() for k, v in model.state_dict().items()}
    ckpt = Checkpoint.capture(TrainState.start(2), _resolved(), model, best, opt, tuple(streams))
    write_checkpoint(tmp_path / "last.safetensors", ckpt)
    tensors, _ = read_safetensors(tmp_path / "last.safetensors")
    assert {k for k in tensors if k.startswith("rng")} == {"rng/torch", "rng/rank1/torch", "rng/rank2/torch"}
    back = read_checkpoint(tmp_path / "last.safetensors")
    fresh = _model()
    fresh_opt = torch.optim.Adam(fresh.parameters())
    for rank, seed in ((0, 0), (1, 1), (2, 2)):
        assert back.restore(fresh, fresh_opt, rank)
        draw = torch.rand(3)
        torch.manual_seed(seed)
        assert torch.equal(draw, torch.rand(3)), rank
    torch.manual_seed(5)
    assert not back.restore(fresh, fresh_opt, rank=3)  # a rank the run did not have
    draw = torch.rand(3)
    torch.manual_seed(5)
    assert torch.equal(draw, torch.rand(3))  # its stream left as it was
