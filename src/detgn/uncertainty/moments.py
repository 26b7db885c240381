"""Sample moments of joints and bones, shared by the joint ellipsoids and the segment tubes.

Both boundaries are built from second moments of the ``K`` forecast samples (``K = M x S``): the joint
ellipsoids (:mod:`detgn.uncertainty.ellipsoid`, paper Eq. 5-7) from each joint's mean and covariance,
the ``"point"`` segment tubes (:mod:`detgn.uncertainty.segment`, Eq. 11-13) from the covariances of a
bone's two end points and their cross-covariance ``C_ab``. This module computes them, once for both
where a forecast needs both (:func:`detgn.uncertainty.segment.forecast_boundaries`):

- :func:`joint_moments`: means ``(N, 3)`` and covariance entries of ``N`` point sets;
- :func:`skeleton_moments`: the joints' covariance entries and the bones' ``C_ab`` of a skeleton;
- :func:`cross_moments`: ``C_ab`` of two paired point sets;
- :func:`covariance_entries` and :func:`covariance_from_entries`: between ``(N, 3, 3)`` matrices (e.g. a
  predicted covariance) and the entry layout.

Conventions. Covariances are unbiased (divisor ``K - 1``; all zero for ``K = 1``) and raw: the repair
(shrinkage and eigenvalue floor) is applied by the builders. A symmetric 3x3 covariance is passed as its
6 *entries* ``(00, 01, 02, 11, 12, 22)``, each an array ``(N,)``, the layout that the builders and the
compiled kernels read. Units are the samples' (millimetres in detgn): means in mm, covariances in mm^2.

Backends: ``kernels`` is the compiled module of :func:`detgn.uncertainty.ellipsoid.compiled_kernels`
(numba), or ``None`` for the numpy code, which is the reference; the two agree to rounding.
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

__all__ = [
    "covariance_entries",
    "covariance_from_entries",
    "cross_moments",
    "joint_moments",
    "samples_last",
    "skeleton_moments",
]

_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the matrix element of each entry
_FULL = (0, 1, 2, 1, 3, 4, 2, 4, 5)  # the entry of each 3x3 element, row by row


def covariance_entries(cov: np.ndarray) -> tuple[np.ndarray, ...]:
    """The 6 entries ``(00, 01, 02, 11, 12, 22)``, each ``(N,)``, of symmetric matrices ``(N, 3, 3)``
    (the upper triangle; views, not copies)."""
    return tuple(cov[:, i, j] for i, j in _UPPER)


def covariance_from_entries(entries: tuple[np.ndarray, ...]) -> np.ndarray:
    """The symmetric matrices ``(N, 3, 3)`` of 6 entries ``(00, 01, 02, 11, 12, 22)``, each ``(N,)``."""
    return np.stack([entries[e] for e in _FULL], -1).reshape(-1, 3, 3)


def samples_last(x: np.ndarray) -> np.ndarray:
    """``(K, *S, 3)`` samples as a contiguous ``(*S, 3, K)`` copy: each coordinate's samples in one
    contiguous row, the layout that the compiled kernels (and the tubes' plane method) read."""
    return np.ascontiguousarray(np.moveaxis(x, 0, -1))


def cross_moments(fa: np.ndarray, fb: np.ndarray) -> np.ndarray:
    """``sum_k a_k b_k^T / (K - 1)`` ``(N, 3, 3)`` of centred samples flattened to ``(K, 3N)``
    (x0 y0 z0 x1 ...), from column products at offsets 0, +-1, +-2: no copies of the samples.

    With ``fb is fa`` (a covariance) the products below the diagonal are those above it.
    """
    k = fa.shape[0]

    def dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.einsum("kn,kn->n", x, y, optimize=False)

    d0 = dot(fa, fb)  # (xx, yy, zz)
    p1 = dot(fa[:, :-1], fb[:, 1:])  # (xy, yz, .)
    p2 = dot(fa[:, :-2], fb[:, 2:])[0::3]  # xz
    if fb is fa:
        m1, m2 = p1, p2
    else:
        m1 = dot(fa[:, 1:], fb[:, :-1])  # (yx, zy, .)
        m2 = dot(fa[:, 2:], fb[:, :-2])[0::3]  # zx
    out = np.empty((fa.shape[1] // 3, 3, 3))
    out[:, 0, 0], out[:, 1, 1], out[:, 2, 2] = d0[0::3], d0[1::3], d0[2::3]
    out[:, 0, 1], out[:, 1, 2], out[:, 0, 2] = p1[0::3], p1[1::3], p2
    out[:, 1, 0], out[:, 2, 1], out[:, 2, 0] = m1[0::3], m1[1::3], m2
    return out * (1.0 / max(k - 1, 1))


def joint_moments(
    x: np.ndarray, kernels: ModuleType | None, xt: np.ndarray | None = None
) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """Means and covariance entries of ``N`` point sets (joints x horizons), Eq. 5's ``mu`` and ``Sigma``.

    Args:
        x: ``(K, N, 3)`` samples, mm.
        kernels: the compiled kernels, or ``None`` for numpy.
        xt: ``samples_last(x)`` if already made (any shape ``(..., 3, K)`` with ``N`` rows); only read
            with ``kernels``.
    Returns:
        means ``(N, 3)`` mm and the 6 unbiased covariance entries ``(00, 01, 02, 11, 12, 22)``, each
        ``(N,)`` mm^2.
    """
    k = x.shape[0]
    if kernels is None:
        mean = x.mean(axis=0)
        flat = (x - mean).reshape(k, -1)  # (K, 3N): x0 y0 z0 x1 y1 z1 ...
        return mean, covariance_entries(cross_moments(flat, flat))
    if xt is None:
        xt = samples_last(x)
    mean, cov = kernels.joint_moments(xt.reshape(-1, 3, k))
    return mean, tuple(cov)


def skeleton_moments(
    x: np.ndarray,
    mean: np.ndarray,
    pairs: np.ndarray,
    kernels: ModuleType | None,
    xt: np.ndarray | None = None,
    entries: tuple[np.ndarray, ...] | None = None,
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """The joints' covariance entries and the bones' end-point cross-covariances of a skeleton's samples.

    Args:
        x: ``(K, B, J, 3)`` joint samples, mm; mean: ``(B, J, 3)`` their means.
        pairs: ``(S, 2)`` the bones' ``(parent, child)`` joint indices.
        kernels: the compiled kernels, or ``None`` for numpy (all joint (cross-)covariances of each
            batch element in one BLAS call).
        xt: ``samples_last(x)`` ``(B, J, 3, K)`` if already made; only read with ``kernels``.
        entries: the joints' covariance entries if already known (as :func:`joint_moments` returns
            them); returned as given.
    Returns:
        the joints' 6 covariance entries, each ``(B * J,)`` mm^2, and the bones' ``C_ab`` ``(B * S, 3, 3)``
        mm^2, both unbiased.
    """
    k, n_joints = x.shape[0], x.shape[2]
    if kernels is not None:
        if xt is None:
            xt = samples_last(x)
        if entries is None:
            entries = tuple(kernels.joint_moments(xt.reshape(-1, 3, k))[1])
        return entries, kernels.bone_cross_moments(xt, mean, pairs)
    xc = (x - mean).reshape(k, -1, 3 * n_joints)
    # all joint (cross-)covariances per batch element in one BLAS call: (B, 3J, 3J)
    full = np.matmul(xc.transpose(1, 2, 0), xc.transpose(1, 0, 2)) * (1.0 / max(k - 1, 1))
    full = full.reshape(-1, n_joints, 3, n_joints, 3)
    if entries is None:  # the diagonal blocks are the joints' covariances
        jj = np.arange(n_joints)
        entries = covariance_entries(full[:, jj, :, jj].transpose(1, 0, 2, 3).reshape(-1, 3, 3))
    cab = full[:, pairs[:, 0], :, pairs[:, 1]].transpose(1, 0, 2, 3).reshape(-1, 3, 3)
    return entries, cab
