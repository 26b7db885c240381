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
