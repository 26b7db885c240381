"""The trained deep ensemble as a :class:`detgn.forecast.SamplingForecaster`: point forecasts, members, and
the predictive distribution (:class:`detgn.uncertainty.boundaries.Predictive`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from detgn.config import resolve_device
from detgn.data.motion import units_problem
from detgn.model.io import load_ensemble
from detgn.model.predictive import MM_PER_M, PAPER_SAMPLES, mc_samples
from detgn.model.sampling import SamplingGraph
from detgn.model.shipped import is_shipped, resolve_model, shipped_names
from detgn.model.tgn import TGN
from detgn.skeleton import PRESETS, skeleton
from detgn.uncertainty.boundaries import Predictive

__all__ = ["MM_PER_M", "PAPER_SAMPLES", "EnsembleForecaster", "load_model"]

DEFAULT_DRAWS = 16
"""Trajectories drawn per member (and MC-dropout pass) from a covariance-heads model's Gaussians."""


class EnsembleForecaster:
    """DE-TGN as a :class:`detgn.forecast.SamplingForecaster`. Inputs and outputs in mm, ``(B, N, J, 3)`` in.

    Observations: the last ``N`` poses (``cfg.input_frames``, oldest first, at ``info["fps"]``, 25 for
    the shipped models) of the ``J`` forecast joints in the order of ``info["joints"]`` (Human3.6M: the 22
    of :data:`detgn.skeleton.H36M_EVAL`), millimetres, in the training data's frame (Human3.6M and CMU: y
    up, global translation and rotation zeroed as their loaders give them; handover: world, z up). One
    window ``(N, J, 3)`` is accepted as well: :meth:`forecast`, :meth:`forecast_members`,
    :meth:`predictive` and :meth:`sample` then return it without the batch axis (the batched result's
    window 0). The dataset's full skeleton (e.g. Human3.6M's 32 joints as :mod:`detgn.data.h36m` gives
    them) is accepted too: the model's joints are picked from it by name
    (:meth:`full_skeleton_joints`; models without context groups).

    Every method refuses, with a one-line ``ValueError``, observations with NaN or inf (naming the window,
    frame and joint) and poses that are not a body in mm (median segment length outside
    :data:`detgn.data.motion.PLAUSIBLE_SEGMENT_MM`, e.g. metres: the check of the streaming Predictor).

    A model trained with context groups (partner, robot: ``TGNConfig.context_nodes > 0``) takes
    ``(B, N, J + J_context, 3)``, the context joints after the forecast ones (:attr:`context_joints`),
    and still returns the ``J`` forecast joints only.

    - :meth:`forecast`: the ensemble mean with dropout off (the point forecast).
    - :meth:`forecast_members`: each member alone, dropout off.
    - :meth:`predictive`: the predictive distribution (moments and trajectory samples) from
      :class:`detgn.model.sampling.SamplingGraph`, the graph the Predictor and the ONNX export run.
    - :meth:`sample`: its samples only.

    ``draws``: trajectories drawn per member (and MC-dropout pass) of a covariance-heads model.
    ``device``: where the network runs (:func:`detgn.config.resolve_device`; ``model`` is moved there);
    the observations go to it and the results come back to the CPU as numpy.
    """

    def __init__(
        self,
        model: TGN,
        name: str = "de-tgn",
        info: dict | None = None,
        device: str = "auto",
        draws: int = DEFAULT_DRAWS,
    ) -> None:
        self.device = resolve_device(device)
        self.model = model.eval().to(self.device)
        self.name = name
        self.info = info or {}
        self.draws = draws
        self.max_batch = 256  # windows per forward pass (the dense attention is (M, B, heads, C, C))
        self._graphs: dict[int, SamplingGraph] = {}

    @classmethod
    def from_path(
        cls, path: str | Path, device: str = "auto", draws: int = DEFAULT_DRAWS
    ) -> EnsembleForecaster:
        """Load a run folder (its ``best.safetensors``), a weights file or a shipped model name."""
        model, info = load_ensemble(resolve_model(path)[0])
        return cls(model, name=str(path), info=info, device=device, draws=draws)

    @property
    def members(self) -> int:
        """``M``, the ensemble's members (``TGNConfig.members``)."""
        return self.model.cfg.members

    @property
    def heads(self) -> bool:
        """Whether the members predict their own covariance (else: the paper's MC-dropout spread only)."""
        return self.model.cfg.covariance_heads

    def mc_samples(self, requested: int | None) -> int:
        """MC-dropout passes per member for this model (:func:`detgn.model.predictive.mc_samples`)."""
        return mc_samples(requested, self.heads)

    @property
    def context_joints(self) -> int:
        """Joints of the context groups the model observes after the forecast joints (0: none)."""
        return self.model.cfg.context_nodes // 3

    @property
    def frames(self) -> tuple[int, int]:
        """``(N, T)``: the observed and forecast frames (at the model's fps) it was trained on."""
        return self.model.cfg.input_frames, self.model.cfg.output_frames

    def full_skeleton_joints(self, joints: int) -> tuple[int, ...] | None:
        """Indices of the model's joints (``info["joints"]``, by name) in a full skeleton of ``joints``
        joints (:data:`detgn.skeleton.PRESETS`: Human3.6M's 32, CMU's 38, ZED's 34), or None when no such
        skeleton holds them all (or the model observes context groups)."""
        names = list(self.info.get("joints", ()))
        if self.context_joints or not names or joints == len(names):
            return None
        for preset in PRESETS:
            full = skeleton(preset)
            if full.num_joints == joints and set(names) <= set(full.joint_names):
                return tuple(full.joint_names.index(n) for n in names)
        return None

    def _check(self, observed: np.ndarray, output_frames: int) -> torch.Tensor:
        """``(B, N, C)`` metres from ``(B, N, J, 3)`` mm: a full skeleton cut to the model's joints; shapes,
        finiteness and units checked (one-line ``ValueError``)."""
        cfg = self.model.cfg
        keep = self.full_skeleton_joints(observed.shape[2])
        if keep is not None:
            observed = observed[:, :, keep]
        b, n, j, _ = observed.shape
        if n != cfg.input_frames or j * 3 != cfg.nodes or output_frames != cfg.output_frames:
            context = f" + {self.context_joints} context" if self.context_joints else ""
            raise ValueError(
                f"{self.name} forecasts {cfg.input_frames} -> {cfg.output_frames} frames of "
                f"{cfg.human_nodes // 3}{context} joints; asked {n} -> {output_frames} frames of {j} joints"
            )
        if observed.dtype.kind not in "fiu":  # as the stream: "12.5" or complex would convert silently
            raise ValueError(f"observed poses must hold real numbers (mm), got dtype {observed.dtype}")
        observed = np.asarray(observed, np.float64)
        bad = ~np.isfinite(observed).all(axis=-1)  # (B, N, J)
        if bad.any():
            w, f, k = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"observed poses: window {w}, frame {f}, joint {self._joint_name(k)}: NaN or inf; a forecast "
                f"needs every joint (the streaming detgn.Predictor holds lost joints); {int(bad.sum())} "
                "value(s) affected"
            )
        human = observed[:, :, : cfg.human_nodes // 3].reshape(b * n, -1, 3)  # (B N, J_human, 3) mm
        segments = self.info.get("segments") or np.stack(np.triu_indices(human.shape[1], 1), 1)
        problem = units_problem(human, segments, "mm")
        if problem is not None:
            frame, why = problem
            raise ValueError(f"observed poses: window {frame // n}, frame {frame % n}: {why}")
        x = torch.as_tensor(observed.astype(np.float32) / MM_PER_M, device=self.device)
        return x.reshape(b, n, j * 3)

    def _joint_name(self, k: int) -> str:
        """Joint ``k`` of the input: its ``info["joints"]`` name, ``joint{k}``, or ``context{j}``."""
        human, names = self.model.cfg.human_nodes // 3, list(self.info.get("joints", ()))
        if k >= human:
            return f"context{k - human}"
        return names[k] if len(names) == human else f"joint{k}"

    def _to_mm(self, y: torch.Tensor) -> np.ndarray:
        """``(..., C_x)`` metres -> ``(..., J, 3)`` mm of the forecast joints."""
        return (y.float().cpu().numpy() * MM_PER_M).reshape(*y.shape[:-1], -1, 3)

    @torch.no_grad()
    def forecast_members(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(M, B, T, J, 3)`` deterministic forecast of each member, mm (``(M, T, J, 3)`` for one
        ``(N, J, 3)`` window)."""
        obs, single = _batched(observed)
        x = self._check(obs, output_frames)
        y = torch.cat([self.model(c) for c in x.split(self.max_batch)])  # (B, M, T, C_x)
        out = self._to_mm(y.transpose(0, 1))  # (M, B, T, J, 3)
        return out[:, 0] if single else out

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """``(B, T, J, 3)`` ensemble mean, mm (``(T, J, 3)`` for one ``(N, J, 3)`` window)."""
        return self.forecast_members(observed, output_frames).mean(axis=0)

    @property
    def dof(self) -> np.ndarray | None:
        """Student-t heads: ``(T,)`` the members' mean degrees of freedom per frame, at which the levels
        are drawn (None: Gaussian heads or none)."""
        dof = self.model.level_dof()
        return None if dof is None else np.asarray(dof)

    def sampling_graph(self, samples: int) -> SamplingGraph:
        """The inference graph with ``samples`` MC-dropout passes per member (made once per ``S``)."""
        if samples not in self._graphs:
            self._graphs[samples] = SamplingGraph(self.model, samples, self.draws)
        return self._graphs[samples]

    @torch.no_grad()
    def predictive(self, observed: np.ndarray, output_frames: int, samples: int) -> Predictive:
        """The predictive distribution of ``B`` windows (batch ``(B, T, J)``), mm; of one ``(N, J, 3)``
        window: batch ``(T, J)`` (:meth:`Predictive.window` ``0``).

        ``samples`` (``S``) MC-dropout passes per member (0: dropout off, heads models only); the
        trajectory samples are ``M x S`` MC samples (paper mode) or ``M x max(S, 1) x draws`` draws
        (heads), component major. One pass of the graph per chunk of at most :attr:`max_batch` rows.
        """
        obs, single = _batched(observed)
        x = self._check(obs, output_frames) * MM_PER_M  # (B, N, C) mm, the graph's input
        graph = self.sampling_graph(samples)
        outs = [graph(c) for c in x.split(max(1, self.max_batch // (samples + 1)))]
        mean, center, cov = (torch.cat([o[i] for o in outs]).cpu().numpy() for i in range(3))
        draws = torch.cat([o[3] for o in outs], dim=1).cpu().numpy()  # (K, B, T, J, 3)
        pred = Predictive(mean, center, cov, draws, "heads" if self.heads else "mc-dropout", self.dof)
        return pred.window(0) if single else pred

    def sample(self, observed: np.ndarray, output_frames: int, samples: int) -> np.ndarray:
        """``(K, B, T, J, 3)`` trajectory samples of :meth:`predictive`, mm, component major (paper mode:
        ``K = M S`` MC-dropout samples, ``[m * S + s]``); ``(K, T, J, 3)`` for one ``(N, J, 3)`` window."""
        return self.predictive(observed, output_frames, samples).samples


def _batched(observed: np.ndarray) -> tuple[np.ndarray, bool]:
    """``(B, N, J, 3)`` observations, and whether a single ``(N, J, 3)`` window was given."""
    observed = np.asarray(observed)
    if observed.ndim not in (3, 4) or observed.shape[-1] != 3:
        raise ValueError(f"observed poses must be (N, J, 3) or (B, N, J, 3), mm; got shape {observed.shape}")
    return (observed[None], True) if observed.ndim == 3 else (observed, False)


def load_model(
    name_or_path: str | Path, device: str = "auto", draws: int = DEFAULT_DRAWS
) -> EnsembleForecaster:
    """The trained ensemble of a shipped model name (:func:`detgn.model.shipped.shipped_names`, its
    SHA-256 checked), a run folder (its ``best.safetensors``) or a ``.safetensors`` weights file; a path
    that exists wins over a shipped name. ``device``: where the network runs (auto, cpu, cuda or cuda:N,
    :func:`detgn.config.resolve_device`); ``draws``: trajectories per member of a covariance-heads model.
    Forecasts take ``(N, J, 3)`` or ``(B, N, J, 3)`` poses in mm (:class:`EnsembleForecaster`);
    ``info["joints"]`` names the joints.

    Raises:
        FileNotFoundError: neither a shipped model nor an existing path (the message lists the shipped).
        detgn.model.io.CheckpointError: a file that is not a detgn ensemble.
        ValueError: a ``device`` torch does not have (:func:`detgn.config.resolve_device`).
    """
    if not is_shipped(name_or_path) and not Path(name_or_path).exists():
        raise FileNotFoundError(
            f"{name_or_path}: neither a shipped model ({', '.join(shipped_names())}) nor an existing run "
            "folder or weights file"
        )
    return EnsembleForecaster.from_path(name_or_path, device=device, draws=draws)
