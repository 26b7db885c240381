"""The observation window of a streaming forecaster: poses in one at a time, checked, held, resampled.

Next to a robot the poses come one at a time from a tracker, at its own rate, with dropped frames,
joints it lost, and timestamps that repeat or go backwards. :class:`ObservationStream` keeps the
last frames, decides for each new one whether it can be used, and once the frames span the model's
input it gives the window a forecaster needs: ``N`` frames at the model's rate. It is pure numpy and
knows no model; :class:`detgn.realtime.predictor.Predictor` runs the network on its windows. Each
frame's outcome is a :class:`Status`.

Behaviour on faulty input (every case is tested):

- **Rates.** Frames may arrive at any rate (timestamps in seconds, strictly increasing). The
  window is the ``N`` instants ``t - (N - 1 - k) / fps`` (``k = 0..N-1``) ending at the newest
  frame's timestamp ``t``, at the model's ``fps`` (25), each linearly interpolated between the two
  stored frames around it (no anti-alias filter: a much faster source is sampled, not averaged).
  At the model's own rate the window is exactly the last ``N`` frames. The forecast starts at
  ``t``: horizon ``k`` is ``(k + 1) / fps`` seconds after it.
- **Window not yet full**: until the frames span ``(N - 1) / fps`` seconds (0.36 s for 10 frames
  at 25 fps), ``Status.FILLING``, no forecast.
- **Dropped frames (gaps).** A gap up to ``max_gap_s`` (default 0.12 s: 3 frame periods at 25 fps)
  is bridged by the interpolation; a longer one resets the window (``Status.GAP_RESET``): the new
  frame starts a new window, which must fill again before the next forecast.
- **Duplicate and out-of-order timestamps** (equal to, or earlier than, the last accepted one, or
  within :data:`MIN_INTERVAL_S` after it: the stored frames stay bounded whatever the input rate):
  the frame is rejected (``Status.DUPLICATE_TIMESTAMP``, ``Status.OUT_OF_ORDER``) and the state is
  unchanged; frames are never reordered. A NaN or infinite timestamp is ``Status.INVALID_TIMESTAMP``.
- **Wild timestamps.** A frame more than ``max_jump_s`` (default 2 s) after the last accepted one is not
  adopted as the new clock (``Status.TIMESTAMP_JUMP``, no forecast): if the next frame follows it within
  ``max_gap_s``, the stream really paused and the held frame starts a new window; otherwise (the next
  frame continues the old clock, or jumps again) it was a wild time and is dropped. One bad timestamp
  thus costs one frame, never the stream.
- **Missing joints**: a joint with any non-finite coordinate (mark lost joints with NaN) is
  missing. Its last good value is held for up to ``max_hold_frames`` consecutive input frames
  (forecasts report the held joints in :attr:`~detgn.realtime.predictor.Forecast.held_joints`); one
  more missing frame refuses to forecast and resets the window (``Status.MISSING_JOINTS``, the
  message names the joints), so no forecast is ever made from a joint held longer than that. A joint
  missing before any good value of it (e.g. right after a reset) has nothing to hold:
  ``Status.MISSING_JOINTS``. Context joints (partner, robot: the model's ``context_nodes / 3`` extra
  input joints) are treated the same way.
- **Implausible values** (``Status.IMPLAUSIBLE_INPUT``, frame rejected, state unchanged): a coordinate
  (human or context) beyond float32's range, or a human pose whose median segment length (the run's
  ``info["segments"]``, else all joint pairs) is outside
  :data:`~detgn.data.motion.PLAUSIBLE_SEGMENT_MM` (5 mm to 5 m), e.g. a pose in metres given as mm;
  the message says which unit it looks like.
- **Garbage that looks like numbers** (``Status.IMPLAUSIBLE_INPUT``, frame rejected, state unchanged): a
  coordinate farther than :data:`MAX_COORDINATE_MM` (100 m) from the origin; any bone (the run's
  ``info["segments"]``) shorter or longer than the training data's range for it (``info["bone_range_mm"]``)
  by more than :data:`BONE_MARGIN`, else outside :data:`GENERIC_BONE_MM`; a joint faster than
  :data:`MAX_JOINT_SPEED_MM_S` (30 m/s), or the mean of the person's joints faster than
  :data:`MAX_BODY_SPEED_MM_S` (15 m/s), from the stored frame before it. When
  :data:`SPEED_RESTART_FRAMES` frames in a row are too fast, the stored frame was the outlier: the window
  restarts at the newest (``Status.GAP_RESET``). Coordinates that are not real numbers (strings, complex,
  booleans) are a ``ValueError``.
- **Non-finite forecast** (the predictor's check on the network's output, not the stream's): a
  forecast (mean, samples or covariances) with NaN or inf is never returned:
  ``Status.NON_FINITE_FORECAST``, no forecast, the window is reset (:meth:`ObservationStream.clear_window`).
  A finite forecast that moves a joint farther than the speed limit allows (``Status.IMPLAUSIBLE_FORECAST``)
  is not returned either.

Units: poses and context in mm, timestamps and horizons in seconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from detgn.data.motion import units_problem

MIN_INTERVAL_S = 5e-4
"""Frames closer than this to the last accepted one (s) are duplicates: no tracker runs above 2 kHz, and
the window stores every frame within its span, so this bounds it (at 25 fps: 720 frames)."""
MAX_COORDINATE_MM = 1e5
"""No coordinate lies farther than this from the origin (100 m): a tracker's or a cell's frame is never that
large, so such a value is garbage (a joint set to 1e12, a frame offset by 1e9)."""
MAX_JOINT_SPEED_MM_S = 30_000.0
"""The fastest a tracked joint moves between two frames, mm/s (30 m/s: above a pitcher's hand at release,
about 20-25 m/s for most throws; a joint 4 m away one frame later moves 100 m/s at 25 fps)."""
MAX_BODY_SPEED_MM_S = 15_000.0
"""The fastest the mean of a person's joints moves between two frames, mm/s (15 m/s: above a sprinter's
12.4 m/s peak); a whole body re-tracked metres away moves faster."""
SPEED_RESTART_FRAMES = 3
"""After this many frames in a row refused for their speed, the stored frame was the outlier: the window
restarts at the newest one (``Status.GAP_RESET``)."""
BONE_MARGIN = 1.5
"""A bone may be up to this factor shorter or longer than the training data's range (another person's
proportions, tracker noise)."""
FORECAST_MARGIN_MM = 500.0
"""How far beyond ``MAX_JOINT_SPEED_MM_S`` times the horizon a forecast joint may lie from its last observed
place before the forecast is refused (``Status.IMPLAUSIBLE_FORECAST``)."""
GENERIC_BONE_MM = (5.0, 1500.0)
"""Each bone's range when the model stores none: no human bone is longer than 1.5 m."""


