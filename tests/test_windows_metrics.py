"""Window sampler, protocols and metrics on hand-made inputs."""

import numpy as np
import pytest

from detgn.data.motion import DataError
from detgn.data.windows import (
    cmu_protocol_starts,
    gather_windows,
    h36m_protocol_starts,
    srnn_draws,
    training_starts,
)
from detgn.metrics import apd, mpjpe_at_frame, mpjpe_up_to_frame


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


def test_mpjpe_at_and_up_to_frame_by_hand():
    gt = np.zeros((2, 3, 2, 3))
    pred = np.zeros_like(gt)
    pred[:, 0, :, 0] = 3.0  # frame 0: every joint 3 mm off
    pred[0, 2, 0, :] = [0.0, 3.0, 4.0]  # frame 2: one joint of one window 5 mm off
    at = mpjpe_at_frame(pred, gt)
    np.testing.assert_allclose(at, [3.0, 0.0, 5.0 / 4])
    np.testing.assert_allclose(mpjpe_up_to_frame(pred, gt), [3.0, 1.5, (3.0 + 5.0 / 4) / 3])
    with pytest.raises(ValueError, match="differ in shape"):
        mpjpe_at_frame(pred[:, :2], gt)


def test_apd_by_hand_and_against_pairwise_loop():
    # two samples whose flattened forecasts differ by a (3, 4) vector: distance 5, not 25
    s = np.zeros((2, 1, 1, 1, 3))
    s[1, 0, 0, 0, :2] = [3.0, 4.0]
    np.testing.assert_allclose(apd(s), [5.0])
    rng = np.random.default_rng(0)
    s = rng.normal(scale=100.0, size=(7, 3, 4, 5, 3))
    flat = s.reshape(7, 3, -1)
    loop = [
        np.mean([np.linalg.norm(flat[i, w] - flat[j, w]) for i in range(7) for j in range(i + 1, 7)])
        for w in range(3)
    ]
    np.testing.assert_allclose(apd(s), loop, rtol=1e-9)
    with pytest.raises(ValueError):
        apd(s[:1])
