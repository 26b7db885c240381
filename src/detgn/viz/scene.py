"""One forecast window to draw, its uncertainty boundaries, and the colours every picture uses.

A :class:`ForecastScene` holds a window on the full skeleton of the data (e.g. CMU's 38 joints): the
observed frames, the ground truth, the ensemble mean, each member and the MC-dropout samples. The
forecaster predicts only ``predicted`` joints; the others are filled as the evaluation fills them
(copies of predicted joints, constant joints from the ground truth, see
:meth:`detgn.skeleton.EvalJoints.full_from_predicted`), so the drawn skeleton is the one that is scored.
All positions are in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from detgn.forecast import SamplingForecaster
from detgn.skeleton import EvalJoints, Skeleton
from detgn.uncertainty import boundaries as builder
from detgn.uncertainty.boundaries import Boundaries, Predictive
from detgn.uncertainty.calibration import Calibration
from detgn.uncertainty.segment import Tubes, tube_surface

__all__ = ["Boundaries", "ForecastScene", "boundaries", "boundary_label", "forecast_scene", "tube_mesh"]

SIDE_COLOURS = {"left": "#1f5fbf", "right": "#d62728", "centre": "#4d4d4d"}
"""Limb colours by the person's side (blue left, red right, dark grey spine and head)."""
PARTNER_COLOUR = "#2ca02c"
"""Robot or partner nodes (green, as the robot arm in the paper's Fig. 5)."""
TRUTH_OVERLAY_COLOUR = "#a3a3a3"
"""The ground truth drawn faintly behind a forecast."""


_TO_Z_UP = {  # proper rotations taking the data's vertical axis to +z
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),  # (x, y, z) -> (x, -z, y)
    "x": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),  # (x, y, z) -> (y, z, x)
    "-z": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),  # (x, y, z) -> (x, -y, -z)
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),  # (x, y, z) -> (x, z, -y)
    "-x": np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]]),  # (x, y, z) -> (z, y, -x)
}


def z_up_rotation(up: str) -> np.ndarray:
    """``(3, 3)`` rotation (det +1) that takes the data axis ``up`` (``"x"``, ``"y"``, ``"z"``, or a negative
    one, ``"-y"``: a camera frame with y down) to +z."""
    return _TO_Z_UP[up]


def to_z_up(points: np.ndarray, up: str) -> np.ndarray:
    """``(..., 3)`` points with vertical axis ``up`` rotated to a z-up frame, same units."""
    return np.asarray(points, np.float64) @ _TO_Z_UP[up].T


def rgba(hex_colour: str, alpha: float = 1.0) -> tuple[float, float, float, float]:
    """``"#rrggbb"`` and an opacity as an RGBA tuple in [0, 1]."""
    h = hex_colour.lstrip("#")
    return (int(h[0:2], 16) / 255.0, int(h[2:4], 16) / 255.0, int(h[4:6], 16) / 255.0, alpha)


def joint_sides(skel: Skeleton) -> list[str]:
    """``"left"``, ``"right"`` or ``"centre"`` for each joint of ``skel`` (by joint name)."""
    left, right = set(skel.left), set(skel.right)
    return ["left" if j in left else "right" if j in right else "centre" for j in range(skel.num_joints)]


def segment_sides(skel: Skeleton, segments: tuple[tuple[int, int], ...]) -> list[str]:
    """Side of each ``(parent, child)`` segment: the child's side, else the parent's, else centre."""
    sides = joint_sides(skel)
    return [sides[c] if sides[c] != "centre" else sides[p] for p, c in segments]


def link_ends(points: np.ndarray, links: tuple[tuple[int, int], ...]) -> np.ndarray:
    """``(..., L, 2, 3)`` end points of the ``(a, b)`` links between ``(..., P, 3)`` points."""
    idx = np.asarray(links, dtype=np.int64).reshape(-1, 2)
    return np.stack([points[..., idx[:, 0], :], points[..., idx[:, 1], :]], axis=-2)


def with_alpha(colours: np.ndarray, alpha: float) -> np.ndarray:
    """``(..., 4)`` RGBA colours with the opacity replaced by ``alpha``."""
    out = np.array(colours, dtype=np.float64, copy=True)
    out[..., 3] = alpha
    return out


