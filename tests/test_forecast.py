"""The two forecaster interfaces: point forecasters (:class:`detgn.forecast.Forecaster`: the baselines)
and sampling forecasters (:class:`detgn.forecast.SamplingForecaster`: the ensemble, or a user's own
class, which the evaluation then scores with the uncertainty metrics)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import eval_windows, heads_model, linear_motion

from detgn.evaluate import evaluate
from detgn.forecast import ConstantVelocity, Forecaster, SamplingForecaster, ZeroVelocity
from detgn.model.ensemble import EnsembleForecaster
from detgn.uncertainty.boundaries import Predictive


class GaussianZeroVelocity:
    """A user-written sampling forecaster: ``members`` copies of zero velocity, and trajectory samples of
    independent Gaussian noise (``spread_mm`` per coordinate) around it, from a seeded generator."""

    name = "gaussian-zero-velocity"
    members = 2
    context_joints = 0
    frames = (10, 25)
    heads = False
    draws = 1

    def __init__(self, spread_mm: float = 10.0, seed: int = 0) -> None:
        self.info: dict = {}
        self.spread_mm = spread_mm
        self.rng = np.random.default_rng(seed)

    def forecast(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        return ZeroVelocity().forecast(observed, output_frames)

    def forecast_members(self, observed: np.ndarray, output_frames: int) -> np.ndarray:
        return np.stack([self.forecast(observed, output_frames)] * self.members)

    def mc_samples(self, requested: int | None) -> int:
        return 4 if requested is None else requested

    def sample(self, observed: np.ndarray, output_frames: int, samples: int) -> np.ndarray:
        mean = self.forecast(observed, output_frames)
        return mean + self.spread_mm * self.rng.normal(size=(self.members * samples, *mean.shape))

    def predictive(self, observed: np.ndarray, output_frames: int, samples: int) -> Predictive:
        return Predictive.from_samples(
            self.forecast(observed, output_frames), self.sample(observed, output_frames, samples)
        )


def test_the_ensemble_samples_and_the_baselines_forecast_points():
    ensemble = EnsembleForecaster(heads_model(), draws=3)
    assert isinstance(ensemble, SamplingForecaster) and isinstance(ensemble, Forecaster)
    assert isinstance(GaussianZeroVelocity(), SamplingForecaster)
    for baseline in (ZeroVelocity(), ConstantVelocity()):
        assert isinstance(baseline, Forecaster) and not isinstance(baseline, SamplingForecaster)


def test_a_user_sampling_forecaster_is_scored_with_uncertainty():
    tw = eval_windows(linear_motion())
    zv = evaluate(ZeroVelocity(), tw)
    got = evaluate(GaussianZeroVelocity(spread_mm=10.0), tw, samples=8, uncertainty=True)
    assert got.mpjpe_mm == zv.mpjpe_mm and got.members == [zv.mpjpe_mm] * 2
    assert got.predictive == "mc-dropout" and got.samples_per_member == 8
    # two independent samples differ by N(0, 2 sigma^2) in each of the D = T J 3 coordinates
    d = tw.output_frames * len(tw.eval_joints.predicted) * 3
    assert got.apd_mm["average"] == pytest.approx(10.0 * np.sqrt(2 * d), rel=0.02)
    for member in got.apd_members_mm:
        assert member["average"] == pytest.approx(10.0 * np.sqrt(2 * d), rel=0.02)
    assert got.uncertainty is not None and got.uncertainty.predictive == "mc-dropout"
    for key in ("coverage", "volume_mm3", "nll", "energy_score_mm", "isotropic"):
        assert key in got.to_json()
    with pytest.raises(ValueError, match="predictive distribution"):
        evaluate(ZeroVelocity(), tw, uncertainty=True)
