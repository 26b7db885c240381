"""Joint ellipsoids (:mod:`detgn.uncertainty.ellipsoid`) against numeric oracles: Monte-Carlo coverage,
np.cov, LAPACK, degenerate samples, the mesh and the volume; the compiled kernels against numpy."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2 as chi2_dist

from detgn.uncertainty import ellipsoid as ellipsoid_module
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
from uncertainty.conftest import assert_same_ellipsoids, forecast_samples, needs_numba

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
    x = forecast_samples(rng) if case == "forecast" else _degenerate_joint_samples(case, rng)
    scale = float(np.max(x.std(axis=0))) + 1.0
    for kwargs in ({}, {"shrinkage": 0.0, "floor_mm2": 0.0}, {"shrinkage": 0.5, "floor_mm2": 4.0}):
        fast = joint_ellipsoids(x, 0.9, backend="numba", **kwargs)
        assert_same_ellipsoids(fast, joint_ellipsoids(x, 0.9, backend="numpy", **kwargs), scale)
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
    assert_same_ellipsoids(fast, ref, np.abs(a).max(axis=(1, 2)).max())
    scale = np.abs(a).max(axis=(1, 2))[:, None, None] + 1e-300
    assert np.all(np.abs(fast.covariance - a) <= 1e-12 * scale + 1e-11 * np.max(scale))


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
