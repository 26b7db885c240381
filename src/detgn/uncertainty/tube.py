"""The segment tube as a solid: its type, local frames, the 2x2 section algebra and the point queries.

A tube (paper Sec. IV-B, Eq. 8-16) surrounds a bone between two joints. Everything is expressed in
a local frame (the paper's Eq. 16) whose first axis ``e1`` is the unit mean direction, with
position ``s in [0, 1]`` along the mean segment: the plane at ``s`` is
``{x : e1 . (x - a_bar) = s L}``, ``L = |b_bar - a_bar|``. (The paper writes each sampled line as
``x(z), y(z)`` (Eq. 9), which divides by zero for a horizontal bone.) ``e2, e3`` complete a
right-handed orthonormal frame built by the branch-free construction of Duff et al. ("Building an
orthonormal basis, revisited", JCGT 2017), which is exact for every direction, including vertical
(``e1 = +-z``), horizontal and axis-aligned bones. A zero-length mean bone (``L = 0``) uses
``e1 = +z``; its "tube" is the flat ellipse at ``s = 0`` (no NaN; the joint ellipsoids cover it).

The in-plane mean at ``s`` is affine in ``s``, ``c_bar + s g_bar``, and the in-plane covariance
exactly quadratic (Eq. 11-13 in the local frame): ``Sigma(s) = C_cc + s (C_cg + C_gc) + s^2 C_gg``
(unbiased, ``K - 1``). It is repaired as the joint covariances are (``detgn.uncertainty.ellipsoid``:
shrinkage toward ``tr/2 I`` with default weight ``2 / (K + 1)``, then an eigenvalue floor of
``floor_mm2``), at every ``s`` where it is used (:func:`section_covariance`).

The tube at level ``p`` is ``{x : 0 <= s(x) <= 1, (u - mu(s))^T Sigma(s)^-1 (u - mu(s)) <= chi2_2(p)}``
with ``s(x)`` the point's own axial coordinate and ``u`` its in-plane coordinates: inside tests use
the covariance recomputed in closed form at the point's ``s`` (no interpolation between stations);
stations are only for display and inspection. Its end faces are flat (the joint ellipsoids close
the ends).

:mod:`detgn.uncertainty.segment` builds tubes from forecast samples; the queries here
(:func:`inside_tube`, :func:`tube_mahalanobis_sq`, :func:`tube_section`, :func:`tube_surface`) and the
link distance of :mod:`detgn.uncertainty.distance` read them. Units are whatever the samples are in
(millimetres in detgn). Everything is vectorised over any batch shape ``B`` (``(T, S)``: horizons x
segments); no Python loops over horizons or segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detgn.uncertainty.ellipsoid import ABS_FLOOR, REL_FLOOR, points_against

__all__ = [
    "Tubes",
    "inside_tube",
    "local_frames",
    "section_covariance",
    "section_mahalanobis_sq",
    "section_quadform",
    "tube_mahalanobis_sq",
    "tube_section",
    "tube_surface",
]


@dataclass(frozen=True, eq=False)
class Tubes:
    """Level-``p`` segment tubes, batch shape ``B`` (``(T, S)``), ``Q`` display stations.

    Attributes:
        stations: ``(Q,)`` positions ``s`` in [0, 1] along the mean segment.
        centers: ``(*B, Q, 3)`` ellipse centres at the stations, input units (mm).
        covariances: ``(*B, Q, 2, 2)`` repaired in-plane covariances in the ``(e2, e3)`` basis, units^2.
        half_axes: ``(*B, Q, 2)`` ellipse semi-axes ``sqrt(chi2_2(p) lambda)``, major first, units.
        axes: ``(*B, Q, 2, 3)`` unit 3D directions of the major and minor ellipse axes.
        origin: ``(*B, 3)`` mean start point ``a_bar`` (parent joint).
        end: ``(*B, 3)`` mean end point ``b_bar`` (child joint).
        frame: ``(*B, 3, 3)`` local frame, columns ``e1`` (mean direction), ``e2``, ``e3``; det = +1.
        length: ``(*B,)`` mean segment length ``L``.
        mean_coef: ``(*B, 2, 2)``: the in-plane mean at ``s`` is
            ``mean_coef[..., 0, :] + s * mean_coef[..., 1, :]`` (``(e2, e3)`` coordinates).
        cov_coef: ``(*B, 3, 3)``: raw in-plane covariance entries ``(00, 01, 11)`` (rows) as polynomials
            in ``s`` with coefficients of ``(1, s, s^2)`` (columns), Eq. 13 in the local frame.
        p: level; chi2: ``chi2_2(p)``; weight: shrinkage weight used; floor_mm2: eigenvalue floor;
        n_samples: ``K``; method: ``"plane"`` or ``"point"``.
    """

    stations: np.ndarray
    centers: np.ndarray
    covariances: np.ndarray
    half_axes: np.ndarray
    axes: np.ndarray
    origin: np.ndarray
    end: np.ndarray
    frame: np.ndarray
    length: np.ndarray
    mean_coef: np.ndarray
    cov_coef: np.ndarray
    p: float
    chi2: float
    weight: float
    floor_mm2: float
    n_samples: int
    method: str

    @property
    def shape(self) -> tuple[int, ...]:
        """The batch shape ``B``."""
        return self.length.shape


# ----------------------------------------------------------------------------------------------
# Frames and the 2x2 section algebra
# ----------------------------------------------------------------------------------------------


def local_frames(direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Right-handed orthonormal frames with first axis along ``direction``.

    Args:
        direction: ``(..., 3)`` vectors (any length; zero vectors get ``e1 = +z``).
    Returns:
        frames ``(..., 3, 3)`` with columns ``e1, e2, e3`` (det = +1), and lengths ``(...,)``.
        ``e2, e3`` follow Duff et al. 2017 (branch-free, exact for every direction).
    """
    d = np.asarray(direction, dtype=np.float64)
    length = np.sqrt(np.sum(d * d, axis=-1))
    ok = length > 1e-300
    e1 = np.where(ok[..., None], d / np.where(ok, length, 1.0)[..., None], np.array([0.0, 0.0, 1.0]))
    x, y, z = e1[..., 0], e1[..., 1], e1[..., 2]
    sign = np.copysign(1.0, z)
    a = -1.0 / (sign + z)
    b = x * y * a
    e2 = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    e3 = np.stack([b, sign + y * y * a, -y], axis=-1)
    return np.stack([e1, e2, e3], axis=-1), length


