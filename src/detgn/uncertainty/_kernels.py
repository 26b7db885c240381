"""Compiled (numba) twins of the hot loops of :mod:`detgn.uncertainty.moments`,
:mod:`detgn.uncertainty.ellipsoid` and :mod:`detgn.uncertainty.segment`.

Each kernel computes what the numpy function it names computes, with the same formulas and branch
decisions, in plain loops without temporary arrays; results agree with the numpy path to rounding
(``tests/uncertainty/``: test_moments, test_ellipsoid, test_segment). The numpy functions stay the
reference and the fallback where numba is not installed. Import this module only through
:func:`detgn.uncertainty.ellipsoid.compiled_kernels` (it imports numba, which is slow to import).

The kernels compile on their first use on a machine and are cached on disk (``cache=True``, in this
package's ``__pycache__``); later processes only load them (first-call cost: docs/UNCERTAINTY.md,
"Speed"). ``error_model="numpy"`` gives IEEE division (inf/NaN, no exception) like numpy.
Single-threaded: the calling process decides about cores.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_jit = numba.njit(cache=True, error_model="numpy", nogil=True)
# sums over samples may be reassociated (and multiply-adds fused) so that LLVM vectorises them; this
# changes only the rounding of the sums (~1e-16 relative), not their terms
_jit_sums = numba.njit(cache=True, error_model="numpy", nogil=True, fastmath={"reassoc", "contract"})
# inlined into the caller at numba's level, which lets LLVM vectorise the caller's loop over samples
_jit_sums_inline = numba.njit(
    cache=True, error_model="numpy", nogil=True, fastmath={"reassoc", "contract"}, inline="always"
)


@_jit_sums
def joint_moments(xt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Twin of ``moments.joint_moments``: means ``(N, 3)`` and covariance entries ``(6, N)``
    (00, 01, 02, 11, 12, 22; divisor ``K - 1``) of samples ``xt (N, 3, K)`` (samples last, contiguous);
    two passes (mean, then centred products), like numpy."""
    n, k = xt.shape[0], xt.shape[2]
    mean = np.empty((n, 3))
    cov = np.empty((6, n))
    inv = 1.0 / max(k - 1, 1)
    for i in range(n):
        x0, x1, x2 = xt[i, 0], xt[i, 1], xt[i, 2]
        m0 = m1 = m2 = 0.0
        for kk in range(k):
            m0 += x0[kk]
            m1 += x1[kk]
            m2 += x2[kk]
        m0, m1, m2 = m0 / k, m1 / k, m2 / k
        s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        for kk in range(k):
            d0, d1, d2 = x0[kk] - m0, x1[kk] - m1, x2[kk] - m2
            s00 += d0 * d0
            s01 += d0 * d1
            s02 += d0 * d2
            s11 += d1 * d1
            s12 += d1 * d2
            s22 += d2 * d2
        mean[i, 0], mean[i, 1], mean[i, 2] = m0, m1, m2
        cov[0, i], cov[1, i], cov[2, i] = s00 * inv, s01 * inv, s02 * inv
        cov[3, i], cov[4, i], cov[5, i] = s11 * inv, s12 * inv, s22 * inv
    return mean, cov


