"""Issue 18 ("Nothing lost, nothing silently wrong"), items 4 and 9.

- Item 4, units checked where they can be: a handover, ICL or detgn-motion file whose positions are in
  the other unit (judged by the median segment length, :func:`detgn.data.motion.units_problem`) is a
  one-line :class:`DataError` naming the file, field and frame and the unit the data look like; the
  :class:`Predictor` refuses frames in metres and coordinates beyond float32
  (``Status.IMPLAUSIBLE_INPUT``) and never returns a forecast with NaN or inf as ``Status.OK``
  (``Status.NON_FINITE_FORECAST``).
- Item 9, named files: a binary ``.csv`` and a single-row CSV with a time column given to
  ``detgn convert``, a recording shorter than a window, a malformed ``calibration.json``, and invalid
  handover files, which are reported as invalid, not as absent.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import shared

from detgn.cli import main
from detgn.config import PredictorConfig
from detgn.convert import csv_to_recording
from detgn.data.datasets import GroupTask, get_dataset
from detgn.data.fileformat import read_csv, read_npz, write_recording
from detgn.data.groups import GroupedMotion, link_skeleton
from detgn.data.handover import load_handover, load_handover_file
from detgn.data.icl import load_icl_file
from detgn.data.motion import DataError, Motion, SkippedFiles, units_problem
from detgn.data.windows import cmu_protocol_starts, h36m_protocol_starts
from detgn.model.io import save_ensemble
from detgn.model.shipped import shipped_calibration, shipped_names
from detgn.model.tgn import TGN, TGNConfig
from detgn.realtime.predictor import Predictor
from detgn.realtime.stream import Status
from detgn.skeleton import skeleton
from detgn.uncertainty.calibration import read_calibration


def _one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert "\n" not in message
    return message


# -------------------------------------------------------------------------------------------------
# Item 4: the shared check


def test_units_problem_tells_metres_from_millimetres() -> None:
    arm = skeleton("arm6")
    rng = np.random.default_rng(0)
    metres = rng.normal(scale=0.15, size=(5, 6, 3)) + np.array([0.0, 0.0, 1.0])  # bones ~0.3 m
    assert units_problem(metres, arm.segments, "m") is None
    assert units_problem(metres * 1000.0, arm.segments, "mm") is None
    frame, why = units_problem(metres, arm.segments, "mm")
    assert frame == 0 and "look like metres" in why and "5 of 5 frame(s)" in why
    frame, why = units_problem(metres * 1000.0, arm.segments, "m")
    assert frame == 0 and "look like millimetres" in why
    mixed = metres.copy()
    mixed[3] *= 1000.0  # one frame in mm among frames in metres
    frame, why = units_problem(mixed, arm.segments, "m")
    assert frame == 3 and "1 of 5 frame(s)" in why
    single = units_problem(metres[0], arm.segments, "mm")  # one (J, 3) frame: no frame index
    assert single is not None and single[0] is None
    assert units_problem(metres[:, :1], (), "mm") is None  # nothing to measure: no verdict


# -------------------------------------------------------------------------------------------------
# Item 4: loaders


def _handover_fields(T: int = 8, scale: float = 1.0, seed: int = 0) -> dict[str, np.ndarray]:
    """A synthetic handover file in metres (bones about 0.2 m), times ``scale``."""
    rng = np.random.default_rng(seed)
    body = rng.normal(scale=0.1, size=(2, T, 34, 3)) + np.array([0.0, 0.0, 1.0])
    quat = rng.normal(size=(T, 4))
    return {
        "pose_giver": (body[0] * scale).astype(np.float32),
        "pose_receiver": (body[1] * scale).astype(np.float32),
        "pose_object": (rng.normal(size=(T, 3)) + 1.0).astype(np.float32),
        "quat_object": (quat / np.linalg.norm(quat, axis=1, keepdims=True)).astype(np.float32),
        "fps": np.array(30, dtype=np.int32),
    }


def _write_handover(folder: Path, index: int, fields: dict[str, np.ndarray]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"motion_normal_{index}.npz"
    np.savez(path, **fields)
    return path


def test_handover_file_in_millimetres_is_named(tmp_path: Path) -> None:
    assert load_handover_file(_write_handover(tmp_path, 0, _handover_fields())).num_frames == 8
    path = _write_handover(tmp_path, 3, _handover_fields(scale=1000.0))
    with pytest.raises(DataError) as err:
        load_handover_file(path)
    message = _one_line(err)
    assert message.startswith(f"{path}: field pose_giver: frame 0: median segment length")
    assert "look like millimetres, not m" in message and "8 of 8 frame(s)" in message


def test_real_handover_file_in_millimetres_is_named(tmp_path: Path) -> None:
    with np.load(shared("handover") / "motion_normal_0.npz") as f:
        fields = {k: f[k] for k in f.files}
    assert load_handover_file(_write_handover(tmp_path, 0, fields)).num_frames > 0
    fields["pose_receiver"] = fields["pose_receiver"] * 1000.0
    path = _write_handover(tmp_path, 1, fields)
    with pytest.raises(
        DataError, match=r"motion_normal_1\.npz: field pose_receiver: .*look like millimetres"
    ):
        load_handover_file(path)


def test_icl_file_in_millimetres_names_line_and_frame(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    values = (rng.normal(scale=0.15, size=(4, 18)) + 0.6) * 1000.0  # mm in a file of metres
    path = tmp_path / "Task1" / "Human1" / "trial1.txt"
    path.parent.mkdir(parents=True)
    path.write_text("\n" + "\n".join(" ".join(f"{v:.6f}" for v in row) for row in values) + "\n")
    for _ in range(2):  # checked outside the conversion cache: also when the table comes from it
        with pytest.raises(DataError) as err:
            load_icl_file(path)
        message = _one_line(err)
        assert message.startswith(f"{path}: line 2, frame 0: median segment length")
        assert "look like millimetres" in message


def _arm_recording(units: str, scale: float) -> GroupedMotion:
    rng = np.random.default_rng(2)
    human = link_skeleton("human", ["RShoulder", "RElbow", "RWrist"], [(0, 1), (1, 2)])
    positions = (rng.normal(scale=0.15, size=(6, 3, 3)) * scale).astype(np.float32)  # bones ~0.3 m
    return GroupedMotion({"human": Motion(positions, 30.0, units, human)}, "world")


def test_own_recording_in_the_wrong_unit_is_named(tmp_path: Path) -> None:
    assert read_npz(write_recording(tmp_path / "ok.npz", _arm_recording("mm", 1000.0))).units == "mm"
    for suffix, read in ((".npz", read_npz), (".csv", read_csv)):
        path = write_recording(tmp_path / f"metres{suffix}", _arm_recording("mm", 1.0))  # says mm, is m
        with pytest.raises(DataError) as err:
            read(path)
        assert _one_line(err).startswith(f"{path}: group human: frame 0: median segment length")
        assert "look like metres, not mm" in str(err.value)


def test_convert_csv_with_the_wrong_units_is_named(tmp_path: Path) -> None:
    src = tmp_path / "take.csv"
    rows = ["a_x,a_y,a_z,b_x,b_y,b_z", *(f"0,0,{1000 + i},300,0,{1000 + i}" for i in range(4))]  # mm
    src.write_text("\n".join(rows) + "\n")
    links = {"human": [["a", "b"]]}
    assert csv_to_recording(src, 30.0, "mm", links=links).units == "mm"
    with pytest.raises(DataError, match=r"take\.csv: group human: frame 0: .*look like millimetres"):
        csv_to_recording(src, 30.0, "m", links=links)


# -------------------------------------------------------------------------------------------------
# Item 4: the streaming predictor

N, T, J, FPS = 6, 5, 4, 25.0
SEGMENTS = [[0, 1], [1, 2], [2, 3]]


@pytest.fixture(scope="module")
def model() -> TGN:
    cfg = TGNConfig(
        input_frames=N, output_frames=T, human_nodes=3 * J, members=2, gat_heads=2, gat_attention_features=8,
        tcn_width=16, tcn_blocks=2, dropout=0.2, spatial_dropout=0.2,
    )  # fmt: skip
    torch.manual_seed(0)
    return TGN(cfg).eval()


def _predictor(model: TGN, **kw) -> Predictor:
    info = {"joints": ["hip", "knee", "ankle", "toe"], "segments": SEGMENTS}
    return Predictor(model, info, PredictorConfig(samples=4, **kw))


def pose(t: float) -> np.ndarray:
    """``(J, 3)`` mm: a chain of 87 mm bones moving at 0.1 m/s."""
    return np.arange(J * 3, dtype=np.float64).reshape(J, 3) * 50.0 + t * np.array([100.0, 0.0, 0.0])


def test_predictor_refuses_metres(model: TGN) -> None:
    pred = _predictor(model)
    results = [pred.step(pose(i / FPS) / 1000.0, i / FPS) for i in range(N + 2)]
    assert {r.status for r in results} == {Status.IMPLAUSIBLE_INPUT}
    assert all(r.forecast is None for r in results)
    assert "look like metres" in results[0].message and "frame rejected" in results[0].message
    # rejected frames leave no trace: the same timestamps in mm fill the window and forecast
    good = [pred.step(pose(i / FPS), i / FPS) for i in range(N)]
    assert [r.status for r in good] == [Status.FILLING] * (N - 1) + [Status.OK]


def test_predictor_without_segments_still_refuses_metres(model: TGN) -> None:
    pred = Predictor(model, {}, PredictorConfig(samples=0))  # falls back to all joint pairs
    assert pred.step(pose(0.0) / 1000.0, 0.0).status is Status.IMPLAUSIBLE_INPUT
    assert pred.step(pose(0.0), 0.0).status is Status.FILLING


def test_predictor_refuses_a_coordinate_beyond_float32(model: TGN) -> None:
    pred = _predictor(model)
    results = [pred.step(pose(i / FPS), i / FPS) for i in range(N - 1)]
    frame = pose((N - 1) / FPS)
    frame[2, 1] = 1e39
    r = pred.step(frame, (N - 1) / FPS)
    assert r.status is Status.IMPLAUSIBLE_INPUT and r.forecast is None
    assert "ankle" in r.message and "float32" in r.message
    results.append(pred.step(pose((N - 1) / FPS), (N - 1) / FPS))  # state unchanged: this one completes it
    assert results[-1].ok and np.isfinite(results[-1].forecast.mean).all()


def test_a_non_finite_forecast_is_never_ok(model: TGN) -> None:
    pred = _predictor(model)
    run = pred.backend.run

    def broken(observed):
        mean, *rest = run(observed)
        mean = mean.copy()
        mean[0, 0, 0] = np.nan
        return (mean, *rest)

    pred.backend.run = broken
    results = [pred.step(pose(i / FPS), i / FPS) for i in range(N + 1)]
    assert [r.status for r in results] == [Status.FILLING] * (N - 1) + [Status.NON_FINITE_FORECAST] + [
        Status.FILLING
    ]  # the window was reset
    assert results[N - 1].forecast is None and "NaN or inf" in results[N - 1].message


# -------------------------------------------------------------------------------------------------
# Item 9: named files


def test_convert_binary_csv_names_the_file(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    src = tmp_path / "photo.csv"
    src.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)))
    with pytest.raises(SystemExit):
        main(["convert", str(src), "--out", str(tmp_path / "out.npz"), "--units", "mm", "--fps", "30"])
    assert f"{src}: not a text file" in capsys.readouterr().err
    with pytest.raises(DataError, match=r"photo\.csv: not a text file"):
        csv_to_recording(src, 30.0, "mm")
    with pytest.raises(DataError, match=r"photo\.csv: not a text file"):
        read_csv(src)


def test_single_row_csv_with_a_time_column_names_the_file(tmp_path: Path) -> None:
    src = tmp_path / "one.csv"
    src.write_text("time,a_x,a_y,a_z\n0.0,1,2,3\n")
    with pytest.raises(DataError) as err:
        csv_to_recording(src, None, "mm", time_column="time")
    assert _one_line(err).startswith(f"{src}: column time: 1 frame")
    src.write_text("time,a_x,a_y,a_z\n0.0,1,2,3\n,1,2,3\n0.2,1,2,3\n")
    with pytest.raises(DataError, match=r"one\.csv: line 3, column time: no timestamp"):
        csv_to_recording(src, None, "mm", time_column="time")


def test_too_short_recording_names_its_file(tmp_path: Path) -> None:
    root = tmp_path / "data"
    human = link_skeleton("human", ["RShoulder", "RElbow"], [(0, 1)])
    for name, frames in (("long.npz", 40), ("short.npz", 10)):
        positions = np.zeros((frames, 2, 3), np.float32) + np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.3]])
        rec = GroupedMotion({"human": Motion(positions, 25.0, "m", human)}, "world")
        write_recording(root / "test" / name, rec)
    with pytest.warns(UserWarning, match=r"short\.npz: 10 frames at 25 fps, shorter than a window of 35"):
        recordings, skipped = get_dataset("npz").load(root, "test", GroupTask(), min_frames=35)
    assert [Path(str(r.meta["source"])).name for r in recordings] == ["long.npz"]
    assert skipped == [root / "test" / "short.npz"] and list(skipped.too_short) == skipped
    assert "too short" in skipped.summary() and "short.npz" in skipped.summary()
    with pytest.raises(DataError, match=r"walking_1\.txt: 60 frames, too short for the srnn8 sampler"):
        cmu_protocol_starts("srnn8", 60, 10, 25, source="walking_1.txt")
    with pytest.raises(DataError, match=r"S1/walking_2\.txt\.gz: sub-sequence 2 of 100 frames is too short"):
        sources = {1: "S1/walking_1.txt.gz", 2: "S1/walking_2.txt.gz"}
        h36m_protocol_starts("srnn8", {1: 900, 2: 100}, 10, 25, sources=sources)


def _run(tmp_path: Path, model: TGN, calibration: str) -> Path:
    save_ensemble(model, tmp_path / "best.safetensors", {"joints": ["hip", "knee", "ankle", "toe"]})
    (tmp_path / "calibration.json").write_text(calibration)
    return tmp_path / "calibration.json"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"scale": {"0.95": [1.0, 2.0', r"calibration\.json: not valid JSON: line 1, column \d+"),
        ("[1, 2]", r"calibration\.json: expected a JSON object, got a list"),
        ('{"levels": [0.95]}', r"calibration\.json: missing field scale"),
        ('{"scale": [1, 2]}', r"calibration\.json: field scale: expected an object"),
        ('{"scale": {"0.95": [1, "x", 3, 4, 5]}}', r"calibration\.json: field scale\['0\.95'\]\[1\]: 'x'"),
        ('{"scale": {"high": [1, 1, 1, 1, 1]}}', r"calibration\.json: field scale: level 'high'"),
        ('{"scale": {"0.95": [1, 1, 1, 1, 1]}, "fitted_on": {"subjects": "S11"}}',
         r"calibration\.json: field fitted_on\.subjects: expected a list"),
        ('{"scale": {"0.95": [1, 1, 1, 1, 1]}, "output_frames": 25}',
         r"calibration\.json: field output_frames: 25, but field scale has 5 horizons"),
    ],
)  # fmt: skip
def test_malformed_calibration_names_file_and_field(
    tmp_path: Path, model: TGN, text: str, message: str
) -> None:
    path = _run(tmp_path, model, text)
    with pytest.raises(DataError, match=message) as err:
        read_calibration(path)
    _one_line(err)
    with pytest.raises(DataError, match=message):
        Predictor.from_run(tmp_path, samples=4, p=0.95)


def test_well_formed_calibration_still_loads(tmp_path: Path, model: TGN) -> None:
    stored = {
        "scale": {"0.95": [1.5, 2.0, 2.5, 3.0, None]},
        "output_frames": 5,
        "fitted_on": {"subjects": ["S11"]},
    }
    _run(tmp_path, model, json.dumps(stored))
    read = read_calibration(tmp_path / "calibration.json")
    assert read["scale"]["0.95"] == [1.5, 2.0, 2.5, 3.0, np.inf]  # null: the strict writer's infinity
    assert read["fitted_on"] == stored["fitted_on"] and read["output_frames"] == 5
    with pytest.raises(ValueError, match=r"calibration\.json: 'scale' for p=0\.95 is not finite"):
        Predictor.from_run(tmp_path, samples=4, p=0.95)
    stored["scale"]["0.95"][-1] = 4.0
    _run(tmp_path, model, json.dumps(stored))
    loaded = Predictor.from_run(tmp_path, samples=4, p=0.95).calibration
    assert loaded is not None and loaded.fitted_on == ("S11",) and loaded.output_frames == 5
    np.testing.assert_array_equal(loaded.scale[0.95], stored["scale"]["0.95"])
    for name in shipped_names():  # the shipped recalibrations pass the same checks
        assert set(shipped_calibration(name).scale) == {0.5, 0.9, 0.95, 0.99, 0.995}


def test_invalid_handover_files_are_reported_as_invalid_not_absent(tmp_path: Path) -> None:
    _write_handover(tmp_path, 0, _handover_fields(seed=0))
    _write_handover(tmp_path, 1, _handover_fields(seed=1))
    in_mm = _write_handover(tmp_path, 3, _handover_fields(scale=1000.0, seed=3))  # 2 is absent
    with pytest.warns(UserWarning, match=r"motion_normal_3\.npz"):
        recordings, skipped = load_handover(tmp_path, skip_invalid=True)
    assert [r.meta["motion_index"] for r in recordings] == [0, 1]
    assert isinstance(skipped, SkippedFiles)
    assert skipped == [tmp_path / "motion_normal_2.npz", in_mm]  # as before: absent, then invalid
    assert skipped.absent == [tmp_path / "motion_normal_2.npz"]
    assert list(skipped.invalid) == [in_mm] and "look like millimetres" in skipped.invalid[in_mm]
    summary = skipped.summary()
    assert "1 absent" in summary and "1 invalid" in summary
    assert "motion_normal_3.npz: field pose_giver" in summary
    # the node-group loader (train / eval) keeps the distinction
    parts = {}
    with pytest.warns(UserWarning):
        for part in ("train", "val", "test"):
            parts[part] = get_dataset("handover").load(tmp_path, part, GroupTask(fps=0))[1]
    assert [p for s in parts.values() for p in s.invalid] == [in_mm]
    assert [p for s in parts.values() for p in s.absent] == [tmp_path / "motion_normal_2.npz"]


# ---- sizes claimed by a file, and bad graphs: refused before any large allocation ----------------------


def test_an_npz_header_claiming_a_huge_array_is_refused_before_allocating(tmp_path):
    import io
    import zipfile

    from detgn.data.motion import DataError, open_npz

    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False,
                                                  "shape": (100_000_000_000, 3, 3)})  # fmt: skip
    path = tmp_path / "take.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("positions.npy", b"\x93NUMPY\x01\x00" + header.getvalue()[8:] + b"\x00" * 64)
    with pytest.raises(DataError, match=r"take\.npz: field positions: claims shape \(100000000000, 3, 3\)"):
        open_npz(path, "a recording")


def test_complex_positions_in_an_npz_are_refused(tmp_path):
    from detgn.data.motion import DataError, open_npz

    path = tmp_path / "take.npz"
    np.savez(path, positions=np.zeros((4, 3, 3), np.complex64))
    with pytest.raises(DataError, match="field positions: complex values"):
        open_npz(path, "a recording")


def test_a_gzip_bomb_stops_at_the_text_limit(tmp_path, monkeypatch):
    import gzip

    from detgn.data import textio
    from detgn.data.motion import DataError

    monkeypatch.setattr(textio, "MAX_TEXT_BYTES", 1 << 20)  # the same rule, at 1 MiB: a fast test
    path = tmp_path / "walking_1.txt.gz"
    path.write_bytes(gzip.compress(b"0" * (8 << 20)))  # 8 MiB of zeros, 8 kB compressed
    with pytest.raises(DataError, match=r"walking_1\.txt\.gz: over 1 MiB of text"):
        textio.read_text(path)


@pytest.mark.parametrize("content", [b"", b"\x00\x01 random bytes, not a protobuf \xff" * 40, None])
def test_serve_with_a_bad_onnx_file_is_one_line(tmp_path, capsys, content):
    pytest.importorskip("onnxruntime")
    from detgn.cli import main

    onnx = tmp_path / "model.onnx"
    if content is not None:
        onnx.write_bytes(content)
    args = f"serve --model cmu-demo-10-25 --backend onnx --onnx-path {onnx} --input stdin --no-zenoh"
    args += " --no-foxglove"
    with pytest.raises(SystemExit) as exit_info:
        main(args.split())
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and "\n" not in err and str(onnx) in err
    assert ("no such ONNX graph" if content is None else "not a readable ONNX graph") in err


# ---- outputs: written atomically, never through a symlink -----------------------------------------------


def test_export_replaces_a_symlinked_target_and_a_failed_export_leaves_the_old_file(tmp_path, monkeypatch):
    pytest.importorskip("onnx")
    import onnx
    from conftest import tiny_model

    from detgn.export import export_onnx

    victim = tmp_path / "victim.bin"
    victim.write_bytes(b"not yours to overwrite")
    target = tmp_path / "model.onnx"
    target.symlink_to(victim)
    export_onnx(tiny_model(), target, samples=0)
    assert victim.read_bytes() == b"not yours to overwrite"  # the link was replaced, not followed
    assert not target.is_symlink() and target.stat().st_size > 1000
    before = target.read_bytes()

    def fail(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(onnx, "save", fail)
    with pytest.raises(OSError, match="No space left"):
        export_onnx(tiny_model(), target, samples=0)
    assert target.read_bytes() == before  # the old graph, whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.onnx", "victim.bin"]  # no leftovers


def test_a_png_written_into_a_symlink_replaces_the_link(tmp_path):
    from detgn.viz.figures import error_vs_horizon

    victim = tmp_path / "victim.png"
    victim.write_bytes(b"keep me")
    link = tmp_path / "errors.png"
    link.symlink_to(victim)
    error_vs_horizon([80.0, 400.0], {"model": [10.0, 50.0]}, link, "title")
    assert victim.read_bytes() == b"keep me" and not link.is_symlink()
    assert link.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_bag_written_over_a_symlink_replaces_the_link(tmp_path, monkeypatch):
    pytest.importorskip("rosbags")
    from detgn.viz import ros_bag

    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("keep me")
    link = tmp_path / "forecast_bag"
    link.symlink_to(victim, target_is_directory=True)

    def fake(scene, bounds, path, max_samples):  # the messages are not the point here: the rename is
        path.mkdir()
        (path / "metadata.yaml").write_text("rosbag2")

    monkeypatch.setattr(ros_bag, "_write_bag", fake)
    ros_bag.write_bag(None, None, link)
    assert sorted(p.name for p in victim.iterdir()) == ["keep.txt"]  # the link's target untouched
    assert not link.is_symlink() and (link / "metadata.yaml").read_text() == "rosbag2"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["forecast_bag", "victim"]  # no staging left


# ---- C3D: bad parameters and truncation ---------------------------------------------------------------


def _c3d(path, units=("mm",), rate=(100.0,), frames=50):
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = list(rate)
    c["parameters"]["POINT"]["LABELS"]["value"] = ("P1:RSHO", "P1:RELB")
    c["parameters"]["POINT"]["UNITS"]["value"] = list(units)
    points = np.ones((4, 2, frames))
    points[:3] = np.random.default_rng(1).normal(size=(3, 2, frames)) * 500
    c["data"]["points"] = points
    c.write(str(path))
    return path


def test_c3d_with_empty_units_is_one_line_not_an_index_error(tmp_path):
    from detgn.convert import c3d_to_recording
    from detgn.data.motion import DataError

    with pytest.raises(DataError, match=r"POINT:UNITS: unknown units ''"):
        c3d_to_recording(_c3d(tmp_path / "take.c3d", units=()))


@pytest.mark.parametrize("rate", [-100.0, float("inf"), 1e-30])
def test_c3d_with_an_impossible_rate_is_refused(tmp_path, rate):
    from detgn.convert import c3d_to_recording
    from detgn.data.motion import DataError

    with pytest.raises(DataError, match=r"POINT:RATE: .* is not a frame rate"):
        c3d_to_recording(_c3d(tmp_path / "take.c3d", rate=(rate,)))


def test_a_truncated_c3d_is_refused_naming_the_frames(tmp_path):
    from detgn.convert import c3d_to_recording
    from detgn.data.motion import DataError

    path = _c3d(tmp_path / "take.c3d")
    data = path.read_bytes()
    path.write_bytes(data[:2048])  # cut inside the frames: ezc3d reads the 16 that are whole
    with pytest.raises(DataError, match=r"take\.c3d: truncated: 16 of the 50 frames its header declares"):
        c3d_to_recording(path)
    path.write_bytes(data[: len(data) // 3])  # cut before the first frame
    with pytest.raises(DataError, match=r"take\.c3d: not a readable C3D file"):
        c3d_to_recording(path)


def test_gif_and_rrd_writers_replace_a_symlink_instead_of_writing_through_it(tmp_path):
    from viz.conftest import CMU_EVAL, N, NoisyZeroVelocity, T, demo_clip_path, load_cmu_file, motion_windows

    from detgn.viz.figures import forecast_gif
    from detgn.viz.scene import boundaries, forecast_scene

    tw = motion_windows(load_cmu_file(demo_clip_path(), use_cache=False), CMU_EVAL, N, T, "walking")
    scene = forecast_scene(NoisyZeroVelocity(), tw.windows("walking")[40], CMU_EVAL, N, 6, "test scene")
    bounds = boundaries(scene, 0.95)
    writers = [("forecast.gif", lambda p: forecast_gif(scene, bounds, p))]
    try:
        import rerun  # noqa: F401

        from detgn.viz.rerun_rrd import write_rrd

        writers.append(("forecast.rrd", lambda p: write_rrd(scene, bounds, p)))
    except ImportError:
        pass
    for name, write in writers:
        victim = tmp_path / f"victim-{name}"
        victim.write_bytes(b"keep me")
        link = tmp_path / name
        link.symlink_to(victim)
        write(link)
        assert victim.read_bytes() == b"keep me" and not link.is_symlink() and link.stat().st_size > 100, name
    assert not list(tmp_path.glob(".*"))  # no staging folders left