class Status(StrEnum):
    """What a :meth:`~detgn.realtime.predictor.Predictor.step` did with its frame."""

    OK = "ok"
    """A forecast was made (from :meth:`ObservationStream.push`: the window is full, forecast from it)."""
    FILLING = "filling"
    """The frame was stored; the window does not yet span ``N`` frames at the model's rate."""
    GAP_RESET = "gap_reset"
    """The time since the previous frame exceeded ``max_gap_s``: the window restarted at this frame."""
    MISSING_JOINTS = "missing_joints"
    """Joints missing longer than ``max_hold_frames`` (or with no earlier value): no forecast, reset."""
    DUPLICATE_TIMESTAMP = "duplicate_timestamp"
    """Same timestamp as the last accepted frame: rejected, state unchanged."""
    OUT_OF_ORDER = "out_of_order"
    """Timestamp earlier than the last accepted frame: rejected, state unchanged."""
    INVALID_TIMESTAMP = "invalid_timestamp"
    """NaN or infinite timestamp: rejected, state unchanged."""
    TIMESTAMP_JUMP = "timestamp_jump"
    """Timestamp more than ``max_jump_s`` after the last accepted one: held, not used, until the next frame
    decides (it follows within ``max_gap_s``: a pause, the held frame starts a new window; otherwise a wild
    time, dropped, the clock unchanged)."""
    IMPLAUSIBLE_INPUT = "implausible_input"
    """A coordinate beyond float32, or a pose not in mm (median segment length outside 5 mm to 5 m, e.g.
    metres): rejected, state unchanged."""
    NON_FINITE_FORECAST = "non_finite_forecast"
    """The network's forecast has NaN or inf values: no forecast, window reset."""
    IMPLAUSIBLE_FORECAST = "implausible_forecast"
    """The forecast moves a joint farther from its last observed place than :data:`MAX_JOINT_SPEED_MM_S`
    allows by that horizon (plus :data:`FORECAST_MARGIN_MM`): no forecast, the window is kept."""

    @property
    def accepted(self) -> bool:
        """Whether the frame was taken as an observation (its finite joints are the truth of earlier
        forecasts: :mod:`detgn.uncertainty.online`)."""
        return self in (Status.OK, Status.FILLING, Status.GAP_RESET, Status.MISSING_JOINTS)


