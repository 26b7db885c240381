"""Segment tubes (:mod:`detgn.uncertainty.segment`) against numeric oracles: the paper's construction
with plain loops, degenerate inputs, rigid-motion invariance (with the ellipsoids and the link
distance); the compiled kernels against numpy, and the shared-moments entry point."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as chi2_dist

from detgn.skeleton import skeleton
from detgn.uncertainty.distance import segment_to_tube_distance
from detgn.uncertainty.ellipsoid import inside, joint_ellipsoids, mahalanobis_sq, volume
from detgn.uncertainty.segment import (
    forecast_boundaries,
    inside_tube,
    local_frames,
    segment_tubes,
    skeleton_tubes,
    tube_mahalanobis_sq,
    tube_section,
)
from uncertainty.conftest import BONES, assert_same_ellipsoids, bone_samples, forecast_samples, needs_numba


def _oracle_section(a, b, s):
    """Independent: the paper's construction with plain loops and np.cov, at position s."""
    a_bar, b_bar = a.mean(0), b.mean(0)
    length = np.linalg.norm(b_bar - a_bar)
    e1 = (b_bar - a_bar) / length
    origin = a_bar + s * length * e1
    helper = np.eye(3)[np.argmin(np.abs(e1))]
    e2 = np.cross(e1, helper)
    e2 /= np.linalg.norm(e2)
    e3 = np.cross(e1, e2)
    pts = []
    for ak, bk in zip(a, b, strict=True):
        d = bk - ak
        assert d @ e1 > 0.5 * max(length, np.linalg.norm(d))  # no sample needs the fallback
        t = ((origin - ak) @ e1) / (d @ e1)  # line k meets the plane at s
        pts.append(ak + t * d)
    u = (np.array(pts) - origin) @ np.stack([e2, e3], 1)
    return origin, e1, np.stack([e2, e3], 1), u.mean(0), np.cov(u.T)


@pytest.mark.parametrize("name", list(BONES))
def test_tube_inside_against_oracle(name):
    rng = np.random.default_rng(len(name))
    a, b = bone_samples(rng, name)
    p = 0.9
    tubes = segment_tubes(a[:, None], b[:, None], p, n_stations=5, shrinkage=0.0, floor_mm2=0.0)
    frame = tubes.frame[0]
    np.testing.assert_allclose(frame.T @ frame, np.eye(3), atol=1e-14)
    assert np.linalg.det(frame) == pytest.approx(1.0)
    c2 = chi2_dist.ppf(p, 2)
    for q, s in enumerate(tubes.stations):
        origin, _, basis, mu, cov = _oracle_section(a, b, s)
        lam = np.linalg.eigvalsh(cov)[::-1]
        np.testing.assert_allclose(tubes.half_axes[0, q], np.sqrt(c2 * lam), rtol=1e-9)
        np.testing.assert_allclose(tubes.centers[0, q], origin + basis @ mu, rtol=1e-9, atol=1e-9)
        # rays from the centre: the boundary crossing r* = sqrt(c2 / n^T C^-1 n), from the oracle
        phi = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)
        n2 = np.stack([np.cos(phi), np.sin(phi)], 1)
        r = np.sqrt(c2 / np.einsum("ni,ij,nj->n", n2, np.linalg.inv(cov), n2))
        centre = origin + basis @ mu
        ray = n2 @ basis.T
        if 0.0 < s < 1.0:
            assert inside_tube(tubes, centre + (1 - 1e-6) * r[:, None] * ray)[:, 0].all()
        assert not inside_tube(tubes, centre + (1 + 1e-6) * r[:, None] * ray)[:, 0].any()
    # random points near the tube at random positions (also beyond the ends)
    s = rng.uniform(-0.15, 1.15, 60)
    pts, expect = [], []
    for si in s:
        origin, e1, basis, mu, cov = _oracle_section(a, b, np.clip(si, 0.0, 1.0))
        x = origin + (si - np.clip(si, 0, 1)) * np.linalg.norm(b.mean(0) - a.mean(0)) * e1
        off = rng.normal(size=2) * np.sqrt(np.diag(cov)) * 1.3
        x = x + basis @ (mu + off)
        pts.append(x)
        expect.append(0.0 <= si <= 1.0 and off @ np.linalg.solve(cov, off) <= c2)
    got = inside_tube(tubes, np.array(pts))[:, 0]
    assert 10 < sum(expect) < 55
    assert got.tolist() == expect


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize(
    "case", ["zero_length", "coincident", "K1", "K2", "identical", "perpendicular_samples"]
)
def test_tube_degenerate_inputs(case):
    rng = np.random.default_rng(11)
    a0, b0 = np.array([0.0, 0.0, 1000.0]), np.array([0.0, 250.0, 1000.0])
    if case == "zero_length":
        a = a0 + rng.normal(size=(100, 3)) * 10
        b = a0 + rng.normal(size=(100, 3)) * 10
        b = b - b.mean(0) + a.mean(0)  # the same mean end points (up to rounding)
    elif case == "coincident":  # every sampled bone has zero length: L = 0 exactly
        a = a0 + rng.normal(size=(100, 3)) * 10
        b = a.copy()
    elif case == "K1":
        a, b = a0[None], b0[None]
    elif case == "K2":
        a, b = a0 + rng.normal(size=(2, 3)) * 10, b0 + rng.normal(size=(2, 3)) * 10
    elif case == "identical":
        a, b = np.broadcast_to(a0, (20, 3)), np.broadcast_to(b0, (20, 3))
    else:  # end points so uncertain that many sampled bones are far off the mean axis
        a = a0 + rng.normal(size=(100, 3)) * 150
        b = b0 + rng.normal(size=(100, 3)) * 150
    tubes = segment_tubes(a[:, None], b[:, None], 0.95)
    if case == "coincident":
        assert tubes.length[0] == 0.0
        np.testing.assert_allclose(tubes.frame[0][:, 0], [0.0, 0.0, 1.0])  # the fallback axis
    for field in ("centers", "covariances", "half_axes", "axes", "frame", "length", "mean_coef", "cov_coef"):
        assert np.all(np.isfinite(getattr(tubes, field))), field
    assert np.all(tubes.half_axes > 0.0)
    pts = a0 + rng.normal(size=(50, 3)) * 100
    assert inside_tube(tubes, pts).shape == (50, 1)
    res = segment_to_tube_distance(tubes, np.array([400.0, 0.0, 900.0]), np.array([400.0, 300.0, 1200.0]))
    assert np.all(np.isfinite(res.distance)) and np.all(np.isfinite(res.on_tube)) and res.distance[0] > 0


