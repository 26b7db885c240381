"""Joint uncertainty ellipsoids from forecast samples (paper Sec. IV-A, Eq. 5-7).

For each joint and horizon, the ``K`` samples (``M x S`` MC-dropout samples of the ensemble) give
a mean and a 3x3 sample covariance ``Sigma``; the boundary at level ``p`` is the ellipsoid

    (x - mu)^T Sigma^-1 (x - mu) <= chi2_3(p)                                  (Mahalanobis form)

which holds the fraction ``p`` of a Gaussian's mass (in 3D, "1 sigma" holds only 19.9 %).

Note on the paper: its Eq. 5 divides the principal coordinates by the eigenvalues (variances)
where the standard deviations belong, and its Eq. 7 puts ``V Lambda^-1/2 V^T`` into a quadratic
form where ``V Lambda^-1 V^T = Sigma^-1`` belongs; both are dimensionally wrong. This module
implements the Mahalanobis form above; the surface follows the paper's (correct) Eq. 6.

Units are whatever the samples are in (millimetres in detgn): covariances in units^2, half-axes in
units, volumes in units^3. Everything is vectorised over any batch shape ``B`` (``(T, J)`` for a
forecast); there are no Python loops over joints or horizons.

Covariance repair (small or degenerate sample sets). The unbiased sample covariance ``S`` (divisor
``K - 1``; ``S = 0`` for ``K = 1``) is singular for ``K < 4``, identical or coplanar samples. It is
repaired in two steps, which never fail and never produce NaN:

1. Shrinkage toward the scaled identity ``tau I``, ``tau = tr(S) / 3`` (the mean variance):
   ``S_w = (1 - w) S + w tau I``. The default weight ``w = d / (K - 1 + d)`` (``d = 3``) is the
   posterior-mean form of a conjugate prior worth ``d`` pseudo-samples of an isotropic covariance
   of the same mean variance: ``w = 1`` for ``K = 1``, ``0.75`` for ``K = 2``, ``0.03`` for
   ``K = 96``, ``7.5e-4`` for ``K = 4000``. A fixed weight can be passed instead (``0`` turns
   shrinkage off).
2. An eigenvalue floor: every eigenvalue is raised to at least ``floor_mm2`` (an absolute variance
   in units^2, default 1 mm^2, i.e. a 1 mm standard deviation, below which forecast uncertainty
   is meaningless), and at least ``1e-12`` times the largest eigenvalue and ``1e-100`` so that
   the result is positive definite even with ``floor_mm2 = 0``. The floor only enlarges the
   ellipsoid (``Sigma_repaired >= S_w``), so it can only raise coverage.

With ``shrinkage=0`` and ``floor_mm2=0`` the plain unbiased estimator is used (up to the 1e-12
relative floor).

Eigen-decomposition: ``solver="analytic"`` (default) is a vectorised closed-form solver for
symmetric 3x3 matrices (D. Eberly, "A Robust Eigensolver for 3x3 Symmetric Matrices", 2014):
trigonometric eigenvalues, eigenvectors from cross products of the most separated eigenvalue and a
2x2 null-space problem in its orthogonal complement, eigenvalues refined as Rayleigh quotients; it
is robust for repeated eigenvalues and faster than batched LAPACK for a forecast's matrices
(docs/UNCERTAINTY.md, "Speed"). ``solver="lapack"`` uses batched ``np.linalg.eigh``; both agree to
~1e-12 relative to the matrix scale (see the tests).

Backends: the sample moments (:mod:`detgn.uncertainty.moments`) and the analytic eigen-decomposition
have compiled twins (:mod:`detgn.uncertainty._kernels`, numba) that run in one pass without temporaries;
``backend="auto"`` (default) uses them when numba is installed, ``"numpy"`` forces the numpy code
(the reference), ``"numba"`` requires the kernels. Both give the same results to rounding (~1e-15
relative); only eigenvectors of repeated eigenvalues, which are not unique, may differ.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from types import ModuleType
from typing import Literal

import numpy as np
from scipy.stats import chi2 as _chi2
from scipy.stats import f as _f

from detgn.uncertainty.moments import covariance_entries, joint_moments

__all__ = [
    "Backend",
    "Ellipsoids",
    "chi2_threshold",
    "compiled_kernels",
    "ellipsoid_mahalanobis_sq",
    "ellipsoids_from_covariance",
    "ellipsoids_from_moments",
    "inside",
    "joint_ellipsoids",
    "mahalanobis_sq",
    "points_against",
    "rotation_to_quaternion_xyzw",
    "shrinkage_weight",
    "surface_mesh",
    "volume",
]

Solver = Literal["analytic", "lapack"]
Backend = Literal["auto", "numba", "numpy"]

REL_FLOOR = 1e-12  # eigenvalues are kept >= REL_FLOOR * largest eigenvalue
ABS_FLOOR = 1e-100  # and >= ABS_FLOOR (units^2), whatever floor_mm2 is


@functools.lru_cache(maxsize=64)
def chi2_threshold(p: float, dof: int) -> float:
    """``chi2_dof(p)``: the squared Mahalanobis radius holding the fraction ``p`` of a Gaussian."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"level p must be in (0, 1), got {p}")
    return float(_chi2.ppf(p, dof))


