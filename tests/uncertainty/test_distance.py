"""Link-to-tube distance (:mod:`detgn.uncertainty.distance`), against a dense brute force."""

import numpy as np
import pytest

from detgn.uncertainty.distance import segment_to_tube_distance
from detgn.uncertainty.segment import inside_tube, segment_tubes, tube_mahalanobis_sq
from uncertainty.conftest import bone_samples, brute_distance


def _links(tubes):
    """Links around a tube in its own frame (axial in units of the length, lateral in units of the
    largest half-axis): parallel, crossing, beyond the end, skew, before the start, across the
    middle, inside, through."""
    o, fr, length = tubes.origin[0], tubes.frame[0], tubes.length[0]
    big = tubes.half_axes[0].max()
    local = [
        ([-0.2, 1.6, 0.0], [1.2, 1.6, 0.3]),
        ([0.5, -2.0, 1.5], [0.5, 2.0, 1.5]),
        ([1.15, 0.1, 0.0], [1.6, 1.0, 1.0]),
        ([-0.4, -2.0, -2.0], [0.3, -1.2, -1.5]),
        ([-0.25, 0.2, -0.1], [-0.6, -0.5, 0.3]),
        ([0.35, 1.25, -1.0], [0.65, 1.2, 1.0]),
        ([0.4, 0.05, 0.0], [0.45, 0.1, 0.05]),
        ([0.5, -3.0, 0.0], [0.5, 3.0, 0.0]),
    ]
    out = []
    for u, v in local:
        u, v = np.asarray(u), np.asarray(v)
        scale = np.array([length, big, big])
        out.append((o + fr @ (u * scale), o + fr @ (v * scale)))
    return out


@pytest.mark.parametrize("name", ["vertical", "horizontal", "oblique", "waisted"])
def test_tube_distance_against_brute_force(name):
    rng = np.random.default_rng(10 + len(name))
    a, b = bone_samples(rng, name, k=200)
    tubes = segment_tubes(a[:, None], b[:, None], 0.95)
    links = _links(tubes)
    p0 = np.stack([x[0] for x in links])[:, None]
    p1 = np.stack([x[1] for x in links])[:, None]
    res = segment_to_tube_distance(tubes, p0, p1)  # all links at once: shape (8, 1)
    assert res.distance.shape == (8, 1)
    for i, (q0, q1) in enumerate(links):
        brute = brute_distance(a, b, q0, q1)
        got = res.distance[i, 0]
        if res.intersects[i, 0]:
            assert got == 0.0  # the link enters the tube (lies inside or crosses it: links 6 and 7)
            assert inside_tube(tubes, res.on_link[i])[0]
            continue
        # the search is exact up to ~1e-6; the brute force overestimates by its sampling error
        assert got <= brute + 1e-6, (i, got, brute)
        assert got > brute - 0.02, (i, got, brute)
        np.testing.assert_allclose(np.linalg.norm(res.on_tube[i, 0] - res.on_link[i, 0]), got, rtol=1e-9)
        d2, s = tube_mahalanobis_sq(tubes, res.on_tube[i])
        on_side = np.isclose(d2[0], tubes.chi2, rtol=1e-6)
        on_end = np.isclose(s[0], 0.0, atol=1e-9) or np.isclose(s[0], 1.0, atol=1e-9)
        assert on_side or (on_end and d2[0] <= tubes.chi2 * (1 + 1e-6))
    assert res.intersects[6, 0] and res.intersects[7, 0] and not res.intersects[:6, 0].any()


def test_link_grazing_an_end_face_intersects():
    """A link that crosses the end face near its rim and leaves through the side at once: too short
    a stretch inside for the link samples, found by the exact end-face candidates."""
    rng = np.random.default_rng(21)
    a, b = bone_samples(rng, "oblique", k=200)
    tubes = segment_tubes(a[:, None], b[:, None], 0.95)
    fr, length = tubes.frame[0], tubes.length[0]
    major, r = tubes.axes[0, -1, 0], tubes.half_axes[0, -1, 0]
    face_point = tubes.centers[0, -1] + 0.97 * r * major  # inside the end face, near its rim
    v = -0.01 * length * fr[:, 0] + 2.0 * r * major  # almost parallel to the face, going outward
    res = segment_to_tube_distance(tubes, face_point - v, face_point + v, n_link=9)
    assert res.intersects[0] and res.distance[0] == 0.0
    np.testing.assert_allclose(res.on_link[0], face_point, atol=1e-6)