@dataclass(frozen=True, eq=False)
class ForecastScene:
    """A forecast window on the full skeleton, in mm.

    Attributes:
        skeleton: the full skeleton of the data; its ``segments`` are the drawn bones.
        observed: ``(N, J, 3)`` observed frames, oldest first.
        truth: ``(T, J, 3)`` ground-truth future frames.
        mean: ``(T, J, 3)`` the point forecast (ensemble mean, dropout off).
        members: ``(M, T, J, 3)`` each member's forecast, or ``None``.
        samples: ``(K, T, J, 3)`` trajectory samples of the predictive distribution (paper mode: the
            ``M x S`` MC-dropout samples).
        predicted: indices of the joints the forecaster predicts (the others carry no uncertainty).
        fps: frames per second; future frame ``k`` lies ``(k + 1) / fps`` s after the last observed one.
        title: what the window is (dataset, file, window), shown on every picture.
        partner: ``(N + T, P, 3)`` robot or partner nodes over the whole window (drawn as given), or ``None``.
        partner_segments: ``(a, b)`` index pairs into the partner nodes, drawn as links.
        up: the data's vertical axis (``"y"`` for the Human3.6M and CMU releases; ``"-y"``: y down).
        predictive: the forecaster's predictive distribution of the predicted joints (batch
            ``(T, len(predicted))``), or ``None``: the samples' own mean and covariance are used.
    """

    skeleton: Skeleton
    observed: np.ndarray
    truth: np.ndarray
    mean: np.ndarray
    members: np.ndarray | None
    samples: np.ndarray
    predicted: tuple[int, ...]
    fps: float
    title: str
    partner: np.ndarray | None = None
    partner_segments: tuple[tuple[int, int], ...] = ()
    up: str = "y"
    predictive: Predictive | None = None

    def __post_init__(self) -> None:
        j = self.skeleton.num_joints
        t = self.truth.shape[0]
        checks = {
            "observed": (self.observed, (j, 3), 3),
            "truth": (self.truth, (j, 3), 3),
            "mean": (self.mean, (t, j, 3), 3),
            "samples": (self.samples, (t, j, 3), 4),
        }
        if self.members is not None:
            checks["members"] = (self.members, (t, j, 3), 4)
        for name, (arr, tail, ndim) in checks.items():
            if arr.ndim != ndim or arr.shape[-len(tail) :] != tail:
                raise ValueError(
                    f"ForecastScene.{name}: shape {arr.shape}, expected (..., {tail}) ({ndim}-D)"
                )
        if self.partner is not None:
            n = self.observed.shape[0] + t
            if self.partner.ndim != 3 or self.partner.shape[0] != n or self.partner.shape[2] != 3:
                raise ValueError(f"ForecastScene.partner: shape {self.partner.shape}, expected ({n}, P, 3)")
        if self.up not in _TO_Z_UP:
            raise ValueError(f"ForecastScene.up: {self.up!r}, expected one of {', '.join(_TO_Z_UP)}")

    @property
    def input_frames(self) -> int:
        return self.observed.shape[0]

    @property
    def output_frames(self) -> int:
        return self.truth.shape[0]

    def horizon_ms(self, frame: int) -> float:
        """Milliseconds after the last observed frame of future frame ``frame`` (0-based)."""
        return (frame + 1) * 1000.0 / self.fps

    @property
    def uncertain_segments(self) -> tuple[tuple[int, int], ...]:
        """Bones with at least one predicted end: those that get a tube."""
        pred = set(self.predicted)
        return tuple((a, b) for a, b in self.skeleton.segments if a in pred or b in pred)

    @property
    def bone_colours(self) -> np.ndarray:
        """``(S, 4)`` opaque RGBA of ``skeleton.segments``, by side."""
        return np.array([rgba(SIDE_COLOURS[s]) for s in segment_sides(self.skeleton, self.skeleton.segments)])

    @property
    def joint_colours(self) -> np.ndarray:
        """``(len(predicted), 4)`` opaque RGBA of the predicted joints, by side."""
        sides = joint_sides(self.skeleton)
        return np.array([rgba(SIDE_COLOURS[sides[j]]) for j in self.predicted])

    @property
    def tube_colours(self) -> np.ndarray:
        """``(len(uncertain_segments), 4)`` opaque RGBA of the tubes, by side."""
        return np.array(
            [rgba(SIDE_COLOURS[s]) for s in segment_sides(self.skeleton, self.uncertain_segments)]
        )


