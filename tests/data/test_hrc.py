"""Node-group tasks and splits (:mod:`detgn.data.hrc`), also on the real handover and ICL releases."""

import pytest
from conftest import shared

from detgn.data.datasets import GroupTask, get_dataset, task_for_model
from detgn.data.hrc import split_counts, split_keys


def test_split_counts_and_keys():
    assert split_counts(900, (0.8, 0.1, 0.1)) == [720, 90, 90]
    assert split_counts(20, (0.75, 0.125, 0.125)) == [15, 3, 2]
    assert sum(split_counts(7, (0.8, 0.1, 0.1))) == 7
    parts = split_keys(range(100), (0.8, 0.1, 0.1), seed=3)
    assert [len(v) for v in parts.values()] == [80, 10, 10]
    assert sorted(k for v in parts.values() for k in v) == list(range(100))
    assert parts == split_keys(list(reversed(range(100))), (0.8, 0.1, 0.1), seed=3)  # order-free
    assert parts != split_keys(range(100), (0.8, 0.1, 0.1), seed=4)


def test_task_for_model_prefers_explicit_fields():
    info = {"groups": {"target": "receiver", "context": ["giver"], "fps": 25.0, "split_seed": 2}}
    assert task_for_model(info) == GroupTask("receiver", ("giver",), 25.0, 2)
    assert task_for_model(info, context=()) == GroupTask("receiver", (), 25.0, 2)
    assert task_for_model(None, "giver", ("receiver",)) == GroupTask("giver", ("receiver",), 25.0, 0)


def test_real_handover_and_icl_splits():
    handover = shared("handover")
    parts = {p: get_dataset("handover").load(handover, p, GroupTask(fps=0))[0] for p in ("val", "test")}
    assert [len(v) for v in parts.values()] == [90, 90]
    ids = [{r.meta["motion_index"] for r in v} for v in parts.values()]
    assert not ids[0] & ids[1]
    rec = parts["val"][0]
    assert set(rec.groups) == {"receiver", "giver", "object"} and rec.fps == 30.0
    assert rec.group("receiver").positions.shape[1:] == (21, 3) and rec.group("object").positions.shape[
        1:
    ] == (1, 3)
    r25 = rec.resampled(25.0)
    assert r25.num_frames == int((rec.num_frames - 1) * 25 / 30 + 1e-9) + 1
    icl = shared("icl_assembly")
    with pytest.warns(UserWarning, match="Task3/Human2/trial2"):
        got = {p: get_dataset("icl").load(icl, p, GroupTask()) for p in ("train", "val", "test")}
    assert [len(got[p][0]) + len(got[p][1]) for p in got] == [15, 3, 2]
    trials = [{(m.meta["task"], m.meta["human"], m.meta["trial"]) for m in got[p][0]} for p in got]
    assert not (trials[0] & trials[1]) and not (trials[0] & trials[2]) and not (trials[1] & trials[2])
