"""Online calibration (adaptive conformal updates in a stream): recovery after a shift, frozen factors,
reset and gaps, delayed truth at other rates; and the Predictor feeding itself back."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import FPS, NAMES, J, N, T, grid, heads_model, pose

from detgn.config import PredictorConfig
from detgn.realtime.predictor import Predictor
from detgn.uncertainty.calibration import PLAUSIBLE_FACTOR, Calibration
from detgn.uncertainty.ellipsoid import chi2_threshold
from detgn.uncertainty.online import OnlineCalibration, initial_factors

LEVELS = (0.9, 0.95, 0.99)
H = 5  # horizons of the synthetic streams
JOINTS = 22


def synthetic_stream(cal: OnlineCalibration, scale: np.ndarray, seed: int = 0) -> list:
    """Feed ``len(scale)`` steps at 25 fps: the truth is 0, each forecast's centre the truth's negative error
    ``N(0, scale[step]^2 I)`` mm under a unit covariance; returns every :class:`Scored`."""
    rng = np.random.default_rng(seed)
    vecs = np.broadcast_to(np.eye(3), (H, JOINTS, 3, 3))
    vals = np.ones((H, JOINTS, 3))
    out = []
    for i, s in enumerate(scale):
        t = i / FPS
        scored = cal.observe(t, np.zeros((JOINTS, 3)))
        if scored is not None:
            out.append((i, scored))
        cal.issue(t, rng.normal(0.0, s, (H, JOINTS, 3)), vecs, vals)
    return out


def windowed_coverage(scored: list, level: int, start: int, stop: int) -> np.ndarray:
    """``(H,)`` coverage of the forecasts scored at steps ``[start, stop)``, each as it was issued."""
    inside, units = np.zeros(H), np.zeros(H)
    for i, s in scored:
        if start <= i < stop:
            limit = np.exp(s.log_factor[:, level])[:, None] * chi2_threshold(LEVELS[level], 3)
            np.add.at(inside, s.horizon, (s.d2 <= limit).sum(axis=1))
            np.add.at(units, s.horizon, s.d2.shape[1])
    return inside / units


def make(frozen: bool = False, initial: float = 1.0) -> OnlineCalibration:
    return OnlineCalibration(
        LEVELS, np.full((len(LEVELS), H), initial), np.arange(1, H + 1) / FPS, 0.05, frozen
    )


def test_coverage_returns_within_1000_steps_after_the_error_scale_doubles():
    change = 3000
    scale = np.r_[np.full(change, 10.0), np.full(2000, 20.0)]
    cal = make(initial=100.0)  # start 10x too wide in standard deviation
    scored = synthetic_stream(cal, scale)
    for level, p in enumerate(LEVELS):
        before = windowed_coverage(scored, level, change - 500, change)
        assert np.all(np.abs(before - p) <= 0.02), (p, before)
        just_after = windowed_coverage(scored, level, change, change + 50)
        assert np.all(just_after < p - 0.05), (p, just_after)  # the shift is real
        recovered = windowed_coverage(scored, level, change + 500, change + 1000)
        assert np.all(np.abs(recovered - p) <= 0.02), (p, recovered)
    # the factor tracks the variance: 4x after the doubling, on the scale of the errors' 100 mm^2
    f95 = cal.factor(0.95)
    assert np.all((f95 > 300.0) & (f95 < 600.0)), f95


def test_frozen_factors_stay_the_stored_ones_exactly():
    cal = make(frozen=True, initial=1.7)
    scored = synthetic_stream(cal, np.full(400, 5.0))
    assert scored  # forecasts were scored ...
    np.testing.assert_array_equal(cal.factors(), np.full((len(LEVELS), H), 1.7))  # ... and nothing moved
    assert np.all(cal.units > 0) and np.all(cal.coverage() < 0.5)  # coverage is still counted


def test_reset_starts_from_the_stored_state_and_forget_pending_keeps_it():
    cal = make(initial=1.0)
    synthetic_stream(cal, np.full(300, 3.0))
    moved = cal.factors().copy()
    assert np.all(moved > 2.0)
    cal.forget_pending()  # a reset of the observation window: the factors stay
    np.testing.assert_array_equal(cal.factors(), moved)
    assert cal.observe(100.0, np.zeros((JOINTS, 3))) is None  # nothing pending any more
    cal.reset()  # a new person
    np.testing.assert_array_equal(cal.factors(), np.ones((len(LEVELS), H)))
    assert cal.units.sum() == 0


def test_a_gap_drops_the_horizons_in_it_and_keeps_the_factors():
    cal = make()
    vecs, vals = np.broadcast_to(np.eye(3), (H, JOINTS, 3, 3)), np.ones((H, JOINTS, 3))
    cal.observe(0.0, np.zeros((JOINTS, 3)))
    cal.issue(0.0, np.full((H, JOINTS, 3), 10.0), vecs, vals)
    before = cal.factors().copy()
    assert cal.observe(1.0, np.zeros((JOINTS, 3))) is None  # 1 s gap: every horizon fell into it
    np.testing.assert_array_equal(cal.factors(), before)
    assert cal.units.sum() == 0


def test_truth_between_frames_is_interpolated_at_other_rates():
    """At 50 fps input a horizon 1/25 s ahead falls on a frame; at 30 fps between two frames."""
    for fps_in in (50.0, 30.0):
        cal = make()
        vecs, vals = np.broadcast_to(np.eye(3), (H, JOINTS, 3, 3)), np.ones((H, JOINTS, 3))
        speed = np.array([100.0, 0.0, 0.0])  # mm/s, the truth moves linearly
        target = np.arange(1, H + 1) / FPS
        cal.observe(0.0, np.zeros((JOINTS, 3)))
        center = np.broadcast_to((target[:, None] * speed)[:, None, :], (H, JOINTS, 3))
        cal.issue(0.0, center, vecs, vals)  # centred on the true future: d2 = 0
        d2 = []
        for i in range(1, int(fps_in * 0.3)):
            s = cal.observe(i / fps_in, np.broadcast_to(speed * i / fps_in, (JOINTS, 3)))
            if s is not None:
                d2.append(s.d2)
        d2 = np.concatenate(d2)
        assert len(d2) == H and np.abs(d2).max() < 1e-9


def test_missing_joints_are_not_scored():
    cal = make()
    vecs, vals = np.broadcast_to(np.eye(3), (H, JOINTS, 3, 3)), np.ones((H, JOINTS, 3))
    cal.observe(0.0, np.zeros((JOINTS, 3)))
    cal.issue(0.0, np.zeros((H, JOINTS, 3)), vecs, vals)
    truth = np.zeros((JOINTS, 3))
    truth[:5] = np.nan
    s = cal.observe(1 / FPS, truth)
    assert s is not None and np.isnan(s.d2[0, :5]).all()
    assert cal.units[0] == JOINTS - 5


def test_initial_factors_and_their_range():
    stored = Calibration(scale={0.95: np.full(H, 2.0), 0.99: np.full(H, np.inf)})
    start = initial_factors((0.9, 0.95, 0.99), H, stored, None)
    np.testing.assert_array_equal(start, [[1.0] * H, [2.0] * H, [1.0] * H])  # inf: own level instead
    with pytest.raises(ValueError, match="must lie in"):
        make(initial=PLAUSIBLE_FACTOR[1] * 10)


# ---- the Predictor feeds itself back -------------------------------------------------------------------


def test_predictor_updates_its_factors_from_its_own_stream():
    model = heads_model(student_t=True)
    info = {"joints": list(NAMES)}
    live = Predictor(model, info, PredictorConfig(draws=2, online_step=0.2))
    frozen = Predictor(model, info, PredictorConfig(draws=2, online=False))
    start = live.online.factors().copy()
    times = grid(N + 3 * T)
    for t in times:
        a, b = live.step(pose(t), t), frozen.step(pose(t), t)
    assert a.ok and b.ok
    assert live.online.units.sum() > 0 and np.all(live.online.units == frozen.online.units)
    assert not np.allclose(live.online.factors(), start)  # the truth moved them
    np.testing.assert_array_equal(frozen.online.factors(), start)
    np.testing.assert_allclose(b.forecast.factors, start[live.online.levels.index(0.95)])
    # the ellipsoids are drawn with the factors the forecast reports
    np.testing.assert_allclose(a.forecast.factors, live.online.factor(0.95))
    # a gap resets the window, not the calibration; an explicit reset returns to the start
    moved = live.online.factors().copy()
    gap = times[-1] + 2.0
    assert live.step(pose(gap), gap).status.value == "gap_reset"
    np.testing.assert_array_equal(live.online.factors(), moved)
    live.reset()
    np.testing.assert_array_equal(live.online.factors(), moved)
    live.reset(calibration=True)
    np.testing.assert_array_equal(live.online.factors(), start)
    assert T == live.output_frames and J == live.joints


def test_the_onnx_backend_gets_the_same_update_outside_its_graph():
    pytest.importorskip("onnxruntime")
    model = heads_model(student_t=True)
    info = {"joints": list(NAMES)}
    cfgs = [PredictorConfig(draws=2, online_step=0.2, backend=b) for b in ("torch", "onnx")]
    runs = [Predictor(model, info, cfg) for cfg in cfgs]
    rng = np.random.default_rng(1)
    for t in grid(N + 2 * T):
        frame = pose(t) + rng.normal(0.0, 30.0, (J, 3))  # errors the random model's sets partly miss
        results = [p.step(frame, t) for p in runs]
    assert all(r.ok for r in results)
    torch_cal, onnx_cal = (p.online for p in runs)
    np.testing.assert_array_equal(torch_cal.units, onnx_cal.units)
    assert not np.allclose(torch_cal.factors(), initial_factors(torch_cal.levels, T, None, runs[0]._dof))
    np.testing.assert_allclose(onnx_cal.factors(), torch_cal.factors(), rtol=0.02)


def test_serve_reports_the_factor_and_running_coverage_and_freezes_on_request():
    from detgn.config import PredictorConfig as Cfg
    from detgn.realtime.serve import ServeConfig, calibration_line

    model = heads_model(student_t=True)
    live = Predictor(model, {"joints": list(NAMES)}, Cfg(draws=0))
    assert "online, step 0.05" in calibration_line(live) and "80ms x" in calibration_line(live)
    assert calibration_line(live).count("/-") == 2  # nothing scored yet at either reported horizon
    for t in grid(N + 4):
        live.step(pose(t), t)
    cell = calibration_line(live).split("80ms x")[1].split()[0]  # factor/coverage
    assert not cell.endswith("/-") and 0.0 <= float(cell.split("/")[1]) <= 1.0
    frozen = Predictor(model, {"joints": list(NAMES)}, Cfg(draws=0, online=False))
    assert "calibration (frozen)" in calibration_line(frozen)
    assert ServeConfig(predictor=Cfg(online=False)).predictor.online is False


def test_eval_online_block_has_the_documented_keys_and_sane_values():
    """``detgn eval --online``'s replay (detgn.uncertainty.replay) on the shipped CMU model and its clip."""
    from detgn.data.cmu import load_cmu_file
    from detgn.data.windows import motion_windows
    from detgn.demo import demo_clip_path
    from detgn.model.ensemble import EnsembleForecaster
    from detgn.model.shipped import shipped_calibration, shipped_model_path
    from detgn.skeleton import CMU_EVAL
    from detgn.uncertainty.replay import online_report

    forecaster = EnsembleForecaster.from_path(shipped_model_path("cmu-demo-10-25"), device="cpu", draws=2)
    tw = motion_windows(load_cmu_file(demo_clip_path(), use_cache=False), CMU_EVAL, 10, 25, "walking")
    stored = shipped_calibration("cmu-demo-10-25")
    block = online_report(forecaster, tw, 0.3, stored)
    assert block["recordings"] == 1 and block["streams"] == 1 and block["start"] == "stored calibration"
    levels = {"0.5", "0.9", "0.95", "0.99", "0.995"}
    for b in (block, block["isotropic"]):
        for key in ("coverage", "radius_mm", "recording_coverage_p10"):
            assert set(b[key]) == levels and all(len(v) == 8 for v in b[key].values()), key
        assert all(0.0 <= c <= 1.0 for v in b["coverage"].values() for c in v)
        assert len(b["nll"]) == 8 and len(b["energy_score_mm"]) == 8
    # one recording: its coverage is the long-run coverage; higher levels give wider sets
    assert block["recording_coverage_p10"]["0.95"] == pytest.approx(block["coverage"]["0.95"])
    assert all(a < b for a, b in zip(block["radius_mm"]["0.9"], block["radius_mm"]["0.99"], strict=True))
    frozen = online_report(forecaster, tw, 0.3, stored, frozen=True)
    assert frozen["coverage"]["0.95"] != block["coverage"]["0.95"]  # the update moved the sets


