"""Helpers of the uncertainty-geometry tests: sampled bones, the brute-force link-to-tube distance, and
the comparison of the compiled (numba) kernels with the numpy reference."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from detgn.uncertainty.ellipsoid import compiled_kernels
from detgn.uncertainty.segment import segment_tubes, tube_surface

BONES = {
    "vertical": ([0.0, 0.0, 0.0], [0.0, 0.0, 300.0]),
    "vertical_down": ([10.0, 0.0, 500.0], [10.0, 0.0, 200.0]),
    "horizontal": ([0.0, 0.0, 1000.0], [0.0, 280.0, 1000.0]),
    "oblique": ([100.0, -200.0, 900.0], [300.0, -50.0, 700.0]),
}


def bone_samples(rng, name, k=300):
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


def brute_distance(a, b, p0, p1, n_st=301, n_th=540, n_rings=40):
    """Dense boundary samples (rings at stations, filled end faces) and the exact point-segment distance."""
    dense = segment_tubes(a[:, None], b[:, None], 0.95, n_stations=n_st)
    rings = tube_surface(dense, n_th)[0]  # (Q, n_th, 3)
    r = np.linspace(0.0, 1.0, n_rings)[:, None, None]
    c = dense.centers[0]
    caps = [c[0] + r * (rings[0] - c[0]), c[-1] + r * (rings[-1] - c[-1])]
    pts = np.concatenate([rings.reshape(-1, 3)] + [x.reshape(-1, 3) for x in caps])
    d = p1 - p0
    t = np.clip((pts - p0) @ d / (d @ d), 0.0, 1.0)
    return np.sqrt(np.min(np.sum((pts - p0 - t[:, None] * d) ** 2, axis=1)))


needs_numba = pytest.mark.skipif(compiled_kernels("auto") is None, reason="numba is not installed")


ELLIPSOID_FIELDS = ("center", "half_axes", "eigenvalues", "covariance")


def assert_same_ellipsoids(fast, ref, scale):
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


def forecast_samples(rng, k=96, t=5, spread=20.0):
    """Samples ``(K, T, 22, 3)`` in mm around a random pose: joints 300 mm apart, end-point spreads
    from ``spread / 10`` to ``spread``."""
    rest = rng.normal(size=(22, 3)) * 300.0
    return rest + rng.normal(size=(k, t, 22, 3)) * rng.uniform(0.1, 1.0, (t, 22, 3)) * spread