def forecast_scene(
    forecaster: SamplingForecaster,
    window: np.ndarray,
    eval_joints: EvalJoints,
    input_frames: int,
    samples: int,
    title: str,
    *,
    fps: float = 25.0,
    partner: np.ndarray | None = None,
    partner_segments: tuple[tuple[int, int], ...] = (),
    up: str = "y",
    model_input: np.ndarray | None = None,
) -> ForecastScene:
    """Run the forecaster on one window and lay the result out on the full skeleton.

    Args:
        forecaster: its members and predictive distribution are drawn (e.g.
            :class:`detgn.model.ensemble.EnsembleForecaster`), mm.
        window: ``(N + T, J_full, 3)`` the window, mm.
        eval_joints: which joints are predicted and how the full skeleton is assembled.
        input_frames: ``N``.
        samples: MC-dropout samples per member (covariance-heads models may use 0).
        partner: ``(N + T, P, 3)`` robot / partner nodes to draw (mm), or ``None``.
        model_input: ``(N, J_in, 3)`` what the forecaster observes, when it is more than the predicted
            joints of ``window`` (context joints after them, :meth:`detgn.data.windows.EvalWindows.split`).
    """
    window = np.asarray(window, np.float32)
    pred = list(eval_joints.predicted)
    obs, truth = window[:input_frames], window[input_frames:]
    t = truth.shape[0]
    x = (
        obs[None, :, pred] if model_input is None else np.asarray(model_input, np.float32)[None]
    )  # (1, N, J_in, 3)
    members = np.asarray(forecaster.forecast_members(x, t))[:, 0]  # (M, T, J_pred, 3)
    mean = members.mean(axis=0)
    dist = forecaster.predictive(x, t, samples).window(0)  # batch (T, J_pred)

    def full(p: np.ndarray) -> np.ndarray:
        return eval_joints.full_from_predicted(p, np.broadcast_to(truth, (*p.shape[:-3], *truth.shape)))

    return ForecastScene(
        skeleton=eval_joints.skeleton,
        observed=obs,
        truth=truth,
        mean=full(mean),
        members=full(members),
        samples=full(dist.samples),
        predicted=tuple(eval_joints.predicted),
        fps=fps,
        title=title,
        partner=partner,
        partner_segments=partner_segments,
        up=up,
        predictive=dist,
    )


def boundaries(
    scene: ForecastScene, p: float = 0.95, calibration: Calibration | None = None, n_stations: int = 8
) -> Boundaries:
    """Joint ellipsoids and segment tubes of the scene at level ``p``
    (:func:`detgn.uncertainty.boundaries.boundaries`: the ellipsoids from the predictive covariance,
    the tubes from the samples on the full skeleton, both recalibrated by the same rule when a
    ``calibration`` holding level ``p`` is given)."""
    pred = list(scene.predicted)
    dist = scene.predictive or Predictive.from_samples(scene.mean[:, pred], scene.samples[:, :, pred])
    return builder.boundaries(dist, p, calibration, scene.uncertain_segments, n_stations, scene.samples)


def boundary_label(
    p: float, recalibration: str | None, coverage: float | None = None, windows: int = 0
) -> str:
    """What a picture's boundary row draws, e.g. ``"p = 0.95 ellipsoids / tubes, recalibrated (stored with
    the model; coverage 0.962 on these 131 windows)"`` or ``"p = 0.95 ellipsoids / tubes, raw (not
    recalibrated; coverage ...)"``.

    Args:
        p: the level. recalibration: how the drawn boundaries were recalibrated (e.g. ``"stored with the
            model"``; ``""``: not said), or None: raw, the model's own level-``p`` regions.
        coverage: fraction of true joint positions inside the drawn kind of ellipsoid on the ``windows``
            scored windows (None: not said).
    """
    notes = ["not recalibrated"] if recalibration is None else [recalibration] if recalibration else []
    if coverage is not None:
        notes.append(f"coverage {coverage:.3f} on these {windows} windows")
    kind = "raw" if recalibration is None else "recalibrated"
    return f"p = {p:g} ellipsoids / tubes, {kind}" + (f" ({'; '.join(notes)})" if notes else "")


def tube_mesh(
    tubes: Tubes | None, frame: int, n_theta: int = 16, station_step: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Triangle mesh of the tubes of one future frame (the rings of
    :func:`detgn.uncertainty.segment.tube_surface` joined station to station; open ends, which the
    joint ellipsoids close).

    Args:
        tubes: batch ``(T, S)`` (None: no tubes, an empty mesh); frame: the future frame.
        n_theta: vertices per ring; station_step: use every ``station_step``-th station (and the last).
    Returns:
        vertices ``(S * Q * n_theta, 3)`` (mm, data frame), triangles ``(F, 3)`` (vertex indices) and
        the segment of each vertex ``(S * Q * n_theta,)``.
    """
    if tubes is None:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    rings = tube_surface(tubes, n_theta)[frame]  # (S, Q, R, 3)
    q_all = rings.shape[1]
    rings = rings[:, np.unique(np.r_[0:q_all:station_step, q_all - 1])]
    n_seg, q, r = rings.shape[:3]
    ids = np.arange(n_seg * q * r).reshape(n_seg, q, r)
    nxt = (np.arange(r) + 1) % r
    a, b = ids[:, :-1], ids[:, :-1][..., nxt]
    c, d = ids[:, 1:][..., nxt], ids[:, 1:]
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    return rings.reshape(-1, 3), tris, np.repeat(np.arange(n_seg), q * r)
