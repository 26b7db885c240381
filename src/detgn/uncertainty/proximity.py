"""Proximity of a partner or robot to the human's forecast uncertainty boundary (the paper's safety use).

Given the human's level-``p`` segment tubes over the forecast horizon
(:func:`~detgn.uncertainty.boundaries.tube_boundaries` of the ``(K, T, J, 3)`` samples, batch ``(T, S)``,
recalibrated like the ellipsoids) and the partner's links (line segments) at every horizon step,
:func:`link_proximity` returns, for each partner link, the minimum over the horizon and over the human's
segments of the link-to-tube distance (:func:`~detgn.uncertainty.distance.segment_to_tube_distance`), with
the time step and the human segment where it occurs and the closest points on the link and on the tube. A
distance of 0 means the link enters the tube: at that step the human may, at level ``p``, be where the link
is.

The partner's links may move over the horizon (a robot's planned trajectory, ``(T, L, 3)`` end points) or
be held where they are now (``(L, 3)``, the same for every step). Units: whatever the samples are in
(mm in detgn), time steps are horizon indices (step ``k`` is ``(k + 1) / fps`` after the last observation).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from detgn.uncertainty.boundaries import tube_boundaries
from detgn.uncertainty.distance import segment_to_tube_distance
from detgn.uncertainty.tube import Tubes

__all__ = ["Proximity", "forecast_proximity", "link_endpoints", "link_proximity"]


@dataclass(frozen=True, eq=False)
class Proximity:
    """Closest approach of each partner link to the human's tubes over the horizon.

    Attributes:
        distance: ``(L,)`` minimum over horizon steps and human segments, units of the input (mm).
        step: ``(L,)`` int, the horizon index ``k`` of the minimum (the earliest one on ties).
        segment: ``(L,)`` int, index (into the tubes' segment axis) of the closest human segment.
        on_link: ``(L, 3)`` closest point on the partner link (at ``step``).
        on_tube: ``(L, 3)`` closest point of the human's tube (on its boundary where ``distance > 0``).
        intersects: ``(L,)`` bool, the link enters a tube at some step.
        per_step: ``(T, L)`` minimum over human segments at each horizon step.
    """

    distance: np.ndarray
    step: np.ndarray
    segment: np.ndarray
    on_link: np.ndarray
    on_tube: np.ndarray
    intersects: np.ndarray
    per_step: np.ndarray


def link_endpoints(positions: np.ndarray, links: Sequence[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """End points ``(..., L, 3)``, ``(..., L, 3)`` of the ``L`` links of a point group ``(..., J, 3)``."""
    pairs = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    x = np.asarray(positions, dtype=np.float64)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= x.shape[-2]):
        raise ValueError(f"link indices out of range for {x.shape[-2]} points")
    return x[..., pairs[:, 0], :], x[..., pairs[:, 1], :]


def link_proximity(tubes: Tubes, p0: np.ndarray, p1: np.ndarray, **search) -> Proximity:
    """Minimum distance of each partner link to the human's tubes over the horizon.

    Args:
        tubes: the human's tubes, batch shape ``(T, S)`` (horizon steps x segments).
        p0, p1: link end points, ``(T, L, 3)`` (moving links, one pose per horizon step) or ``(L, 3)``
            (the same links at every step), same units as the tubes.
        search: passed to :func:`~detgn.uncertainty.distance.segment_to_tube_distance` (``n_s``,
            ``n_theta``, ...).
    Returns:
        :class:`Proximity` over the ``L`` links.
    """
    if len(tubes.shape) != 2:
        raise ValueError(f"tubes must have batch shape (T, S), got {tubes.shape}")
    steps, segs = tubes.shape
    a0, a1 = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    if a0.shape != a1.shape or a0.shape[-1] != 3 or a0.ndim not in (2, 3):
        raise ValueError(f"p0 and p1 must both be (T, L, 3) or (L, 3), got {a0.shape} and {a1.shape}")
    if a0.ndim == 2:
        a0, a1 = (np.broadcast_to(x, (steps, *x.shape)) for x in (a0, a1))
    if a0.shape[0] != steps:
        raise ValueError(f"links given for {a0.shape[0]} steps, the tubes have {steps}")
    n_links = a0.shape[1]
    # (L, T, 1, 3) against tubes (T, S): every link, step and segment at once -> (L, T, S)
    d = segment_to_tube_distance(
        tubes, a0.transpose(1, 0, 2)[:, :, None], a1.transpose(1, 0, 2)[:, :, None], **search
    )
    flat = d.distance.reshape(n_links, steps * segs)
    best = np.argmin(flat, axis=1)  # first minimum: earliest step, then lowest segment
    rows = np.arange(n_links)
    on_link = d.on_link.reshape(n_links, steps * segs, 3)[rows, best]
    on_tube = d.on_tube.reshape(n_links, steps * segs, 3)[rows, best]
    return Proximity(
        distance=flat[rows, best],
        step=best // segs,
        segment=best % segs,
        on_link=on_link,
        on_tube=on_tube,
        intersects=np.asarray(d.intersects.reshape(n_links, -1).any(axis=1)),
        per_step=d.distance.min(axis=2).T,
    )


def forecast_proximity(
    samples: np.ndarray,
    segments: Sequence[tuple[int, int]],
    partner: np.ndarray,
    links: Sequence[tuple[int, int]],
    p: float = 0.95,
    factor: np.ndarray | None = None,
    **search,
) -> Proximity:
    """:func:`link_proximity` from forecast samples and a partner point group.

    Args:
        samples: ``(K, T, J, 3)`` the human's trajectory samples (e.g. ``Forecast.samples``, mm).
        segments: the human's ``S`` bones as joint index pairs.
        partner: ``(T, J_p, 3)`` partner/robot points over the horizon, or ``(J_p, 3)`` held (mm).
        links: the partner's ``L`` links as index pairs into its points.
        p: level of the tubes.
        factor: ``(T,)`` recalibration factors of level ``p``
            (:meth:`detgn.uncertainty.calibration.Calibration.factor`), or None for the raw tubes.
    """
    tubes = tube_boundaries(samples, segments, p, factor)
    p0, p1 = link_endpoints(partner, links)
    return link_proximity(tubes, p0, p1, **search)
