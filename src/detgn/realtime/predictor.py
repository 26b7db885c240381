"""Streaming forecasting for real-time use: one pose in per :meth:`Predictor.step`, a forecast out.

:class:`Predictor` joins the observation window (:class:`detgn.realtime.stream.ObservationStream`,
whose docstring is the contract for faulty input: rates, gaps, timestamps, missing joints,
implausible values) and a backend that runs the ensemble's sampling graph
(:mod:`detgn.realtime.backends`). Each step returns a :class:`StepResult` whose
:class:`~detgn.realtime.stream.Status` says what happened, and a :class:`Forecast` only when the
input was good enough to forecast from and the network's output is finite (else
``Status.NON_FINITE_FORECAST``, the window is reset). The ellipsoids and the proximity tubes come from
the one builder, :mod:`detgn.uncertainty.boundaries`, recalibrated by a stored ``calibration.json``.

Making a predictor changes nothing process-wide. A process that serves one predictor in a real-time
loop (``detgn bench`` times it so) takes two explicit steps: :func:`set_torch_threads` before making
it, :func:`freeze_gc` once it is made.

Units: poses and context in mm, timestamps and horizons in seconds, covariances in mm^2.
"""

from __future__ import annotations

import gc
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from detgn.config import PredictorConfig
from detgn.model.io import load_ensemble
from detgn.model.predictive import mc_samples
from detgn.model.shipped import resolve_model
from detgn.model.tgn import TGN, TGNConfig
from detgn.realtime.backends import make_backend, resolve_backend
from detgn.realtime.stream import FORECAST_MARGIN_MM, MAX_JOINT_SPEED_MM_S, ObservationStream, Status
from detgn.uncertainty.boundaries import Predictive, joint_boundaries, scaled
from detgn.uncertainty.calibration import LEVELS, Calibration, has_calibration
from detgn.uncertainty.ellipsoid import Ellipsoids
from detgn.uncertainty.online import OnlineCalibration, initial_factors, online_margin, online_step

if TYPE_CHECKING:
    from detgn.uncertainty.proximity import Proximity


@dataclass(frozen=True, eq=False)
class Forecast:
    """One forecast of the human joints, mm, starting at the input frame's timestamp.

    Attributes:
        timestamp: the input frame's timestamp (s); horizon ``k`` lies ``horizons_s[k]`` after it.
        horizons_s: ``(T,)`` seconds after ``timestamp``, ``(k + 1) / fps``.
        joint_names: ``J`` names, the order of the joint axis.
        mean: ``(T, J, 3)`` the point forecast: all members with dropout off, averaged, mm.
        samples: ``(M * S, T, J, 3)`` MC-dropout samples, member-major, mm; None when ``S = 0``.
        covariances: ``(T, J, 3, 3)`` the covariances of the ellipsoids (sample covariance,
            repaired, times the recalibration factor of level ``p`` where applied), mm^2; or None.
        ellipsoids: level-``p`` :class:`Ellipsoids` of batch shape ``(T, J)``, centred on the sample
            mean; or None.
        p: the ellipsoids' level.
        recalibrated: whether the stored conformal factors were applied (as the online update's start).
        held_joints: names of joints (``context{j}`` for context joints) held from an earlier frame
            somewhere in the window.
        predictive: the predictive distribution (None without uncertainty).
        factors: ``(T,)`` the factors on ``chi2_3(p)`` the ellipsoids were drawn with (stored or own
            level, moved by the online update); None without uncertainty.
        tube_factors: ``(T,)`` the factors the proximity tubes' samples are scaled with (None: none).
    """

    timestamp: float
    horizons_s: np.ndarray
    joint_names: tuple[str, ...]
    mean: np.ndarray
    samples: np.ndarray | None
    covariances: np.ndarray | None
    ellipsoids: Ellipsoids | None
    p: float
    recalibrated: bool
    held_joints: tuple[str, ...]
    predictive: Predictive | None = None
    factors: np.ndarray | None = None
    tube_factors: np.ndarray | None = None


