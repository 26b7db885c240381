"""The public API (``detgn/__init__.py``): names resolve lazily, ``py.typed`` ships, ``load_model``
takes a shipped name, run folder or weights file."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import detgn


def test_public_names_resolve_lazily():
    from detgn import EnsembleForecaster, Predictor, PredictorConfig, load_model  # noqa: F401

    assert set(detgn.__all__) == {*detgn._EXPORTS, "__version__"}
    for name in detgn.__all__:
        assert getattr(detgn, name) is not None
    assert detgn.PredictorConfig is detgn.realtime.predictor.PredictorConfig  # re-exported, not copied
    assert detgn.Status is detgn.realtime.predictor.Status
    assert detgn.TrainConfig is detgn.train.TrainConfig
    with pytest.raises(AttributeError, match="no_such_name"):
        detgn.no_such_name  # noqa: B018


def test_py_typed_ships():
    assert (Path(detgn.__file__).parent / "py.typed").is_file()
    assert '"py.typed"' in (Path(__file__).parents[1] / "pyproject.toml").read_text()


def test_load_model_shipped_run_folder_and_file(tmp_path):
    import shutil

    from detgn.model import shipped

    by_name = detgn.load_model("cmu-demo-10-25")
    assert isinstance(by_name, detgn.EnsembleForecaster) and by_name.info["joints"]
    shutil.copy(shipped.resolve_model("cmu-demo-10-25")[0], tmp_path / "best.safetensors")
    from detgn.skeleton import CMU_EVAL

    rest = CMU_EVAL.skeleton.rest_positions_mm()[list(CMU_EVAL.predicted)]  # a body in mm, held still
    obs = np.broadcast_to(rest, (1, by_name.model.cfg.input_frames, *rest.shape))
    for where in (tmp_path, tmp_path / "best.safetensors"):
        np.testing.assert_allclose(detgn.load_model(where).forecast(obs, 25), by_name.forecast(obs, 25))
    with pytest.raises(FileNotFoundError, match="cmu-demo-10-25"):
        detgn.load_model(tmp_path / "absent")
