"""Segment (bone) uncertainty tubes from forecast samples (paper Sec. IV-B, Eq. 8-16).

For a bone between two joints, the ``K`` sampled segments ``a_k -> b_k`` give at each position
along the mean segment ``a_bar -> b_bar`` a 2x2 covariance in the plane perpendicular to it (a
dynamic error ellipse, Eq. 13-15); the union over positions is a tube around the bone. The tube
itself (its local frame ``e1, e2, e3`` and position ``s``, the section algebra, the solid and its
point queries) is :mod:`detgn.uncertainty.tube`; this module builds tubes from samples. With local
coordinates ``alpha = E^T (a_k - a_bar)``, ``delta = E^T (b_k - a_k)``, each sample's in-plane point
at ``s`` is ``u_k(s) = c_k + s g_k``, from one of two constructions (``method``):

- ``"plane"`` (default, the paper's): the intersection of each sampled *line* with the plane at
  ``s``: ``c_k = alpha_23 - alpha_1 delta_23 / delta_1`` and ``g_k = L delta_23 / delta_1``, the
  paper's Eq. 9-10 with ``z = s L``. It is the cross-section of the bundle of sampled lines in
  exactly the plane where points are tested. Guard: a sampled segment that is nearly parallel to
  the plane (more than 60 degrees off the mean axis) or whose axial extent is under half the mean
  length has no meaningful intersection; for such samples the point at ``s`` (below) is used
  instead, which keeps every value finite.
- ``"point"``: the projection onto the plane of the sampled segment's point at the same parameter,
  ``a_k + s (b_k - a_k)``: ``c_k = alpha_23``, ``g_k = delta_23``. Always defined, but it mixes a
  sample's axial error into the lateral spread of tilted samples; the two agree to first order in
  the angular spread of the samples (docs/UNCERTAINTY.md compares them). Being linear in the
  samples, it is computed in closed form from the end points' covariances and cross-covariance (one
  BLAS call for all joints of a skeleton), faster in numpy.

The default is ``"plane"`` because it is the paper's construction and because its ellipse at ``s``
is the exact cross-section, in the plane used by the inside test, of the bundle of sampled lines.
With the compiled kernels (below) it is also the faster of the two, so the streaming path keeps it.
Either way the ellipse centre at ``s`` is the mean in-plane point ``c_bar + s g_bar`` (exactly the
mean segment's point for ``"point"``, within second-order terms of it for ``"plane"``), lifted to 3D.

Backends: the per-sample work (plane intersections and their moments, the end points' moments) and
the station ellipses have compiled twins (:mod:`detgn.uncertainty._kernels`, numba), used by
``backend="auto"`` when numba is installed; ``"numpy"`` runs the reference code. They agree to
rounding. :func:`forecast_boundaries` computes a forecast's ellipsoids and tubes together, the
moments once (timings: ``benchmarks/bench_uncertainty.py``). The samples' moments that the tubes
share with the joint ellipsoids are computed in :mod:`detgn.uncertainty.moments`.

The tube type and its queries are re-exported here, so that ``segment`` stays the one import for
building and querying tubes. Units are whatever the samples are in (millimetres in detgn).
Everything is vectorised over any batch shape ``B``; no Python loops over horizons or segments.
"""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import Literal

import numpy as np

from detgn.uncertainty.ellipsoid import (
    ABS_FLOOR,
    REL_FLOOR,
    Backend,
    Ellipsoids,
    Solver,
    chi2_threshold,
    compiled_kernels,
    ellipsoids_from_moments,
    shrinkage_weight,
)
from detgn.uncertainty.moments import (
    covariance_from_entries,
    cross_moments,
    joint_moments,
    samples_last,
    skeleton_moments,
)
from detgn.uncertainty.tube import (
    Tubes,
    inside_tube,
    local_frames,
    section_covariance,
    section_mahalanobis_sq,
    section_quadform,
    tube_mahalanobis_sq,
    tube_section,
    tube_surface,
)

__all__ = [
    "Tubes",
    "forecast_boundaries",
    "inside_tube",
    "local_frames",
    "section_covariance",
    "section_mahalanobis_sq",
    "section_quadform",
    "segment_tubes",
    "skeleton_tubes",
    "tube_mahalanobis_sq",
    "tube_section",
    "tube_surface",
]

