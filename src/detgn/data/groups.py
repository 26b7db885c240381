"""Node groups: one recording holding several time-aligned point sets (a human, a partner or robot, an
object), each with its own skeleton or link list.

A :class:`GroupedMotion` maps group names (``human``, ``receiver``, ``giver``, ``robot``, ``object``,
...) to :class:`~detgn.data.motion.Motion` records that share one frame count, one frame rate, one unit
and one coordinate frame. Groups are resampled together (:meth:`GroupedMotion.resampled`: linear
interpolation on time, the same instants for every group) and converted together
(:meth:`GroupedMotion.in_units`), so they stay aligned.

A forecasting task names one group as the **target** (forecast, ``C_x = 3 J_target`` nodes) and zero or
more **context** groups (observed only, ``C_y = 3 sum J_context`` nodes, the paper's robot input):
:meth:`GroupedMotion.stacked` lays them out as one ``(T, J_target + sum J_context, 3)`` array, target
first, which is the order of :class:`detgn.model.tgn.TGN`'s input nodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from detgn.data.motion import DataError, Motion
from detgn.skeleton import Skeleton

UNIT_SCALE = {"m": 1.0, "mm": 1000.0}
"""Length units a recording may state, as multiples of one metre."""


def link_skeleton(name: str, joint_names: Sequence[str], links: Sequence[tuple[int, int]] = ()) -> Skeleton:
    """A skeleton given by joint names and a link list (no kinematic tree, no rest offsets).

    Args:
        name: the skeleton's name (e.g. the group name).
        joint_names: ``J`` unique names.
        links: ``(i, j)`` index pairs of the segments (bones, robot links); order within a pair is kept.
    Raises:
        ValueError: duplicate names, or a link index outside ``[0, J)`` or joining a point to itself.
    """
    names = tuple(str(n) for n in joint_names)
    pairs = tuple((int(a), int(b)) for a, b in links)
    for a, b in pairs:
        if not (0 <= a < len(names) and 0 <= b < len(names)) or a == b:
            raise ValueError(f"skeleton {name}: link ({a}, {b}) is not two distinct joints of {len(names)}")
    return Skeleton(name, names, (-1,) * len(names), None, None, pairs)


def stack_skeletons(parts: Sequence[tuple[str, Skeleton]]) -> Skeleton:
    """One skeleton of the groups' joints side by side (names ``group/joint``, links kept per group)."""
    names: list[str] = []
    parents: list[int] = []
    segments: list[tuple[int, int]] = []
    for group, skel in parts:
        base = len(names)
        names += [f"{group}/{n}" for n in skel.joint_names]
        parents += [p + base if p >= 0 else -1 for p in skel.parents]
        segments += [(a + base, b + base) for a, b in skel.segments]
    label = "+".join(group for group, _ in parts)
    return Skeleton(label, tuple(names), tuple(parents), None, None, tuple(segments))


