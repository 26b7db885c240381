"""The evaluation contract end to end: baselines on synthetic motion with known errors, the CLI's
tables and JSON on real data, missing sub-sequences."""

import itertools
import json

import numpy as np
from conftest import eval_windows, linear_motion, shared

from detgn.cli import main
from detgn.evaluate import evaluate, horizons
from detgn.forecast import ConstantVelocity, ZeroVelocity


def test_horizons_at_25_fps():
    assert horizons(25, 25.0) == [
        (80, 1),
        (160, 3),
        (320, 7),
        (400, 9),
        (560, 13),
        (720, 17),
        (880, 21),
        (1000, 24),
    ]
    assert horizons(10, 25.0)[-1] == (400, 9)
    assert horizons(50, 25.0)[-1] == (2000, 49)


def test_baselines_on_linear_motion_have_known_errors():
    tw = eval_windows(linear_motion())
    cv = evaluate(ConstantVelocity(), tw)
    np.testing.assert_allclose(cv.mpjpe_mm["22"]["walking"], 0.0, atol=1e-3)
    zv = evaluate(ZeroVelocity(), tw)
    frames = np.array([k for _, k in horizons(25, 25.0)])
    # zero velocity is (k + 1) * 2 mm off at future frame k on the 22 predicted joints
    np.testing.assert_allclose(zv.mpjpe_mm["22"]["walking"], (frames + 1) * 2.0, rtol=1e-5)
    # 32-joint average: the 4 ground-truth joints are exact, the 6 copies are as wrong as their source
    np.testing.assert_allclose(zv.mpjpe_mm["32"]["walking"], (frames + 1) * 2.0 * 28 / 32, rtol=1e-5)
    assert zv.mpjpe_mm["22"]["average"] == zv.mpjpe_mm["22"]["walking"]
    # ADE: (k + 1) * 2 mm averaged over the 25 future frames; FDE: the last frame's 50 mm
    assert zv.trajectory_joints == 22 and "min_ade_mm" not in zv.to_json()  # a baseline draws no samples
    np.testing.assert_allclose(zv.ade_mm["walking"], 2.0 * np.arange(1, 26).mean(), rtol=1e-5)
    np.testing.assert_allclose(zv.fde_mm["walking"], 50.0, rtol=1e-5)
    np.testing.assert_allclose(cv.ade_mm["average"], 0.0, atol=1e-3)


def test_best_of_n_takes_each_windows_best_sample():
    from detgn.metrics import ade_fde_sums, best_of_n_sums

    target = np.zeros((2, 3, 1, 3))
    samples = np.zeros((3, 2, 3, 1, 3))
    samples[0, 0, :, 0, 0] = 1.0  # window 0: sample 0 is 1 mm off, samples 1 and 2 are 3 and 5 mm off
    samples[1, 0, :, 0, 0] = 3.0
    samples[2, 0, :, 0, 0] = 5.0
    samples[:, 1, -1, 0, 1] = [4.0, 2.0, 6.0]  # window 1: only the last frame is off
    np.testing.assert_allclose(best_of_n_sums(samples, target), [1.0 + 2.0 / 3.0, 1.0 + 2.0])
    np.testing.assert_allclose(ade_fde_sums(samples[2], target), [5.0 + 2.0, 5.0 + 6.0])


def test_cli_eval_on_real_validation_subject(tmp_path, capsys):
    root = shared("h36m")
    out = tmp_path / "r.json"
    args = "--model zero-velocity --dataset h36m --subjects S11 --protocol srnn8 "
    args += "--input-frames 10 --output-frames 10"
    main(["eval", *args.split(), "--root", str(root), "--json", str(out)])
    result = json.loads(out.read_text())
    for key in (
        "protocol",
        "subjects",
        "input_frames",
        "output_frames",
        "fps",
        "horizons_ms",
        "mpjpe_mm",
        "windows",
        "missing",
    ):
        assert key in result
    assert result["horizons_ms"] == [80, 160, 320, 400]
    assert set(result["mpjpe_mm"]) == {"22", "32"}
    assert len(result["mpjpe_mm"]["22"]) == 16 and result["windows"]["walking"] == 8
    assert result["missing"] == []
    avg = result["mpjpe_mm"]["22"]["average"]
    assert all(a < b for a, b in itertools.pairwise(avg))  # error grows with the horizon
    text = capsys.readouterr().out
    assert "walkingtogether" in text and "protocol srnn8" in text


def test_missing_subsequence_reported_under_mao256_and_evaluated_under_all(tmp_path):
    root = shared("h36m")
    common = ["eval", "--root", str(root), "--subjects", "S7", "--output-frames", "10"]
    main([*common, "--protocol", "mao256", "--json", str(tmp_path / "a.json")])
    main([*common, "--protocol", "all", "--json", str(tmp_path / "b.json")])
    mao, every = json.loads((tmp_path / "a.json").read_text()), json.loads((tmp_path / "b.json").read_text())
    # S7 lacks phoning_1, sitting_1, smoking_*, waiting_*, discussion_*, sittingdown_* (data README)
    assert set(mao["missing"]) == {"discussion", "phoning", "sitting", "sittingdown", "smoking", "waiting"}
    assert "phoning" in every["windows"] and "sitting" in every["windows"]
    assert set(every["missing"]) == {"discussion", "sittingdown", "smoking", "waiting"}


def test_eval_observes_the_frames_the_model_was_trained_on(tmp_path):
    """Without --input-frames / --output-frames a model is evaluated on its own N -> T windows (a
    20 -> 10 frame model on the shipped CMU clip); a baseline on the paper's 10 -> 25."""
    from detgn.model.io import load_ensemble, save_ensemble
    from detgn.model.shipped import assets, resolve_model
    from detgn.model.tgn import TGN, preset

    _, info = load_ensemble(resolve_model("cmu-demo-10-25")[0])
    keep = ("dataset", "joints", "segments", "fps", "units_inside", "bone_range_mm")
    model = TGN(preset("mlp", members=1, human_nodes=75, input_frames=20, output_frames=10)).eval()
    save_ensemble(model, tmp_path / "m.safetensors", {k: info[k] for k in keep} | {"members": [0]})
    data = ["--dataset", "cmu", "--root", str(assets() / "cmu"), "--subjects", "val", "--protocol", "srnn8"]
    for name, frames in ((str(tmp_path / "m.safetensors"), (20, 10)), ("zero-velocity", (10, 25))):
        main(["eval", "--model", name, *data, "--actions", "walking", "--json", str(tmp_path / "r.json")])
        result = json.loads((tmp_path / "r.json").read_text())
        assert (result["input_frames"], result["output_frames"]) == frames