@_jit_sums
def bone_cross_moments(xt: np.ndarray, mean: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``C_ab = sum_k (a_k - a_bar)(b_k - b_bar)^T / (K - 1)`` ``(B * S, 3, 3)`` for the bones
    ``pairs (S, 2)`` of ``xt (B, J, 3, K)`` with joint means ``mean (B, J, 3)``: the off-diagonal
    blocks of the full covariance that ``moments.skeleton_moments`` takes from BLAS."""
    nb, k = xt.shape[0], xt.shape[3]
    ns = pairs.shape[0]
    out = np.empty((nb * ns, 3, 3))
    inv = 1.0 / max(k - 1, 1)
    for b in range(nb):
        for s in range(ns):
            ja, jb = pairs[s, 0], pairs[s, 1]
            for i in range(3):
                xa, ma = xt[b, ja, i], mean[b, ja, i]
                for j in range(3):
                    xb, mb = xt[b, jb, j], mean[b, jb, j]
                    acc = 0.0
                    for kk in range(k):
                        acc += (xa[kk] - ma) * (xb[kk] - mb)
                    out[b * ns + s, i, j] = acc * inv
    return out


@_jit_sums_inline
def _plane_z(
    xa: np.ndarray, xb: np.ndarray, kk: int, e: tuple[float, ...], ref: tuple[float, float, float],
    length: float, min_axial: float, tilt: float,
) -> tuple[float, float, float, float]:  # fmt: skip
    """Sample ``kk``'s ``(c_2, c_3, g_2, g_3)``, as ``segment._plane_samples``, from its start and end
    points ``xa, xb (3, K)``; ``e`` = the frame's entries row by row, ``ref`` = ``E^T a_bar``."""
    a0, a1, a2 = xa[0, kk], xa[1, kk], xa[2, kk]
    b0, b1, b2 = xb[0, kk], xb[1, kk], xb[2, kk]
    ax_a, ax_b = e[0] * a0 + e[3] * a1 + e[6] * a2, e[0] * b0 + e[3] * b1 + e[6] * b2
    ua2, ua3 = e[1] * a0 + e[4] * a1 + e[7] * a2, e[2] * a0 + e[5] * a1 + e[8] * a2
    d1 = ax_b - ax_a  # delta_1
    del2 = e[1] * b0 + e[4] * b1 + e[7] * b2 - ua2  # delta_23
    del3 = e[2] * b0 + e[5] * b1 + e[8] * b2 - ua3
    al1, al2, al3 = ax_a - ref[0], ua2 - ref[1], ua3 - ref[2]  # alpha_1, alpha_23
    ok = (del2 * del2 + del3 * del3) * tilt < d1 * d1 and d1 > min_axial * length
    # selects, not branches (so the loop vectorises); the fallback is the sample's point at s
    inv = 1.0 / d1 if ok else 0.0
    s2, s3 = del2 * inv, del3 * inv
    return al2 - al1 * s2, al3 - al1 * s3, s2 * length if ok else del2, s3 * length if ok else del3


@_jit_sums
def plane_moments(
    xt: np.ndarray, pairs: np.ndarray, frame: np.ndarray, a_bar: np.ndarray, length: np.ndarray,
    min_axial: float, tilt: float,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Twin of ``segment._plane_moments``: mean ``(N, 4)`` and covariance ``(N, 4, 4)`` (divisor
    ``K - 1``) of ``z = (c_2, c_3, g_2, g_3)`` for the ``N = B * S`` tubes of the bones ``pairs (S, 2)``
    of ``xt (B, J, 3, K)``; frame ``(N, 3, 3)``, a_bar ``(N, 3)``, length ``(N,)``; guard constants
    ``min_axial`` and ``tilt`` as ``segment._MIN_AXIAL`` and ``segment._TILT``. Two passes over the
    samples (mean, then centred products); ``z`` is recomputed in the second, cheaper than storing it."""
    nb, k = xt.shape[0], xt.shape[3]
    ns = pairs.shape[0]
    z_bar = np.empty((nb * ns, 4))
    m4 = np.empty((nb * ns, 4, 4))
    inv = 1.0 / max(k - 1, 1)
    for b in range(nb):
        for s in range(ns):
            n = b * ns + s
            xa, xb = xt[b, pairs[s, 0]], xt[b, pairs[s, 1]]
            f, a = frame[n], a_bar[n]
            e = (f[0, 0], f[0, 1], f[0, 2], f[1, 0], f[1, 1], f[1, 2], f[2, 0], f[2, 1], f[2, 2])
            ref = (
                e[0] * a[0] + e[3] * a[1] + e[6] * a[2],
                e[1] * a[0] + e[4] * a[1] + e[7] * a[2],
                e[2] * a[0] + e[5] * a[1] + e[8] * a[2],
            )
            ln = length[n]
            m0 = m1 = m2 = m3 = 0.0
            for kk in range(k):
                z0, z1, z2, z3 = _plane_z(xa, xb, kk, e, ref, ln, min_axial, tilt)
                m0 += z0
                m1 += z1
                m2 += z2
                m3 += z3
            m0, m1, m2, m3 = m0 / k, m1 / k, m2 / k, m3 / k
            s00 = s01 = s02 = s03 = s11 = s12 = s13 = s22 = s23 = s33 = 0.0
            for kk in range(k):
                z0, z1, z2, z3 = _plane_z(xa, xb, kk, e, ref, ln, min_axial, tilt)
                z0, z1, z2, z3 = z0 - m0, z1 - m1, z2 - m2, z3 - m3
                s00 += z0 * z0
                s01 += z0 * z1
                s02 += z0 * z2
                s03 += z0 * z3
                s11 += z1 * z1
                s12 += z1 * z2
                s13 += z1 * z3
                s22 += z2 * z2
                s23 += z2 * z3
                s33 += z3 * z3
            z_bar[n, 0], z_bar[n, 1], z_bar[n, 2], z_bar[n, 3] = m0, m1, m2, m3
            sums = (s00, s01, s02, s03, s11, s12, s13, s22, s23, s33)
            q = 0
            for i in range(4):
                for j in range(i, 4):
                    m4[n, i, j] = m4[n, j, i] = sums[q] * inv
                    q += 1
    return z_bar, m4


@_jit
def _cross(u0: float, u1: float, u2: float, v0: float, v1: float, v2: float) -> tuple[float, float, float]:
    return u1 * v2 - u2 * v1, u2 * v0 - u0 * v2, u0 * v1 - u1 * v0


@_jit
def _sym_mv(
    a00: float, a01: float, a02: float, a11: float, a12: float, a22: float, u0: float, u1: float, u2: float
) -> tuple[float, float, float]:
    """``A u`` for the symmetric 3x3 ``A`` with upper entries ``a``."""
    return a00 * u0 + a01 * u1 + a02 * u2, a01 * u0 + a11 * u1 + a12 * u2, a02 * u0 + a12 * u1 + a22 * u2


@_jit
def _safe(x: float) -> float:
    return x if x > 0.0 else 1.0


@_jit
def _eigh3_one(
    e00: float, e01: float, e02: float, e11: float, e12: float, e22: float, vals: np.ndarray, vecs: np.ndarray
) -> None:
    """Twin of ``ellipsoid._eigh3_analytic`` (D. Eberly's closed form) for one matrix: eigenvalues
    ``vals (3,)`` descending and right-handed eigenvector columns ``vecs (3, 3)``, written in place."""
    third = 1.0 / 3.0
    scale = max(abs(e00), abs(e01), abs(e02), abs(e11), abs(e12), abs(e22))
    sc = _safe(scale)
    a00, a01, a02 = e00 / sc, e01 / sc, e02 / sc
    a11, a12, a22 = e11 / sc, e12 / sc, e22 / sc
    if a01 == 0.0 and a02 == 0.0 and a12 == 0.0:
        # exactly diagonal: eigenvalues the (unscaled) diagonal, stable descending sort, axes the basis
        dg = (e00, e11, e22)
        o0, o1, o2 = 0, 1, 2
        parity = 1.0
        if dg[o0] < dg[o1]:
            o0, o1, parity = o1, o0, -parity
        if dg[o1] < dg[o2]:
            o1, o2, parity = o2, o1, -parity
        if dg[o0] < dg[o1]:
            o0, o1, parity = o1, o0, -parity
        vals[0], vals[1], vals[2] = dg[o0], dg[o1], dg[o2]
        vecs[:] = 0.0
        vecs[o0, 0] = 1.0
        vecs[o1, 1] = 1.0
        vecs[o2, 2] = parity  # det = +1
        return
    q = (a00 + a11 + a22) / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0)
    ps = _safe(p)
    c00, c01, c02, c11, c12, c22 = b00 / ps, a01 / ps, a02 / ps, b11 / ps, a12 / ps, b22 / ps
    half_det = 0.5 * (
        c00 * (c11 * c22 - c12 * c12) - c01 * (c01 * c22 - c12 * c02) + c02 * (c01 * c12 - c11 * c02)
    )
    angle = math.acos(min(max(half_det, -1.0), 1.0)) * third
    ev0 = q + p * (2.0 * math.cos(angle))
    ev1 = q + p * (2.0 * math.cos(angle + 4.0 * math.pi / 3.0))
    ev2 = q + p * (2.0 * math.cos(angle + 2.0 * math.pi / 3.0))
    first_is_max = half_det >= 0.0
    lam = ev0 if first_is_max else ev2
    # 1) the best-conditioned cross product of two rows of A - lam I
    r00, r11, r22 = a00 - lam, a11 - lam, a22 - lam
    x0, x1, x2 = _cross(r00, a01, a02, a01, r11, a12)
    y0, y1, y2 = _cross(r00, a01, a02, a02, a12, r22)
    z0, z1, z2 = _cross(a01, r11, a12, a02, a12, r22)
    dx, dy, dz = x0 * x0 + x1 * x1 + x2 * x2, y0 * y0 + y1 * y1 + y2 * y2, z0 * z0 + z1 * z1 + z2 * z2
    w0, w1, w2, dmax = x0, x1, x2, dx
    if dy > dmax:
        w0, w1, w2, dmax = y0, y1, y2, dy
    if dz > dmax:
        w0, w1, w2, dmax = z0, z1, z2, dz
    rn = math.sqrt(_safe(dmax))
    w0, w1, w2 = w0 / rn, w1 / rn, w2 / rn
    if not dmax > 0.0:
        w0 = 1.0
    # 2) the middle eigenvector in an orthonormal basis u, v of w's complement
    if abs(w0) > abs(w1):
        n0 = 1.0 / math.sqrt(_safe(w0 * w0 + w2 * w2))
        u0, u1, u2 = -w2 * n0, 0.0, w0 * n0
    else:
        n1 = 1.0 / math.sqrt(_safe(w1 * w1 + w2 * w2))
        u0, u1, u2 = 0.0, w2 * n1, -w1 * n1
    v0, v1, v2 = _cross(w0, w1, w2, u0, u1, u2)
    au0, au1, au2 = _sym_mv(a00, a01, a02, a11, a12, a22, u0, u1, u2)
    av0, av1, av2 = _sym_mv(a00, a01, a02, a11, a12, a22, v0, v1, v2)
    m00 = u0 * au0 + u1 * au1 + u2 * au2 - ev1
    m01 = u0 * av0 + u1 * av1 + u2 * av2
    m11 = v0 * av0 + v1 * av1 + v2 * av2 - ev1
    if abs(m00) >= abs(m11):
        xx, yy = m00, m01
    else:
        xx, yy = m01, m11
    norm = math.hypot(xx, yy)
    if norm > 0.0:
        inv = 1.0 / norm
        cy, cx = yy * inv, xx * inv
    else:
        cy, cx = 1.0, 0.0
    f0, f1, f2 = cy * u0 - cx * v0, cy * u1 - cx * v1, cy * u2 - cx * v2
    # 3) the third by a cross product; columns (e_max, e_mid, -e_min), det = +1
    t0, t1, t2 = _cross(f0, f1, f2, w0, w1, w2)
    if first_is_max:
        vecs[0, 0], vecs[1, 0], vecs[2, 0] = w0, w1, w2
        vecs[0, 2], vecs[1, 2], vecs[2, 2] = -t0, -t1, -t2
    else:
        vecs[0, 0], vecs[1, 0], vecs[2, 0] = -t0, -t1, -t2
        vecs[0, 2], vecs[1, 2], vecs[2, 2] = -w0, -w1, -w2
    vecs[0, 1], vecs[1, 1], vecs[2, 1] = f0, f1, f2
    for j in range(3):  # Rayleigh quotients
        g0, g1, g2 = vecs[0, j], vecs[1, j], vecs[2, j]
        ag0, ag1, ag2 = _sym_mv(a00, a01, a02, a11, a12, a22, g0, g1, g2)
        vals[j] = (g0 * ag0 + g1 * ag1 + g2 * ag2) * scale


@_jit
def _quaternion_one(r: np.ndarray, q: np.ndarray) -> None:
    """Twin of ``ellipsoid.rotation_to_quaternion_xyzw`` (Shepperd) for one rotation ``r (3, 3)``:
    ``q (4,)`` = (x, y, z, w), ``w >= 0``, written in place."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
        r[0, 0], r[0, 1], r[0, 2], r[1, 0], r[1, 1], r[1, 2], r[2, 0], r[2, 1], r[2, 2]
    )  # fmt: skip
    diag = (1.0 + r00 - r11 - r22, 1.0 - r00 + r11 - r22, 1.0 - r00 - r11 + r22, 1.0 + r00 + r11 + r22)
    i = 0
    for j in range(1, 4):
        if diag[j] > diag[i]:
            i = j
    if i == 0:  # the row i of 4 q q^T
        q[0], q[1], q[2], q[3] = diag[0], r01 + r10, r02 + r20, r21 - r12
    elif i == 1:
        q[0], q[1], q[2], q[3] = r01 + r10, diag[1], r12 + r21, r02 - r20
    elif i == 2:
        q[0], q[1], q[2], q[3] = r02 + r20, r12 + r21, diag[2], r10 - r01
    else:
        q[0], q[1], q[2], q[3] = r21 - r12, r02 - r20, r10 - r01, diag[3]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    sign = -1.0 if q[3] / norm < 0.0 else 1.0
    for j in range(4):
        q[j] = q[j] / norm * sign


@_jit
def ellipsoid_arrays(
    cov6: np.ndarray, weight: float, floor_mm2: float, chi2: float, rel_floor: float, abs_floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Twin of the numeric part of ``ellipsoid.ellipsoids_from_moments`` (solver ``"analytic"``): from raw
    covariance entries ``cov6 (6, N)`` (00, 01, 02, 11, 12, 22), the shrinkage toward ``tr / 3 I`` with
    ``weight``, the eigen-decomposition, the eigenvalue floor, and the ellipsoid: half-axes ``(N, 3)``,
    rotation ``(N, 3, 3)``, quaternion ``(N, 4)``, eigenvalues ``(N, 3)``, covariance ``(N, 3, 3)``."""
    n_mat = cov6.shape[1]
    half = np.empty((n_mat, 3))
    vecs = np.empty((n_mat, 3, 3))
    quat = np.empty((n_mat, 4))
    vals = np.empty((n_mat, 3))
    cov = np.empty((n_mat, 3, 3))
    keep = 1.0 - weight
    for n in range(n_mat):
        s00, s01, s02, s11, s12, s22 = cov6[0, n], cov6[1, n], cov6[2, n], cov6[3, n], cov6[4, n], cov6[5, n]
        if weight > 0.0:
            tau = (s00 + s11 + s22) / 3.0
            s00, s11, s22 = keep * s00 + weight * tau, keep * s11 + weight * tau, keep * s22 + weight * tau
            s01, s02, s12 = keep * s01, keep * s02, keep * s12
        lam, v = vals[n], vecs[n]
        _eigh3_one(s00, s01, s02, s11, s12, s22, lam, v)
        floor = max(max(rel_floor * lam[0], floor_mm2), abs_floor)
        for j in range(3):
            lam[j] = max(lam[j], floor)
            half[n, j] = math.sqrt(chi2 * lam[j])
        for i in range(3):
            for j in range(3):
                cov[n, i, j] = (
                    v[i, 0] * lam[0] * v[j, 0] + v[i, 1] * lam[1] * v[j, 1] + v[i, 2] * lam[2] * v[j, 2]
                )
        _quaternion_one(v, quat[n])
    return half, vecs, quat, vals, cov


@_jit
def tube_stations(
    coef: np.ndarray, mean_coef: np.ndarray, a_bar: np.ndarray, b_bar: np.ndarray, frame: np.ndarray,
    stations: np.ndarray, weight: float, floor: float, chi2: float, rel_floor: float, abs_floor: float,
    off_axis: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Twin of ``segment._stations`` (``segment.section_covariance`` at each station): centres ``(N, Q, 3)``,
    repaired covariances ``(N, Q, 2, 2)``, half-axes ``(N, Q, 2)`` and axes ``(N, Q, 2, 3)`` of the
    tubes with ``cov_coef (N, 3, 3)`` and ``mean_coef (N, 2, 2)`` (added to the centres if
    ``off_axis``) at ``stations (Q,)``."""
    n_tubes, n_st = coef.shape[0], stations.shape[0]
    centers = np.empty((n_tubes, n_st, 3))
    covs = np.empty((n_tubes, n_st, 2, 2))
    half = np.empty((n_tubes, n_st, 2))
    axes = np.empty((n_tubes, n_st, 2, 3))
    keep = 1.0 - weight
    fl = max(floor, abs_floor)
    for n in range(n_tubes):
        c = coef[n]
        for q in range(n_st):
            s = stations[q]
            r00 = c[0, 0] + s * (c[0, 1] + s * c[0, 2])  # Eq. 13
            r01 = c[1, 0] + s * (c[1, 1] + s * c[1, 2])
            r11 = c[2, 0] + s * (c[2, 1] + s * c[2, 2])
            mid = 0.5 * (r00 + r11)
            h = (0.5 * keep) * (r00 - r11)
            off = keep * r01
            rad = math.sqrt(h * h + off * off)
            lam1, lam2 = mid + rad, mid - rad
            f = max(rel_floor * lam1, fl)
            l1, l2 = max(lam1, f), max(lam2, f)
            k = (l1 - l2) / max(2.0 * rad, 1e-300)
            m2 = 0.5 * (l1 + l2)
            kh = k * h
            covs[n, q, 0, 0], covs[n, q, 0, 1], covs[n, q, 1, 0], covs[n, q, 1, 1] = (
                m2 + kh,
                k * off,
                k * off,
                m2 - kh,
            )
            half[n, q, 0], half[n, q, 1] = math.sqrt(chi2 * l1), math.sqrt(chi2 * l2)
            c2 = h / rad if rad > 0.0 else 1.0
            ca = math.sqrt(max(0.5 * (1.0 + c2), 0.0))
            sa = math.copysign(math.sqrt(max(0.5 * (1.0 - c2), 0.0)), off)
            mu0 = mean_coef[n, 0, 0] + s * mean_coef[n, 1, 0]
            mu1 = mean_coef[n, 0, 1] + s * mean_coef[n, 1, 1]
            for i in range(3):
                e2, e3 = frame[n, i, 1], frame[n, i, 2]
                ci = a_bar[n, i] + s * (b_bar[n, i] - a_bar[n, i])
                if off_axis:
                    ci = ci + mu0 * e2 + mu1 * e3
                centers[n, q, i] = ci
                axes[n, q, 0, i] = ca * e2 + sa * e3
                axes[n, q, 1, i] = ca * e3 - sa * e2
    return centers, covs, half, axes


@_jit_sums
def energy_terms(xt: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Twin of ``calibration.energy_score`` before its averaging: per unit the energy score
    ``mean_k ||x_k - y|| - 0.5 mean_{k != l} ||x_k - x_l||`` (``(N,)``) of samples ``xt (N, 3, K)``
    (samples last, contiguous) and targets ``(N, 3)``; all ``K (K - 1) / 2`` pairs."""
    n, k = xt.shape[0], xt.shape[2]
    out = np.empty(n)
    for i in range(n):
        x0, x1, x2 = xt[i, 0], xt[i, 1], xt[i, 2]
        y0, y1, y2 = target[i, 0], target[i, 1], target[i, 2]
        first = 0.0
        pair = 0.0
        for a in range(k):
            d0, d1, d2 = x0[a] - y0, x1[a] - y1, x2[a] - y2
            first += math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            for b in range(a + 1, k):
                e0, e1, e2 = x0[a] - x0[b], x1[a] - x1[b], x2[a] - x2[b]
                pair += math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        out[i] = first / k - pair / (k * (k - 1))  # 0.5 * 2 pair / (k (k - 1))
    return out