@dataclass(frozen=True)
class StepResult:
    """The outcome of one :meth:`Predictor.step`: a status, a message saying why, maybe a forecast."""

    status: Status
    message: str
    forecast: Forecast | None = None

    @property
    def ok(self) -> bool:
        return self.status is Status.OK


class Predictor:
    """A streaming DE-TGN forecaster: :meth:`step` one frame at a time (see the module docstring).

    Args:
        model: the ensemble (``M`` members); ``human_nodes / 3`` joints, ``context_nodes`` extra.
        info: the run's info (``"joints"``: joint names; ``"fps"``: the model's rate; ``"segments"``:
            the bones, for the unit check and the proximity tubes).
        config: backend (``auto``: the fastest expected here, :func:`detgn.cpu.choose_backend`), device,
            samples, level and the fault handling (``model`` itself stays where it is: the backend runs
            a copy on ``config.device``).
        calibration: a stored recalibration (:class:`~detgn.uncertainty.calibration.Calibration`), or None.
    """

    def __init__(
        self,
        model: TGN,
        info: dict | None = None,
        config: PredictorConfig | None = None,
        calibration: Calibration | None = None,
    ) -> None:
        # "auto" is resolved here, once: config.backend is the backend that runs
        cfg, self.backend_choice = resolve_backend(config or PredictorConfig())
        self.config = cfg
        """The settings, ``backend`` resolved (``backend_choice``: what ``auto`` chose and why, or None)."""
        self.info = info = info or {}
        mc = model.cfg
        if mc.human_nodes % 3 or mc.context_nodes % 3:
            raise ValueError(f"human_nodes={mc.human_nodes}, context_nodes={mc.context_nodes}: not 3 a joint")
        self.joints, self.context_joints = mc.human_nodes // 3, mc.context_nodes // 3
        self._heads = mc.covariance_heads
        self.input_frames, self.output_frames = mc.input_frames, mc.output_frames
        self.fps = float(cfg.fps or info.get("fps", 25.0))
        names = tuple(info.get("joints", ())) or tuple(f"joint{j}" for j in range(self.joints))
        if len(names) != self.joints:
            raise ValueError(f"info['joints'] names {len(names)} joints, the model has {self.joints}")
        self.joint_names = names
        self.stream = ObservationStream(
            names,
            mc.input_frames,
            self.fps,
            context_joints=self.context_joints,
            segments=info.get("segments", ()),
            max_hold_frames=cfg.max_hold_frames,
            max_gap_s=cfg.max_gap_s,
            max_jump_s=cfg.max_jump_s,
            bone_range_mm=info.get("bone_range_mm"),
        )
        self.samples = mc_samples(cfg.samples, mc.covariance_heads)
        # a predictive distribution: the heads' Gaussians, or the spread of M x S >= 2 MC samples
        self.uncertain = mc.covariance_heads or mc.members * self.samples >= 2
        self.calibration = calibration if cfg.recalibrate and self.uncertain else None
        dof = model.level_dof()
        self._dof = None if dof is None else np.asarray(dof)  # (T,) Student-t levels
        self.horizons_s = np.arange(1, mc.output_frames + 1) / self.fps
        self.online: OnlineCalibration | None = None
        """The stream's calibration state (None without uncertainty): :meth:`step` feeds it back."""
        if self.uncertain:
            levels = tuple(sorted({*LEVELS, cfg.p}))
            start = initial_factors(levels, mc.output_frames, self.calibration, self._dof)
            step = online_step(cfg.online_step, calibration)
            frozen = not cfg.online
            self.online = OnlineCalibration(
                levels, start, self.horizons_s, step, frozen, cfg.max_gap_s, margin=online_margin(calibration)
            )
            # the tubes' factors before the update, by the rule of the drawn boundaries (the stored ones,
            # else the own 2D level); the update multiplies them by its ratio
            cal = self.calibration or Calibration()
            self._tube_start = cal.factor_at(self._dof, cfg.p, mc.output_frames, dim=2)
        self.window_s = self.stream.window_s
        self.backend = make_backend(model, info, cfg, self.samples, self.fps)
        self._warm_up(mc)

    def _warm_up(self, mc: TGNConfig) -> None:
        """One pass of the network and the ellipsoids on synthetic input, so the first real forecast
        does not pay for their first calls (compilation, the numba ellipsoid kernels' first call)."""
        self._predict(np.zeros((mc.input_frames, mc.nodes), np.float32))

    def _predict(self, observed: np.ndarray) -> tuple[Predictive, Ellipsoids | None] | None:
        """The predictive distribution of one ``(N, C)`` mm window and its unscaled level-``p`` ellipsoids
        (the floored covariance; :meth:`step` applies the factors); None when the network's output has
        NaN or inf."""
        out = self.backend.run(observed)
        if not all(np.isfinite(o).all() for o in out):
            return None
        mean, center, cov, samples = out
        pred = Predictive(mean, center, cov, samples, "heads" if self._heads else "mc-dropout", self._dof)
        return pred, (joint_boundaries(pred, self.config.p) if self.uncertain else None)

    @classmethod
    def from_run(cls, path: Path | str, **config) -> Predictor:
        """Load a run folder (``best.safetensors`` and, if present, ``calibration.json``), a weights
        file or a shipped model name; keyword arguments are :class:`PredictorConfig` fields, e.g.
        ``backend="onnx"``.

        Raises:
            TypeError: an unknown keyword.
            ValueError: a stored calibration without finite factors of level ``p`` for every horizon
                (a malformed one: :class:`~detgn.data.motion.DataError`, a ValueError).
        """
        known = {f.name for f in fields(PredictorConfig)}
        unknown = set(config) - known
        if unknown:
            raise TypeError(f"unknown Predictor option(s) {sorted(unknown)}; known: {sorted(known)}")
        cfg = PredictorConfig(**config)
        weights, calib_file = resolve_model(path)
        model, info = load_ensemble(weights)
        calibration = None
        if cfg.recalibrate and has_calibration(calib_file):
            calibration = Calibration.read(calib_file).require(cfg.p, model.cfg.output_frames)
        return cls(model, info, cfg, calibration)

    def reset(self, calibration: bool = False) -> None:
        """Forget every frame (the next one starts a new window, timestamps may start over) and the
        forecasts still waiting for their truth. The online calibration keeps its factors unless
        ``calibration`` (a new person): then it starts again from the stored ones."""
        self.stream.reset()
        if self.online is not None:
            self.online.reset() if calibration else self.online.forget_pending()

    def step(self, frame: np.ndarray, timestamp: float, context: np.ndarray | None = None) -> StepResult:
        """Add one frame and forecast from the window ending at it.

        Args:
            frame: ``(J, 3)`` human joint positions, mm, in the model's joint order; NaN marks a
                missing joint.
            timestamp: capture time in seconds (any origin), strictly increasing.
            context: ``(J_context, 3)`` context joints (partner / robot, ``context_nodes / 3``), mm,
                after the human joints in the model's input; required when the model has
                ``context_nodes > 0``; NaN marks a missing joint.
        Returns:
            :class:`StepResult`; ``.forecast`` is set only when ``.status`` is ``Status.OK``.
        """
        seen = self.stream.push(frame, timestamp, context)
        if self.online is not None and seen.status.accepted:
            self.online.observe(timestamp, frame)  # the truth of earlier forecasts' horizons
        if seen.window is None:
            return StepResult(seen.status, seen.message)
        predicted = self._predict(seen.window)
        if predicted is None:
            self.stream.clear_window()
            return StepResult(
                Status.NON_FINITE_FORECAST, "the forecast has NaN or inf values: no forecast; window reset"
            )
        pred, ell = predicted
        last = seen.window[-1, : 3 * self.joints].reshape(self.joints, 3)
        moved = np.linalg.norm(pred.mean - last, axis=-1).max(axis=1)  # (T,) mm, the farthest joint
        reach = MAX_JOINT_SPEED_MM_S * self.horizons_s + FORECAST_MARGIN_MM
        if np.any(moved > reach):
            k = int(np.argmax(moved > reach))
            return StepResult(
                Status.IMPLAUSIBLE_FORECAST,
                f"the forecast moves a joint {moved[k]:.4g} mm in {self.horizons_s[k]:.3g} s (more than "
                f"{reach[k]:.4g} mm): no forecast",
            )
        factors = tube_factors = None
        if self.online is not None and ell is not None:
            self.online.issue(timestamp, ell.center, ell.rotation, ell.eigenvalues)
            factors = self.online.factor(self.config.p)
            ratio = self.online.ratio(self.config.p)
            tube_factors = ratio if self._tube_start is None else self._tube_start * ratio
            ell = scaled(ell, factors)
        forecast = Forecast(
            timestamp=float(timestamp),
            horizons_s=self.horizons_s,
            joint_names=self.joint_names,
            mean=pred.mean,
            samples=pred.samples if len(pred.samples) else None,
            covariances=None if ell is None else ell.covariance,
            ellipsoids=ell,
            p=self.config.p,
            recalibrated=self.calibration is not None,
            held_joints=seen.held_joints,
            predictive=pred if self.uncertain else None,
            factors=factors,
            tube_factors=tube_factors,
        )
        return StepResult(Status.OK, "ok", forecast)

    def proximity(
        self,
        forecast: Forecast,
        partner: np.ndarray,
        links: Sequence[tuple[int, int]],
        segments: Sequence[tuple[int, int]] | None = None,
    ) -> Proximity:
        """Minimum distance of each partner/robot link to the forecast's level-``p`` segment tubes over
        the horizon, with the step and the points where it occurs
        (:func:`detgn.uncertainty.proximity.forecast_proximity`; tubes from the trajectory samples,
        recalibrated by the same factors as the ellipsoids).

        Args:
            forecast: a forecast with samples (heads models: ``PredictorConfig.draws > 0``; paper
                mode: ``samples > 0``).
            partner: ``(T, J_p, 3)`` partner points over the horizon (e.g. the robot's plan) or
                ``(J_p, 3)`` held at their current place, mm.
            links: the partner's links as index pairs into its points.
            segments: the human's bones as joint index pairs (default: the run's ``info["segments"]``).
        """
        from detgn.uncertainty.proximity import forecast_proximity

        if forecast.samples is None or len(forecast.samples) < 2:
            raise ValueError(
                "proximity needs trajectory samples: make the Predictor with draws > 0 (covariance "
                "heads) or samples > 0 (paper mode)"
            )
        bones = segments if segments is not None else self.info.get("segments")
        if not bones:
            raise ValueError("no human segments: pass segments=, or use a run whose info lists them")
        bones = [tuple(b) for b in bones]
        return forecast_proximity(forecast.samples, bones, partner, links, forecast.p, forecast.tube_factors)


# Process-wide steps of a serving process: explicit, never taken on import or when a Predictor is made.


def set_torch_threads(threads: int | None) -> None:
    """Run torch on ``threads`` CPU threads (``torch.set_num_threads``; None or 0: leave torch's default).

    torch's thread pool is process-wide: this sets the threads of every torch backend (and all other
    torch work) in the process. Call it before making the predictor, so that its warm-up (and a
    compiled backend's compilation) runs as its steps will. The ``onnx`` backend's session takes its
    own, :attr:`detgn.config.PredictorConfig.threads`.
    """
    if threads:
        torch.set_num_threads(threads)


def freeze_gc() -> None:
    """``gc.collect()``, then ``gc.freeze()``: every object alive now is left out of later collections.

    Call it once the predictor is made (and warmed up), in a process that serves it: a compiled graph
    holds about a million objects, and a full collection over them stalls one step in a few hundred by
    hundreds of milliseconds (docs/REALTIME.md); frozen, they are never scanned again.
    Process-wide, as Python's collector is (``gc.unfreeze()`` undoes it).
    """
    gc.collect()
    gc.freeze()
