"""Accuracy and diversity metrics. Pure functions; units are whatever the inputs are in (mm here).

Names say what they average:
- :func:`mpjpe_at_frame`: the field's standard, the error at the single future frame ``t``.
- :func:`mpjpe_up_to_frame`: the STS-GCN / GAGCN variant, the mean over future frames ``1..t``;
  always label numbers made with it, they are not comparable with the standard.
"""

from __future__ import annotations

import numpy as np

STANDARD_HORIZONS_MS = (80, 160, 320, 400, 560, 720, 880, 1000, 2000)
"""Horizons the literature reports; those that fall on a forecast frame are reported."""


def horizons(output_frames: int, fps: float) -> list[tuple[int, int]]:
    """``(milliseconds, future frame index)`` of the standard horizons within ``output_frames`` frames.

    Future frame ``k`` (0-based) lies ``(k + 1) / fps`` seconds after the last observed frame: at 25
    fps, 80 ms is index 1 and 1000 ms index 24.
    """
    out = []
    for ms in STANDARD_HORIZONS_MS:
        frames = ms * fps / 1000.0
        if abs(frames - round(frames)) < 1e-9 and 1 <= round(frames) <= output_frames:
            out.append((ms, round(frames) - 1))
    return out


def joint_errors(prediction: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Non-squared L2 distance per joint: ``(..., J, 3)`` x 2 -> ``(..., J)``."""
    if prediction.shape != target.shape:
        raise ValueError(f"prediction {prediction.shape} and target {target.shape} differ in shape")
    return np.linalg.norm(np.asarray(prediction, np.float64) - np.asarray(target, np.float64), axis=-1)


def mpjpe_at_frame(prediction: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Mean per-joint position error at each future frame.

    Args:
        prediction: ``(W, T, J, 3)`` forecasts of ``W`` windows.
        target: ``(W, T, J, 3)`` ground truth, same units.
    Returns:
        ``(T,)``: entry ``t`` is the mean over windows and joints of ``||pred - gt||_2`` at frame ``t``.
    """
    return joint_errors(prediction, target).mean(axis=(0, 2))


def ade_fde_sums(prediction: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(2,)`` the sums over windows of ADE and FDE: per window, the per-joint L2 error averaged over the
    joints and all ``T`` future frames (ADE), and over the joints at the last frame (FDE), as the
    trajectory-forecasting literature defines them on joint positions (same units as the inputs).

    Args:
        prediction, target: ``(W, T, J, 3)``.
    """
    err = joint_errors(prediction, target).mean(axis=2)  # (W, T)
    return np.array([err.mean(axis=1).sum(), err[:, -1].sum()])


def best_of_n_sums(samples: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(2,)`` the sums over windows of the best-of-N ADE and FDE of ``samples`` ``(K, W, T, J, 3)``: per
    window the smallest ADE (and, separately, the smallest FDE) over its ``K`` sampled trajectories (the
    stochastic-forecasting protocol's minADE / minFDE with N = K)."""
    err = np.linalg.norm(samples - target[None], axis=-1).mean(axis=3)  # (K, W, T)
    return np.array([err.mean(axis=2).min(axis=0).sum(), err[:, :, -1].min(axis=0).sum()])


def mpjpe_up_to_frame(prediction: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The STS-GCN / GAGCN variant: entry ``t`` is the mean of :func:`mpjpe_at_frame` over frames ``0..t``.

    Args and shapes as :func:`mpjpe_at_frame`. Not comparable with the standard metric.
    """
    at = mpjpe_at_frame(prediction, target)
    return np.cumsum(at) / np.arange(1, len(at) + 1)


def apd(samples: np.ndarray) -> np.ndarray:
    """Average pairwise distance of forecast samples (DLow / BeLFusion, non-squared).

    For each window, the mean over sample pairs ``i < j`` of ``||x_i - x_j||_2``, where ``x`` is the
    whole forecast (all frames, joints and coordinates) flattened. The paper's Eq. 18 squares the
    distance and divides by ``T``; we follow the protocol of the diversity literature.

    Args:
        samples: ``(K, W, T, J, 3)``: ``K >= 2`` samples for each of ``W`` windows.
    Returns:
        ``(W,)`` APD per window, in the input's units.
    """
    k = samples.shape[0]
    if k < 2:
        raise ValueError("APD needs at least 2 samples")
    flat = np.asarray(samples, np.float64).reshape(k, samples.shape[1], -1).transpose(1, 0, 2)  # (W, K, D)
    flat = flat - flat.mean(axis=1, keepdims=True)  # centring keeps the Gram trick below accurate
    sq = (flat * flat).sum(axis=-1)  # (W, K)
    d2 = sq[:, :, None] + sq[:, None, :] - 2.0 * (flat @ flat.transpose(0, 2, 1))  # (W, K, K), BLAS
    i, j = np.triu_indices(k, 1)
    return np.sqrt(np.maximum(d2[:, i, j], 0.0)).mean(axis=1)
