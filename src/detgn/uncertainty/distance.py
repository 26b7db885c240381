"""Shortest distance from line segments (robot or partner links) to the segment tubes.

Besides inside tests, the paper's use of the tubes: how close a link comes to the human's level-``p``
uncertainty boundary (the tubes of :mod:`detgn.uncertainty.segment`, Eq. 8-16), and where. The tube is
a solid: a point is inside iff its axial parameter ``s`` is in [0, 1] and its in-plane squared
Mahalanobis distance at that ``s`` is ``<= chi2_2(p)`` (Eq. 13, 15). The distance is ``min |x - link|``
over the solid tube: an exact inside test of samples along the link, then compass (pattern) searches
over the tube's lateral surface and the rims of its end faces, and the flat end faces in closed form
(:func:`segment_to_tube_distance`). Vectorised over all tubes and links, no Python loops over them.
Units are the tubes' (millimetres in detgn). :mod:`detgn.uncertainty.proximity` takes the minimum over
horizon steps and human segments.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from detgn.uncertainty.tube import Tubes, section_covariance, section_mahalanobis_sq, section_quadform

__all__ = ["TubeDistance", "segment_to_tube_distance"]


@dataclass(frozen=True, eq=False)
class TubeDistance:
    """Result of :func:`segment_to_tube_distance`, shape ``R`` (links broadcast against tubes).

    Attributes:
        distance: ``R`` shortest distance from the link to the tube (0 where they intersect), units.
        on_link: ``(*R, 3)`` closest point on the link.
        on_tube: ``(*R, 3)`` closest point of the tube (on its boundary where ``distance > 0``).
        intersects: bool ``R``: the link enters the tube (one of its samples is inside, or it crosses
            an end face inside the face ellipse).
    """

    distance: np.ndarray
    on_link: np.ndarray
    on_tube: np.ndarray
    intersects: np.ndarray


@dataclass(frozen=True)
class _Flat:
    """``M`` tube-link pairs as ``(M, 1)`` columns (x, y, z components split) that broadcast against
    ``(M, C)`` candidate arrays; component-wise arithmetic avoids slow trailing axes of length 3."""

    origin: tuple[np.ndarray, ...]
    e1: tuple[np.ndarray, ...]
    e2: tuple[np.ndarray, ...]
    e3: tuple[np.ndarray, ...]
    length: np.ndarray
    mean: tuple[np.ndarray, ...]  # c_bar_0, c_bar_1, g_bar_0, g_bar_1
    cov_coef: np.ndarray  # (M, 1, 3, 3)
    p0: tuple[np.ndarray, ...]
    d: tuple[np.ndarray, ...]  # link direction p1 - p0
    dd: np.ndarray  # |d|^2, 1 where 0
    radius: float  # sqrt(chi2)
    weight: float
    floor: float

    def repeat(self, r: int) -> _Flat:
        def rep(v: Any) -> Any:  # a field of any of _Flat's types, repeated r times along axis 0
            if isinstance(v, np.ndarray):
                return np.repeat(v, r, axis=0)
            if isinstance(v, tuple):
                return tuple(np.repeat(x, r, axis=0) for x in v)
            return v

        return _Flat(**{k: rep(v) for k, v in self.__dict__.items()})


def _tube_points(f: _Flat, s: np.ndarray, w0: np.ndarray, w1: np.ndarray) -> list[np.ndarray]:
    """x, y, z ``(M, C)`` of the solid tube at axial ``s`` and unit-disc coordinates ``(w0, w1)``
    (all ``(M, C)``): ``|w| = 1`` is the lateral boundary, ``s in {0, 1}`` the end faces. The disc is
    mapped by the Cholesky factor of the section covariance (smooth in ``s``, unlike eigenvectors)."""
    c00, c01, _, l1, l2 = section_covariance(f.cov_coef, s, f.weight, f.floor)
    l11 = np.sqrt(c00)
    r0 = f.radius * w0
    r1 = f.radius * w1
    o0 = f.mean[0] + s * f.mean[2] + l11 * r0
    o1 = f.mean[1] + s * f.mean[3] + (c01 * r0 + np.sqrt(l1 * l2) * r1) / l11
    ax = s * f.length
    return [f.origin[i] + ax * f.e1[i] + o0 * f.e2[i] + o1 * f.e3[i] for i in range(3)]


def _unit_disc(
    c00: np.ndarray, c01: np.ndarray, l1: np.ndarray, l2: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of the Cholesky map of :func:`_tube_points`: ``w = L^-1 v`` for in-plane offsets ``v``
    ``(M, 2)`` (in units of ``sqrt(chi2)``)."""
    l11 = np.sqrt(c00)
    l22 = np.sqrt(l1 * l2) / l11
    w0 = v[:, 0] / l11
    return w0, (v[:, 1] - c01 / l11 * w0) / l22