def resample_positions(positions: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear interpolation on time from ``fps_in`` to ``fps_out``.

    Output frame ``k`` is at time ``k / fps_out`` (frame 0 at time 0, the first input frame), for every
    ``k`` with ``k / fps_out <= (T - 1) / fps_in``: no frame is extrapolated.

    Args:
        positions: ``(T, ...)`` values, any units.
    Returns:
        ``(T', ...)`` float32, ``T' = floor((T - 1) fps_out / fps_in) + 1``.
    """
    x = np.asarray(positions, dtype=np.float64)
    if fps_in <= 0 or fps_out <= 0:
        raise ValueError(f"frame rates must be positive, got {fps_in} -> {fps_out}")
    if fps_in == fps_out or len(x) < 2:
        return x.astype(np.float32)
    n_out = int(np.floor((len(x) - 1) * fps_out / fps_in + 1e-9)) + 1
    t = np.arange(n_out) * (fps_in / fps_out)  # output instants in input frames
    i0 = np.minimum(np.floor(t).astype(np.int64), len(x) - 2)
    w = (t - i0).reshape(-1, *([1] * (x.ndim - 1)))
    return ((1.0 - w) * x[i0] + w * x[i0 + 1]).astype(np.float32)


@dataclass(frozen=True, eq=False)
class GroupedMotion:
    """Time-aligned node groups of one recording.

    Attributes:
        groups: ``{name: Motion}``; every motion is ``(T, J_g, 3)`` with the same ``T``, ``fps`` and
            ``units``; each has its own skeleton (or link list, see :func:`link_skeleton`).
        frame: the coordinate frame all groups are expressed in (e.g. ``"world, z up"``).
        meta: descriptive fields: ``source`` (the file), ``dataset``, and e.g. ``task``/``trial``.
    """

    groups: dict[str, Motion]
    frame: str = "unspecified"
    meta: dict[str, str | int | float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        src = self.meta.get("source", "<recording>")
        if not self.groups:
            raise DataError(f"{src}: no node groups")
        first_name, first = next(iter(self.groups.items()))
        for name, m in self.groups.items():
            for what, value, ref in (
                ("frames", m.num_frames, first.num_frames),
                ("fps", m.fps, first.fps),
                ("units", m.units, first.units),
            ):
                if value != ref:
                    raise DataError(
                        f"{src}: group {name!r} has {what} {value}, group {first_name!r} has {ref}; "
                        "the groups of one recording must be time-aligned in one unit"
                    )

    @property
    def num_frames(self) -> int:
        return next(iter(self.groups.values())).num_frames

    @property
    def fps(self) -> float:
        return next(iter(self.groups.values())).fps

    @property
    def units(self) -> str:
        return next(iter(self.groups.values())).units

    def group(self, name: str) -> Motion:
        """The group ``name``; a :class:`DataError` naming the file and the groups present if absent."""
        if name not in self.groups:
            raise DataError(
                f"{self.meta.get('source', '<recording>')}: no node group {name!r} "
                f"(groups: {', '.join(self.groups)})"
            )
        return self.groups[name]

    def _map(self, fn, fps: float | None = None, units: str | None = None) -> GroupedMotion:
        out = {
            name: Motion(fn(m.positions), fps or m.fps, units or m.units, m.skeleton, dict(m.meta))
            for name, m in self.groups.items()
        }
        return GroupedMotion(out, self.frame, dict(self.meta))

    def resampled(self, fps: float) -> GroupedMotion:
        """All groups at ``fps`` by linear interpolation on time (:func:`resample_positions`)."""
        if fps == self.fps:
            return self
        return self._map(lambda p: resample_positions(p, self.fps, fps), fps=float(fps))

    def in_units(self, units: str) -> GroupedMotion:
        """All groups converted to ``units`` (``"m"`` or ``"mm"``)."""
        if units not in UNIT_SCALE:
            raise ValueError(f"unknown units {units!r}; known: {', '.join(UNIT_SCALE)}")
        if units == self.units:
            return self
        to, of = UNIT_SCALE[units], UNIT_SCALE[self.units]
        # by the whole ratio: one correctly rounded operation (mm -> m is x / 1000, not x * 0.001)
        if to >= of:
            return self._map(lambda p: (p * (to / of)).astype(np.float32), units=units)
        return self._map(lambda p: (p / (of / to)).astype(np.float32), units=units)

    def stacked(self, target: str, context: Sequence[str] = ()) -> Motion:
        """The target group's joints, then each context group's, as one :class:`Motion`.

        Returns:
            ``(T, J_target + sum J_context, 3)`` positions in this recording's units, with the
            :func:`stack_skeletons` skeleton (names ``group/joint``) and ``meta`` plus ``groups``.
        """
        names = [target, *context]
        if len(set(names)) != len(names):
            raise ValueError(f"target and context groups must be distinct, got {names}")
        parts = [self.group(n) for n in names]
        positions = np.concatenate([m.positions for m in parts], axis=1)
        skel = stack_skeletons([(n, m.skeleton) for n, m in zip(names, parts, strict=True)])
        meta = {**self.meta, "groups": "+".join(names)}
        return Motion(np.ascontiguousarray(positions, dtype=np.float32), self.fps, self.units, skel, meta)
