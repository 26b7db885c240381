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
