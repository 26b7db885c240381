"""The C3D and generic CSV converters (:mod:`detgn.convert`) and ``detgn convert``."""

import numpy as np
import pytest

from detgn.data.fileformat import read_recording
from detgn.data.motion import DataError


def test_c3d_converter(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    from detgn.convert import c3d_to_recording

    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [100.0]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("P1:RSHO", "P1:RELB", "UR5:base", "UR5:tool", "extra")
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    points = np.ones((4, 5, 30))
    points[:3] = np.random.default_rng(1).normal(size=(3, 5, 30)) * 500
    c["data"]["points"] = points
    c.write(str(tmp_path / "take.c3d"))
    links = {"human": [["RSHO", "RELB"]], "robot": [["base", "tool"]]}
    rec = c3d_to_recording(tmp_path / "take.c3d", {"P1": "human", "UR5": "robot"}, "markers", links)
    assert list(rec.groups) == ["human", "robot", "markers"]
    assert (rec.fps, rec.units, rec.num_frames) == (100.0, "mm", 30)
    np.testing.assert_allclose(rec.group("robot").positions[:, 1], points[:3, 3].T, rtol=1e-5)
    assert rec.group("robot").skeleton.segments == ((0, 1),)
    # a gap is named by marker and frame, or the marker is left out on request
    points[:3, 3, 12] = np.nan
    c["data"]["points"] = points
    c.write(str(tmp_path / "gap.c3d"))
    with pytest.raises(DataError, match=r"gap.c3d: marker UR5:tool, frame 12: gap"):
        c3d_to_recording(tmp_path / "gap.c3d")
    rec = c3d_to_recording(tmp_path / "gap.c3d", drop_gappy=True)
    assert rec.group("UR5").joint_names == ("base",)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["in"]
    c.write(str(tmp_path / "inch.c3d"))
    with pytest.raises(DataError, match=r"inch.c3d: parameter POINT:UNITS: unknown units 'in'"):
        c3d_to_recording(tmp_path / "inch.c3d")


def test_generic_csv_converter_and_cli(tmp_path):
    from detgn.cli import main
    from detgn.convert import csv_to_recording

    t = np.arange(12) / 30.0
    cols = [
        "time",
        "RShoulder_x",
        "RShoulder_y",
        "RShoulder_z",
        "robot/tool.X",
        "robot/tool.Y",
        "robot/tool.Z",
    ]
    rows = [[f"{ti:.6f}", *(f"{v:.3f}" for v in np.arange(6) + 10 * i)] for i, ti in enumerate(t)]
    src = tmp_path / "take.csv"
    src.write_text("\n".join([",".join(cols)] + [",".join(r) for r in rows]))
    rec = csv_to_recording(src, None, "mm", time_column="time")
    assert rec.fps == pytest.approx(30.0, rel=1e-4) and list(rec.groups) == ["human", "robot"]
    np.testing.assert_allclose(rec.group("robot").positions[2, 0], [23, 24, 25])
    main(["convert", str(src), "--out", str(tmp_path / "take.npz"), "--units", "m", "--fps", "30"])
    back = read_recording(tmp_path / "take.npz")
    assert back.units == "m" and back.group("human").joint_names == ("RShoulder",)
    bad = tmp_path / "bad.csv"
    bad.write_text("a_x,a_y\n1,2\n")
    with pytest.raises(DataError, match=r"bad.csv: line 1, column 1 \('a_x'\): expected three columns"):
        csv_to_recording(bad, 30.0, "mm")
    bad.write_text("a_x,a_y,a_z\n1,2,3\n1,2\n")
    with pytest.raises(DataError, match=r"bad.csv: line 3: 2 values, expected 3"):
        csv_to_recording(bad, 30.0, "mm")
    bad.write_text("time,a_x,a_y,a_z\n0,1,2,3\n0.1,1,2,3\n0.3,1,2,3\n")
    with pytest.raises(DataError, match=r"bad.csv: column time: timestamps are not uniform"):
        csv_to_recording(bad, None, "mm", time_column="time")


def test_csv_without_a_rate_names_the_flags(tmp_path, capsys):
    from detgn.cli import main

    src = tmp_path / "take.csv"
    src.write_text("a_x,a_y,a_z\n1,2,3\n4,5,6\n")
    with pytest.raises(SystemExit):
        main(["convert", str(src), "--out", str(tmp_path / "take.npz"), "--units", "mm"])
    err = capsys.readouterr().err
    assert "no frame rate: give --fps, or --time-column naming a column of seconds" in err
    assert "time_column" not in err and not (tmp_path / "take.npz").exists()


def test_the_readme_convert_command_stores_the_links_proximity_needs(tmp_path, monkeypatch):
    """The README's own-data ``detgn convert`` line, run as written on a CSV and the links it shows."""
    import json
    import re
    import shlex
    from pathlib import Path

    from detgn.cli import main

    readme = (Path(__file__).parents[1] / "README.md").read_text()
    command = next(line for line in readme.splitlines() if line.startswith("detgn convert "))
    assert "--links" in command
    links = json.loads(re.search(r"`links.json` names the segments per group, e.g. `(.*?)`", readme, re.S)[1])
    monkeypatch.chdir(tmp_path)
    Path("links.json").write_text(json.dumps(links))
    joints = ["RShoulder", "RElbow", "RWrist", "robot/base", "robot/tool"]
    rest = np.array([[0, 0, 1400], [0, 0, 1100], [0, 0, 850], [600, 0, 0], [600, 0, 500]], float)
    rows = [",".join(f"{v:.1f}" for v in (rest + k).ravel()) for k in range(5)]
    header = ",".join(f"{j}_{a}" for j in joints for a in "xyz")
    Path("take01.csv").write_text("\n".join([header, *rows]))
    main(shlex.split(command.split("#")[0])[1:])
    rec = read_recording(tmp_path / "data" / "take01.npz")
    assert rec.group("human").skeleton.segments == ((0, 1), (1, 2))
    assert rec.group("robot").skeleton.segments == ((0, 1),)