def section_covariance(
    coef: np.ndarray, s: np.ndarray, weight: float, floor_mm2: float, axis: bool = False
) -> tuple[np.ndarray, ...]:
    """Repaired in-plane covariance at ``s`` in closed form (Eq. 13, then the repair of the module
    docstring: shrinkage toward ``tr/2 I`` with ``weight``, eigenvalue floor ``floor_mm2``).

    Args:
        coef: ``(..., 3, 3)`` ``cov_coef`` of :class:`Tubes` (broadcasting with ``s``), mm^2.
        s: ``(...)`` axial positions (not clipped here).
        weight: shrinkage weight in [0, 1]; floor_mm2: eigenvalue floor, mm^2.
        axis: also return the direction of the major axis.
    Returns:
        ``(c00, c01, c11, lam_major, lam_minor)`` (and ``cos, sin`` of the major axis angle in the
        ``(e2, e3)`` plane if ``axis``), each ``(...)``: repaired entries and eigenvalues, mm^2
        (major >= minor > 0).
    """
    r00 = coef[..., 0, 0] + s * (coef[..., 0, 1] + s * coef[..., 0, 2])  # Eq. 13
    r01 = coef[..., 1, 0] + s * (coef[..., 1, 1] + s * coef[..., 1, 2])
    r11 = coef[..., 2, 0] + s * (coef[..., 2, 1] + s * coef[..., 2, 2])
    mid = 0.5 * (r00 + r11)  # shrinkage toward mid * I keeps the trace
    h = (0.5 * (1.0 - weight)) * (r00 - r11)
    off = (1.0 - weight) * r01
    rad = np.sqrt(h * h + off * off)
    lam1, lam2 = mid + rad, mid - rad
    f = np.maximum(REL_FLOOR * lam1, max(floor_mm2, ABS_FLOOR))
    l1, l2 = np.maximum(lam1, f), np.maximum(lam2, f)
    # f(Sigma) = (l1 + l2)/2 I + (l1 - l2)/(2 rad) (Sigma_w - mid I): the eigenvalue floor in closed form
    # (l1 - l2 <= 2 rad, and = 0 where rad = 0)
    k = (l1 - l2) / np.maximum(2.0 * rad, 1e-300)
    m2 = 0.5 * (l1 + l2)
    kh = k * h
    out = (m2 + kh, k * off, m2 - kh, l1, l2)
    if not axis:
        return out
    # major axis at angle phi with cos 2 phi = h / rad, sin 2 phi = off / rad (phi = 0 where rad = 0)
    c2 = np.where(rad > 0.0, h, 1.0) / np.where(rad > 0.0, rad, 1.0)
    cos = np.sqrt(np.maximum(0.5 * (1.0 + c2), 0.0))
    sin = np.copysign(np.sqrt(np.maximum(0.5 * (1.0 - c2), 0.0)), off)
    return (*out, cos, sin)


