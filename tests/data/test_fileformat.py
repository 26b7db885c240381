"""detgn's recording format (:mod:`detgn.data.fileformat`: npz and CSV, version 1), its errors, and a
folder of recordings as the ``npz`` dataset, trained and evaluated on end to end."""

import json

import numpy as np
import pytest
from conftest import recording, write_arm_takes

from detgn.data.fileformat import read_csv, read_npz, read_recording, write_recording
from detgn.data.motion import DataError


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_round_trip(tmp_path, suffix):
    rec = recording()
    back = read_recording(write_recording(tmp_path / f"r{suffix}", rec))
    assert list(back.groups) == ["human", "robot"]
    assert (back.fps, back.units, back.frame, back.num_frames) == (30.0, "mm", "world, z up", 40)
    for g in rec.groups:
        np.testing.assert_allclose(back.group(g).positions, rec.group(g).positions, rtol=1e-6, atol=1e-4)
        assert back.group(g).joint_names == rec.group(g).joint_names
        assert back.group(g).skeleton.segments == rec.group(g).skeleton.segments
    if suffix == ".npz":
        assert back.meta["subject"] == "P1"


def _npz(tmp_path, **over):
    path = write_recording(tmp_path / "r.npz", recording())
    with np.load(path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    for k, v in over.items():
        if v is None:
            arrays.pop(k.replace("__", "/"))
        else:
            arrays[k.replace("__", "/")] = v
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"units": np.array("inch")}, r"r.npz: field units: unknown units 'inch'"),
        ({"fps": np.array(-1.0)}, r"r.npz: field fps: -1.0 is not a positive frame rate"),
        ({"fps": None}, r"r.npz: missing field\(s\) fps"),
        (
            {"format_version": np.array(2)},
            r"r.npz: field format_version: 2; this detgn reads versions 1 to 1",
        ),
        (
            {"robot__positions": None},
            r"r.npz: group 'robot' listed in field groups but field\(s\) robot/positions",
        ),
        (
            {"robot__positions": np.zeros((39, 3, 3))},
            r"r.npz: group 'robot' has frames 39, group 'human' has 40",
        ),
        (
            {"human__positions": np.zeros((40, 2, 3))},
            r"field human/positions: shape \(40, 2, 3\), expected \(T, 3, 3\)",
        ),
        ({"human__links": np.array([[0, 5]])}, r"fields human/joints, human/links: .*link \(0, 5\)"),
    ],
)
def test_npz_errors_name_file_and_field(tmp_path, over, message):
    with pytest.raises(DataError, match=message):
        read_npz(_npz(tmp_path, **over))


def test_gaps_are_named_by_group_joint_and_frame(tmp_path):
    rec = recording()
    pos = rec.group("robot").positions.copy()
    pos[7, 2] = np.nan
    path = _npz(tmp_path, robot__positions=pos)
    with pytest.raises(DataError, match=r"r.npz: group robot, joint tool, frame 7: missing"):
        read_npz(path)


def test_csv_errors(tmp_path):
    path = write_recording(tmp_path / "r.csv", recording())
    lines = path.read_text().splitlines()
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join([*lines[:6], lines[6] + ",1.0", *lines[7:]]))
    with pytest.raises(DataError, match=r"bad.csv: line 7: 19 values, expected 18"):
        read_csv(bad)
    bad.write_text("\n".join([lines[0], "# fps: 30", "# units: cm", *lines[3:]]))
    with pytest.raises(DataError, match=r"bad.csv: field units: unknown units 'cm'"):
        read_csv(bad)
    bad.write_text("\n".join([lines[0], "# fps: 30", *lines[3:]]))
    with pytest.raises(DataError, match=r"bad.csv: header: missing field units"):
        read_csv(bad)
    bad.write_text("\n".join([*lines[:5], lines[5].replace("human/RElbow/y", "human/RElbow/q"), *lines[6:]]))
    with pytest.raises(DataError, match=r"bad.csv: line 6, columns 4-6 .*expected group/joint/x"):
        read_csv(bad)
    links = json.dumps({"human": [["RShoulder", "Hand"]]})
    bad.write_text("\n".join([*lines[:4], f"# links: {links}", *lines[5:]]))
    with pytest.raises(
        DataError, match=r"bad.csv: field links: human: \['RShoulder', 'Hand'\] is not a pair"
    ):
        read_csv(bad)


