"""Sample moments shared by ellipsoids and tubes (:mod:`detgn.uncertainty.moments`), against np.cov."""

import numpy as np
import pytest

from detgn.skeleton import skeleton
from detgn.uncertainty.ellipsoid import compiled_kernels
from detgn.uncertainty.moments import (
    covariance_entries,
    covariance_from_entries,
    cross_moments,
    joint_moments,
    samples_last,
    skeleton_moments,
)

BACKENDS = [
    "numpy",
    pytest.param("numba", marks=pytest.mark.skipif(compiled_kernels("auto") is None, reason="no numba")),
]


def _samples(k=40, batch=3, joints=22, seed=0):
    """``(K, B, J, 3)`` mm: joints ~300 mm apart, correlated spreads of 5-30 mm."""
    rng = np.random.default_rng(seed)
    rest = rng.normal(size=(batch, joints, 3)) * 300.0
    x = rest + rng.normal(size=(k, batch, joints, 3)) * rng.uniform(5.0, 30.0, (batch, joints, 3))
    return x + 0.5 * np.roll(x - rest, 1, axis=2)  # neighbouring joints correlated


def test_entries_round_trip():
    a = np.random.default_rng(1).normal(size=(7, 3, 3))
    a = a + a.transpose(0, 2, 1)
    entries = covariance_entries(a)
    assert len(entries) == 6 and entries[2].shape == (7,)
    np.testing.assert_array_equal(covariance_from_entries(entries), a)


@pytest.mark.parametrize("backend", BACKENDS)
def test_joint_moments_against_numpy_cov(backend):
    x = _samples().reshape(40, -1, 3)
    mean, entries = joint_moments(x, compiled_kernels(backend))
    cov = covariance_from_entries(entries)
    np.testing.assert_allclose(mean, x.mean(axis=0), rtol=1e-12)
    for n in (0, 17, 65):
        np.testing.assert_allclose(cov[n], np.cov(x[:, n].T), rtol=1e-9, atol=1e-9)
    one = joint_moments(x[:1], compiled_kernels(backend))[1]  # K = 1: no spread
    assert all(np.all(e == 0.0) for e in one)


def test_cross_moments_against_numpy_cov():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(50, 4, 3)) * 10.0
    b = 0.7 * a + rng.normal(size=(50, 4, 3))
    fa, fb = ((v - v.mean(axis=0)).reshape(50, -1) for v in (a, b))
    cab, caa = cross_moments(fa, fb), cross_moments(fa, fa)
    for n in range(4):
        full = np.cov(np.concatenate([a[:, n], b[:, n]], axis=1).T)  # (6, 6): [[C_aa, C_ab], [C_ba, C_bb]]
        np.testing.assert_allclose(cab[n], full[:3, 3:], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(caa[n], full[:3, :3], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_skeleton_moments_are_the_joint_and_bone_blocks(backend):
    x = _samples()
    pairs = np.asarray(skeleton("h36m22").segments, dtype=np.int64)
    kernels = compiled_kernels(backend)
    mean = x.mean(axis=0)
    entries, cab = skeleton_moments(x, mean, pairs, kernels, samples_last(x) if kernels else None)
    _, joint = joint_moments(x.reshape(40, -1, 3), None)
    for got, want in zip(entries, joint, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    cab = cab.reshape(3, len(pairs), 3, 3)
    for t, s in [(0, 0), (1, 7), (2, len(pairs) - 1)]:
        a, b = x[:, t, pairs[s, 0]], x[:, t, pairs[s, 1]]
        full = np.cov(np.concatenate([a, b], axis=1).T)
        np.testing.assert_allclose(cab[t, s], full[:3, 3:], rtol=1e-9, atol=1e-9)
    given = tuple(e + 1.0 for e in joint)  # known entries are passed through
    assert skeleton_moments(x, mean, pairs, kernels, None, given)[0] is given
