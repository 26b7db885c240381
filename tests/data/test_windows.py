"""Window sampling and the named test protocols (:mod:`detgn.data.windows`) on hand-made inputs."""

import numpy as np
import pytest

from detgn.data.motion import DataError
from detgn.data.windows import (
    EvalWindows,
    cmu_protocol_starts,
    gather_windows,
    h36m_protocol_starts,
    srnn_draws,
    training_starts,
)
from detgn.skeleton import EvalJoints, skeleton


def test_srnn_sampler_first_indices_for_known_frame_counts():
    # RandomState(1234567890), randint(16, 850) then randint(16, 1050), alternating
    idx_1, idx_2 = srnn_draws(1000, 1200, 3)
    assert idx_1.tolist() == [402, 121, 414]
    assert idx_2.tolist() == [955, 332, 660]


def test_protocol_windows_follow_the_contract():
    frames = {1: 1000, 2: 1200}
    starts = h36m_protocol_starts("srnn8", frames, input_frames=10, output_frames=25)
    # window = [idx + 50 - N, idx + 50 + T)
    assert starts[1][:3].tolist() == [402 + 40, 121 + 40, 414 + 40]
    assert starts[2][:3].tolist() == [955 + 40, 332 + 40, 660 + 40]
    assert len(starts[1]) == len(starts[2]) == 4
    mao = h36m_protocol_starts("mao256", frames, input_frames=10, output_frames=25)
    assert len(mao[1]) == len(mao[2]) == 128
    # srnn8 is the first 4 draws of mao256 per sub-sequence; N shifts the start, not the draw
    np.testing.assert_array_equal(mao[1][:4], starts[1])
    n50 = h36m_protocol_starts("mao256", frames, input_frames=50, output_frames=25)
    np.testing.assert_array_equal(n50[2], mao[2] - 40)
    every = h36m_protocol_starts("all", frames, input_frames=10, output_frames=25)
    assert every[1].tolist() == list(range(1000 - 35 + 1)) and len(every[2]) == 1200 - 35 + 1


def test_missing_subsequence_blocks_srnn_but_not_all():
    assert h36m_protocol_starts("mao256", {2: 900}, 10, 25) is None
    assert list(h36m_protocol_starts("all", {2: 900}, 10, 25)) == [2]


def test_protocol_errors():
    with pytest.raises(ValueError, match="unknown protocol"):
        h36m_protocol_starts("srnn4", {1: 900, 2: 900}, 10, 25)
    with pytest.raises(DataError, match="too short"):
        h36m_protocol_starts("srnn8", {1: 160, 2: 900}, 10, 25)
    with pytest.raises(DataError, match="N <= 66"):
        h36m_protocol_starts("srnn8", {1: 900, 2: 900}, 70, 25)  # idx + 50 - 70 can be negative
    with pytest.raises(ValueError, match="not defined for CMU"):
        cmu_protocol_starts("mao256", 500, 10, 25)


def test_cmu_sampler():
    rng = np.random.RandomState(1234567890)
    expected = [rng.randint(0, 500 - 75) + 40 for _ in range(8)]
    assert cmu_protocol_starts("srnn8", 500, 10, 25).tolist() == expected


def test_training_windows_and_gather():
    assert training_starts(10, 4, stride=3).tolist() == [0, 3, 6]
    pos = np.arange(10, dtype=np.float32)[:, None, None] * np.ones((1, 2, 3), np.float32)
    win = gather_windows(pos, np.array([0, 6]), 4)
    assert win.shape == (2, 4, 2, 3) and win[1, :, 0, 0].tolist() == [6, 7, 8, 9]
    with pytest.raises(DataError):
        gather_windows(pos, np.array([7]), 4)


def test_eval_windows_split_feeds_context_after_the_predicted_joints():
    ej = EvalJoints(skeleton("arm6"), (0, 1, 2, 3), (), (4, 5))
    tw = EvalWindows(
        "icl", "all", ("val",), 10, 5, 25.0, ej, context_joints=2, input_groups=("human", "robot")
    )
    chunk = np.arange(4 * 15 * 8 * 3, dtype=np.float32).reshape(4, 15, 8, 3)
    obs, fut = tw.split(chunk)
    assert obs.shape == (4, 10, 4, 3) and fut.shape == (4, 5, 6, 3)
    obs, _ = tw.split(chunk, 2)
    np.testing.assert_array_equal(obs[:, :, 4:], chunk[:, :10, 6:])
    np.testing.assert_array_equal(obs[:, :, :4], chunk[:, :10, :4])
    with pytest.raises(ValueError, match="takes 3 context joints; these windows carry 2"):
        tw.split(chunk, 3)