def student_level_factor(p: float, nu: float | np.ndarray, dim: int = 3) -> float | np.ndarray:
    """The factor on ``chi2_dim(p)`` that makes the level-``p`` region of a ``dim``-D Student-t with
    ``nu > 2`` degrees of freedom (a number, or an array: one factor each), drawn as a Mahalanobis
    contour of its covariance: with covariance ``Sigma`` the distance ``d2`` satisfies
    ``d2 nu / ((nu - 2) dim) ~ F(dim, nu)``, so the radius is ``dim F^-1(p) (nu - 2) / nu``. Below 1
    at middling levels (a t is peaked), above at high ones."""
    nu = np.asarray(nu, np.float64)
    factor = dim * _f.ppf(p, dim, nu) * (nu - 2.0) / nu / chi2_threshold(p, dim)
    return float(factor) if factor.ndim == 0 else factor


@functools.lru_cache(maxsize=1)
def _import_kernels() -> ModuleType | None:
    try:
        from detgn.uncertainty import _kernels
    except ImportError:  # numba missing (or built for another numpy): the numpy path is used
        return None
    return _kernels


def compiled_kernels(backend: Backend) -> ModuleType | None:
    """The compiled kernels module for ``backend``, or ``None`` for the numpy path.

    ``"auto"``: the kernels if numba imports, else ``None``; ``"numba"``: the kernels or ImportError;
    ``"numpy"``: ``None``. numba is imported on the first call, not with this module.
    """
    if backend == "numpy":
        return None
    if backend not in ("auto", "numba"):
        raise ValueError(f"unknown backend {backend!r}")
    kernels = _import_kernels()
    if kernels is None and backend == "numba":
        raise ImportError("backend='numba' needs numba (pip install numba)")
    return kernels


def shrinkage_weight(n_samples: int, dim: int, shrinkage: float | None = None) -> float:
    """Weight ``w`` of the scaled identity in the repaired covariance (see the module docstring).

    ``None`` gives the default ``dim / (n_samples - 1 + dim)``; a float in ``[0, 1]`` is used as is.
    """
    if n_samples < 1:
        raise ValueError(f"need at least one sample, got {n_samples}")
    if shrinkage is None:
        return dim / (n_samples - 1 + dim)
    if not 0.0 <= shrinkage <= 1.0:
        raise ValueError(f"shrinkage must be in [0, 1], got {shrinkage}")
    return float(shrinkage)


