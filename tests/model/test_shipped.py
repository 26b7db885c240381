"""Shipped models (:mod:`detgn.model.shipped`) are found by name, checksum-verified, and resolve like run
folders wherever a model is loaded (eval, viz, export, assemble, bench, the Predictor)."""

from __future__ import annotations

import numpy as np
import pytest

from detgn.cli import main
from detgn.demo import shipped_model_path
from detgn.forecast import make_forecaster
from detgn.model import shipped
from detgn.model.io import load_ensemble
from detgn.model.shipped import ChecksumError, sha256, verify
from detgn.skeleton import CMU_EVAL


def test_shipped_model_by_name_forecasts_without_data():
    assert "cmu-demo-10-25" in shipped.shipped_names()
    f = make_forecaster("cmu-demo-10-25")
    cfg = f.model.cfg
    rest = CMU_EVAL.skeleton.rest_positions_mm()[list(CMU_EVAL.predicted)]  # a body in mm, held still
    obs = np.broadcast_to(rest, (2, cfg.input_frames, *rest.shape)).astype(np.float32)
    out = f.forecast(obs, cfg.output_frames)
    assert out.shape == (2, cfg.output_frames, cfg.human_nodes // 3, 3) and np.isfinite(out).all()


def test_resolve_model_run_folder_and_file(tmp_path):
    weights, calib = shipped.resolve_model(tmp_path)
    assert weights == tmp_path / "best.safetensors" and calib == tmp_path / "calibration.json"
    weights, calib = shipped.resolve_model(tmp_path / "x.safetensors")
    assert weights == tmp_path / "x.safetensors" and calib == tmp_path / "calibration.json"
    weights, calib = shipped.resolve_model("cmu-demo-10-25")
    assert weights.parent == shipped.models_dir() and calib.name == "cmu-demo-10-25.calibration.json"


def test_unknown_name_lists_the_shipped_models():
    with pytest.raises(ValueError, match="cmu-demo-10-25"):
        make_forecaster("no-such-model")


def test_assemble_accepts_shipped_names(tmp_path):
    main(["assemble", "--runs", "cmu-demo-10-25", "cmu-demo-10-25", "--out", str(tmp_path / "two")])
    model, info = load_ensemble(tmp_path / "two" / "best.safetensors")  # float32 again, said so
    one, _ = load_ensemble(shipped.resolve_model("cmu-demo-10-25")[0])
    assert model.cfg.members == 2 * one.cfg.members and "stored_dtype" not in info
    assert info["assembled_from"] == ["cmu-demo-10-25", "cmu-demo-10-25"]


def test_bench_times_a_shipped_name():
    from detgn.bench import BenchCase, _model

    model, info = _model(BenchCase(model="cmu-demo-10-25", backend="torch", members=1, samples=0))
    assert model.cfg.members == 1 and info["stored_dtype"] == "float16"


def test_shipped_model_checksum(tmp_path):
    path = shipped_model_path()  # verified
    assert path.stat().st_size < 5_000_000
    bad = tmp_path / path.name
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF
    bad.write_bytes(bytes(data))
    (tmp_path / (path.name + ".sha256")).write_text(f"{sha256(path)}  {path.name}\n")
    with pytest.raises(ChecksumError, match=path.name):
        verify(bad, tmp_path / (path.name + ".sha256"))
    with pytest.raises(ChecksumError, match="missing"):
        verify(bad, tmp_path / "absent.sha256")


def test_assemble_refuses_an_existing_ensemble_unless_overwrite(tmp_path, capsys):
    out = tmp_path / "two"
    main(["assemble", "--runs", "cmu-demo-10-25", "cmu-demo-10-25", "--out", str(out)])
    before = (out / "best.safetensors").read_bytes()
    (out / "calibration.json").write_text("{}")
    with pytest.raises(SystemExit) as err:
        main(["assemble", "--runs", "cmu-demo-10-25", "--out", str(out)])
    assert err.value.code == 2
    message = capsys.readouterr().err
    assert "--overwrite" in message and "best.safetensors" in message and "Traceback" not in message
    assert (out / "best.safetensors").read_bytes() == before and (out / "calibration.json").exists()
    main(["assemble", "--runs", "cmu-demo-10-25", "--out", str(out), "--overwrite"])
    model, _ = load_ensemble(out / "best.safetensors")
    one, _ = load_ensemble(shipped.resolve_model("cmu-demo-10-25")[0])
    assert model.cfg.members == one.cfg.members and not (out / "calibration.json").exists()
