"""Hostile input on the live path (Predictor and serve): wild timestamps, duplicate JSON keys."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FPS, NAMES, J, N, grid, pose

from detgn.realtime.stream import ObservationStream, Status
from detgn.realtime.wire import BadInput, Codec, PoseReader


def make() -> ObservationStream:
    return ObservationStream(NAMES, N, FPS, max_hold_frames=2, max_gap_s=0.12, max_jump_s=2.0)


def test_one_far_future_timestamp_does_not_wedge_the_stream():
    stream = make()
    times = grid(N + 5)
    seen = [stream.push(pose(t), t) for t in times[:N]]
    assert seen[-1].status is Status.OK
    wild = stream.push(pose(times[N]), 1e9)
    assert wild.status is Status.TIMESTAMP_JUMP and wild.window is None and "max_jump_s" in wild.message
    after = [stream.push(pose(t), t) for t in times[N:]]  # the old clock goes on
    assert [s.status for s in after] == [Status.OK] * len(after)


def test_a_real_pause_is_adopted_at_the_next_frame():
    stream = make()
    for t in grid(N):
        stream.push(pose(t), t)
    resumed = grid(N + 2, start=60.0)
    first = stream.push(pose(resumed[0]), resumed[0])
    assert first.status is Status.TIMESTAMP_JUMP
    seen = [stream.push(pose(t), t) for t in resumed[1:]]
    assert seen[0].status is Status.FILLING  # the held frame started the new window, this one continues it
    assert seen[N - 2].status is Status.OK  # N frames from 60.0 s on, the held one included
    np.testing.assert_allclose(seen[N - 2].window[0], pose(60.0).reshape(-1), rtol=1e-6)


def test_serve_refuses_a_json_line_with_a_duplicate_key():
    reader = PoseReader(NAMES, 0, Codec())
    joints = np.zeros((J, 3)).tolist()
    with pytest.raises(BadInput, match="'t' given twice"):
        reader.read(f'{{"t": 0.48, "t": 100.48, "joints": {joints}}}')


@pytest.mark.parametrize(
    "bad", [np.full((J, 3), "12.5"), np.zeros((J, 3)) + 1j, np.zeros((J, 3), bool)],
    ids=["str", "complex", "bool"],
)  # fmt: skip
def test_the_stream_refuses_coordinates_that_are_not_real_numbers(bad):
    with pytest.raises(ValueError, match="real numbers"):
        make().push(bad, 0.0)


def test_serve_refuses_strings_for_coordinates_and_duplicate_joint_names():
    reader = PoseReader(NAMES, 0, Codec())
    rows = np.zeros((J, 3)).tolist()
    rows[0][1] = "12.5"
    with pytest.raises(BadInput, match=r"'12\.5' is not a number"):
        reader.read(f'{{"t": 0.0, "joints": {rows}}}'.replace("'", '"'))
    names = [*NAMES, NAMES[0]]
    joints = np.zeros((len(names), 3)).tolist()
    with pytest.raises(BadInput, match="more than once"):
        reader.read(f'{{"t": 0.0, "joints": {joints}, "names": {names}}}'.replace("'", '"'))


# ---- garbage that looks like numbers: the shipped CMU model on its own clip -----------------------------


@pytest.fixture(scope="module")
def cmu():
    from detgn.data.cmu import load_cmu_file
    from detgn.demo import MODEL_NAME, demo_clip_path
    from detgn.realtime.predictor import Predictor

    clip = load_cmu_file(demo_clip_path(), use_cache=False)
    pred = Predictor.from_run(MODEL_NAME, draws=0)
    idx = [clip.skeleton.joint_names.index(n) for n in pred.joint_names]
    return pred, clip.positions[:, idx].astype(np.float64), clip.fps


def replay(pred, frames, fps, start=0):
    pred.reset(calibration=True)
    return [pred.step(f, (start + i) / fps) for i, f in enumerate(frames)]


def test_the_real_clip_forecasts_ok(cmu):
    pred, x, fps = cmu
    assert all(r.ok for r in replay(pred, x[:40], fps)[9:])


def test_one_joint_at_1e12_mm_is_refused_and_the_rest_goes_on(cmu):
    pred, x, fps = cmu
    bad = x[:40].copy()
    bad[20, 3] = 1e12
    out = replay(pred, bad, fps)
    assert out[20].status is Status.IMPLAUSIBLE_INPUT and "1e+12" in out[20].message
    assert all(r.ok for r in out[21:])


def test_ten_frames_of_uniform_noise_never_forecast(cmu):
    pred, _, fps = cmu
    noise = np.random.default_rng(0).uniform(-1000.0, 1000.0, (10, pred.joints, 3))
    assert not any(r.ok for r in replay(pred, noise, fps))


def test_a_frame_offset_by_1e9_mm_is_refused(cmu):
    pred, x, fps = cmu
    bad = x[:40].copy()
    bad[20] += 1e9
    out = replay(pred, bad, fps)
    assert out[20].status is Status.IMPLAUSIBLE_INPUT and all(r.ok for r in out[21:])


def test_a_joint_moved_4_m_in_one_frame_is_refused(cmu):
    pred, x, fps = cmu
    bad = x[:40].copy()
    bad[20, 5] += [4000.0, 0.0, 0.0]
    out = replay(pred, bad, fps)
    assert out[20].status is Status.IMPLAUSIBLE_INPUT
    assert not any(r.ok and r.forecast is None for r in out)


def test_a_stream_that_stays_where_it_jumped_restarts_after_three_frames(cmu):
    pred, x, fps = cmu
    moved = x[:60].copy()
    moved[20:] += [3000.0, 0.0, 0.0]  # the person is re-tracked 3 m away and stays there
    out = replay(pred, moved, fps)
    assert [r.status for r in out[20:22]] == [Status.IMPLAUSIBLE_INPUT] * 2
    assert out[22].status is Status.GAP_RESET
    assert all(r.ok for r in out[22 + 9 :])


def test_a_forecast_beyond_reach_is_refused():
    import torch
    from conftest import tiny_model

    from detgn.config import PredictorConfig
    from detgn.realtime.predictor import Predictor

    model = tiny_model()
    with torch.no_grad():
        model.fc_w.mul_(1e5)  # a broken network: finite, and far off
    pred = Predictor(model, {"joints": list(NAMES)}, PredictorConfig(samples=0))
    out = [pred.step(pose(t), t) for t in grid(N + 2)]
    assert all(r.status is Status.IMPLAUSIBLE_FORECAST and r.forecast is None for r in out[N - 1 :])


# ---- calibration files ---------------------------------------------------------------------------------


def _run_with_calibration(tmp_path, scale):
    import json

    from detgn.model.shipped import resolve_model

    run = tmp_path / "run"
    run.mkdir()
    (run / "best.safetensors").write_bytes(resolve_model("cmu-demo-10-25")[0].read_bytes())
    if scale is not None:
        (run / "calibration.json").write_text(json.dumps({"scale": {"0.95": [scale] * 25}}))
    return run


@pytest.mark.parametrize("factor", [1e308, 1e200, 1e-300])
def test_extreme_calibration_factors_are_refused_naming_file_and_field(tmp_path, factor):
    from detgn.data.motion import DataError
    from detgn.realtime.predictor import Predictor

    run = _run_with_calibration(tmp_path, factor)
    with pytest.raises(DataError, match=r"calibration\.json: field scale\['0\.95'\]\[0\]: factor .* not in"):
        Predictor.from_run(run)


@pytest.mark.parametrize("kind", ["folder", "loop", "dangling"])
def test_a_calibration_that_cannot_be_read_is_an_error_not_silence(tmp_path, kind):
    from detgn.data.motion import DataError
    from detgn.realtime.predictor import Predictor

    run = _run_with_calibration(tmp_path, None)
    target = run / "calibration.json"
    if kind == "folder":
        target.mkdir()
    elif kind == "loop":
        target.symlink_to(target)
    else:
        target.symlink_to(tmp_path / "nowhere.json")
    with pytest.raises(DataError, match=r"calibration\.json: .*not a calibration file|not a readable"):
        Predictor.from_run(run)


def test_serve_refuses_a_negative_report_interval():
    from detgn.realtime.serve import ServeConfig

    with pytest.raises(ValueError, match="--report-every-s must be >= 0"):
        ServeConfig(report_every_s=-1.0)


def test_frames_1_us_apart_keep_the_stored_frames_bounded():
    from detgn.realtime.stream import MIN_INTERVAL_S

    stream = make()
    statuses = {stream.push(pose(1e-6 * i), 1e-6 * i).status for i in range(20_000)}
    assert Status.DUPLICATE_TIMESTAMP in statuses and len(stream._times) <= 1 + 0.02 / MIN_INTERVAL_S
    seen = [stream.push(pose(t), t) for t in grid(N, start=1.0)]  # a real stream goes on afterwards
    assert seen[-1].status is Status.OK


def test_an_endless_stdin_line_is_skipped_in_bounded_chunks_and_refused(monkeypatch):
    import io

    from detgn.realtime import transport

    monkeypatch.setattr(transport, "MAX_LINE_CHARS", 1000)
    good = '{"t": 0.0, "joints": ' + str(np.zeros((J, 3)).tolist()) + "}\n"
    stream = io.StringIO("x" * 50_000 + "\n" + good)
    inbox = transport.Inbox(10)
    transport.read_lines(stream, inbox).join(5)
    first, second = inbox.get(1.0).payload, inbox.get(1.0).payload
    assert isinstance(first, transport.TooLongLine) and int(first) == 50_001
    assert second == good
    with pytest.raises(BadInput, match="a message of 50001 characters"):
        PoseReader(NAMES, 0, Codec()).read(first)