@dataclass(frozen=True, eq=False)
class Ellipsoids:
    """Level-``p`` uncertainty ellipsoids, batch shape ``B`` (``(T, J)`` for a forecast).

    Attributes:
        center: ``(*B, 3)`` sample means, input units (mm).
        half_axes: ``(*B, 3)`` semi-axis lengths ``sqrt(chi2 * eigenvalues)``, descending, units.
        rotation: ``(*B, 3, 3)`` rotation whose columns are the axes (same order as ``half_axes``),
            right-handed (det = +1); maps ellipsoid-local coordinates to the input frame.
        quaternion_xyzw: ``(*B, 4)`` the same rotation as a unit quaternion, scalar last, ``w >= 0``.
        eigenvalues: ``(*B, 3)`` eigenvalues of ``covariance``, descending, units^2.
        covariance: ``(*B, 3, 3)`` the repaired covariance, units^2.
        p: the level (probability mass inside for a Gaussian).
        chi2: ``chi2_3(p)``, the squared Mahalanobis radius of the boundary.
        n_samples: ``K``, or 0 when built from a given covariance.
    """

    center: np.ndarray
    half_axes: np.ndarray
    rotation: np.ndarray
    quaternion_xyzw: np.ndarray
    eigenvalues: np.ndarray
    covariance: np.ndarray
    p: float
    chi2: float
    n_samples: int

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape ``B``."""
        return self.center.shape[:-1]


# ----------------------------------------------------------------------------------------------
# Closed-form symmetric 3x3 eigen-decomposition (vectorised)
# ----------------------------------------------------------------------------------------------


def _safe(x: np.ndarray) -> np.ndarray:
    return np.where(x > 0.0, x, 1.0)


_NEXT, _PREV = [1, 2, 0], [2, 0, 1]


def _cross0(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Cross product along axis 0 of ``(3, ...)`` arrays."""
    return u[_NEXT] * v[_PREV] - u[_PREV] * v[_NEXT]


