"""The forecaster interface every model implements, and the two classical baselines."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Forecaster(Protocol):
    """Anything that forecasts future poses from observed ones.

    Implementations receive only the joints they predict (e.g. the 22 moving Human3.6M joints, in
    the evaluation skeleton's order); the evaluation assembles the full skeleton afterwards.
    """

    name: str

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        """Point forecast (for stochastic models, the mean over samples; never best-of-N).

        Args:
            observed: ``(B, N, J, 3)`` observed poses, oldest first, in mm.
            output_frames: ``T``, the number of future frames.
        Returns:
            ``(B, T, J, 3)`` forecast poses in mm, frame ``0`` being the first future frame.
        """
        ...


class ZeroVelocity:
    """Repeats the last observed pose: the baseline every forecaster must beat at short horizons."""

    name = "zero-velocity"

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        last = observed[:, -1:]  # (B, 1, J, 3)
        return np.repeat(last, output_frames, axis=1)


class ConstantVelocity:
    """Extrapolates the last observed velocity: ``x_{N-1} + (t + 1) (x_{N-1} - x_{N-2})``."""

    name = "constant-velocity"

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        if observed.shape[1] < 2:
            raise ValueError("constant velocity needs at least 2 observed frames")
        last = observed[:, -1:]  # (B, 1, J, 3)
        velocity = last - observed[:, -2:-1]  # per frame
        steps = np.arange(1, output_frames + 1, dtype=observed.dtype)[None, :, None, None]
        return last + steps * velocity


BASELINES: dict[str, type] = {ZeroVelocity.name: ZeroVelocity, ConstantVelocity.name: ConstantVelocity}


def make_forecaster(name: str, draws: int | None = None) -> Forecaster:
    """A forecaster by name: ``zero-velocity``, ``constant-velocity``, a shipped model
    (:func:`detgn.model.shipped.shipped_names`), or the path of a trained run folder / ``.safetensors``
    ensemble (``draws``: its trajectories per member with covariance heads; None: the default)."""
    from detgn.model.shipped import shipped_names

    if name in BASELINES:
        return BASELINES[name]()
    if Path(name).exists() or name in shipped_names():
        from detgn.model.ensemble import DEFAULT_DRAWS, EnsembleForecaster  # torch: trained models only

        return EnsembleForecaster.from_path(name, draws=DEFAULT_DRAWS if draws is None else draws)
    raise ValueError(
        f"unknown model {name!r}: not a baseline ({', '.join(BASELINES)}), a shipped model "
        f"({', '.join(shipped_names())}) nor an existing run path"
    )