def test_local_frames_every_orientation():
    special = [[1.0, 1.0, 0.0], [0.0, -1e-30, -1.0], [0.0, 0.0, 0.0], [3.0, -4.0, 1e-12]]
    dirs = np.concatenate(
        [np.eye(3), -np.eye(3), special, Rotation.random(50, random_state=7).apply([1.0, 0, 0])]
    )
    frames, length = local_frames(dirs)
    assert np.all(np.isfinite(frames))
    np.testing.assert_allclose(
        frames.transpose(0, 2, 1) @ frames, np.broadcast_to(np.eye(3), frames.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.linalg.det(frames), 1.0, atol=1e-14)
    ok = length > 0
    np.testing.assert_allclose(frames[ok, :, 0], dirs[ok] / length[ok, None], atol=1e-14)


def test_skeleton_tubes_shapes_and_consistency():
    sk = skeleton("h36m22")
    rng = np.random.default_rng(12)
    rest = rng.normal(size=(22, 3)) * 300
    x = rest + rng.normal(size=(40, 3, 22, 3)) * 10  # (K, T, J, 3)
    tubes = skeleton_tubes(x, sk.segments, 0.9, n_stations=6)
    n_seg = len(sk.segments)
    assert tubes.shape == (3, n_seg) and tubes.centers.shape == (3, n_seg, 6, 3)
    assert tubes.axes.shape == (3, n_seg, 6, 2, 3) and tubes.covariances.shape == (3, n_seg, 6, 2, 2)
    pairs = np.array(sk.segments)
    ref = segment_tubes(x[:, :, pairs[:, 0]], x[:, :, pairs[:, 1]], 0.9, n_stations=6)
    np.testing.assert_allclose(tubes.half_axes, ref.half_axes, rtol=1e-12)
    np.testing.assert_allclose(tubes.centers, ref.centers, rtol=1e-12)
    # the mean of the plane intersections is the mean segment's point up to second-order terms
    gap = np.linalg.norm(tubes.centers[..., 0, :] - x.mean(0)[:, pairs[:, 0]], axis=-1)
    assert gap.max() < 0.5 and np.median(gap) > 0.0
    # axes are unit, orthogonal to each other and to the bone
    ax = tubes.axes
    np.testing.assert_allclose(np.linalg.norm(ax, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(ax[..., 0, :] * ax[..., 1, :], -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(ax * tubes.frame[:, :, None, None, :, 0], -1), 0.0, atol=1e-12)
    mu, cov = tube_section(tubes, tubes.stations[:, None, None])
    np.testing.assert_allclose(cov.transpose(1, 2, 0, 3, 4), tubes.covariances, rtol=1e-12)
    inside_every = inside_tube(tubes, rng.normal(size=(9, 3)) * 300)
    assert inside_every.shape == (9, 3, n_seg)
    assert mu.shape == (6, 3, n_seg, 2)


def test_point_method_against_oracle():
    rng = np.random.default_rng(13)
    a, b = bone_samples(rng, "oblique")
    tubes = segment_tubes(
        a[:, None], b[:, None], 0.9, method="point", n_stations=4, shrinkage=0.0, floor_mm2=0.0
    )
    s = tubes.stations[:, None]
    a_bar, b_bar = a.mean(0), b.mean(0)
    np.testing.assert_allclose(tubes.centers[0], a_bar + s * (b_bar - a_bar), atol=1e-9)
    basis = tubes.frame[0][:, 1:]
    for q, sq in enumerate(tubes.stations):  # oracle: np.cov of the projected points at s
        u = (a + sq * (b - a)) @ basis
        lam = np.linalg.eigvalsh(np.cov(u.T))[::-1]
        np.testing.assert_allclose(tubes.half_axes[0, q], np.sqrt(chi2_dist.ppf(0.9, 2) * lam), rtol=1e-9)
    plane = segment_tubes(a[:, None], b[:, None], 0.9, method="plane", n_stations=4)
    np.testing.assert_allclose(plane.half_axes, tubes.half_axes, rtol=0.1)  # the two agree to first order
    # the skeleton path (one BLAS covariance of all joints) equals the pairwise path
    x = rng.normal(size=(30, 2, 22, 3)) * 20 + rng.normal(size=(22, 3)) * 300
    segs = skeleton("h36m22").segments
    pairs = np.array(segs)
    sk_t = skeleton_tubes(x, segs, 0.9, method="point")
    pw_t = segment_tubes(x[:, :, pairs[:, 0]], x[:, :, pairs[:, 1]], 0.9, method="point")
    np.testing.assert_allclose(sk_t.cov_coef, pw_t.cov_coef, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(sk_t.half_axes, pw_t.half_axes, rtol=1e-9)


def test_rigid_motion_invariance():
    rng = np.random.default_rng(14)
    rot = Rotation.random(random_state=15).as_matrix()
    shift = np.array([1234.0, -567.0, 89.0])

    def move(x):
        return x @ rot.T + shift

    k = 120
    x = rng.normal(size=(22, 3)) * 300 + rng.normal(size=(k, 2, 22, 3)) * rng.uniform(3.0, 40.0, (2, 22, 3))
    pts = x.mean(0) + rng.normal(size=(30, 2, 22, 3)) * 40
    e0, e1 = joint_ellipsoids(x, 0.9), joint_ellipsoids(move(x), 0.9)
    np.testing.assert_allclose(e1.half_axes, e0.half_axes, rtol=1e-6)
    np.testing.assert_allclose(volume(e1), volume(e0), rtol=1e-6)
    np.testing.assert_allclose(e1.center, move(e0.center), rtol=1e-6, atol=1e-6)
    m0 = mahalanobis_sq(e0.center, e0.covariance, pts)
    safe = np.abs(m0 - e0.chi2) > 1e-6 * e0.chi2  # skip points on the boundary itself
    assert np.array_equal(inside(e0, pts)[safe], inside(e1, move(pts))[safe])

    segs = skeleton("h36m22").segments
    t0, t1 = skeleton_tubes(x, segs, 0.9), skeleton_tubes(move(x), segs, 0.9)
    np.testing.assert_allclose(t1.half_axes, t0.half_axes, rtol=1e-6)
    np.testing.assert_allclose(t1.centers, move(t0.centers), rtol=1e-6, atol=1e-6)
    tp = pts[:, :, [c for _, c in segs]] * 0.6 + pts[:, :, [p for p, _ in segs]] * 0.4
    d0, _ = tube_mahalanobis_sq(t0, tp)
    safe = np.abs(d0 - t0.chi2) > 1e-6 * t0.chi2
    assert np.array_equal(inside_tube(t0, tp)[safe], inside_tube(t1, move(tp))[safe])
    link0 = x.mean(0)[:, [9]] + np.array([150.0, 80.0, -40.0])  # one link per horizon, against all tubes
    link1 = link0 + np.array([0.0, 200.0, 250.0])
    r0 = segment_to_tube_distance(t0, link0, link1)
    r1 = segment_to_tube_distance(t1, move(link0), move(link1))
    assert r0.distance.shape == t0.shape
    np.testing.assert_allclose(r1.distance, r0.distance, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(r1.intersects, r0.intersects)


TUBE_FIELDS = (
    "centers",
    "covariances",
    "half_axes",
    "origin",
    "end",
    "frame",
    "length",
    "mean_coef",
    "cov_coef",
)


def _assert_same_tubes(fast, ref, scale):
    for field in TUBE_FIELDS:
        got, want = getattr(fast, field), getattr(ref, field)
        tol = scale**2 if field in ("covariances", "cov_coef") else scale
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10 * tol, err_msg=field)
    # axes of (nearly) circular sections are not unique: compare where the half-axes differ
    ha = ref.half_axes
    gap = ha[..., 0] - ha[..., 1] > 1e-6 * np.maximum(ha[..., 0], scale)
    np.testing.assert_allclose(np.abs(np.sum(fast.axes * ref.axes, -1))[gap], 1.0, atol=1e-9)
    assert (fast.weight, fast.chi2, fast.method) == (ref.weight, ref.chi2, ref.method)


@needs_numba
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("method", ["plane", "point"])
def test_compiled_tubes_match_numpy(method):
    rng = np.random.default_rng(31)
    segs = skeleton("h36m22").segments
    x = forecast_samples(rng, k=96, t=4)
    # bone 0 of horizon 1 very uncertain (the plane guard falls back for many samples); horizon 2 with
    # every sample identical; in horizon 3 bone 0 has length 0 in every sample (frame e1 = +z; a mean
    # bone of length ~0 by cancellation would have a frame set by rounding, different in each backend)
    x[:, 1, 1] = x[:, 1, 0] + 60.0 + rng.normal(size=(96, 3)) * 150.0
    x[:, 2] = x[0, 2]
    x[:, 3, 1] = x[:, 3, 0]
    for kwargs in ({}, {"shrinkage": 0.0, "floor_mm2": 0.0}):
        fast = skeleton_tubes(x, segs, 0.9, 7, method=method, backend="numba", **kwargs)
        ref = skeleton_tubes(x, segs, 0.9, 7, method=method, backend="numpy", **kwargs)
        _assert_same_tubes(fast, ref, 100.0)
        if kwargs:  # without the floor, the sections of identical samples are rounding noise
            continue
        pts = x.mean(0)[None] + rng.normal(size=(20, 4, 22, 3)) * 30.0
        pts = pts[:, :, [c for _, c in segs]] * 0.5 + pts[:, :, [p for p, _ in segs]] * 0.5
        d_fast, _ = tube_mahalanobis_sq(fast, pts)
        d_ref, _ = tube_mahalanobis_sq(ref, pts)
        np.testing.assert_allclose(d_fast, d_ref, rtol=1e-8)
    a, b = bone_samples(rng, "oblique")  # the pairwise entry point takes the same kernels
    fast = segment_tubes(a[:, None], b[:, None], 0.95, method=method, backend="numba")
    _assert_same_tubes(
        fast, segment_tubes(a[:, None], b[:, None], 0.95, method=method, backend="numpy"), 50.0
    )


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
@pytest.mark.parametrize("method", ["plane", "point"])
def test_forecast_boundaries_equals_separate_calls(method, backend):
    rng = np.random.default_rng(32)
    segs = skeleton("h36m22").segments
    x = forecast_samples(rng, k=40, t=3)
    ell, tubes = forecast_boundaries(x, segs, 0.9, 6, method=method, backend=backend)
    assert ell.shape == (3, 22) and tubes.shape == (3, len(segs))
    assert_same_ellipsoids(ell, joint_ellipsoids(x, 0.9, backend="numpy"), 20.0)
    _assert_same_tubes(tubes, skeleton_tubes(x, segs, 0.9, 6, method=method, backend="numpy"), 20.0)
