"""detgn's recording format (npz and CSV, version 1), its errors, and the C3D / generic CSV converters."""

import json

import numpy as np
import pytest

from detgn.data.fileformat import read_csv, read_npz, read_recording, write_recording
from detgn.data.groups import GroupedMotion, link_skeleton
from detgn.data.motion import DataError, Motion


def recording(frames: int = 40, fps: float = 30.0, units: str = "mm") -> GroupedMotion:
    rng = np.random.default_rng(0)
    human = link_skeleton("human", ["RShoulder", "RElbow", "RWrist"], [(0, 1), (1, 2)])
    robot = link_skeleton("robot", ["base", "elbow", "tool"], [(0, 1), (1, 2)])
    groups = {
        "human": Motion(rng.normal(size=(frames, 3, 3)).astype(np.float32) * 100, fps, units, human),
        "robot": Motion(rng.normal(size=(frames, 3, 3)).astype(np.float32) * 100, fps, units, robot),
    }
    return GroupedMotion(groups, "world, z up", {"subject": "P1"})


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