@dataclass(frozen=True, eq=False)
class Observation:
    """What :meth:`ObservationStream.push` did with one frame.

    Attributes:
        status: ``Status.OK`` when the window is full (``window`` is set), else why there is no window.
        message: why, in one line.
        window: ``(N, C)`` float32 mm, the model's input at the instants ending at the frame's
            timestamp (human joints flattened, then the context); None unless ``status`` is OK.
        held_joints: names of joints (``context{j}`` for context joints) held from an earlier frame
            somewhere in the window.
    """

    status: Status
    message: str
    window: np.ndarray | None = None
    held_joints: tuple[str, ...] = ()


class ObservationStream:
    """The last frames of one tracked person (and its context), checked as the module docstring says.

    Args:
        joint_names: ``J`` names of the human joints, in the model's joint order.
        input_frames: ``N``, the frames of a window at ``fps``.
        fps: the model's frame rate (Hz); the window spans ``(N - 1) / fps`` seconds.
        context_joints: extra input joints after the human ones (partner, robot), named ``context{j}``.
        segments: the human's bones as joint index pairs, whose median length checks the unit (none:
            every pair of joints).
        max_hold_frames: a missing joint's last good value is held for up to this many input frames.
        max_gap_s: the longest time between two frames bridged by interpolation (s).
        max_jump_s: a frame later than this after the last accepted one is held until the next frame
            confirms its clock (s; ``Status.TIMESTAMP_JUMP``).
        bone_range_mm: ``(S, 2)`` the shortest and longest length of each of ``segments`` in the training
            data (the model's ``info["bone_range_mm"]``), mm; None: :data:`GENERIC_BONE_MM` for each.
    """

    def __init__(
        self,
        joint_names: Sequence[str],
        input_frames: int,
        fps: float,
        *,
        context_joints: int = 0,
        segments: Sequence[Sequence[int]] = (),
        max_hold_frames: int,
        max_gap_s: float,
        max_jump_s: float = 2.0,
        bone_range_mm: Sequence[Sequence[float]] | None = None,
    ) -> None:
        self.joint_names = tuple(joint_names)
        self.joints, self.context_joints = len(self.joint_names), context_joints
        self.input_frames, self.fps = input_frames, float(fps)
        self.max_hold_frames, self.max_gap_s, self.max_jump_s = max_hold_frames, max_gap_s, max_jump_s
        self.window_s = (input_frames - 1) / self.fps
        self._offsets = (np.arange(input_frames) - (input_frames - 1)) / self.fps  # (N,) s
        context = [f"context{j}" for j in range(context_joints)]
        self._node_names = np.repeat([*self.joint_names, *context], 3)  # (C,) the joint of every node
        bones = [(int(a), int(b)) for a, b in segments if max(a, b) < self.joints]
        # the pairs whose median length checks the unit: the run's bones, else every pair of joints
        self._unit_pairs = (
            np.array(bones, np.int64) if bones else np.stack(np.triu_indices(self.joints, 1), 1)
        )
        self._bones = np.array(bones, np.int64).reshape(-1, 2)
        ranges = np.asarray(bone_range_mm if bone_range_mm is not None else [GENERIC_BONE_MM] * len(bones))
        if bone_range_mm is not None and ranges.shape != (len(bones), 2):
            raise ValueError(f"bone_range_mm has shape {ranges.shape}, segments {len(bones)} bones")
        self._bone_lo = ranges[:, 0] / BONE_MARGIN if len(bones) else np.zeros(0)
        self._bone_hi = ranges[:, 1] * BONE_MARGIN if len(bones) else np.zeros(0)
        self._too_fast = 0
        self.reset()

    def reset(self) -> None:
        """Forget every frame (the next one starts a new window, timestamps may start over)."""
        self._times: list[float] = []
        self._values: list[np.ndarray] = []  # (C,) mm per stored frame, all finite
        self._held: list[np.ndarray] = []  # (C,) bool: node held from an earlier frame
        self._missing_run = np.zeros(3 * (self.joints + self.context_joints), np.int64)
        self._last_t: float | None = None
        self._jump: tuple[float, np.ndarray] | None = None  # a frame far ahead, held until confirmed

    def clear_window(self) -> None:
        """Drop the stored frames: the window must fill again. The last accepted timestamp and how long
        each joint has been missing are kept."""
        self._times, self._values, self._held = [], [], []

    def push(self, frame: np.ndarray, timestamp: float, context: np.ndarray | None = None) -> Observation:
        """Check one frame, store it if it can be used, and give the window ending at it once full.

        Args:
            frame: ``(J, 3)`` human joint positions, mm, in the model's joint order; NaN marks a
                missing joint.
            timestamp: capture time in seconds (any origin), strictly increasing.
            context: ``(J_context, 3)`` context joints, mm; required when ``context_joints > 0``;
                NaN marks a missing joint.
        Returns:
            :class:`Observation`; ``.window`` is set only when ``.status`` is ``Status.OK``.
        Raises:
            ValueError: a frame or context of the wrong shape, or context the stream has no room for.
        """
        vec = self._node_vector(frame, context)
        t = float(timestamp)
        if not np.isfinite(t):
            return Observation(
                Status.INVALID_TIMESTAMP, f"timestamp {timestamp!r} not finite: frame rejected"
            )
        self._settle_jump(t)
        if self._last_t is not None and t <= self._last_t:
            status = Status.DUPLICATE_TIMESTAMP if t == self._last_t else Status.OUT_OF_ORDER
            return Observation(status, f"timestamp {t!r} s <= last accepted {self._last_t!r} s: rejected")
        if self._last_t is not None and t - self._last_t < MIN_INTERVAL_S:
            return Observation(
                Status.DUPLICATE_TIMESTAMP,
                f"timestamp {t!r} s within {MIN_INTERVAL_S * 1e3:g} ms of the last accepted "
                f"{self._last_t!r} s (faster than any tracker): rejected",
            )
        if self._last_t is not None and t - self._last_t > self.max_jump_s:
            self._jump = (t, vec)
            return Observation(
                Status.TIMESTAMP_JUMP,
                f"timestamp {t!r} s jumps {t - self._last_t:.3g} s > max_jump_s={self.max_jump_s:g} s ahead: "
                f"held; the next frame adopts it only if it follows within max_gap_s={self.max_gap_s:g} s",
            )
        return self._accept(vec, t)

    def _settle_jump(self, t: float) -> None:
        """Decide a held jump (``Status.TIMESTAMP_JUMP``) by the next frame, at ``t``: one that follows it
        within ``max_gap_s`` confirms the new clock (the held frame is stored and starts a new window); any
        other shows it was wild, and it is dropped (a later jump is held in its place by :meth:`push`)."""
        if self._jump is None:
            return
        held_t, held_vec = self._jump
        self._jump = None
        if held_t < t <= held_t + self.max_gap_s:
            self._accept(held_vec, held_t)  # a real pause: the clock moved on

    def _accept(self, vec: np.ndarray, t: float) -> Observation:
        """Store a frame whose timestamp follows the clock (see :meth:`push`)."""
        why = self._implausible(vec)
        if why is not None:
            return Observation(Status.IMPLAUSIBLE_INPUT, f"{why}; frame rejected")
        fast = self._too_fast_from_last(vec, t)
        restarted = fast is not None  # past here only when SPEED_RESTART_FRAMES in a row were too fast
        if restarted:
            self._too_fast += 1
            if self._too_fast < SPEED_RESTART_FRAMES:
                return Observation(Status.IMPLAUSIBLE_INPUT, f"{fast}; frame rejected")
            self.clear_window()  # the frames keep disagreeing with the stored one: it was the outlier
        self._too_fast = 0
        self._last_t = t
        gap = None
        if self._times and t - self._times[-1] > self.max_gap_s:
            gap = t - self._times[-1]
            self.clear_window()
        missing = self._missing(vec)
        self._missing_run = np.where(missing, self._missing_run + 1, 0)
        if missing.any():
            k = self.max_hold_frames
            if not self._times or self._missing_run.max() > k:
                why = f"missing > max_hold_frames={k} frames" if self._times else "no earlier value to hold"
                too_long = missing & ((self._missing_run > k) | (not self._times))
                names = ", ".join(self._names(too_long))
                self.clear_window()
                return Observation(
                    Status.MISSING_JOINTS, f"{names}: {why}; window reset, no forecast until it refills"
                )
            vec = np.where(missing, self._values[-1], vec)
        self._times.append(t)
        self._values.append(vec)
        self._held.append(missing)
        self._prune(t)
        if gap is not None:
            return Observation(
                Status.GAP_RESET,
                f"gap of {gap:.3f} s > max_gap_s={self.max_gap_s} s: window restarted at {t} s",
            )
        if restarted:
            return Observation(
                Status.GAP_RESET,
                f"{SPEED_RESTART_FRAMES} frames in a row too fast from the stored one: window restarted "
                f"at {t} s",
            )
        span = t - self._times[0]
        if span < self.window_s - 1e-3 / self.fps:
            return Observation(
                Status.FILLING,
                f"window not full: {span:.3f} of {self.window_s:.3f} s "
                f"({self.input_frames} frames at {self.fps:g} fps)",
            )
        window, held = self._window(t)
        return Observation(Status.OK, "window full", window, tuple(self._names(held)))

    def _node_vector(self, frame: np.ndarray, context: np.ndarray | None) -> np.ndarray:
        """``(C,)`` float64 mm: the frame's joints flattened, then the context; shapes checked."""
        for name, a in (("frame", frame), ("context", context)):
            # numpy would read "12.5" as a number and drop an imaginary part with only a warning
            if a is not None and np.asarray(a).dtype.kind not in "fiu":
                raise ValueError(f"{name} must hold real numbers (mm), got dtype {np.asarray(a).dtype}")
        frame = np.asarray(frame, np.float64)
        if frame.shape != (self.joints, 3):
            raise ValueError(f"frame must be ({self.joints}, 3) mm, got {frame.shape}")
        if self.context_joints == 0:
            if context is not None:
                raise ValueError("context given, but the model has no context nodes (context_nodes=0)")
            return frame.reshape(-1)
        if context is None:
            raise ValueError(f"the model needs context ({self.context_joints}, 3) mm with every frame")
        ctx = np.asarray(context, np.float64)
        if ctx.shape != (self.context_joints, 3):
            raise ValueError(f"context must be ({self.context_joints}, 3) mm, got {ctx.shape}")
        return np.concatenate([frame.reshape(-1), ctx.reshape(-1)])

    def _missing(self, vec: np.ndarray) -> np.ndarray:
        """``(C,)`` bool: nodes without a value; a joint is missing as a whole if any coordinate is."""
        return np.repeat((~np.isfinite(vec)).reshape(-1, 3).any(axis=1), 3)

    def _names(self, nodes: np.ndarray) -> list[str]:
        return list(dict.fromkeys(self._node_names[nodes]))  # joints once each, in order

    def _implausible(self, vec: np.ndarray) -> str | None:
        """Why the ``(C,)`` mm frame cannot be used (see ``Status.IMPLAUSIBLE_INPUT``), or None."""
        huge = np.abs(vec) > np.finfo(np.float32).max  # NaN compares False: missing, not huge
        if huge.any():
            return f"{', '.join(self._names(huge))}: coordinate {vec[huge][0]:.3g} mm beyond float32's range"
        human = vec[: 3 * self.joints].reshape(-1, 3)
        problem = units_problem(human, self._unit_pairs, "mm")
        if problem is not None:
            return problem[1]
        far = np.abs(vec) > MAX_COORDINATE_MM
        if far.any():
            names = ", ".join(self._names(far))
            return f"{names}: coordinate {vec[far][0]:.3g} mm, beyond {MAX_COORDINATE_MM:g} mm"
        if len(self._bones):
            length = np.linalg.norm(
                human[self._bones[:, 0]] - human[self._bones[:, 1]], axis=1
            )  # (S,) NaN: lost
            bad = (length < self._bone_lo) | (length > self._bone_hi)
            if bad.any():
                i = int(np.argmax(bad))
                a, b = (self.joint_names[k] for k in self._bones[i])
                lo, hi = self._bone_lo[i], self._bone_hi[i]
                return f"bone {a}-{b} {length[i]:.4g} mm, outside {lo:.4g}-{hi:.4g} mm"
        return None

    def _too_fast_from_last(self, vec: np.ndarray, t: float) -> str | None:
        """Why the frame moves a joint faster than :data:`MAX_JOINT_SPEED_MM_S` from the stored frame
        before it (within ``max_gap_s``), or None."""
        if not self._times or t - self._times[-1] > self.max_gap_s:
            return None
        dt = t - self._times[-1]
        delta = (vec - self._values[-1]).reshape(-1, 3)  # (J + J_ctx, 3) mm, NaN: lost
        seen = np.isfinite(delta[: self.joints]).all(axis=1)
        body = np.linalg.norm(delta[: self.joints][seen].mean(axis=0)) / dt if seen.any() else 0.0
        if body > MAX_BODY_SPEED_MM_S:
            limit = MAX_BODY_SPEED_MM_S / 1000
            return f"the body moved {body * dt:.4g} mm in {dt:.3g} s ({body / 1000:.3g} m/s > {limit:g} m/s)"
        step = np.linalg.norm(delta, axis=1)
        speed = step / dt
        fast = speed > MAX_JOINT_SPEED_MM_S
        if not fast.any():
            return None
        k = int(np.argmax(fast))
        name = self._node_names[3 * k]
        limit = MAX_JOINT_SPEED_MM_S / 1000
        return f"{name} moved {step[k]:.4g} mm in {dt:.3g} s ({speed[k] / 1000:.3g} m/s > {limit:g} m/s)"

    def _prune(self, t: float) -> None:
        """Drop frames that no window instant can need (keep one at or before the window's start)."""
        start = t - self.window_s
        drop = 0
        while drop + 1 < len(self._times) and self._times[drop + 1] <= start:
            drop += 1
        if drop:
            del self._times[:drop], self._values[:drop], self._held[:drop]

    def _window(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(N, C)`` float32 mm at the instants ``t + offsets``, interpolated; and ``(C,)`` held nodes."""
        times = np.asarray(self._times)
        values = np.asarray(self._values)  # (n, C)
        held = np.any(self._held, axis=0)
        if len(times) == 1:
            return np.repeat(values, self.input_frames, axis=0).astype(np.float32), held
        q = np.clip(t + self._offsets, times[0], times[-1])  # (N,)
        i = np.clip(np.searchsorted(times, q, side="right") - 1, 0, len(times) - 2)
        w = ((q - times[i]) / (times[i + 1] - times[i]))[:, None]
        window = values[i] * (1.0 - w) + values[i + 1] * w  # (N, C)
        return window.astype(np.float32), held