Method = Literal["plane", "point"]

_MIN_AXIAL = 0.5  # plane intersection needs delta_1 > _MIN_AXIAL * L ...
_MAX_TILT_COS2 = 0.25  # ... and cos^2(angle to e1) > 0.25 (angle < 60 degrees)
_TILT = _MAX_TILT_COS2 / (1.0 - _MAX_TILT_COS2)  # the same as |delta_23|^2 _TILT < delta_1^2


def _check(method: str, floor_mm2: float, n_stations: int) -> None:
    if method not in ("plane", "point"):
        raise ValueError(f"unknown method {method!r}")
    if floor_mm2 < 0.0:
        raise ValueError(f"floor_mm2 must be >= 0, got {floor_mm2}")
    if n_stations < 2:
        raise ValueError(f"need at least 2 stations, got {n_stations}")


def _plane_frames(frame: np.ndarray) -> np.ndarray:
    """``(N, 2, 3, 3)``: ``E^T`` with rows ``(e1, e2, e3)`` for the start and ``(e2, e3, e1)`` for the end
    point, so that in ``E^T x`` the four in-plane rows form one evenly strided block (no copies later)."""
    frame_t = frame.transpose(0, 2, 1)
    return np.stack([frame_t, frame_t[:, [1, 2, 0]]], axis=1)


def _plane_samples(proj: np.ndarray, a_bar: np.ndarray, frame: np.ndarray, length: np.ndarray) -> np.ndarray:
    """``method="plane"``: each sample's in-plane intercept and slope ``z = (c_2, c_3, g_2, g_3)``.

    Args:
        proj: ``(N, 2, 3, K)`` contiguous ``_plane_frames(frame) @ x`` of the start (``[:, 0]``) and
            end (``[:, 1]``) point samples (Eq. 16); overwritten.
        a_bar: ``(N, 3)`` mean start points; frame: ``(N, 3, 3)``; length: ``(N,)``.
    Returns:
        ``z`` ``(N, 4, K)``, a view into ``proj``.
    """
    n, k = proj.shape[0], proj.shape[-1]
    frame_t = frame.transpose(0, 2, 1)  # rows e1, e2, e3
    ax_a, u_a = proj[:, 0, 0], proj[:, 0, 1:]
    u_b, ax_b = proj[:, 1, :2], proj[:, 1, 2]
    ref = np.sum(frame_t * a_bar[:, None, :], axis=-1)  # E^T a_bar
    d1 = ax_b - ax_a  # delta_1 = e1 . (b_k - a_k)
    u_b -= u_a  # delta_23
    ax_a -= ref[:, :1]  # alpha_1 = e1 . (a_k - a_bar)
    u_a -= ref[:, 1:, None]  # alpha_23
    # u_k(s) = alpha_23 + t_k(s) delta_23 with t_k(s) = (s L - alpha_1) / delta_1 (Eq. 9 with z = s L)
    # guard: delta_1 > L / 2 and cos^2(angle to e1) > c, i.e. delta_1^2 (1 - c) > c |delta_23|^2
    ok = np.einsum("nik,nik->nk", u_b, u_b, optimize=False)
    ok *= _TILT
    ok = np.less(ok, d1 * d1)
    ok &= d1 > _MIN_AXIAL * length[:, None]
    keep = None if ok.all() else np.where(ok[:, None], 0.0, u_b)  # fallback: the point at s
    inv = np.where(ok, d1, np.inf)
    np.reciprocal(inv, out=inv)  # 0 for fallback samples
    u_b *= inv[:, None]  # slope delta_23 / delta_1 of each sampled line
    for i in range(2):  # the two in-plane coordinates, not a loop over joints or horizons
        u_a[:, i] -= ax_a * u_b[:, i]  # c_k = alpha_23 - alpha_1 slope
    u_b *= length[:, None, None]  # g_k = L slope
    if keep is not None:
        u_b += keep
    return proj.reshape(n, 6 * k)[:, k : 5 * k].reshape(n, 4, k)  # rows c_2, c_3, g_2, g_3 (a view)


