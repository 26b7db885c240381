"""The metrics (:mod:`detgn.metrics`) on hand-made inputs."""

import numpy as np
import pytest

from detgn.metrics import apd, mpjpe_at_frame, mpjpe_up_to_frame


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