def section_quadform(
    c00: np.ndarray, c01: np.ndarray, c11: np.ndarray, det: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """``u^T C^-1 u`` ``(...)`` for 2x2 ``C = [[c00, c01], [c01, c11]]`` with determinant ``det`` (entries
    ``(...)``, e.g. of :func:`section_covariance`, mm^2) and in-plane offsets ``u`` ``(..., 2)``, mm (Eq. 15,
    Mahalanobis form: the paper's ``V Lambda^-1/2 V^T`` is dimensionally off, as in its Eq. 7)."""
    u0, u1 = u[..., 0], u[..., 1]
    return (c11 * u0 * u0 - 2.0 * c01 * u0 * u1 + c00 * u1 * u1) / det


# ----------------------------------------------------------------------------------------------
# Queries
# ----------------------------------------------------------------------------------------------


def tube_section(tubes: Tubes, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """In-plane mean ``(..., *B, 2)`` and repaired covariance ``(..., *B, 2, 2)`` (``(e2, e3)`` basis)
    at positions ``s`` (``(..., *B)`` broadcasting against the batch, clipped to [0, 1])."""
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    c00, c01, c11, _, _ = section_covariance(tubes.cov_coef, s, tubes.weight, tubes.floor_mm2)
    mu = tubes.mean_coef[..., 0, :] + s[..., None] * tubes.mean_coef[..., 1, :]
    return mu, np.stack([np.stack([c00, c01], -1), np.stack([c01, c11], -1)], -2)


def section_mahalanobis_sq(
    origin: np.ndarray, frame: np.ndarray, length: np.ndarray, mean_coef: np.ndarray, cov_coef: np.ndarray,
    weight: float, floor_mm2: float, x: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The tube query on the tube's arrays (fields of :class:`Tubes`, broadcasting against the points
    ``x (..., 3)``, mm): the in-plane squared Mahalanobis distance ``(...)`` at the point's own (clipped)
    ``s`` (Eq. 13, 15), the unclipped ``s`` ``(...)``, and whether the point is axially within the tube
    (bool ``(...)``). :func:`tube_mahalanobis_sq` and :func:`inside_tube` on a :class:`Tubes`."""
    y = np.sum((x - origin)[..., :, None] * frame, axis=-2)  # E^T (x - a_bar), Eq. 16
    pos = length > 0.0
    s = y[..., 0] / np.where(pos, length, 1.0)
    axial_ok = (s >= 0.0) & (s <= 1.0) & (pos | (y[..., 0] == 0.0))
    sc = np.clip(s, 0.0, 1.0)
    c00, c01, c11, l1, l2 = section_covariance(cov_coef, sc, weight, floor_mm2)
    mu = mean_coef[..., 0, :] + sc[..., None] * mean_coef[..., 1, :]
    return section_quadform(c00, c01, c11, l1 * l2, y[..., 1:] - mu), s, axial_ok


def tube_mahalanobis_sq(tubes: Tubes, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane squared Mahalanobis distance of points at their own axial position.

    Args:
        points: ``(..., *B, 3)`` broadcasting against the batch ``B``, or ``(P, 3)`` (every point
            against every tube), input units.
    Returns:
        ``(d2, s)``: ``d2`` ``(..., *B)`` evaluated with ``s`` clipped to [0, 1], and the unclipped
        axial parameter ``s`` (inside the tube iff ``0 <= s <= 1`` and ``d2 <= chi2``).
    """
    x = points_against(points, tubes.shape)
    t = tubes
    d2, s, _ = section_mahalanobis_sq(
        t.origin, t.frame, t.length, t.mean_coef, t.cov_coef, t.weight, t.floor_mm2, x
    )
    return d2, s


def inside_tube(tubes: Tubes, points: np.ndarray) -> np.ndarray:
    """Whether points lie inside (or on) the level-``p`` tubes.

    A point is inside iff its axial parameter ``s`` (projection on the mean segment) is in [0, 1]
    and its in-plane squared Mahalanobis distance, with the covariance recomputed exactly at that
    ``s`` (Eq. 13, no interpolation), is ``<= chi2_2(p)`` (Eq. 15, Mahalanobis form).

    Args:
        points: ``(..., *B, 3)`` (e.g. ``(P, T, S, 3)``) or ``(P, 3)`` (every point against every
            tube). Same units as the tubes.
    Returns:
        bool ``(..., *B)`` (``(P, *B)`` for 2-D points).
    """
    x = points_against(points, tubes.shape)
    t = tubes
    d2, _, axial_ok = section_mahalanobis_sq(
        t.origin, t.frame, t.length, t.mean_coef, t.cov_coef, t.weight, t.floor_mm2, x
    )
    return axial_ok & (d2 <= t.chi2)


def tube_surface(tubes: Tubes, n_theta: int = 24) -> np.ndarray:
    """Boundary rings at the stations (Eq. 14): vertices ``(*B, Q, n_theta, 3)``, input units."""
    t = 2.0 * np.pi * np.arange(n_theta) / n_theta
    h = tubes.half_axes[..., None, :, None]  # (*B, Q, 1, 2, 1)
    ring = np.cos(t)[:, None] * h[..., 0, :] * tubes.axes[..., None, 0, :]
    ring = ring + np.sin(t)[:, None] * h[..., 1, :] * tubes.axes[..., None, 1, :]
    return tubes.centers[..., None, :] + ring