def test_train_and_eval_on_own_recordings_with_robot_context(tmp_path):
    """A folder of detgn-motion files trains with --dataset npz and the robot as context, end to end."""
    from detgn.cli import main

    data = tmp_path / "data"
    write_arm_takes(data, csv_every_other=True)
    run = tmp_path / "run"
    main(["train", "--dataset", "npz", "--root", str(data), "--context", "robot", "--input-frames", "10",
          "--output-frames", "10", "--members", "2", "--preset", "cpu", "--max-steps", "2",
          "--batch-size", "4", "--out", str(run)])  # fmt: skip
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model"]["human_nodes"] == 9 and cfg["model"]["context_nodes"] == 6
    # the recalibration fitted on the val part is stored with the run and used on the test part
    main(["calibrate", "--model", str(run), "--dataset", "npz", "--root", str(data), "--subjects", "val",
          "--protocol", "all", "--samples", "3"])  # fmt: skip
    out = tmp_path / "test.json"
    main(["eval", "--model", str(run), "--dataset", "npz", "--root", str(data), "--subjects", "test",
          "--protocol", "all", "--input-frames", "10", "--output-frames", "10", "--samples", "3",
          "--uncertainty", "--json", str(out)])  # fmt: skip
    result = json.loads(out.read_text())
    assert result["input_groups"] == ["human", "robot"] and result["subjects"] == ["test"]
    assert result["fps"] == 25.0 and result["horizons_ms"] == [80, 160, 320, 400]
    assert len(result["members"]) == 2 and "coverage" in result and "3" in result["mpjpe_mm"]
    assert result["recalibration"] == "stored with the model"
    # the windows: test part = 1 file of 60 frames at 30 fps -> 50 at 25 fps -> 31 windows of 20
    assert result["windows"] == {"npz": 31}
    # the streaming predictor of docs/OWN_DATA.md: robot as context, proximity of the robot's link
    from detgn.realtime.predictor import Predictor

    pred = Predictor.from_run(run, samples=4)
    assert pred.fps == 25.0 and pred.joint_names == ("RShoulder", "RElbow", "RWrist")
    take = read_recording(data / "take00.npz").in_units("mm")
    human, robot = take.group("human").positions, take.group("robot").positions
    results = [pred.step(human[k], k / 25.0, context=robot[k]) for k in range(10)]
    near = pred.proximity(results[-1].forecast, robot[9], [(0, 1)])
    assert near.distance.shape == (1,) and 0 <= near.step[0] < 10 and near.segment[0] in (0, 1)


def _takes(folder, n: int) -> None:
    """``n`` detgn-motion takes (``recording()``: 40 frames at 30 fps) in ``folder``."""
    for i in range(n):
        write_recording(folder / f"take{i:02d}.npz", recording())


def test_the_split_note_says_how_many_takes_go_where(tmp_path, capsys):
    from detgn.data.datasets import GroupTask, get_dataset

    _takes(tmp_path, 10)
    own = get_dataset("npz")
    note = own.split_note(tmp_path, 0)
    assert "train 8, val 1, test 1, 10 recordings split 80/10/10 by file (--split-seed 0;" in note
    assert note.endswith("val is a single recording, test is a single recording")
    recs, _ = own.load(tmp_path, "test", GroupTask(fps=0))
    own.load(tmp_path, "val", GroupTask(fps=0))
    assert len(recs) == 1 and capsys.readouterr().err.count("npz split of") == 1  # once per folder and seed
    _takes(tmp_path / "many", 20)
    assert "train 16, val 2, test 2" in own.split_note(tmp_path / "many", 3)
    assert "single" not in own.split_note(tmp_path / "many", 3)


def test_too_few_takes_for_a_part_is_one_line_on_the_split(tmp_path, capsys):
    from detgn.cli import main

    _takes(tmp_path / "data", 2)
    with pytest.raises(SystemExit) as exit_:
        main(["train", "--dataset", "npz", "--root", str(tmp_path / "data"), "--input-frames", "5",
              "--output-frames", "5", "--max-steps", "1", "--out", str(tmp_path / "run")])  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert exit_.value.code == 2
    assert "no recordings in the val part: npz split of" in err and "train 2, val 0, test 0" in err
    assert "7 or more give every part one" in err and "val is empty, test is empty" in err
    assert "docs/OWN_DATA.md" in err and "--resume" not in err  # a data problem, no run to resume


def test_split_folders_without_a_part_name_it_empty(tmp_path):
    from detgn.data.datasets import GroupTask, get_dataset

    _takes(tmp_path / "train", 3)
    _takes(tmp_path / "test", 1)
    own = get_dataset("npz")
    assert len(own.load(tmp_path, "train", GroupTask(fps=0))[0]) == 3
    with pytest.raises(
        ValueError,
        match=r"no recordings in the val part: .*train 3, val 0, test 1, "
        r"from the folders train/, val/, test/; val is empty, test is a single recording",
    ):
        own.load(tmp_path, "val", GroupTask(fps=0))
