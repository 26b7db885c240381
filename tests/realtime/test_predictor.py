"""Streaming predictor: window filling, resampling, gaps, bad timestamps, missing joints, context,
recalibration, backends, no process-wide change unless asked; against the offline ensemble forecaster
as the oracle. The observation window alone, without a model: test_stream.py."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from conftest import FPS, NAMES, J, N, T, grid, heads_model, pose, tiny_model

from detgn.config import BACKENDS, PredictorConfig
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.io import save_ensemble
from detgn.model.tgn import TGN
from detgn.realtime.predictor import Predictor, freeze_gc, set_torch_threads
from detgn.realtime.stream import Status
from detgn.uncertainty.boundaries import boundaries, joint_boundaries
from detgn.uncertainty.calibration import Calibration
from detgn.uncertainty.ellipsoid import joint_ellipsoids


def feed(pred: Predictor, times, frame=pose):
    return [pred.step(frame(t), t) for t in times]


@pytest.fixture(scope="module")
def model() -> TGN:
    return tiny_model()


@pytest.fixture(scope="module")
def oracle(model) -> EnsembleForecaster:
    return EnsembleForecaster(model)


def offline_mean(oracle: EnsembleForecaster, t_last: float) -> np.ndarray:
    """The offline point forecast from the 25 fps window ending at ``t_last``."""
    window = np.stack([pose(t_last - (N - 1 - k) / FPS) for k in range(N)])[None]  # (1, N, J, 3)
    return oracle.forecast(window, T)[0]


def make(model, **kw) -> Predictor:
    return Predictor(model, {"joints": list(NAMES)}, PredictorConfig(**{"samples": 4, **kw}))


def test_window_fills_then_forecasts_like_the_offline_model(model, oracle):
    pred = make(model)
    results = feed(pred, grid(N))
    assert [r.status for r in results[:-1]] == [Status.FILLING] * (N - 1)
    assert all(r.forecast is None for r in results[:-1])
    assert "window not full" in results[0].message
    last = results[-1]
    assert last.ok and last.forecast is not None
    f = last.forecast
    assert f.timestamp == grid(N)[-1]
    assert f.joint_names == NAMES
    np.testing.assert_allclose(f.horizons_s, np.arange(1, T + 1) / FPS)
    assert f.mean.shape == (T, J, 3) and f.samples.shape == (2 * 4, T, J, 3)
    assert f.covariances.shape == (T, J, 3, 3) and f.ellipsoids.shape == (T, J)
    np.testing.assert_allclose(f.mean, offline_mean(oracle, f.timestamp), atol=1e-3)
    assert not f.recalibrated and f.held_joints == ()
    # the ellipsoids are those of the returned samples (the graph computes their covariance in fp32)
    ref = joint_ellipsoids(f.samples, 0.95)
    np.testing.assert_allclose(f.covariances, ref.covariance, rtol=1e-4, atol=1e-4 * ref.covariance.max())
    assert np.ptp(f.samples, axis=0).max() > 1.0  # MC dropout is live


@pytest.mark.parametrize("fps_in", [30.0, 60.0, 12.5])
def test_other_input_rates_are_resampled_on_timestamps(model, oracle, fps_in):
    pred = make(model, samples=0)
    times = grid(int(fps_in * 0.4), start=3.0, fps=fps_in)
    results = feed(pred, times)
    first_ok = next(i for i, r in enumerate(results) if r.ok)
    assert times[first_ok] - times[0] >= (N - 1) / FPS - 1e-9  # not before the window spans N frames
    assert times[first_ok - 1] - times[0] < (N - 1) / FPS
    for r, t in zip(results[first_ok:], times[first_ok:], strict=True):
        assert r.ok
        np.testing.assert_allclose(r.forecast.mean, offline_mean(oracle, t), atol=1e-3)
        assert r.forecast.samples is None and r.forecast.ellipsoids is None


def test_duplicate_and_out_of_order_timestamps_are_rejected_without_changing_state(model):
    clean, faulty = make(model, samples=0), make(model, samples=0)
    times = grid(N + 3)
    for i, t in enumerate(times):
        a, b = clean.step(pose(t), t), faulty.step(pose(t), t)
        assert a.status == b.status
        if i == 2:
            dup = faulty.step(pose(t) + 500.0, t)
            assert dup.status is Status.DUPLICATE_TIMESTAMP and dup.forecast is None
            assert "rejected" in dup.message
            back = faulty.step(pose(t) + 500.0, t - 0.5 / FPS)
            assert back.status is Status.OUT_OF_ORDER and back.forecast is None
            nan = faulty.step(pose(t), float("nan"))
            assert nan.status is Status.INVALID_TIMESTAMP
    np.testing.assert_array_equal(a.forecast.mean, b.forecast.mean)  # nothing of the rejected frames kept


def test_short_gap_is_bridged_and_long_gap_resets(model, oracle):
    pred = make(model, samples=0, max_gap_s=0.1)
    times = grid(N + 2)
    short = [*times, times[-1] + 2 / FPS]  # one frame dropped: 0.08 s
    results = feed(pred, short)
    assert results[-1].ok
    np.testing.assert_allclose(results[-1].forecast.mean, offline_mean(oracle, short[-1]), atol=1e-3)
    t_reset = short[-1] + 0.5
    reset = pred.step(pose(t_reset), t_reset)
    assert reset.status is Status.GAP_RESET and reset.forecast is None and "max_gap_s" in reset.message
    after = feed(pred, grid(N - 1, start=t_reset + 1 / FPS))
    assert [r.status for r in after[:-1]] == [Status.FILLING] * (N - 2)
    assert after[-1].ok  # N frames since the reset
    expected = offline_mean(oracle, t_reset + (N - 1) / FPS)
    np.testing.assert_allclose(after[-1].forecast.mean, expected, atol=1e-3)


def test_missing_joint_is_held_up_to_k_frames_then_refused(model):
    k = 2
    pred, ref = make(model, samples=0, max_hold_frames=k), make(model, samples=0)
    times = grid(N + 6)
    lost = {N + 1, N + 2}  # k frames without the knee, then it is back
    for i, t in enumerate(times):
        frame = pose(t)
        held = frame.copy()
        if i in lost:
            frame[1] = np.nan
            held[1] = pose(times[N])[1]  # the last good value
        r, r_ref = pred.step(frame, t), ref.step(held, t)
        assert r.status is Status.OK if i >= N - 1 else Status.FILLING
        if r.ok:
            np.testing.assert_array_equal(r.forecast.mean, r_ref.forecast.mean)  # held = last good value
            in_window = any(j in lost for j in range(i - N + 1, i + 1))
            assert r.forecast.held_joints == (("knee",) if in_window else ())
    # k + 1 consecutive missing frames: refused, window reset, joint named
    t0 = times[-1]
    out = []
    for i in range(1, k + 3):
        frame = pose(t0 + i / FPS)
        frame[2, 0] = np.nan  # one coordinate is enough
        out.append(pred.step(frame, t0 + i / FPS))
    assert [r.status for r in out[:k]] == [Status.OK] * k
    assert out[k].status is Status.MISSING_JOINTS and out[k].forecast is None
    assert "ankle" in out[k].message and "max_hold_frames=2" in out[k].message
    assert out[k + 1].status is Status.MISSING_JOINTS and "no earlier value" in out[k + 1].message
    back = feed(pred, grid(N, start=t0 + (k + 3) / FPS))
    assert [r.status for r in back] == [Status.FILLING] * (N - 1) + [Status.OK]


def test_missing_joint_before_any_good_value_is_refused(model):
    pred = make(model, samples=0)
    frame = pose(0.0)
    frame[3] = np.nan
    r = pred.step(frame, 0.0)
    assert r.status is Status.MISSING_JOINTS and "toe" in r.message


def test_context_joints_are_extra_inputs_with_the_same_checks():
    model = tiny_model(context_joints=2)
    pred = Predictor(model, {}, PredictorConfig(samples=0))
    ctx = np.array([[10.0, 20.0, 30.0], [-5.0, 0.0, 5.0]])
    with pytest.raises(ValueError, match="context"):
        pred.step(pose(0.0), 0.0)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        pred.step(pose(0.0), 0.0, ctx[:1])
    results = [pred.step(pose(t), t, ctx + t) for t in grid(N)]
    assert results[-1].ok and results[-1].forecast.mean.shape == (T, J, 3)
    window = np.stack([np.concatenate([pose(t), ctx + t]).reshape(-1) for t in grid(N)])  # (N, C) mm
    with torch.no_grad():  # the network on metres, members averaged
        expected = model(torch.tensor(window[None] / 1000.0, dtype=torch.float32)).mean(1)[0] * 1000.0
    np.testing.assert_allclose(results[-1].forecast.mean, expected.numpy().reshape(T, J, 3), atol=1e-3)
    lost = ctx.copy()
    lost[1] = np.nan
    t = grid(N + 1)[-1]
    r = pred.step(pose(t), t, lost)
    assert r.ok and r.forecast.held_joints == ("context1",)
    with pytest.raises(ValueError, match="context_nodes=0"):
        make(tiny_model()).step(pose(0.0), 0.0, ctx)


def test_bad_frame_shape_is_an_error(model):
    with pytest.raises(ValueError, match=r"frame must be \(4, 3\)"):
        make(model).step(np.zeros((J + 1, 3)), 0.0)


def test_from_run_applies_the_stored_recalibration(model, tmp_path):
    save_ensemble(model, tmp_path / "best.safetensors", {"joints": list(NAMES)})
    factors = np.linspace(1.5, 4.0, T)
    (tmp_path / "calibration.json").write_text(json.dumps({"scale": {"0.95": factors.tolist()}}))
    pred = Predictor.from_run(tmp_path, samples=8, p=0.95)
    f = feed(pred, grid(N))[-1].forecast
    assert f.recalibrated and f.joint_names == NAMES
    raw = joint_ellipsoids(f.samples, 0.95).covariance
    np.testing.assert_allclose(f.covariances, raw * factors[:, None, None, None], rtol=1e-6)
    np.testing.assert_allclose(f.ellipsoids.covariance, f.covariances)
    off = Predictor.from_run(tmp_path, samples=8, recalibrate=False)
    assert not feed(off, grid(N))[-1].forecast.recalibrated
    with pytest.raises(ValueError, match=r"p=0\.9"):
        Predictor.from_run(tmp_path, samples=8, p=0.9)
    with pytest.raises(TypeError, match="unknown Predictor option"):
        Predictor.from_run(tmp_path, sample=8)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="backend"):
        PredictorConfig(backend="cuda")
    with pytest.raises(ValueError, match="max_gap_s"):
        PredictorConfig(max_gap_s=0.0)
    with pytest.raises(ValueError, match="p must"):
        PredictorConfig(p=1.0)
    with pytest.raises(ValueError, match="set_torch_threads"):  # torch's threads are process-wide
        PredictorConfig(threads=2)
    assert PredictorConfig(backend="onnx", threads=2).threads == 2  # the session's own


def test_bf16_backend_is_close_to_fp32(model):
    a, b = make(model, samples=0), make(model, samples=0, backend="torch-bf16")
    fa, fb = feed(a, grid(N))[-1].forecast, feed(b, grid(N))[-1].forecast
    displacement = np.abs(fa.mean - pose(grid(N)[-1])).max()
    assert np.abs(fa.mean - fb.mean).max() <= 0.05 * displacement + 0.5  # bf16: ~3 significant digits


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_compiled_backend_matches_eager(model):
    """torch.compile (inductor) computes the same graph: the deterministic mean to float rounding,
    and MC samples that still differ from each other."""
    a, b = make(model, samples=3), make(model, samples=3, backend="torch-compile")
    fa, fb = feed(a, grid(N))[-1].forecast, feed(b, grid(N))[-1].forecast
    assert np.abs(fa.mean - fb.mean).max() <= 1e-3  # mm
    assert fb.samples.shape == fa.samples.shape and np.abs(np.diff(fb.samples, axis=0)).max() > 1e-3


@pytest.fixture(scope="module", params=BACKENDS)
def on_backend(request, model) -> Predictor:
    """A predictor (S = 3) on every backend of :data:`detgn.config.BACKENDS`, compiled or exported once
    by its warm-up; each test resets it."""
    if request.param == "onnx":
        pytest.importorskip("onnxruntime")
    return make(model, samples=3, backend=request.param)


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_every_backend_fills_the_window_then_forecasts_finite_samples(on_backend, oracle):
    """What does not depend on the backend: the statuses, the shapes, finite values, MC samples that
    differ, and a mean within bf16's rounding of the offline model's."""
    pred = on_backend
    pred.reset()
    results = feed(pred, grid(N))
    assert [r.status for r in results] == [Status.FILLING] * (N - 1) + [Status.OK]
    f = results[-1].forecast
    assert f.mean.shape == (T, J, 3) and f.samples.shape == (2 * 3, T, J, 3)
    assert f.covariances.shape == (T, J, 3, 3) and f.ellipsoids.shape == (T, J)
    assert all(np.isfinite(a).all() for a in (f.mean, f.samples, f.covariances, f.ellipsoids.half_axes))
    assert np.abs(np.diff(f.samples, axis=0)).max() > 1e-3  # MC dropout is live
    displacement = np.abs(f.mean - pose(grid(N)[-1])).max()
    assert np.abs(f.mean - offline_mean(oracle, f.timestamp)).max() <= 0.05 * displacement + 0.5


@pytest.mark.slow  # torch.compile, several processes or a whole demo: minutes on some CPUs
def test_every_backend_refuses_faulty_frames_without_a_forecast(on_backend):
    """The fault contract is the stream's, whatever runs the network: bad timestamps, a missing joint
    before any good value and a long gap give their status and no forecast; a joint missing for one
    frame is held and named."""
    pred = on_backend
    pred.reset()
    first = pose(0.0)
    first[3] = np.nan
    r = pred.step(first, 0.0)
    assert r.status is Status.MISSING_JOINTS and r.forecast is None
    times = grid(N, start=1 / FPS)  # 0.0 was seen
    assert feed(pred, times)[-1].ok
    t = times[-1]
    rejected = {
        t: Status.DUPLICATE_TIMESTAMP,
        t - 0.5 / FPS: Status.OUT_OF_ORDER,
        math.nan: Status.INVALID_TIMESTAMP,
    }
    for when, status in rejected.items():
        r = pred.step(pose(t), when)
        assert r.status is status and r.forecast is None
    held = pose(t + 1 / FPS)
    held[1] = np.nan
    r = pred.step(held, t + 1 / FPS)
    assert r.ok and r.forecast.held_joints == ("knee",) and np.isfinite(r.forecast.mean).all()
    r = pred.step(pose(t + 1.0), t + 1.0)
    assert r.status is Status.GAP_RESET and r.forecast is None


def test_predictor_freezes_the_collector_and_sets_threads_only_when_asked(model):
    """Making a predictor changes nothing process-wide; a serving process asks for it explicitly:
    ``freeze_gc`` moves what is alive out of the collector's reach (a full collection of a compiled
    graph's objects stalls a step), ``set_torch_threads`` sets torch's pool."""
    import gc

    gc.unfreeze()
    threads = torch.get_num_threads()
    make(model, samples=2)
    assert gc.get_freeze_count() == 0 and torch.get_num_threads() == threads
    freeze_gc()
    assert gc.get_freeze_count() > 0
    gc.unfreeze()
    set_torch_threads(None)  # None or 0: torch's default kept
    set_torch_threads(0)
    assert torch.get_num_threads() == threads
    set_torch_threads(1)
    try:
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)


def test_predictor_ellipsoids_come_from_the_total_covariance_and_recalibrate_with_the_tubes():
    model = heads_model()
    factor = np.linspace(1.5, 4.0, T)
    calibration = Calibration(scale={0.95: factor})
    raw = Predictor(model, {"joints": list(NAMES)}, PredictorConfig(draws=16))
    cal = Predictor(model, {"joints": list(NAMES)}, PredictorConfig(draws=16), calibration=calibration)
    assert raw.samples == 0  # heads: no MC dropout by default
    f = [raw.step(pose(t), t) for t in grid(N)][-1].forecast
    g = [cal.step(pose(t), t) for t in grid(N)][-1].forecast
    assert f.samples.shape == (2 * 16, T, len(NAMES), 3) and g.recalibrated and not f.recalibrated
    ref = joint_boundaries(f.predictive, 0.95)
    np.testing.assert_allclose(f.covariances, ref.covariance)
    # recalibrated: every covariance times c_t (the covariance itself is deterministic without dropout)
    np.testing.assert_allclose(g.covariances, f.covariances * factor[:, None, None, None], rtol=1e-5)
    grown = f.ellipsoids.half_axes * np.sqrt(factor)[:, None, None]
    np.testing.assert_allclose(g.ellipsoids.half_axes, grown, rtol=1e-5)
    # and the proximity tubes grow by the same factor: the samples' deviations times sqrt(c_t) (the
    # sections of sampled segments are close to, not exactly, linear in them)
    segments = [(0, 1), (1, 2), (2, 3)]
    b_raw = boundaries(f.predictive, 0.95, None, segments)
    b_cal = boundaries(f.predictive, 0.95, calibration, segments)
    ratio = np.sqrt(np.linalg.det(b_cal.tubes.covariances) / np.linalg.det(b_raw.tubes.covariances))
    np.testing.assert_allclose(np.median(ratio.reshape(T, -1), axis=1), factor, rtol=0.15)
    far = np.array([[5000.0, 0.0, 0.0], [5000.0, 100.0, 0.0]])
    d_raw = raw.proximity(f, far, [(0, 1)], segments).distance[0]
    d_cal = cal.proximity(g, far, [(0, 1)], segments).distance[0]
    assert d_cal < d_raw  # the recalibrated (larger) tubes come closer to the link


def test_student_t_proximity_tubes_are_those_of_the_one_builder():
    """Without a recalibration, a Student-t model's proximity tubes are the t's own level-p sections, as
    :func:`detgn.uncertainty.boundaries.boundaries` draws them, not the Gaussian's."""
    from detgn.uncertainty.proximity import forecast_proximity

    pred = Predictor(heads_model(student_t=True), {"joints": list(NAMES)}, PredictorConfig(draws=16))
    f = [pred.step(pose(t), t) for t in grid(N)][-1].forecast
    segments = [(0, 1), (1, 2), (2, 3)]
    link = np.array([[5000.0, 0.0, 0.0], [5000.0, 100.0, 0.0]])  # held, mm
    got = pred.proximity(f, link, [(0, 1)], segments)
    own = Calibration().factor(f.predictive, 0.95, dim=2)
    assert own is not None and not np.allclose(own, 1.0)  # the t's level differs from the Gaussian's
    want = forecast_proximity(f.samples, segments, link, [(0, 1)], 0.95, own)
    gaussian = forecast_proximity(f.samples, segments, link, [(0, 1)], 0.95, None)
    np.testing.assert_allclose(got.distance, want.distance)
    assert not np.allclose(got.distance, gaussian.distance)