def _to_link(f: _Flat, x: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Squared distance ``(M, C)`` from points (x, y, z, each ``(M, C)``) to the link, and the link
    parameter ``t`` in [0, 1] of the closest link points (exact point-to-segment projection)."""
    r = [x[i] - f.p0[i] for i in range(3)]
    t = np.clip((r[0] * f.d[0] + r[1] * f.d[1] + r[2] * f.d[2]) / f.dd, 0.0, 1.0)
    dist2 = (r[0] - t * f.d[0]) ** 2 + (r[1] - t * f.d[1]) ** 2 + (r[2] - t * f.d[2]) ** 2
    return dist2, t


_S0, _S1 = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)], dtype=np.float64).T


def _compass(
    evaluate: Callable[[np.ndarray, np.ndarray], np.ndarray],
    project: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0: np.ndarray,
    x1: np.ndarray,
    cur: np.ndarray,
    h0: np.ndarray,
    h1: np.ndarray,
    n_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised 2D compass search: the 8 neighbours at steps ``(h0, h1)``; move to the best one if
    it improves, else halve the steps. Parameters, values and steps are ``(M,)``; ``evaluate`` maps
    candidates ``(M, C)`` x 2 to values ``(M, C)``; ``project`` maps them into the feasible set.
    Stops after ``n_iter`` iterations or when every step is below 1e-6 of its initial size."""
    rows = np.arange(len(x0))
    stop0, stop1 = 1e-6 * h0.max(), 1e-6 * h1.max()
    for _ in range(n_iter):
        c0, c1 = project(x0[:, None] + h0[:, None] * _S0, x1[:, None] + h1[:, None] * _S1)
        val = evaluate(c0, c1)
        j = np.argmin(val, axis=1)
        v = val[rows, j]
        better = v < cur
        x0 = np.where(better, c0[rows, j], x0)
        x1 = np.where(better, c1[rows, j], x1)
        cur = np.where(better, v, cur)
        h0 = np.where(better, h0, 0.5 * h0)
        h1 = np.where(better, h1, 0.5 * h1)
        if np.all(h0 <= stop0) and np.all(h1 <= stop1):
            break
    return x0, x1, cur


_Candidate = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""A candidate closest point of each of ``M`` tube-link pairs: squared distance to the link, axial
``s`` and unit-disc coordinates ``(w0, w1)`` on the tube (:func:`_tube_points`), each ``(M,)``."""


@dataclass(frozen=True)
class _Pairs:
    """The ``M`` tube-link pairs of a query, broadcast and flattened: link ends ``q0, q1`` and
    direction ``d`` ``(M, 3)``, the tube fields (of :class:`Tubes`) ``(M, ...)``, the same as
    ``(M, 1)`` columns in ``flat``, and the broadcast batch ``shape`` (``M`` elements)."""

    shape: tuple[int, ...]
    q0: np.ndarray
    q1: np.ndarray
    d: np.ndarray
    origin: np.ndarray
    frame: np.ndarray
    length: np.ndarray
    mean_coef: np.ndarray
    cov_coef: np.ndarray
    flat: _Flat


def _pairs(tubes: Tubes, p0: np.ndarray, p1: np.ndarray) -> _Pairs:
    """Every link ``p0 -> p1`` ``(..., 3)`` against the tube it broadcasts with, flattened."""
    a0 = np.asarray(p0, dtype=np.float64)
    a1 = np.asarray(p1, dtype=np.float64)
    shape = np.broadcast_shapes(a0.shape[:-1], a1.shape[:-1], tubes.shape)

    def flat(x: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
        return np.broadcast_to(x, (*shape, *tail)).reshape(-1, *tail)

    def cols(x: np.ndarray) -> tuple[np.ndarray, ...]:
        return tuple(np.ascontiguousarray(x[:, i, None]) for i in range(x.shape[1]))

    q0, q1 = flat(a0, (3,)), flat(a1, (3,))
    d = q1 - q0
    dd = np.sum(d * d, axis=-1)[:, None]
    origin, frame, length = flat(tubes.origin, (3,)), flat(tubes.frame, (3, 3)), flat(tubes.length, ())
    mean_coef, cov_coef = flat(tubes.mean_coef, (2, 2)), flat(tubes.cov_coef, (3, 3))
    f = _Flat(
        origin=cols(origin), e1=cols(frame[:, :, 0]), e2=cols(frame[:, :, 1]), e3=cols(frame[:, :, 2]),
        length=length[:, None], mean=cols(mean_coef.reshape(-1, 4)), cov_coef=cov_coef[:, None], p0=cols(q0),
        d=cols(d), dd=np.where(dd > 0.0, dd, 1.0), radius=float(np.sqrt(tubes.chi2)), weight=tubes.weight,
        floor=tubes.floor_mm2,
    )  # fmt: skip
    return _Pairs(shape, q0, q1, d, origin, frame, length, mean_coef, cov_coef, f)


def _link_inside(pr: _Pairs, tubes: Tubes, n_link: int) -> tuple[np.ndarray, np.ndarray]:
    """Step (1): whether any of ``n_link`` points along each link is inside its tube (exact test),
    bool ``(M,)``, and the first such point ``(M, 3)`` (the link's start where none is)."""
    t_link = np.linspace(0.0, 1.0, n_link)
    pts = pr.q0[:, None] + t_link[None, :, None] * pr.d[:, None]  # (M, n_link, 3)
    d2, _, axial_ok = section_mahalanobis_sq(
        pr.origin[:, None], pr.frame[:, None], pr.length[:, None], pr.mean_coef[:, None],
        pr.cov_coef[:, None], tubes.weight, tubes.floor_mm2, pts,
    )  # fmt: skip
    hit = axial_ok & (d2 <= tubes.chi2)  # (M, n_link)
    return hit.any(axis=1), pts[np.arange(len(pts)), np.argmax(hit, axis=1)]


def _lateral(f: _Flat) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """Squared distance to the link of the lateral surface point at ``(s, theta)``, both ``(M, C)``."""
    return lambda s, th: _to_link(f, _tube_points(f, s, np.cos(th), np.sin(th)))[0]


def _clip_s(s: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lateral surface's feasible set: ``s`` in [0, 1], any ``theta``."""
    return np.clip(s, 0.0, 1.0), th


@dataclass(frozen=True)
class _Grid:
    """The coarse ``n_s x n_theta`` grid over the lateral surface that seeds the searches: ``s`` and
    ``theta`` ``(1, n_s * n_theta)`` (``s`` major) and the squared distances ``(M, n_s * n_theta)``."""

    s: np.ndarray
    theta: np.ndarray
    value: np.ndarray
    n_s: int
    n_theta: int


def _surface_grid(f: _Flat, m: int, n_s: int, n_theta: int) -> _Grid:
    """The lateral surface's squared distances to the links on the coarse grid, for ``m`` pairs."""
    ring = 2.0 * np.pi * np.arange(n_theta) / n_theta
    gs, gth = (g.reshape(1, -1) for g in np.meshgrid(np.linspace(0.0, 1.0, n_s), ring, indexing="ij"))
    val = _lateral(f)(np.broadcast_to(gs, (m, gs.size)), np.broadcast_to(gth, (m, gs.size)))
    return _Grid(gs, gth, val, n_s, n_theta)


def _lateral_candidate(f: _Flat, grid: _Grid, n_starts: int, n_iter: int) -> _Candidate:
    """Step (2): the best of compass searches over ``(s, theta)`` from the grid's ``n_starts`` best
    points of each pair."""
    m = len(grid.value)
    rows = np.arange(m)
    n_starts = max(1, min(n_starts, grid.s.size - 1))
    best = np.argpartition(grid.value, n_starts - 1, axis=1)[:, :n_starts].ravel()  # (M * n_starts,)
    r_rows = np.repeat(rows, n_starts)
    s_l, th_l, v_l = _compass(
        _lateral(f.repeat(n_starts)), _clip_s, grid.s[0, best], grid.theta[0, best], grid.value[r_rows, best],
        np.full(len(best), 1.0 / (grid.n_s - 1)), np.full(len(best), 2.0 * np.pi / grid.n_theta), n_iter,
    )  # fmt: skip
    k = np.argmin(v_l.reshape(m, n_starts), axis=1)
    pick = rows * n_starts + k
    return v_l[pick], s_l[pick], np.cos(th_l[pick]), np.sin(th_l[pick])


def _rim_candidates(f: _Flat, grid: _Grid, n_iter: int) -> list[_Candidate]:
    """Step (3): the rims of the end faces, 1D compass searches over ``theta`` at ``s = 0`` and
    ``s = 1`` from the best grid point of the grid's first and last rows."""
    m, n_theta = len(grid.value), grid.n_theta
    rows = np.arange(m)
    out = []
    for s_end, row in ((0.0, 0), (1.0, grid.n_s - 1)):
        j = row * n_theta + np.argmin(grid.value[:, row * n_theta : (row + 1) * n_theta], axis=1)
        s_r, th_r, v_r = _compass(
            _lateral(f), _clip_s, np.full(m, s_end), grid.theta[0, j], grid.value[rows, j], np.zeros(m),
            np.full(m, 2.0 * np.pi / n_theta), n_iter,
        )  # fmt: skip
        out.append((v_r, s_r, np.cos(th_r), np.sin(th_r)))
    return out


def _face_candidates(pr: _Pairs, tubes: Tubes) -> list[_Candidate]:
    """Step (4): the interiors of the flat end faces, exactly. The link's closest point to a face
    interior is an end point (perpendicular foot inside the face ellipse) or the link's crossing of
    the face plane (squared distance 0); a foot outside the ellipse is no candidate (``inf``)."""
    m = len(pr.q0)
    e1 = pr.frame[:, :, 0]
    out = []
    for s_end in (0.0, 1.0):
        mu = pr.mean_coef[:, 0] + s_end * pr.mean_coef[:, 1]
        section = section_covariance(pr.cov_coef, np.full(m, s_end), tubes.weight, tubes.floor_mm2)
        c00, c01, c11, l1, l2 = section
        plane = s_end * pr.length
        h0 = np.sum((pr.q0 - pr.origin) * e1, axis=-1) - plane  # signed heights of the end points
        h1 = np.sum((pr.q1 - pr.origin) * e1, axis=-1) - plane
        dh = h1 - h0
        t_cross = np.clip(np.where(dh != 0.0, -h0 / np.where(dh != 0.0, dh, 1.0), 0.0), 0.0, 1.0)
        crosses = h0 * h1 <= 0.0
        zero, one = np.zeros(m), np.ones(m)
        for t_c, height, ok in ((zero, h0, one > 0), (one, h1, one > 0), (t_cross, zero, crosses)):
            foot = pr.q0 + t_c[:, None] * pr.d - height[:, None] * e1  # on the face plane
            y = np.sum((foot - pr.origin)[:, :, None] * pr.frame[:, :, 1:], axis=1)  # in-plane coordinates
            inside = ok & (section_quadform(c00, c01, c11, l1 * l2, y - mu) <= tubes.chi2)
            # the foot in the (s, w) parametrisation of _tube_points, for the common exit below
            w = _unit_disc(c00, c01, l1, l2, (y - mu) / np.sqrt(tubes.chi2))
            out.append((np.where(inside, height * height, np.inf), np.full(m, s_end), w[0], w[1]))
    return out


def _closest(pr: _Pairs, cands: list[_Candidate], any_hit: np.ndarray, hit_point: np.ndarray) -> TubeDistance:
    """The smallest candidate of each pair as the result, 0 where a link sample was inside
    (``any_hit``, at ``hit_point``) or the link crosses an end face inside its ellipse."""
    rows = np.arange(len(pr.q0))
    vals = np.stack([c[0] for c in cands], axis=1)
    pick = np.argmin(vals, axis=1)
    touch = vals[rows, pick] == 0.0  # the link crosses an end face inside its ellipse
    s_b, w0_b, w1_b = (np.stack([c[i] for c in cands], axis=1)[rows, pick][:, None] for i in (1, 2, 3))
    xyz = _tube_points(pr.flat, s_b, w0_b, w1_b)
    dist2, t = _to_link(pr.flat, xyz)
    on_tube = np.concatenate(xyz, axis=1)
    on_link = pr.q0 + t * pr.d
    dist = np.where(any_hit | touch, 0.0, np.sqrt(dist2[:, 0]))
    on_link = np.where(touch[:, None], on_tube, on_link)
    on_tube = np.where(any_hit[:, None], hit_point, on_tube)
    on_link = np.where(any_hit[:, None], hit_point, on_link)
    shape = pr.shape
    return TubeDistance(
        distance=dist.reshape(shape),
        on_link=on_link.reshape(*shape, 3),
        on_tube=on_tube.reshape(*shape, 3),
        intersects=(any_hit | touch).reshape(shape),
    )


def segment_to_tube_distance(
    tubes: Tubes,
    p0: np.ndarray,
    p1: np.ndarray,
    *,
    n_s: int = 17,
    n_theta: int = 24,
    n_link: int = 33,
    n_starts: int = 2,
    n_iter: int = 40,
) -> TubeDistance:
    """Shortest distance from line segments (robot links) to the tubes (0 where they intersect).

    Method: ``min |x - link|`` over the solid tube, the inner minimum over the link being the exact
    point-to-segment projection. (1) ``n_link`` points along the link are tested with the exact
    inside test; any inside gives distance 0. (2) Lateral surface, parametrised by ``(s, theta)``
    (the ellipse at ``s`` mapped from the unit circle by the Cholesky factor of its covariance): a
    coarse ``n_s x n_theta`` grid seeds a compass (pattern) search from its ``n_starts`` best points
    (8-point stencil, ``s`` clipped to [0, 1], step halving on failure, at most ``n_iter``
    iterations). (3) The rims of the two end faces: the same search over ``theta`` alone, seeded by
    the grid rows at ``s = 0`` and ``s = 1``. (4) The interiors of the flat end faces, in closed
    form: there the closest point is the perpendicular foot of a link end point, or the link's
    crossing of the face plane (distance 0), whenever it lies inside the face ellipse. The smallest
    candidate wins. Vectorised over all tubes and links (no Python loops over them).

    Accuracy: the searches stop at steps of ~1e-6 of the grid spacing, so a found minimum is exact to
    ~1e-7 of the tube length or better (well below a micrometre for human bones in mm; tested against
    dense brute force: never above it, and below it only by the brute force's own sampling error).
    The lateral surface is not convex (a tube can be waisted), so the search can miss the global
    minimum where another local minimum lies within the coarse grid's error of the seeds, about
    ``(pi r / n_theta)^2 / (2 d)`` for radius ``r`` and distance ``d`` (0.2 mm at r = d = 50 mm);
    raise ``n_theta``, ``n_s`` or ``n_starts`` to shrink it. A link that passes through the lateral
    surface between two of the ``n_link`` samples without ending inside gets distance ~0 from the
    search (and ``intersects`` False).

    Args:
        tubes: batch ``B``.
        p0, p1: ``(..., 3)`` link end points broadcasting against ``B`` (``(3,)``: one link for all
            tubes; ``(L, 1, 1, 3)``: ``L`` links against ``(T, S)`` tubes). Same units.
    Returns:
        :class:`TubeDistance` of shape ``broadcast(p0.shape[:-1], p1.shape[:-1], B)``.
    """
    pr = _pairs(tubes, p0, p1)
    any_hit, hit_point = _link_inside(pr, tubes, n_link)
    grid = _surface_grid(pr.flat, len(pr.q0), n_s, n_theta)
    cands = [_lateral_candidate(pr.flat, grid, n_starts, n_iter), *_rim_candidates(pr.flat, grid, n_iter)]
    cands += _face_candidates(pr, tubes)
    return _closest(pr, cands, any_hit, hit_point)
