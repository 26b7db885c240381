"""Streaming predictor: window filling, resampling, gaps, bad timestamps, missing joints, context,
recalibration, backends, no process-wide change unless asked; against the offline ensemble forecaster
as the oracle. The observation window alone, without a model: test_stream.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from detgn.config import PredictorConfig
from detgn.model.ensemble import EnsembleForecaster
from detgn.model.io import save_ensemble
from detgn.model.tgn import TGN, TGNConfig
from detgn.realtime.predictor import Predictor, freeze_gc, set_torch_threads
from detgn.realtime.stream import Status
from detgn.uncertainty.ellipsoid import joint_ellipsoids

N, T, J, FPS = 6, 5, 4, 25.0
NAMES = ("hip", "knee", "ankle", "toe")


def tiny_model(context_joints: int = 0, members: int = 2, seed: int = 0) -> TGN:
    """A small random TGN whose head is not zero (an untrained head forecasts zero velocity)."""
    cfg = TGNConfig(
        input_frames=N, output_frames=T, human_nodes=3 * J, context_nodes=3 * context_joints, members=members,
        gat_heads=2, gat_attention_features=8, tcn_width=16, tcn_blocks=2, dropout=0.2, spatial_dropout=0.2,
    )  # fmt: skip
    torch.manual_seed(seed)
    model = TGN(cfg)
    with torch.no_grad():
        model.fc_w.normal_(0.0, 0.05)
    return model.eval()


def pose(t: float) -> np.ndarray:
    """``(J, 3)`` mm, linear in time: interpolation reproduces it exactly."""
    base = np.arange(J * 3, dtype=np.float64).reshape(J, 3) * 50.0
    return base + t * np.array([100.0, -40.0, 20.0])


def feed(pred: Predictor, times, frame=pose):
    return [pred.step(frame(t), t) for t in times]


def grid(n: int, start: float = 0.0, fps: float = FPS) -> list[float]:
    return [start + i / fps for i in range(n)]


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


def test_compiled_backend_matches_eager(model):
    """torch.compile (inductor) computes the same graph: the deterministic mean to float rounding,
    and MC samples that still differ from each other."""
    a, b = make(model, samples=3), make(model, samples=3, backend="torch-compile")
    fa, fb = feed(a, grid(N))[-1].forecast, feed(b, grid(N))[-1].forecast
    assert np.abs(fa.mean - fb.mean).max() <= 1e-3  # mm
    assert fb.samples.shape == fa.samples.shape and np.abs(np.diff(fb.samples, axis=0)).max() > 1e-3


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


def test_bench_rows_time_every_step(model, tmp_path):
    from detgn.bench import benchmark, format_rows

    save_ensemble(model, tmp_path / "best.safetensors", {"joints": list(NAMES)})
    rows = benchmark((str(tmp_path),), ("torch",), ((1, 2),), isolate=False, steps=7, warmup=2)
    (row,) = rows
    assert row["forecasts"] == 7 and row["members"] == 1 and row["samples"] == 2
    assert 0.0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"] and row["peak_rss_mib"] > 0.0
    assert 0.0 < row["cpu_p50_ms"] <= row["cpu_p99_ms"]
    assert row["params_per_member"] == sum(p.numel() for p in model.parameters()) // 2
    assert "torch" in format_rows(rows)
    # a preset with covariance heads and no MC dropout: ellipsoids from the predicted covariance
    (heads,) = benchmark(("realtime",), ("torch",), ((1, 0),), isolate=False, steps=3, warmup=1, heads=True)
    assert heads["heads"] and heads["forecasts"] == 3 and heads["samples"] == 0
    assert format_rows([heads]).splitlines()[1].split()[5] == "8"  # D: the default draws