def _plane_coefficients(z_bar: np.ndarray, m4: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``mean_coef (N, 2, 2)`` and ``cov_coef (N, 3, 3)`` (see :class:`Tubes`) from the mean ``(N, 4)``
    and covariance ``(N, 4, 4)`` of the samples' ``z = (c_2, c_3, g_2, g_3)``."""
    coef = np.stack(
        [np.stack([m4[:, 0, 0], 2.0 * m4[:, 0, 2], m4[:, 2, 2]], -1),
         np.stack([m4[:, 0, 1], m4[:, 0, 3] + m4[:, 1, 2], m4[:, 2, 3]], -1),
         np.stack([m4[:, 1, 1], 2.0 * m4[:, 1, 3], m4[:, 3, 3]], -1)], axis=-2,
    )  # fmt: skip  # Eq. 13: Var(c + s g) = C_cc + s (C_cg + C_gc) + s^2 C_gg
    return np.stack([z_bar[:, :2], z_bar[:, 2:]], axis=-2), coef


def _plane_moments(
    proj: np.ndarray, a_bar: np.ndarray, frame: np.ndarray, length: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Mean ``(N, 4)`` and covariance ``(N, 4, 4)`` (divisor ``K - 1``, Eq. 12) of :func:`_plane_samples`."""
    z = _plane_samples(proj, a_bar, frame, length)
    k = z.shape[-1]
    z_bar = z.mean(axis=-1)
    z -= z_bar[..., None]
    return z_bar, np.matmul(z, z.transpose(0, 2, 1)) * (1.0 / max(k - 1, 1))


def _point_coefficients(
    caa: np.ndarray, cab: np.ndarray, cbb: np.ndarray, frame: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``method="point"`` in closed form from the end points' second moments ``(N, 3, 3)``:
    ``Var(u(s)) = P^T [(1-s)^2 C_aa + s (1-s) (C_ab + C_ba) + s^2 C_bb] P``, ``P = [e2 e3]``."""
    cross = cab + cab.transpose(0, 2, 1)
    basis = frame[:, :, 1:]
    mats = np.stack([caa, cross - 2.0 * caa, caa - cross + cbb], axis=1)  # coefficients of 1, s, s^2
    m = basis.transpose(0, 2, 1)[:, None] @ mats @ basis[:, None]  # (N, 3 powers, 2, 2)
    coef = np.stack([m[..., 0, 0], m[..., 0, 1], m[..., 1, 1]], axis=1)  # (N, 3 entries, 3 powers)
    return np.zeros((len(frame), 2, 2)), coef


def _stations(
    coef: np.ndarray, mean_coef: np.ndarray, a_bar: np.ndarray, b_bar: np.ndarray, frame: np.ndarray,
    stations: np.ndarray, weight: float, floor_mm2: float, chi2: float, off_axis: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The ellipses at the ``Q`` stations of ``N`` tubes: centres ``(N, Q, 3)``, repaired covariances
    ``(N, Q, 2, 2)``, half-axes ``(N, Q, 2)``, axes ``(N, Q, 2, 3)``. The in-plane mean
    (``mean_coef``) is added to the centres only if ``off_axis`` (it is 0 for ``"point"``)."""
    # (Q, N) arrays, component by component: broadcasting over short trailing axes (3, Q) is slow
    st = stations[:, None]
    c00, c01, c11, l1, l2, ca, sa = section_covariance(coef, st, weight, floor_mm2, axis=True)
    mu = [mean_coef[:, 0, i] + st * mean_coef[:, 1, i] for i in range(2)] if off_axis else None
    centers, major, minor = [], [], []
    for i in range(3):  # x, y, z
        e2, e3 = frame[:, i, 1], frame[:, i, 2]
        c = a_bar[:, i] + st * (b_bar[:, i] - a_bar[:, i])  # point s on the mean bone
        if mu is not None:  # the mean plane point, c_bar + s g_bar, off the mean bone
            c = c + mu[0] * e2 + mu[1] * e3
        centers.append(c)
        major.append(ca * e2 + sa * e3)
        minor.append(ca * e3 - sa * e2)

    def out(parts: list[np.ndarray], tail: tuple[int, ...]) -> np.ndarray:  # (Q, N) parts -> (N, Q, *tail)
        return np.stack(parts, -1).transpose(1, 0, 2).reshape(-1, len(stations), *tail)

    half = np.sqrt(chi2 * out([l1, l2], (2,)))
    return out(centers, (3,)), out([c00, c01, c01, c11], (2, 2)), half, out(major + minor, (2, 3))


def _assemble(
    mean_coef: np.ndarray, coef: np.ndarray, a_bar: np.ndarray, b_bar: np.ndarray, frame: np.ndarray,
    length: np.ndarray, batch: tuple[int, ...], p: float, n_stations: int, weight: float, floor_mm2: float,
    k: int, method: str, kernels: ModuleType | None,
) -> Tubes:  # fmt: skip
    chi2 = chi2_threshold(p, 2)
    stations = np.linspace(0.0, 1.0, n_stations)
    args = (coef, mean_coef, a_bar, b_bar, frame, stations, float(weight), float(floor_mm2), chi2)
    if kernels is not None:
        centers, covs, half, axes = kernels.tube_stations(*args, REL_FLOOR, ABS_FLOOR, method == "plane")
    else:
        centers, covs, half, axes = _stations(*args, method == "plane")
    q = (n_stations,)
    return Tubes(
        stations=stations,
        centers=centers.reshape(*batch, *q, 3),
        covariances=covs.reshape(*batch, *q, 2, 2),
        half_axes=half.reshape(*batch, *q, 2),
        axes=axes.reshape(*batch, *q, 2, 3),
        origin=a_bar.reshape(*batch, 3),
        end=b_bar.reshape(*batch, 3),
        frame=frame.reshape(*batch, 3, 3),
        length=length.reshape(batch),
        mean_coef=mean_coef.reshape(*batch, 2, 2),
        cov_coef=coef.reshape(*batch, 3, 3),
        p=float(p),
        chi2=chi2,
        weight=weight,
        floor_mm2=float(floor_mm2),
        n_samples=k,
        method=method,
    )


def segment_tubes(
    a: np.ndarray,
    b: np.ndarray,
    p: float = 0.95,
    n_stations: int = 8,
    *,
    method: Method = "plane",
    shrinkage: float | None = None,
    floor_mm2: float = 1.0,
    backend: Backend = "auto",
) -> Tubes:
    """Level-``p`` tubes from samples of segment end points.

    Args:
        a: ``(K, *B, 3)`` samples of the start (parent) joints, e.g. ``(K, T, S, 3)``, in mm.
        b: ``(K, *B, 3)`` samples of the end (child) joints, paired with ``a`` sample by sample.
        p: level in (0, 1); the ellipses are ``chi2_2(p)`` Mahalanobis contours.
        n_stations: number ``Q`` of display stations ``s = linspace(0, 1, Q)``.
        method: ``"plane"`` (sampled lines intersected with the plane, the paper's) or ``"point"``
            (computed in closed form from the end points' covariances; faster in numpy).
        shrinkage, floor_mm2: covariance repair, as :func:`detgn.uncertainty.ellipsoid.joint_ellipsoids`.
        backend: ``"auto"`` (compiled kernels when numba is installed), ``"numba"`` or ``"numpy"``.
    """
    _check(method, floor_mm2, n_stations)
    xa = np.asarray(a, dtype=np.float64)
    xb = np.asarray(b, dtype=np.float64)
    if xa.shape != xb.shape or xa.ndim < 2 or xa.shape[-1] != 3:
        raise ValueError(f"a and b must both be (K, ..., 3), got {xa.shape} and {xb.shape}")
    k, batch = xa.shape[0], xa.shape[1:-1]
    xa, xb = xa.reshape(k, -1, 3), xb.reshape(k, -1, 3)
    kernels = compiled_kernels(backend)
    if kernels is not None:  # as a skeleton of N two-joint bodies: (K, N, J = 2, 3)
        x = np.stack([xa, xb], axis=2)
        tubes, _ = _skeleton(x, x.mean(axis=0), _ONE_BONE, batch, p, n_stations, method, shrinkage,
                             floor_mm2, kernels)  # fmt: skip
        return tubes
    a_bar, b_bar = xa.mean(axis=0), xb.mean(axis=0)
    frame, length = local_frames(b_bar - a_bar)
    if method == "plane":
        proj = np.matmul(
            _plane_frames(frame), np.stack([xa, xb], axis=1).transpose(2, 1, 3, 0)
        )  # (N, 2, 3, K)
        mean_coef, coef = _plane_coefficients(*_plane_moments(proj, a_bar, frame, length))
    else:
        fa, fb = (xa - a_bar).reshape(k, -1), (xb - b_bar).reshape(k, -1)
        mean_coef, coef = _point_coefficients(
            cross_moments(fa, fa), cross_moments(fa, fb), cross_moments(fb, fb), frame
        )
    weight = shrinkage_weight(k, 2, shrinkage)
    return _assemble(
        mean_coef, coef, a_bar, b_bar, frame, length, batch, p, n_stations, weight, floor_mm2, k, method, None
    )


_ONE_BONE = np.array([[0, 1]], dtype=np.int64)


def _skeleton(
    x: np.ndarray, mean: np.ndarray, pairs: np.ndarray, shape: tuple[int, ...], p: float, n_stations: int,
    method: str, shrinkage: float | None, floor_mm2: float, kernels: ModuleType | None,
    entries: tuple[np.ndarray, ...] | None = None, xt: np.ndarray | None = None,
) -> tuple[Tubes, tuple[np.ndarray, ...] | None]:  # fmt: skip
    """Tubes of batch ``shape`` (``B * S`` elements) for the bones ``pairs (S, 2)`` of joint samples
    ``x (K, B, J, 3)`` with means ``mean (B, J, 3)`` (``xt = samples_last(x)`` if already made).
    ``method="point"`` needs the joints' covariance entries (6 of ``(B * J,)``): pass them if known;
    they are returned (``None`` for ``"plane"``)."""
    k, n_joints = x.shape[0], x.shape[2]
    a_bar = mean[:, pairs[:, 0]].reshape(-1, 3)
    b_bar = mean[:, pairs[:, 1]].reshape(-1, 3)
    frame, length = local_frames(b_bar - a_bar)
    if xt is None and (method == "plane" or kernels is not None):
        xt = samples_last(x)  # (B, J, 3, K)
    if method == "plane" and kernels is not None:
        mean_coef, coef = _plane_coefficients(
            *kernels.plane_moments(xt, pairs, frame, a_bar, length, _MIN_AXIAL, _TILT)
        )
    elif method == "plane":
        # gather and project start and end points in turn: (B * S, parent/child, 3, K); each gathered
        # block is freed at once (a smaller peak of temporaries means less page faulting)
        assert xt is not None  # made above for "plane"
        frames2 = _plane_frames(frame)
        proj = np.empty((len(frame), 2, 3, k))
        for e in range(2):  # start, end point
            np.matmul(frames2[:, e], np.take(xt, pairs[:, e], axis=1).reshape(-1, 3, k), out=proj[:, e])
        mean_coef, coef = _plane_coefficients(*_plane_moments(proj, a_bar, frame, length))
    else:
        entries, cab = skeleton_moments(x, mean, pairs, kernels, xt, entries)
        cov = covariance_from_entries(entries).reshape(-1, n_joints, 3, 3)
        caa = cov[:, pairs[:, 0]].reshape(-1, 3, 3)
        cbb = cov[:, pairs[:, 1]].reshape(-1, 3, 3)
        mean_coef, coef = _point_coefficients(caa, cab, cbb, frame)
    weight = shrinkage_weight(k, 2, shrinkage)
    tubes = _assemble(
        mean_coef,
        coef,
        a_bar,
        b_bar,
        frame,
        length,
        shape,
        p,
        n_stations,
        weight,
        floor_mm2,
        k,
        method,
        kernels,
    )
    return tubes, entries


def _joint_samples(
    samples: np.ndarray, segments: Sequence[tuple[int, int]] | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Checked ``(K, B, J, 3)`` float64 samples (all batch axes flattened) and ``(S, 2)`` bone pairs."""
    x = np.asarray(samples, dtype=np.float64)
    pairs = np.asarray(segments, dtype=np.int64).reshape(-1, 2)
    if x.ndim < 3 or x.shape[-1] != 3:
        raise ValueError(f"samples must be (K, ..., J, 3), got {x.shape}")
    n_joints = x.shape[-2]
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n_joints):
        raise ValueError(f"segment indices out of range for {n_joints} joints")
    return x.reshape(x.shape[0], -1, n_joints, 3), pairs


def skeleton_tubes(
    samples: np.ndarray,
    segments: Sequence[tuple[int, int]] | np.ndarray,
    p: float = 0.95,
    n_stations: int = 8,
    *,
    method: Method = "plane",
    shrinkage: float | None = None,
    floor_mm2: float = 1.0,
    backend: Backend = "auto",
) -> Tubes:
    """Level-``p`` tubes for the bones of a skeleton.

    Args:
        samples: ``(K, *B, J, 3)`` joint samples, e.g. ``(K, T, J, 3)``, in mm.
        segments: ``S`` ``(parent, child)`` joint index pairs, e.g. ``skeleton("h36m22").segments``.
        Others as :func:`segment_tubes`.
    Returns:
        :class:`Tubes` of batch shape ``(*B, S)``.
    """
    _check(method, floor_mm2, n_stations)
    x, pairs = _joint_samples(samples, segments)
    shape = (*np.shape(samples)[1:-2], len(pairs))
    kernels = compiled_kernels(backend)
    mean = x.mean(axis=0)  # (B, J, 3)
    tubes, _ = _skeleton(x, mean, pairs, shape, p, n_stations, method, shrinkage, floor_mm2, kernels)
    return tubes


def forecast_boundaries(
    samples: np.ndarray,
    segments: Sequence[tuple[int, int]] | np.ndarray,
    p: float = 0.95,
    n_stations: int = 8,
    *,
    method: Method = "plane",
    shrinkage: float | None = None,
    floor_mm2: float = 1.0,
    solver: Solver = "analytic",
    backend: Backend = "auto",
) -> tuple[Ellipsoids, Tubes]:
    """Joint ellipsoids and bone tubes of one forecast, the samples' moments computed once.

    The same as ``joint_ellipsoids(samples, p, ...)`` and ``skeleton_tubes(samples, segments, p,
    n_stations, ...)`` (to rounding), faster: the joint means are shared, and for ``method="point"``
    also the joint covariances (the tubes' end-point covariances are the ellipsoids' raw ones).

    Args:
        samples: ``(K, *B, J, 3)`` joint samples, e.g. ``(K, T, J, 3)`` with ``K = M x S``, in mm.
        segments: ``S`` ``(parent, child)`` joint index pairs.
        p: level of both the ellipsoids (``chi2_3(p)``) and the tube sections (``chi2_2(p)``).
        n_stations, method: as :func:`skeleton_tubes`; solver: as :func:`joint_ellipsoids`.
        shrinkage, floor_mm2: covariance repair of both (default weights ``3 / (K + 2)`` and
            ``2 / (K + 1)``).
        backend: ``"auto"`` (compiled kernels when numba is installed), ``"numba"`` or ``"numpy"``.
    Returns:
        ``(ellipsoids, tubes)`` of batch shapes ``(*B, J)`` and ``(*B, S)``.
    """
    _check(method, floor_mm2, n_stations)
    x, pairs = _joint_samples(samples, segments)
    batch = np.shape(samples)[1:-2]
    k, n_joints = x.shape[0], x.shape[2]
    kernels = compiled_kernels(backend)
    entries = xt = None
    if kernels is not None or method == "plane":
        xt = samples_last(x)  # (B, J, 3, K), made once for both
        mean, entries = joint_moments(x.reshape(k, -1, 3), kernels, xt)
        mean = mean.reshape(-1, n_joints, 3)
    else:  # numpy "point": the joint covariances come with the tubes' BLAS call
        mean = x.mean(axis=0)
    tubes, entries = _skeleton(
        x,
        mean,
        pairs,
        (*batch, len(pairs)),
        p,
        n_stations,
        method,
        shrinkage,
        floor_mm2,
        kernels,
        entries,
        xt,
    )
    assert entries is not None
    weight = shrinkage_weight(k, 3, shrinkage)
    ellipsoids = ellipsoids_from_moments(
        mean.reshape(-1, 3), entries, (*batch, n_joints), p, weight, floor_mm2, solver, k, kernels
    )
    return ellipsoids, tubes
