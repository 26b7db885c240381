"""The observation stream alone, with no model and no torch: window filling, resampling on timestamps,
gaps, bad timestamps, missing and held joints, context joints, implausible values; the window is
checked against the poses it was fed (a pose linear in time is reproduced exactly by the
interpolation)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import FPS, NAMES, J, N, grid, pose

from detgn.realtime.stream import ObservationStream, Status


def expected_window(t: float, fps: float = FPS) -> np.ndarray:
    """``(N, J * 3)`` float32 mm: the poses at the ``N`` instants at ``fps`` ending at ``t``."""
    return np.stack([pose(t - (N - 1 - k) / fps).reshape(-1) for k in range(N)]).astype(np.float32)


def make(**kw) -> ObservationStream:
    return ObservationStream(NAMES, N, FPS, **{"max_hold_frames": 2, "max_gap_s": 0.12, **kw})


def test_importing_the_stream_loads_no_torch():
    code = "import sys, detgn.realtime.stream; assert 'torch' not in sys.modules, 'torch imported'"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_window_fills_then_is_the_last_n_frames():
    stream = make()
    seen = [stream.push(pose(t), t) for t in grid(N + 2)]
    assert [s.status for s in seen] == [Status.FILLING] * (N - 1) + [Status.OK] * 3
    assert all(s.window is None for s in seen[: N - 1])
    assert "window not full: 0.000 of 0.200 s (6 frames at 25 fps)" in seen[0].message
    for s, t in zip(seen[N - 1 :], grid(N + 2)[N - 1 :], strict=True):
        assert s.window.dtype == np.float32 and s.window.shape == (N, J * 3)
        np.testing.assert_allclose(s.window, expected_window(t), rtol=1e-6)
        assert s.held_joints == ()


@pytest.mark.parametrize("fps_in", [30.0, 60.0, 12.5])
def test_other_input_rates_are_resampled_on_timestamps(fps_in):
    stream = make()
    times = grid(int(fps_in * 0.4), start=3.0, fps=fps_in)
    seen = [stream.push(pose(t), t) for t in times]
    first = next(i for i, s in enumerate(seen) if s.status is Status.OK)
    assert times[first] - times[0] >= (N - 1) / FPS - 1e-9 > times[first - 1] - times[0]
    for s, t in zip(seen[first:], times[first:], strict=True):
        assert s.status is Status.OK
        np.testing.assert_allclose(s.window, expected_window(t), rtol=1e-6, atol=1e-3)


def test_duplicate_out_of_order_and_invalid_timestamps_are_rejected_without_changing_state():
    clean, faulty = make(), make()
    for i, t in enumerate(grid(N + 1)):
        a, b = clean.push(pose(t), t), faulty.push(pose(t), t)
        assert a.status is b.status
        if i == 2:
            dup = faulty.push(pose(t) + 500.0, t)
            assert dup.status is Status.DUPLICATE_TIMESTAMP and dup.window is None
            assert "rejected" in dup.message
            assert faulty.push(pose(t) + 500.0, t - 0.5 / FPS).status is Status.OUT_OF_ORDER
            assert faulty.push(pose(t), float("nan")).status is Status.INVALID_TIMESTAMP
            assert faulty.push(pose(t), float("inf")).status is Status.INVALID_TIMESTAMP
    np.testing.assert_array_equal(a.window, b.window)  # nothing of the rejected frames kept


def test_short_gap_is_bridged_and_long_gap_resets():
    stream = make(max_gap_s=0.1)
    times = [*grid(N + 2), grid(N + 2)[-1] + 2 / FPS]  # one frame dropped: 0.08 s
    seen = [stream.push(pose(t), t) for t in times]
    assert seen[-1].status is Status.OK
    np.testing.assert_allclose(seen[-1].window, expected_window(times[-1]), rtol=1e-6)
    t_reset = times[-1] + 0.5
    reset = stream.push(pose(t_reset), t_reset)
    assert reset.status is Status.GAP_RESET and reset.window is None
    assert "gap of 0.500 s > max_gap_s=0.1 s" in reset.message
    after = [stream.push(pose(t), t) for t in grid(N - 1, start=t_reset + 1 / FPS)]
    assert [s.status for s in after] == [Status.FILLING] * (N - 2) + [Status.OK]  # N frames since the reset
    np.testing.assert_allclose(after[-1].window, expected_window(t_reset + (N - 1) / FPS), rtol=1e-6)


def test_missing_joint_is_held_up_to_k_frames_then_refused():
    k = 2
    stream = make(max_hold_frames=k)
    times = grid(N + 1)
    for t in times:
        stream.push(pose(t), t)
    last_good = pose(times[-1])[1]
    for i in range(1, k + 1):  # k frames without the knee: held at its last good value
        t = times[-1] + i / FPS
        frame = pose(t)
        frame[1, 2] = np.nan  # one coordinate is enough
        seen = stream.push(frame, t)
        assert seen.status is Status.OK and seen.held_joints == ("knee",)
        knee = seen.window.reshape(N, J, 3)[-1, 1]
        np.testing.assert_allclose(knee, last_good, rtol=1e-6)
    t = times[-1] + (k + 1) / FPS
    frame = pose(t)
    frame[1] = np.nan
    refused = stream.push(frame, t)
    assert refused.status is Status.MISSING_JOINTS and refused.window is None
    assert "knee" in refused.message and "max_hold_frames=2" in refused.message
    again = stream.push(frame, t + 1 / FPS)  # the window was reset: nothing to hold
    assert again.status is Status.MISSING_JOINTS and "no earlier value" in again.message
    back = [stream.push(pose(t), t) for t in grid(N, start=t + 2 / FPS)]
    assert [s.status for s in back] == [Status.FILLING] * (N - 1) + [Status.OK]
    assert back[-1].held_joints == ()


def test_missing_joint_before_any_good_value_is_refused():
    frame = pose(0.0)
    frame[3] = np.nan
    seen = make().push(frame, 0.0)
    assert seen.status is Status.MISSING_JOINTS and "toe" in seen.message


def test_implausible_values_are_rejected_without_changing_state():
    stream, clean = make(), make()
    metres = stream.push(pose(0.0) / 1000.0, 0.0)
    assert metres.status is Status.IMPLAUSIBLE_INPUT and "metres" in metres.message
    huge = pose(0.0)
    huge[2, 1] = 1e39
    beyond = stream.push(huge, 0.0)
    assert beyond.status is Status.IMPLAUSIBLE_INPUT and "ankle" in beyond.message
    assert "beyond float32" in beyond.message
    for t in grid(N):  # the same timestamp is still free: nothing was accepted
        a, b = stream.push(pose(t), t), clean.push(pose(t), t)
    assert a.status is b.status is Status.OK
    np.testing.assert_array_equal(a.window, b.window)


def test_segments_choose_the_bones_that_check_the_unit():
    stream = make(segments=[(0, 1), (1, 2), (2, 3), (0, 9)])  # a pair beyond the joints is left out
    assert stream.push(pose(0.0) / 1000.0, 0.0).status is Status.IMPLAUSIBLE_INPUT
    assert stream.push(pose(0.0), 0.0).status is Status.FILLING


def test_context_joints_follow_the_human_joints_with_the_same_checks():
    stream = make(context_joints=2)
    ctx = np.array([[10.0, 20.0, 30.0], [-5.0, 0.0, 5.0]])
    with pytest.raises(ValueError, match="context"):
        stream.push(pose(0.0), 0.0)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        stream.push(pose(0.0), 0.0, ctx[:1])
    seen = [stream.push(pose(t), t, ctx + t) for t in grid(N)]
    window = np.stack([np.concatenate([pose(t), ctx + t]).reshape(-1) for t in grid(N)])  # (N, C) mm
    assert seen[-1].status is Status.OK and seen[-1].window.shape == (N, 3 * (J + 2))
    np.testing.assert_allclose(seen[-1].window, window, rtol=1e-6)
    lost = ctx.copy()
    lost[1] = np.nan
    t = grid(N + 1)[-1]
    held = stream.push(pose(t), t, lost)
    assert held.status is Status.OK and held.held_joints == ("context1",)
    with pytest.raises(ValueError, match="context_nodes=0"):
        make().push(pose(0.0), 0.0, ctx)


def test_bad_frame_shape_is_an_error():
    with pytest.raises(ValueError, match=r"frame must be \(4, 3\)"):
        make().push(np.zeros((J + 1, 3)), 0.0)


def test_clear_window_refills_but_keeps_the_last_timestamp_and_reset_forgets_it():
    stream = make()
    for t in grid(N):
        stream.push(pose(t), t)
    stream.clear_window()  # what the predictor does after a non-finite forecast
    t = grid(N)[-1]
    assert stream.push(pose(t), t).status is Status.DUPLICATE_TIMESTAMP
    assert stream.push(pose(t + 1 / FPS), t + 1 / FPS).status is Status.FILLING
    stream.reset()
    assert stream.push(pose(0.0), 0.0).status is Status.FILLING  # timestamps may start over
