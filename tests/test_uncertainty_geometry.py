"""Uncertainty-boundary geometry: joint ellipsoids and segment tubes, against numeric oracles."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as chi2_dist

from detgn.skeleton import skeleton
from detgn.uncertainty import ellipsoid as ellipsoid_module
from detgn.uncertainty.distance import segment_to_tube_distance
from detgn.uncertainty.ellipsoid import (
    _eigh3_analytic,
    _eigh3_lapack,
    compiled_kernels,
    ellipsoids_from_covariance,
    inside,
    joint_ellipsoids,
    mahalanobis_sq,
    rotation_to_quaternion_xyzw,
    surface_mesh,
    volume,
)
from detgn.uncertainty.segment import (
    forecast_boundaries,
    inside_tube,
    local_frames,
    segment_tubes,
    skeleton_tubes,
    tube_mahalanobis_sq,
    tube_section,
)

ROT = Rotation.from_euler("zyx", [35.0, -50.0, 20.0], degrees=True).as_matrix()
COVS = {
    "isotropic": 100.0 * np.eye(3),
    "anisotropic": np.diag([400.0, 100.0, 4.0]),
    "rotated": ROT @ np.diag([900.0, 25.0, 4.0]) @ ROT.T,
    "near_degenerate": ROT @ np.diag([100.0, 1.0, 1e-6]) @ ROT.T,
}
LEVELS = (0.5, 0.9, 0.95, 0.99)


def _gaussian(rng, cov, n, mean=(100.0, -200.0, 900.0)):
    return rng.multivariate_normal(np.asarray(mean), cov, size=n, method="eigh")


# ----------------------------------------------------------------------------------------------
# Joint ellipsoids
# ----------------------------------------------------------------------------------------------


def _coverage_tolerance(p, n_fit, n_test):
    """4 standard errors: binomial error of the test points plus the error of the fitted covariance
    (the coverage moves by f(c) c tr(E)/3 for a relative covariance error E, sd(tr E / 3) = sqrt(2/(3K)))."""
    c = chi2_dist.ppf(p, 3)
    fit = chi2_dist.pdf(c, 3) * c * np.sqrt(2.0 / (3.0 * n_fit))
    return 4.0 * np.sqrt(p * (1 - p) / n_test + fit**2)


@pytest.mark.parametrize("name", list(COVS))
def test_monte_carlo_coverage(name):
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    cov = COVS[name]
    n_fit, n_test = 20000, 40000
    fit = _gaussian(rng, cov, n_fit)[:, None, None, :]  # (K, T=1, J=1, 3)
    test = _gaussian(rng, cov, n_test)[:, None, None, :]
    # the near-degenerate variance (1e-6) is far below the default 1 mm^2 floor: use the plain estimator
    exact = {"shrinkage": 0.0, "floor_mm2": 0.0} if name == "near_degenerate" else {}
    for p in LEVELS:
        for solver in ("analytic", "lapack"):
            ell = joint_ellipsoids(fit, p, solver=solver, **exact)
            frac = inside(ell, test)[:, 0, 0].mean()
            assert abs(frac - p) < _coverage_tolerance(p, n_fit, n_test), (name, p, solver, frac)
    if name == "near_degenerate":  # with the default repair the ellipsoid only grows: conservative
        for p in LEVELS:
            frac = inside(joint_ellipsoids(fit, p), test)[:, 0, 0].mean()
            assert frac > p - _coverage_tolerance(p, n_fit, n_test)


def test_covariance_matches_numpy_and_batches():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(96, 5, 4, 3)) * [10.0, 20.0, 5.0] + rng.normal(size=(5, 4, 3)) * 1000.0
    ell = joint_ellipsoids(x, 0.95, shrinkage=0.0, floor_mm2=0.0)
    assert ell.shape == (5, 4) and ell.covariance.shape == (5, 4, 3, 3)
    for t, j in [(0, 0), (4, 3), (2, 1)]:
        np.testing.assert_allclose(ell.covariance[t, j], np.cov(x[:, t, j].T), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ell.center[t, j], x[:, t, j].mean(0), rtol=1e-12)
    np.testing.assert_allclose(ell.half_axes**2 / ell.chi2, ell.eigenvalues, rtol=1e-12)
    assert np.all(np.diff(ell.half_axes, axis=-1) <= 0.0)
    # default shrinkage: weight 3 / (K + 2) toward the mean variance
    w = 3.0 / 98.0
    raw = np.cov(x[:, 1, 2].T)
    expect = (1 - w) * raw + w * np.trace(raw) / 3.0 * np.eye(3)
    np.testing.assert_allclose(joint_ellipsoids(x).covariance[1, 2], expect, rtol=1e-9)


def _special_matrices(rng):
    rots = Rotation.random(300, random_state=3).as_matrix()
    spectra = [rng.uniform(0.0, 10.0, (100, 3)), np.tile([100.0, 1.0, 1e-6], (40, 1)),
               np.tile([5.0, 5.0, 1.0], (40, 1)), np.tile([5.0, 1.0, 1.0], (40, 1)),
               np.tile([3.0, 3.0, 3.0], (40, 1)), np.tile([3.0, 0.0, 0.0], (40, 1))]  # fmt: skip
    ev = np.concatenate(spectra)
    a = (rots * ev[:, None, :]) @ rots.transpose(0, 2, 1)
    a[-10:] = np.diag([2.0, 7.0, 7.0])  # exactly diagonal, repeated
    a[-20:-10] = 0.0
    return 0.5 * (a + a.transpose(0, 2, 1))


def test_analytic_eigensolver_matches_lapack():
    a = _special_matrices(np.random.default_rng(1))
    entries = tuple(
        np.ascontiguousarray(a[:, i, j]) for i, j in [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vals, vecs = _eigh3_analytic(*entries)
    ref_vals, _ = _eigh3_lapack(*entries)
    scale = np.abs(a).max(axis=(1, 2)) + 1e-300
    assert np.all(np.abs(vals - ref_vals).max(1) <= 1e-12 * scale)
    np.testing.assert_allclose(
        vecs.transpose(0, 2, 1) @ vecs, np.broadcast_to(np.eye(3), a.shape), atol=1e-12
    )
    np.testing.assert_allclose(np.linalg.det(vecs), 1.0, atol=1e-12)
    rebuilt = (vecs * vals[:, None, :]) @ vecs.transpose(0, 2, 1)
    assert np.all(np.abs(rebuilt - a).max(axis=(1, 2)) <= 1e-12 * scale)
    assert np.all(np.diff(vals, axis=1) <= 1e-13 * scale[:, None])


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("case", ["K1", "K2", "K3", "identical", "coplanar", "identical_no_floor"])
def test_repair_degenerate_samples(case):
    rng = np.random.default_rng(2)
    base = np.array([300.0, -50.0, 1000.0])
    kwargs = {}
    if case == "K1":
        x = base[None, None, :]
    elif case == "K2":
        x = base + rng.normal(size=(2, 1, 3)) * 30
    elif case == "K3":
        x = base + rng.normal(size=(3, 1, 3)) * 30
    elif case == "identical":
        x = np.broadcast_to(base, (50, 1, 3))
    elif case == "identical_no_floor":
        x = np.broadcast_to(base, (50, 1, 3))
        kwargs = {"floor_mm2": 0.0}
    else:  # 200 samples on a rotated plane
        flat = rng.normal(size=(200, 1, 3)) * [40.0, 10.0, 0.0]
        x = base + flat @ ROT.T
        kwargs = {"shrinkage": 0.0}
    ell = joint_ellipsoids(x, 0.95, **kwargs)
    for field in ("center", "half_axes", "rotation", "quaternion_xyzw", "eigenvalues", "covariance"):
        assert np.all(np.isfinite(getattr(ell, field))), field
    lam = np.linalg.eigvalsh(ell.covariance)
    floor = kwargs.get("floor_mm2", 1.0)
    assert np.all(lam > 0.0) and np.all(lam >= floor * (1 - 1e-9))
    if case in ("K2", "K3"):  # shrinkage fills the missing directions with the mean variance
        assert lam.min() > 0.1 * lam.max()
    far = base + np.array([[1e3, 2e3, -5e2], [0.0, 0.0, 0.0]])
    d2 = mahalanobis_sq(ell.center, ell.covariance, far[:, None, :])
    assert np.all(np.isfinite(d2)) and np.all(np.isfinite(volume(ell)))
    assert inside(ell, far).tolist() == [[False], [True]]


def test_quaternion_matches_rotation():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(64, 6, 5, 3)) * rng.uniform(1.0, 30.0, size=(6, 5, 3))
    ell = joint_ellipsoids(x)
    q = ell.quaternion_xyzw
    assert np.all(q[..., 3] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-14)
    as_matrix = Rotation.from_quat(q.reshape(-1, 4)).as_matrix()
    np.testing.assert_allclose(as_matrix, ell.rotation.reshape(-1, 3, 3), atol=1e-12)
    # every Shepperd branch, including rotations by ~180 degrees (trace ~ -1)
    near_half_turn = (np.pi - 1e-9) * np.array([[1.0, 1.0, 0.0]]) / np.sqrt(2)
    rots = np.concatenate(
        [
            Rotation.random(500, random_state=4).as_matrix(),
            Rotation.from_rotvec(np.pi * np.eye(3)).as_matrix(),
            Rotation.from_rotvec(near_half_turn).as_matrix(),
        ]
    )
    q = rotation_to_quaternion_xyzw(rots)
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), rots, atol=1e-12)


def test_surface_mesh_lies_on_the_boundary():
    cov = np.stack([COVS["rotated"], COVS["anisotropic"], 25.0 * np.eye(3)])
    mean = np.array([[0.0, 0.0, 0.0], [500.0, 20.0, -30.0], [1.0, 2.0, 3.0]])
    ell = ellipsoids_from_covariance(mean, cov, 0.9, floor_mm2=0.0)
    verts, faces = surface_mesh(ell, n_theta=48, n_phi=24)
    assert verts.shape == (3, 2 + 23 * 48, 3) and faces.shape == (2 * 48 * 23, 3)
    assert faces.min() == 0 and faces.max() == verts.shape[1] - 1
    d2 = mahalanobis_sq(mean[:, None, :], cov[:, None], verts)  # independent of the eigen path
    np.testing.assert_allclose(d2, ell.chi2, rtol=1e-9)
    # outward orientation: the divergence-theorem volume of the mesh is positive and close to 4/3 pi abc
    tri = verts[:, faces] - mean[:, None, None, :]  # (3, F, 3 vertices, 3)
    mesh_vol = np.einsum("nfi,nfi->n", tri[:, :, 0], np.cross(tri[:, :, 1], tri[:, :, 2])) / 6.0
    np.testing.assert_allclose(mesh_vol, volume(ell), rtol=0.02)
    assert np.all(mesh_vol < volume(ell))  # inscribed polyhedron


def test_volume_against_monte_carlo():
    rng = np.random.default_rng(5)
    mean = np.array([[10.0, 20.0, 30.0], [0.0, 0.0, 0.0]])
    cov = np.stack([COVS["rotated"], COVS["isotropic"]])
    ell = ellipsoids_from_covariance(mean, cov, 0.95)
    n = 200000
    r = ell.half_axes[:, :1]  # the largest semi-axis bounds the ellipsoid
    box = mean[None] + rng.uniform(-1.0, 1.0, size=(n, 2, 3)) * r[None]
    frac = inside(ell, box).mean(axis=0)
    mc = frac * (2.0 * r[:, 0]) ** 3
    se = np.sqrt(frac * (1 - frac) / n) * (2.0 * r[:, 0]) ** 3
    assert np.all(np.abs(mc - volume(ell)) < 4.0 * se + 1e-3 * volume(ell))


def test_points_broadcasting():
    rng = np.random.default_rng(6)
    ell = joint_ellipsoids(rng.normal(size=(50, 4, 3, 3)) * 10.0)
    pts = rng.normal(size=(7, 3)) * 10.0
    every = inside(ell, pts)
    assert every.shape == (7, 4, 3)
    assert every[2, 1, 0] == inside(ell, np.broadcast_to(pts[2], (4, 3, 3)))[1, 0]
    assert inside(ell, rng.normal(size=(5, 4, 3, 3))).shape == (5, 4, 3)


# ----------------------------------------------------------------------------------------------
# Segment tubes
# ----------------------------------------------------------------------------------------------

BONES = {
    "vertical": ([0.0, 0.0, 0.0], [0.0, 0.0, 300.0]),
    "vertical_down": ([10.0, 0.0, 500.0], [10.0, 0.0, 200.0]),
    "horizontal": ([0.0, 0.0, 1000.0], [0.0, 280.0, 1000.0]),
    "oblique": ([100.0, -200.0, 900.0], [300.0, -50.0, 700.0]),
}


def _bone_samples(rng, name, k=300):
    if name == "waisted":  # anti-correlated end points: sampled bones pivot about a point, an hourglass tube
        a0, b0 = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 300.0])
        a = a0 + rng.normal(size=(k, 3)) * 20.0
        b = b0 + rng.normal(size=(k, 3)) * [3.0, 3.0, 30.0]
        b[:, :2] -= 1.5 * a[:, :2]
        return a, b
    a0, b0 = (np.asarray(v) for v in BONES[name])
    a = a0 + rng.normal(size=(k, 3)) * [15.0, 25.0, 10.0]
    b = b0 + rng.normal(size=(k, 3)) * [30.0, 20.0, 25.0] + 0.5 * (a - a0)  # correlated end points
    return a, b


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
    a, b = _bone_samples(rng, name)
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
    a, b = _bone_samples(rng, "oblique")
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


# ----------------------------------------------------------------------------------------------
# Rigid-motion invariance
# ----------------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------------
# Compiled kernels (numba) against the numpy reference, and the combined entry point
# ----------------------------------------------------------------------------------------------

needs_numba = pytest.mark.skipif(compiled_kernels("auto") is None, reason="numba is not installed")
ELLIPSOID_FIELDS = ("center", "half_axes", "eigenvalues", "covariance")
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


def _assert_same_ellipsoids(fast, ref, scale):
    """Equal to rounding; axes compared where the eigenvalues are separated (else they are not unique)."""
    for field in ELLIPSOID_FIELDS:
        got, want = getattr(fast, field), getattr(ref, field)
        tol = scale**2 if field in ("eigenvalues", "covariance") else scale
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-10 * tol, err_msg=field)
    lam = ref.eigenvalues  # (rounding noise, e.g. of identical samples without a floor, has no axes)
    gap = np.min(np.abs(np.diff(lam, axis=-1)), axis=-1) > 1e-6 * np.maximum(lam[..., 0], scale**2)
    np.testing.assert_allclose(fast.rotation[gap], ref.rotation[gap], atol=1e-8)
    np.testing.assert_allclose(fast.quaternion_xyzw[gap], ref.quaternion_xyzw[gap], atol=1e-8)
    np.testing.assert_allclose(np.linalg.det(fast.rotation), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        Rotation.from_quat(fast.quaternion_xyzw.reshape(-1, 4)).as_matrix(),
        fast.rotation.reshape(-1, 3, 3),
        atol=1e-12,
    )
    assert np.all(fast.quaternion_xyzw[..., 3] >= 0.0)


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


def _forecast(rng, k=96, t=5, spread=20.0):
    """Samples ``(K, T, 22, 3)`` in mm around a random pose: joints 300 mm apart, end-point spreads
    from ``spread / 10`` to ``spread``."""
    rest = rng.normal(size=(22, 3)) * 300.0
    return rest + rng.normal(size=(k, t, 22, 3)) * rng.uniform(0.1, 1.0, (t, 22, 3)) * spread


def _degenerate_joint_samples(case, rng):
    """``(K, 4, 3)`` samples of four joints in awkward configurations."""
    base = np.array([300.0, -50.0, 1000.0])
    if case == "K1":
        return np.broadcast_to(base, (1, 4, 3)).copy()
    if case == "K2":
        return base + rng.normal(size=(2, 4, 3)) * 30
    if case == "identical":
        return np.broadcast_to(base, (50, 4, 3)).copy()
    if case == "coplanar":
        return base + (rng.normal(size=(200, 4, 3)) * [40.0, 10.0, 0.0]) @ ROT.T
    if case == "near_degenerate":
        return _gaussian(rng, COVS["near_degenerate"], 500)[:, None, :] + np.arange(4)[:, None] * 100.0
    if case == "diagonal_repeated":  # exactly axis-aligned, two equal variances
        return base + rng.choice([-1.0, 1.0], size=(64, 4, 3)) * [5.0, 5.0, 2.0]
    return base + rng.normal(size=(96, 4, 3)) * [30.0, 1e-3, 7.0]  # "tiny": far below the 1 mm^2 floor


@needs_numba
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize(
    "case", ["forecast", "K1", "K2", "identical", "coplanar", "near_degenerate", "diagonal_repeated", "tiny"]
)
def test_compiled_ellipsoids_match_numpy(case):
    rng = np.random.default_rng(30)
    x = _forecast(rng) if case == "forecast" else _degenerate_joint_samples(case, rng)
    scale = float(np.max(x.std(axis=0))) + 1.0
    for kwargs in ({}, {"shrinkage": 0.0, "floor_mm2": 0.0}, {"shrinkage": 0.5, "floor_mm2": 4.0}):
        fast = joint_ellipsoids(x, 0.9, backend="numba", **kwargs)
        _assert_same_ellipsoids(fast, joint_ellipsoids(x, 0.9, backend="numpy", **kwargs), scale)
        lapack = joint_ellipsoids(x, 0.9, solver="lapack", backend="numpy", **kwargs)
        np.testing.assert_allclose(fast.eigenvalues, lapack.eigenvalues, rtol=1e-9, atol=1e-10 * scale**2)
        np.testing.assert_allclose(fast.covariance, lapack.covariance, rtol=1e-9, atol=1e-10 * scale**2)


@needs_numba
@pytest.mark.filterwarnings("error")
def test_compiled_eigensolver_on_special_matrices():
    """Random, repeated, near-singular, zero and exactly diagonal spectra (as the numpy solver's test)."""
    a = _special_matrices(np.random.default_rng(1))
    mean = np.zeros((len(a), 3))
    fast = ellipsoids_from_covariance(mean, a, 0.9, floor_mm2=0.0, backend="numba")
    ref = ellipsoids_from_covariance(mean, a, 0.9, floor_mm2=0.0, backend="numpy")
    _assert_same_ellipsoids(fast, ref, np.abs(a).max(axis=(1, 2)).max())
    scale = np.abs(a).max(axis=(1, 2))[:, None, None] + 1e-300
    assert np.all(np.abs(fast.covariance - a) <= 1e-12 * scale + 1e-11 * np.max(scale))


@needs_numba
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("method", ["plane", "point"])
def test_compiled_tubes_match_numpy(method):
    rng = np.random.default_rng(31)
    segs = skeleton("h36m22").segments
    x = _forecast(rng, k=96, t=4)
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
    a, b = _bone_samples(rng, "oblique")  # the pairwise entry point takes the same kernels
    fast = segment_tubes(a[:, None], b[:, None], 0.95, method=method, backend="numba")
    _assert_same_tubes(
        fast, segment_tubes(a[:, None], b[:, None], 0.95, method=method, backend="numpy"), 50.0
    )


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=needs_numba)])
@pytest.mark.parametrize("method", ["plane", "point"])
def test_forecast_boundaries_equals_separate_calls(method, backend):
    rng = np.random.default_rng(32)
    segs = skeleton("h36m22").segments
    x = _forecast(rng, k=40, t=3)
    ell, tubes = forecast_boundaries(x, segs, 0.9, 6, method=method, backend=backend)
    assert ell.shape == (3, 22) and tubes.shape == (3, len(segs))
    _assert_same_ellipsoids(ell, joint_ellipsoids(x, 0.9, backend="numpy"), 20.0)
    _assert_same_tubes(tubes, skeleton_tubes(x, segs, 0.9, 6, method=method, backend="numpy"), 20.0)


def test_backend_selection(monkeypatch):
    assert compiled_kernels("numpy") is None
    with pytest.raises(ValueError, match="backend"):
        joint_ellipsoids(np.zeros((4, 1, 3)), backend="fortran")
    # without numba, "auto" falls back to numpy and "numba" says what is missing
    monkeypatch.setattr(ellipsoid_module, "_import_kernels", lambda: None)
    x = np.random.default_rng(33).normal(size=(10, 2, 3))
    assert joint_ellipsoids(x, backend="auto").covariance.shape == (2, 3, 3)
    with pytest.raises(ImportError, match="numba"):
        joint_ellipsoids(x, backend="numba")