def test_a_margin_lifts_the_long_run_coverage_to_p_plus_the_margin_capped_at_half_the_misses():
    margin = 0.008
    cal = OnlineCalibration(LEVELS, np.full((len(LEVELS), H), 100.0), np.arange(1, H + 1) / FPS, 0.05,
                            margin=margin)  # fmt: skip
    plain = make(initial=100.0)
    scale = np.full(6000, 10.0)
    scored, unshifted = synthetic_stream(cal, scale), synthetic_stream(plain, scale)
    for level, p in enumerate(LEVELS):
        aimed = p + min(margin, (1 - p) / 2)  # 0.908, 0.958, 0.995
        assert np.isclose(cal.aimed()[level], aimed)
        late = windowed_coverage(scored, level, 2000, 6000)
        assert np.all(np.abs(late - aimed) <= 0.004), (p, late)
        assert np.all(late > windowed_coverage(unshifted, level, 2000, 6000)), p
    with pytest.raises(ValueError, match="margin"):
        OnlineCalibration(LEVELS, np.ones((len(LEVELS), H)), np.arange(1, H + 1) / FPS, margin=0.5)


def test_the_stored_margin_reaches_the_predictor_and_a_bad_one_names_its_field(tmp_path):
    from detgn.data.motion import DataError
    from detgn.fileio import write_json
    from detgn.uncertainty.calibration import read_calibration

    model = heads_model(student_t=True)
    stored = Calibration(online_step=0.2, online_margin=0.006)
    live = Predictor(model, {"joints": list(NAMES)}, PredictorConfig(draws=2), calibration=stored)
    assert live.online.margin == 0.006
    np.testing.assert_allclose(live.online.aimed(), [p + min(0.006, (1 - p) / 2) for p in live.online.levels])
    assert Predictor(model, {"joints": list(NAMES)}, PredictorConfig(draws=2)).online.margin == 0.0
    path = tmp_path / "calibration.json"
    write_json(path, {"scale": {"0.95": [1.0, 1.5]}, "online_margin": 0.006})
    assert Calibration.from_json(read_calibration(path)).online_margin == 0.006
    write_json(path, {"scale": {"0.95": [1.0, 1.5]}, "online_margin": 0.2})
    with pytest.raises(DataError, match=r"calibration\.json: field online_margin: 0\.2"):
        read_calibration(path)