def _eigh3_analytic(
    a00: np.ndarray, a01: np.ndarray, a02: np.ndarray, a11: np.ndarray, a12: np.ndarray, a22: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues ``(N, 3)`` descending and right-handed eigenvector columns ``(N, 3, 3)`` of the
    symmetric matrices with entries ``(N,)`` each (D. Eberly's robust closed-form solver)."""
    n = a00.shape[0]
    a = np.stack([a00, a01, a02, a01, a11, a12, a02, a12, a22]).reshape(3, 3, n)  # a[i, j, n]
    scale = np.abs(a).max(axis=(0, 1))
    a = a / _safe(scale)
    diag = ([0, 1, 2], [0, 1, 2])
    q = (a[0, 0] + a[1, 1] + a[2, 2]) / 3.0
    b = a.copy()
    b[diag] -= q
    p = np.sqrt(np.sum(b * b, axis=(0, 1)) / 6.0)
    c = b / _safe(p)
    half_det = 0.5 * (
        c[0, 0] * (c[1, 1] * c[2, 2] - c[1, 2] * c[1, 2])
        - c[0, 1] * (c[0, 1] * c[2, 2] - c[1, 2] * c[0, 2])
        + c[0, 2] * (c[0, 1] * c[1, 2] - c[1, 1] * c[0, 2])
    )
    angle = np.arccos(np.clip(half_det, -1.0, 1.0)) / 3.0
    # descending: 2 cos(angle), 2 cos(angle + 4 pi / 3), 2 cos(angle + 2 pi / 3)
    beta = 2.0 * np.cos(angle + np.array([0.0, 4.0 * np.pi / 3.0, 2.0 * np.pi / 3.0])[:, None])
    ev = q + p * beta  # (3, N)
    # 1) the eigenvector of the eigenvalue farthest from the middle one (the largest if
    #    half_det >= 0): the largest cross product of two rows of A - lam I
    first_is_max = half_det >= 0.0
    m = a.copy()
    m[diag] -= np.where(first_is_max, ev[0], ev[2])
    cr = _cross0(m[[0, 0, 1]].transpose(1, 0, 2), m[[1, 2, 2]].transpose(1, 0, 2))  # (3 comp, 3 pairs, N)
    d = np.sum(cr * cr, axis=0)
    i = np.argmax(d, axis=0)
    dmax = np.take_along_axis(d, i[None], axis=0)[0]
    w = np.take_along_axis(cr, i[None, None], axis=1)[:, 0] / np.sqrt(_safe(dmax))
    w[0] = np.where(dmax > 0.0, w[0], 1.0)
    # 2) the middle eigenvector: a 2x2 null-space problem in an orthonormal basis u, v of w's complement
    use0 = np.abs(w[0]) > np.abs(w[1])
    n0 = 1.0 / np.sqrt(_safe(w[0] * w[0] + w[2] * w[2]))
    n1 = 1.0 / np.sqrt(_safe(w[1] * w[1] + w[2] * w[2]))
    zero = np.zeros(n)
    u = np.stack([np.where(use0, -w[2] * n0, zero), np.where(use0, zero, w[2] * n1),
                  np.where(use0, w[0] * n0, -w[1] * n1)])  # fmt: skip
    v = _cross0(w, u)
    au = np.sum(a * u[None], axis=1)
    av = np.sum(a * v[None], axis=1)
    m00 = np.sum(u * au, axis=0) - ev[1]
    m01 = np.sum(u * av, axis=0)
    m11 = np.sum(v * av, axis=0) - ev[1]
    row0 = np.abs(m00) >= np.abs(m11)
    x = np.where(row0, m00, m01)  # the larger row (x, y) has null vector y u - x v
    y = np.where(row0, m01, m11)
    norm = np.hypot(x, y)
    ok = norm > 0.0
    inv = 1.0 / _safe(norm)
    e1 = np.where(ok, y * inv, 1.0) * u - np.where(ok, x * inv, 0.0) * v
    # 3) the third by a cross product; columns (e_max, e_mid, -e_min) are descending with det = +1
    x3 = _cross0(e1, w)  # = e_min when w = e_max, else -e_max
    e_max = np.where(first_is_max, w, -x3)
    e_min = np.where(first_is_max, x3, w)
    vv = np.stack([e_max, e1, -e_min])  # (vector, comp, N)
    # Rayleigh quotients: accurate eigenvalues also where the trigonometric ones are not (repeated)
    vals = np.sum(vv * np.sum(a[None] * vv[:, None], axis=2), axis=1)
    vals = vals.T * scale[:, None]
    vecs = vv.transpose(2, 1, 0).copy()
    # exactly diagonal matrices (incl. multiples of I): eigenvalues are the diagonal, axes the basis
    isdiag = (a[0, 1] == 0.0) & (a[0, 2] == 0.0) & (a[1, 2] == 0.0)
    if np.any(isdiag):
        dg = np.stack([a00[isdiag], a11[isdiag], a22[isdiag]], axis=-1)
        order = np.argsort(-dg, axis=-1, kind="stable")
        basis = np.eye(3)[order].transpose(0, 2, 1)
        basis[..., 2] *= np.linalg.det(basis)[:, None]
        vals[isdiag] = np.take_along_axis(dg, order, axis=-1)
        vecs[isdiag] = basis
    return vals, vecs


def _eigh3_lapack(
    a00: np.ndarray, a01: np.ndarray, a02: np.ndarray, a11: np.ndarray, a12: np.ndarray, a22: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    m = np.stack([np.stack([a00, a01, a02], -1), np.stack([a01, a11, a12], -1),
                  np.stack([a02, a12, a22], -1)], axis=-2)  # fmt: skip
    vals, vecs = np.linalg.eigh(m)
    vals, vecs = vals[:, ::-1], vecs[:, :, ::-1].copy()
    vecs[..., 2] *= np.sign(np.linalg.det(vecs))[:, None]
    return vals, vecs


def rotation_to_quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` (x, y, z, w; ``w >= 0``) of rotation matrices ``(..., 3, 3)``.

    Shepperd's method, vectorised: each row ``i`` of the symmetric matrix ``4 q q^T`` (built from
    ``R``) is proportional to ``q``; the row with the largest diagonal is used.
    """
    r = np.asarray(rotation, dtype=np.float64)
    shape = r.shape[:-2]
    r = r.reshape(-1, 9).T  # (9, N)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    m = np.empty((4, 4, r.shape[1]))  # 4 q q^T, order (x, y, z, w)
    m[0, 0] = 1.0 + r00 - r11 - r22
    m[1, 1] = 1.0 - r00 + r11 - r22
    m[2, 2] = 1.0 - r00 - r11 + r22
    m[3, 3] = 1.0 + r00 + r11 + r22
    m[0, 1] = m[1, 0] = r01 + r10
    m[0, 2] = m[2, 0] = r02 + r20
    m[1, 2] = m[2, 1] = r12 + r21
    m[0, 3] = m[3, 0] = r21 - r12
    m[1, 3] = m[3, 1] = r02 - r20
    m[2, 3] = m[3, 2] = r10 - r01
    i = np.argmax(m[[0, 1, 2, 3], [0, 1, 2, 3]], axis=0)
    q = np.take_along_axis(m, i[None, None], axis=0)[0].T  # (N, 4)
    q = q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    q = q.reshape(*shape, 4)
    return q * np.where(q[..., 3:] < 0.0, -1.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Construction
# ----------------------------------------------------------------------------------------------


def ellipsoids_from_moments(
    center: np.ndarray,
    entries: tuple[np.ndarray, ...],
    batch: tuple[int, ...],
    p: float,
    weight: float,
    floor_mm2: float,
    solver: Solver,
    n_samples: int,
    kernels: ModuleType | None = None,
) -> Ellipsoids:
    """Level-``p`` ellipsoids from means and raw covariances: the repair and the decomposition.

    The shared step of :func:`joint_ellipsoids`, :func:`ellipsoids_from_covariance` and
    :func:`detgn.uncertainty.segment.forecast_boundaries`.

    Args:
        center: ``(N, 3)`` means, mm.
        entries: the raw covariances as 6 entries ``(00, 01, 02, 11, 12, 22)``, each ``(N,)`` mm^2
            (:mod:`detgn.uncertainty.moments`).
        batch: the batch shape ``B`` (``prod(B) = N``) of the result.
        p: level in (0, 1); weight: shrinkage weight toward ``tr / 3 I`` (:func:`shrinkage_weight`);
            floor_mm2: eigenvalue floor, mm^2 (module docstring).
        solver: ``"analytic"`` or ``"lapack"``; n_samples: ``K`` recorded in the result (0: none).
        kernels: the compiled kernels (:func:`compiled_kernels`), or ``None`` for numpy.
    Returns:
        :class:`Ellipsoids` of batch shape ``B``.
    """
    if floor_mm2 < 0.0:
        raise ValueError(f"floor_mm2 must be >= 0, got {floor_mm2}")
    chi2 = chi2_threshold(p, 3)
    if solver == "analytic" and kernels is not None:  # the whole repair and decomposition, compiled
        half, vecs, quat, vals, cov = kernels.ellipsoid_arrays(
            np.stack(entries), float(weight), float(floor_mm2), chi2, REL_FLOOR, ABS_FLOOR
        )
        return Ellipsoids(
            center=center.reshape(*batch, 3),
            half_axes=half.reshape(*batch, 3),
            rotation=vecs.reshape(*batch, 3, 3),
            quaternion_xyzw=quat.reshape(*batch, 4),
            eigenvalues=vals.reshape(*batch, 3),
            covariance=cov.reshape(*batch, 3, 3),
            p=float(p),
            chi2=chi2,
            n_samples=n_samples,
        )
    s00, s01, s02, s11, s12, s22 = entries
    if weight > 0.0:
        tau = (s00 + s11 + s22) / 3.0
        keep = 1.0 - weight
        s00, s11, s22 = keep * s00 + weight * tau, keep * s11 + weight * tau, keep * s22 + weight * tau
        s01, s02, s12 = keep * s01, keep * s02, keep * s12
    if solver == "analytic":
        vals, vecs = _eigh3_analytic(s00, s01, s02, s11, s12, s22)
    elif solver == "lapack":
        vals, vecs = _eigh3_lapack(s00, s01, s02, s11, s12, s22)
    else:
        raise ValueError(f"unknown solver {solver!r}")
    floor = np.maximum(np.maximum(REL_FLOOR * vals[:, :1], floor_mm2), ABS_FLOOR)
    vals = np.maximum(vals, floor)
    cov = (vecs * vals[:, None, :]) @ vecs.transpose(0, 2, 1)
    return Ellipsoids(
        center=center.reshape(*batch, 3),
        half_axes=np.sqrt(chi2 * vals).reshape(*batch, 3),
        rotation=vecs.reshape(*batch, 3, 3),
        quaternion_xyzw=rotation_to_quaternion_xyzw(vecs).reshape(*batch, 4),
        eigenvalues=vals.reshape(*batch, 3),
        covariance=cov.reshape(*batch, 3, 3),
        p=float(p),
        chi2=chi2,
        n_samples=n_samples,
    )


def joint_ellipsoids(
    samples: np.ndarray,
    p: float = 0.95,
    *,
    shrinkage: float | None = None,
    floor_mm2: float = 1.0,
    solver: Solver = "analytic",
    backend: Backend = "auto",
) -> Ellipsoids:
    """Level-``p`` ellipsoids per joint and horizon from forecast samples.

    Args:
        samples: ``(K, *B, 3)``, e.g. ``(K, T, J, 3)`` with ``K = M x S`` samples, in mm.
        p: level in (0, 1); the boundary is ``(x - mu)^T Sigma^-1 (x - mu) = chi2_3(p)``.
        shrinkage: weight of the scaled identity; ``None`` = ``3 / (K + 2)`` (module docstring).
        floor_mm2: absolute eigenvalue floor in units^2 (mm^2).
        solver: ``"analytic"`` (closed form, default) or ``"lapack"`` (``np.linalg.eigh``).
        backend: ``"auto"``, ``"numba"`` or ``"numpy"`` (module docstring).
    Returns:
        :class:`Ellipsoids` of batch shape ``B``.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim < 2 or x.shape[-1] != 3:
        raise ValueError(f"samples must be (K, ..., 3), got {x.shape}")
    k, batch = x.shape[0], x.shape[1:-1]
    kernels = compiled_kernels(backend)
    mean, entries = joint_moments(x.reshape(k, -1, 3), kernels)
    weight = shrinkage_weight(k, 3, shrinkage)
    return ellipsoids_from_moments(mean, entries, batch, p, weight, floor_mm2, solver, k, kernels)


def ellipsoids_from_covariance(
    mean: np.ndarray,
    cov: np.ndarray,
    p: float = 0.95,
    *,
    floor_mm2: float = 1.0,
    solver: Solver = "analytic",
    backend: Backend = "auto",
) -> Ellipsoids:
    """Level-``p`` ellipsoids from given means ``(*B, 3)`` and covariances ``(*B, 3, 3)`` (symmetrised;
    only the eigenvalue floor of the repair applies, no shrinkage)."""
    mu = np.asarray(mean, dtype=np.float64)
    c = np.asarray(cov, dtype=np.float64)
    c = 0.5 * (c + np.swapaxes(c, -1, -2))
    batch = mu.shape[:-1]
    c = np.broadcast_to(c, (*batch, 3, 3)).reshape(-1, 3, 3)
    kernels = compiled_kernels(backend)
    return ellipsoids_from_moments(
        mu.reshape(-1, 3), covariance_entries(c), batch, p, 0.0, floor_mm2, solver, 0, kernels
    )


# ----------------------------------------------------------------------------------------------
# Queries
# ----------------------------------------------------------------------------------------------


def points_against(points: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
    """Query points as float64 ready to broadcast against a boundary batch ``B`` (ellipsoids or tubes).

    Args:
        points: ``(..., *B, 3)`` (shape kept), or 2-D ``(P, 3)``: each point against every member of
            the batch, returned as ``(P, 1, .., 1, 3)``. Any units (the boundaries').
    """
    x = np.asarray(points, dtype=np.float64)
    if x.shape[-1] != 3:
        raise ValueError(f"points must be (..., 3), got {x.shape}")
    if x.ndim == 2 and len(batch) > 0:
        x = x.reshape(x.shape[0], *([1] * len(batch)), 3)
    return x


def mahalanobis_sq(mean: np.ndarray, cov: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance ``(x - mu)^T Sigma^-1 (x - mu)``, broadcasting.

    Args:
        mean: ``(..., D)``; cov: ``(..., D, D)`` positive definite; points: ``(..., D)``.
    Returns:
        ``(...)``, dimensionless.
    """
    d = np.asarray(points, dtype=np.float64) - np.asarray(mean, dtype=np.float64)
    c = np.asarray(cov, dtype=np.float64)
    c, d2 = np.broadcast_arrays(c, d[..., None])
    sol = np.linalg.solve(c, d2)[..., 0]
    return np.sum(d * sol, axis=-1)


def ellipsoid_mahalanobis_sq(ellipsoids: Ellipsoids, points: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distance of points to the ellipsoid centres (eigenbasis form).

    Args:
        points: ``(..., *B, 3)`` broadcasting against the batch ``B``, or ``(P, 3)`` (each point
            against every ellipsoid). Same units as the ellipsoids.
    Returns:
        ``(..., *B)``; ``<= ellipsoids.chi2`` means inside.
    """
    x = points_against(points, ellipsoids.shape)
    d = x - ellipsoids.center
    y = np.sum(d[..., :, None] * ellipsoids.rotation, axis=-2)  # R^T (x - mu), Eq. 16-style local frame
    return np.sum(y * y / ellipsoids.eigenvalues, axis=-1)


def inside(ellipsoids: Ellipsoids, points: np.ndarray) -> np.ndarray:
    """Whether points lie inside (or on) the level-``p`` ellipsoids (Mahalanobis form, not Eq. 7).

    Args:
        points: ``(..., *B, 3)`` broadcasting against the batch shape ``B`` (e.g. ``(P, T, J, 3)``),
            or ``(P, 3)``: each of the ``P`` points against every ellipsoid. Same units.
    Returns:
        bool ``(..., *B)`` (``(P, *B)`` for 2-D points).
    """
    return ellipsoid_mahalanobis_sq(ellipsoids, points) <= ellipsoids.chi2


def volume(ellipsoids: Ellipsoids) -> np.ndarray:
    """Ellipsoid volumes ``(*B,)`` = 4/3 pi a b c, in units^3 (mm^3)."""
    return (4.0 / 3.0) * np.pi * np.prod(ellipsoids.half_axes, axis=-1)


def unit_sphere_mesh(n_theta: int = 24, n_phi: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere: unit vertices ``(V, 3)``, ``V = 2 + (n_phi - 1) n_theta``, and outward-oriented
    (counter-clockwise seen from outside) triangles ``(F, 3)``, ``F = 2 n_theta (n_phi - 1)``."""
    if n_theta < 3 or n_phi < 2:
        raise ValueError(f"need n_theta >= 3 and n_phi >= 2, got {n_theta}, {n_phi}")
    theta = 2.0 * np.pi * np.arange(n_theta) / n_theta  # azimuth
    phi = np.pi * np.arange(1, n_phi) / n_phi  # zenith, poles excluded
    ring = np.stack(
        [np.cos(theta)[None, :] * np.sin(phi)[:, None], np.sin(theta)[None, :] * np.sin(phi)[:, None],
         np.broadcast_to(np.cos(phi)[:, None], (n_phi - 1, n_theta))], axis=-1,
    ).reshape(-1, 3)  # fmt: skip
    verts = np.concatenate([[[0.0, 0.0, 1.0]], ring, [[0.0, 0.0, -1.0]]])
    south = len(verts) - 1
    j = np.arange(n_theta)
    jn = (j + 1) % n_theta
    top = np.stack([np.zeros(n_theta, np.int64), 1 + j, 1 + jn], -1)
    i = np.arange(n_phi - 2)[:, None]
    a, b = 1 + i * n_theta + j, 1 + i * n_theta + jn  # upper ring
    c, d = a + n_theta, b + n_theta  # lower ring
    quads = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, b], -1).reshape(-1, 3)])
    last = 1 + (n_phi - 2) * n_theta
    bottom = np.stack([last + j, np.full(n_theta, south), last + jn], -1)
    return verts, np.concatenate([top, quads, bottom]).astype(np.int64)


def surface_mesh(ellipsoids: Ellipsoids, n_theta: int = 24, n_phi: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Triangle meshes of the ellipsoid boundaries (Eq. 6: ``mu + sqrt(chi2) V Lambda^1/2 u``).

    Args:
        n_theta: azimuth steps; n_phi: zenith steps (see :func:`unit_sphere_mesh`).
    Returns:
        vertices ``(*B, V, 3)`` in the input units, and faces ``(F, 3)`` (shared by all ellipsoids,
        outward oriented). Every vertex has squared Mahalanobis distance ``chi2``.
    """
    u, faces = unit_sphere_mesh(n_theta, n_phi)
    axes = ellipsoids.rotation * ellipsoids.half_axes[..., None, :]  # V Lambda^1/2 sqrt(chi2), Eq. 6
    verts = ellipsoids.center[..., None, :] + np.sum(axes[..., None, :, :] * u[:, None, :], axis=-1)
    return verts, faces
