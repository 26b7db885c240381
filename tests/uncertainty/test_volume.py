"""Occupied volume against ISO 13855: the voxel count against the closed-form ball, exact coverage."""

from __future__ import annotations

import math

import numpy as np

from detgn.uncertainty.volume import ISO_K_MM_S, occupied_volume


def test_a_ball_and_the_iso_balls_have_their_closed_form_volume():
    t, sigma, chi2 = 3, 100.0, 4.0  # each frame's set: a ball of radius sqrt(chi2) sigma = 200 mm
    center = np.zeros((t, 1, 3))
    center[:, 0, 0] = [0.0, 1000.0, 2000.0]  # the ball moves 1 m a frame: the union is three balls
    cov = np.broadcast_to(np.eye(3) * sigma**2, (t, 1, 3, 3))
    truth = center.copy()
    truth[2, 0, 1] = 500.0  # outside every ball at the last frame
    v = occupied_volume(center, cov, np.full(t, chi2), np.zeros((1, 3)), truth, [0, 2], 25.0)
    ball = 4.0 / 3.0 * math.pi * 200.0**3 * 1e-9  # m^3
    np.testing.assert_allclose(v.volume_m3, [ball, 3 * ball], rtol=0.05)
    np.testing.assert_allclose(v.coverage, [1.0, 2.0 / 3.0])
    radius = ISO_K_MM_S * np.array([1, 3]) / 25.0
    np.testing.assert_allclose(v.iso_volume_m3, 4.0 / 3.0 * math.pi * radius**3 * 1e-9, rtol=0.05)
    # ISO: 1000 and 2000 mm away from the start are outside 64 mm and 192 mm
    np.testing.assert_allclose(v.iso_coverage, [1.0, 1.0 / 3.0])


def test_a_rotated_ellipsoid_has_its_closed_form_volume_and_overlaps_count_once():
    # one elongated, rotated ellipsoid (semi-axes 300 / 120 / 60 mm); the second frame's set is the same one
    # shifted 100 mm along its long axis, so the union grows by much less than a second ellipsoid
    rot = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]
    cov = rot @ np.diag([300.0, 120.0, 60.0]) ** 2 @ rot.T
    center = np.zeros((2, 1, 3))
    center[1, 0] = 100.0 * rot[:, 0]
    v = occupied_volume(center, np.broadcast_to(cov, (2, 1, 3, 3)), np.ones(2), np.zeros((1, 3)), center,
                        [0, 1], 25.0, voxel_mm=10.0, iso=False)  # fmt: skip
    one = 4.0 / 3.0 * math.pi * 300.0 * 120.0 * 60.0 * 1e-9
    np.testing.assert_allclose(v.volume_m3[0], one, rtol=0.03)
    assert one * 1.05 < v.volume_m3[1] < one * 1.5
    assert np.isnan(v.iso_volume_m3).all()
