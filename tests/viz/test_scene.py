"""The forecast scene (:mod:`detgn.viz.scene`): the evaluated full skeleton, recalibrated boundaries."""

from __future__ import annotations

import numpy as np
import pytest

from detgn.skeleton import CMU_EVAL
from detgn.uncertainty.calibration import Calibration
from detgn.viz.scene import ForecastScene, boundaries
from viz.conftest import N, T


def test_scene_is_the_evaluated_full_skeleton(scene, clip_windows):
    window = clip_windows.windows("walking")[40]
    assert scene.samples.shape == (12, T, 38, 3) and scene.members.shape == (2, T, 38, 3)
    np.testing.assert_array_equal(scene.truth, window[N:])
    # joints the model does not predict come from the ground truth or copy a predicted joint
    gt = list(CMU_EVAL.from_ground_truth)
    np.testing.assert_array_equal(
        scene.samples[:, :, gt], np.broadcast_to(window[N:, gt], (12, T, len(gt), 3))
    )
    for dst, src in CMU_EVAL.copies:
        np.testing.assert_array_equal(scene.mean[:, dst], scene.mean[:, src])
    assert all(a in scene.predicted or b in scene.predicted for a, b in scene.uncertain_segments)
    with pytest.raises(ValueError, match=r"ForecastScene\.mean"):
        ForecastScene(scene.skeleton, scene.observed, scene.truth, scene.mean[:, :5], None, scene.samples,
                      scene.predicted, 25.0, "bad")  # fmt: skip


def test_recalibration_scales_ellipsoids_and_tubes(scene):
    raw = boundaries(scene, 0.9)
    cal = Calibration.from_json({"scale": {"0.9": [4.0] * T}})  # covariance x 4: every half-axis x 2
    big = boundaries(scene, 0.9, cal)
    assert big.recalibrated and not raw.recalibrated
    np.testing.assert_allclose(big.ellipsoids.half_axes, 2.0 * raw.ellipsoids.half_axes, rtol=1e-6)
    ratio = big.tubes.half_axes / raw.tubes.half_axes
    assert np.median(ratio) == pytest.approx(2.0, rel=0.05)
    with pytest.raises(ValueError, match="horizons"):
        boundaries(scene, 0.9, Calibration.from_json({"scale": {"0.9": [1.0] * 3}}))


@pytest.mark.parametrize("up", ["x", "y", "z", "-x", "-y", "-z"])
def test_the_vertical_axis_is_drawn_upwards(up):
    from detgn.viz.figures import axis_labels
    from detgn.viz.scene import to_z_up, z_up_rotation

    rot = z_up_rotation(up)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3))
    assert np.linalg.det(rot) == pytest.approx(1.0)  # a rotation, not a mirror: left stays left
    axis = np.zeros(3)
    axis["xyz".index(up[-1])] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_allclose(to_z_up(axis, up), [0.0, 0.0, 1.0])
    assert axis_labels(up)[2] == f"{up}, up (mm)"
