"""detgn: uncertainty-aware 3D human motion forecasting (DE-TGN and beyond).

The public API and the submodules (``detgn.train``, ...), imported on first use (``import detgn`` loads
neither torch nor numpy)::

    import numpy as np
    from detgn import load_model

    model = load_model("h36m-10-25")  # a shipped name, a run folder or a .safetensors file
    observed_mm = np.zeros((10, 22, 3))  # (N, J, 3): the last N poses, joints as model.info["joints"], mm
    forecast_mm = model.forecast(observed_mm, 25)  # (T, J, 3) mm; (B, N, J, 3) in gives (B, T, J, 3)
    pred = model.predictive(observed_mm, 25, samples=0)  # covariance (T, J, 3, 3) mm^2, samples (K, T, J, 3)

Positions are in millimetres in the dataset's frame (Human3.6M, CMU: y up). For one pose at a time from
a tracker: :class:`Predictor` with a :class:`PredictorConfig`.
"""

from __future__ import annotations

from importlib import import_module
from importlib.util import find_spec
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS = {
    "load_model": "detgn.model.ensemble",
    "EnsembleForecaster": "detgn.model.ensemble",
    "shipped_names": "detgn.model.shipped",
    "Forecaster": "detgn.forecast",
    "SamplingForecaster": "detgn.forecast",
    "ZeroVelocity": "detgn.forecast",
    "ConstantVelocity": "detgn.forecast",
    "make_forecaster": "detgn.forecast",
    "Predictive": "detgn.uncertainty.boundaries",
    "Predictor": "detgn.realtime.predictor",
    "PredictorConfig": "detgn.config",
    "Forecast": "detgn.realtime.predictor",
    "StepResult": "detgn.realtime.predictor",
    "Status": "detgn.realtime.stream",
    "TrainConfig": "detgn.config",
    "TGN": "detgn.model.tgn",
    "TGNConfig": "detgn.model.tgn",
    "Skeleton": "detgn.skeleton",
    "EvalJoints": "detgn.skeleton",
    "test_windows": "detgn.data.datasets",
    "WindowSpec": "detgn.data.datasets",
    "resolve_data": "detgn.data.defaults",
}
"""Public name -> the module that defines it (loaded on first access, PEP 562)."""

__all__ = [
    "TGN",
    "ConstantVelocity",
    "EnsembleForecaster",
    "EvalJoints",
    "Forecast",
    "Forecaster",
    "Predictive",
    "Predictor",
    "PredictorConfig",
    "SamplingForecaster",
    "Skeleton",
    "Status",
    "StepResult",
    "TGNConfig",
    "TrainConfig",
    "WindowSpec",
    "ZeroVelocity",
    "__version__",
    "load_model",
    "make_forecaster",
    "resolve_data",
    "shipped_names",
    "test_windows",
]

if TYPE_CHECKING:
    from detgn.config import PredictorConfig, TrainConfig
    from detgn.data.datasets import WindowSpec, test_windows
    from detgn.data.defaults import resolve_data
    from detgn.forecast import ConstantVelocity, Forecaster, SamplingForecaster, ZeroVelocity, make_forecaster
    from detgn.model.ensemble import EnsembleForecaster, load_model
    from detgn.model.shipped import shipped_names
    from detgn.model.tgn import TGN, TGNConfig
    from detgn.realtime.predictor import Forecast, Predictor, StepResult
    from detgn.realtime.stream import Status
    from detgn.skeleton import EvalJoints, Skeleton
    from detgn.uncertainty.boundaries import Predictive


def __getattr__(name: str) -> object:
    if name not in _EXPORTS:
        if not name.startswith("_") and find_spec(f"{__name__}.{name}") is not None:
            # a submodule (detgn.train, detgn.realtime, ...), imported on first access like the names:
            # ``import detgn`` imports none, and a name need not live in the submodule that re-exports it
            return import_module(f"{__name__}.{name}")
        raise AttributeError(f"module 'detgn' has no attribute {name!r}")
    value = getattr(import_module(_EXPORTS[name]), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
