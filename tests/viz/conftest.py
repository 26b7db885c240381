"""The visualisation tests' forecast: a sampling forecaster with known behaviour on the shipped CMU clip."""

from __future__ import annotations

import numpy as np
import pytest

from detgn.data.cmu import load_cmu_file
from detgn.data.windows import motion_windows
from detgn.demo import demo_clip_path
from detgn.skeleton import CMU_EVAL
from detgn.uncertainty.boundaries import Predictive
from detgn.viz.scene import ForecastScene, forecast_scene

N, T = 10, 25


class NoisyZeroVelocity:
    """A sampling forecaster with known behaviour: members and samples are the last observed pose plus
    Gaussian noise growing with the horizon (``spread_mm`` per axis at the last frame)."""

    name = "noisy-zero-velocity"
    members = 2
    context_joints = 0
    frames = (10, 25)
    heads = False
    draws = 1

    def __init__(self, spread_mm: float = 30.0, seed: int = 0) -> None:
        self.info: dict = {}
        self.spread = spread_mm
        self.rng = np.random.default_rng(seed)

    def _noisy(self, observed: np.ndarray, t: int, k: int) -> np.ndarray:
        last = np.repeat(observed[None, :, -1:], t, axis=2)  # (1, B, T, J, 3)
        scale = self.spread * np.linspace(0.2, 1.0, t)[None, None, :, None, None]
        return (last + scale * self.rng.normal(size=(k, *last.shape[1:]))).astype(np.float32)

    def forecast_members(self, observed: np.ndarray, t: int) -> np.ndarray:
        return self._noisy(observed, t, self.members)

    def forecast(self, observed: np.ndarray, t: int) -> np.ndarray:
        return self.forecast_members(observed, t).mean(axis=0)

    def sample(self, observed: np.ndarray, t: int, samples: int) -> np.ndarray:
        return self._noisy(observed, t, self.members * samples)

    def predictive(self, observed: np.ndarray, t: int, samples: int) -> Predictive:
        return Predictive.from_samples(self.forecast(observed, t), self.sample(observed, t, samples))

    def mc_samples(self, requested: int | None) -> int:
        return 6 if requested is None else requested


@pytest.fixture(scope="module")
def clip_windows():
    return motion_windows(load_cmu_file(demo_clip_path(), use_cache=False), CMU_EVAL, N, T, "walking")


@pytest.fixture(scope="module")
def scene(clip_windows) -> ForecastScene:
    window = clip_windows.windows("walking")[40]
    return forecast_scene(NoisyZeroVelocity(), window, CMU_EVAL, N, 6, "test scene")
