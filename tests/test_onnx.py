"""ONNX export: MC dropout stays random in onnxruntime, and matches the torch model in distribution;
the deterministic mean matches torch, for one window and a batch; the graph's declared shapes and its
``io`` metadata; the predictor's onnx backend and ``detgn export``."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import NAMES, N, T, grid, heads_model, pose, tiny_model

from detgn.cli import main
from detgn.config import PredictorConfig
from detgn.export import OnnxSampler, export_onnx
from detgn.model.io import load_ensemble, save_ensemble
from detgn.model.layers import hash_bits
from detgn.model.sampling import RowDropout, SamplingGraph
from detgn.model.tgn import BACKBONES, TGN
from detgn.realtime.predictor import Predictor

S = 64


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    model = tiny_model(members=2, seed=1)
    path = export_onnx(model, tmp_path_factory.mktemp("onnx") / "m.onnx", S, {"joints": list(NAMES)})
    return model, path


def observation() -> np.ndarray:
    """``(N, C)`` mm, a realistic pose window (hundreds of mm, tens of mm of motion)."""
    return np.stack([pose(k / 25.0).reshape(-1) for k in range(N)]).astype(np.float32)


def windows() -> np.ndarray:
    """``(3, N, C)`` mm, three different windows: the observation, reversed in time, and moved 200 mm."""
    x = observation()
    return np.stack([x, x[::-1], x + np.float32(200.0)])


# (model, S, draws): paper mode (MC dropout), Gaussian and Student-t covariance heads
KINDS = {
    "mc-dropout": (lambda: tiny_model(members=2, seed=1), 8, 0),
    "heads": (lambda: heads_model(), 0, 6),
    "student-t": (lambda: heads_model(student_t=True), 0, 6),
}


@pytest.fixture(scope="module", params=list(KINDS))
def batched(request, tmp_path_factory):
    make, samples, draws = KINDS[request.param]
    model = make()
    path = tmp_path_factory.mktemp("batched") / "m.onnx"
    export_onnx(model, path, samples, {"joints": list(NAMES)}, draws=draws)
    return model, SamplingGraph(model, samples, draws), OnnxSampler(path), path


def test_batched_graph_matches_torch_window_by_window(batched):
    """A batch of 3 windows: the point forecast (and a heads model's moments, which draw nothing) match
    torch per window; every output is batch first; a batch of one and one plain window work too."""
    model, graph, sampler, _ = batched
    x = windows()
    mean, center, cov, samples = sampler.run(x)
    k = graph.sample_count
    assert mean.shape == center.shape == (3, T, len(NAMES), 3) and cov.shape == (3, T, len(NAMES), 3, 3)
    assert samples.shape == (3, k, T, len(NAMES), 3) and np.isfinite(samples).all()
    with torch.inference_mode():
        ref = [o.numpy() for o in graph(torch.from_numpy(x))]
    exact = (0, 1, 2) if model.cfg.covariance_heads else (0,)  # MC-dropout moments are random
    for i in exact:
        onnx_out, torch_out = (mean, center, cov)[i], ref[i]
        for w in range(3):
            scale = np.abs(torch_out[w]).max()
            np.testing.assert_allclose(onnx_out[w], torch_out[w], atol=1e-4 * scale, rtol=0)
    assert np.abs(mean[0] - mean[1]).max() > 1.0  # the windows differ, and so do their forecasts
    one = sampler.run(x[:1])
    assert [o.shape for o in one] == [(1, *o.shape[1:]) for o in (mean, center, cov, samples)]
    np.testing.assert_array_equal(one[0][0], mean[0])
    plain = sampler.run(x[0])
    assert [o.shape for o in plain] == [o.shape[1:] for o in (mean, center, cov, samples)]
    np.testing.assert_array_equal(plain[0], mean[0])


def test_batched_samples_are_new_every_run_and_every_window(batched):
    _, graph, sampler, _ = batched
    same = np.stack([observation()] * 3)  # one window three times: only the random numbers differ
    a, b = sampler.run(same)[3], sampler.run(same)[3]
    assert a.shape == (3, graph.sample_count, T, len(NAMES), 3)
    assert np.abs(a - b).max() > 1.0  # a new draw every run
    assert np.abs(a[0] - a[1]).max() > 1.0 and np.abs(a[1] - a[2]).max() > 1.0  # every window its own


def test_graph_declares_its_shapes_and_io_metadata(batched):
    """What a non-Python user reads: the declared input/output shapes (batch axis named), the random
    nodes (shaped like the batch, so drawn anew per window), and the ``io`` metadata with the joints."""
    import onnx

    model, graph, sampler, path = batched
    cfg, j, k = model.cfg, len(NAMES), graph.sample_count
    want = {
        "observed_mm": ["batch", N, cfg.nodes],
        "mean_mm": ["batch", T, j, 3],
        "center_mm": ["batch", T, j, 3],
        "covariance_mm2": ["batch", T, j, 3, 3],
        "samples_mm": ["batch", k, T, j, 3],
    }
    declared = {v.name: v.shape for v in (*sampler.session.get_inputs(), *sampler.session.get_outputs())}
    assert declared == want
    io = json.loads(sampler.session.get_modelmeta().custom_metadata_map["io"])
    assert {t["name"]: t["shape"] for t in (*io["inputs"], *io["outputs"])} == want
    assert io["joints"] == list(NAMES) and io["context_joints"] == 0
    assert {t["unit"] for t in io["outputs"]} == {"mm", "mm^2"}
    ops = {n.op_type for n in onnx.load(str(path)).graph.node}
    # dropout masks only where MC-dropout passes are drawn; Gaussian draws only with heads
    assert ("RandomUniformLike" in ops) == (graph.samples > 0)
    assert ("RandomNormalLike" in ops) == cfg.covariance_heads
    assert not ops & {"RandomUniform", "RandomNormal"}  # those have a fixed shape


@pytest.mark.parametrize("kind", ["heads", "student-t"])
def test_one_window_graph_matches_the_batched_one(kind, tmp_path):
    """``batch=False`` (the Predictor's own export): fixed shapes with ``B = 1``, the same deterministic
    outputs as the batched graph for one window; a batch of two is refused by onnxruntime."""
    make, samples, draws = KINDS[kind]
    model = make()
    one = OnnxSampler(export_onnx(model, tmp_path / "one.onnx", samples, {}, draws=draws, batch=False))
    many = OnnxSampler(export_onnx(model, tmp_path / "many.onnx", samples, {}, draws=draws))
    declared = {v.name: v.shape[0] for v in (*one.session.get_inputs(), *one.session.get_outputs())}
    assert set(declared.values()) == {1}
    x = observation()
    for a, b in list(zip(one.run(x), many.run(x), strict=True))[:3]:  # mean, center, covariance
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-3)
    with pytest.raises(Exception, match=r"(?i)dimension|shape"):
        one.run(windows()[:2])


def test_dynamo_export_has_the_batch_axis(tmp_path):
    pytest.importorskip("onnxscript")  # the dynamo exporter's dependency, not in the onnx extra
    model = heads_model()
    path = export_onnx(model, tmp_path / "d.onnx", 2, {"joints": list(NAMES)}, exporter="dynamo", draws=3)
    sampler = OnnxSampler(path)
    x = windows()
    mean, _, _, samples = sampler.run(x)
    with torch.inference_mode():
        ref = SamplingGraph(model, 2, 3)(torch.from_numpy(x))[0].numpy()
    np.testing.assert_allclose(mean, ref, atol=1e-4 * np.abs(ref).max(), rtol=0)
    assert samples.shape == (3, 2 * 2 * 3, T, len(NAMES), 3)
    assert np.abs(samples[0] - sampler.run(x[:1])[3][0]).max() > 1.0


def test_metadata_round_trip(exported):
    model, path = exported
    sampler = OnnxSampler(path)
    assert sampler.cfg == model.cfg and sampler.samples == S
    assert sampler.info["joints"] == list(NAMES) and sampler.fps == 25.0


def test_deterministic_mean_matches_torch(exported):
    model, path = exported
    x = observation()
    with torch.inference_mode():
        mean_torch = SamplingGraph(model, S)(torch.from_numpy(x))[0]
    mean_onnx = OnnxSampler(path).run(x)[0]
    scale = np.abs(mean_torch.numpy()).max()
    assert scale > 100.0  # mm-scale values
    np.testing.assert_allclose(mean_onnx, mean_torch.numpy(), atol=1e-4 * scale, rtol=0)
    again = OnnxSampler(path).run(x)[0]
    np.testing.assert_array_equal(again, mean_onnx)  # dropout off in the mean row


def test_samples_are_random_and_match_torch_in_distribution(exported):
    model, path = exported
    x = observation()
    import onnxruntime  # optional dependency of the package, installed with [dev]

    onnxruntime.set_seed(0)  # seeded like torch below: the z^2 bound is then checked for one draw, every run
    sampler = OnnxSampler(path)
    draws = 8
    onnx = np.concatenate([sampler.run(x)[3].reshape(2, S, T, -1) for _ in range(draws)], axis=1)
    a, b = sampler.run(x)[3], sampler.run(x)[3]
    assert np.abs(a - b).max() > 1.0  # a new draw every run
    assert np.abs(a[0] - a[1]).max() > 1.0  # and every sample its own masks
    graph = SamplingGraph(model, S * draws)
    torch.manual_seed(0)
    with torch.inference_mode():
        ref = graph(torch.from_numpy(x))[3].numpy().reshape(2, S * draws, T, -1)  # (M, K, T, C_x)
    n = S * draws
    for m in range(2):  # per member: mean within sampling error, spread within 15 %
        mo, mt = onnx[m].mean(0), ref[m].mean(0)
        so, st = onnx[m].std(0), ref[m].std(0)
        assert st.mean() > 1.0  # the reference itself is spread out
        z2 = (mo - mt) ** 2 / ((so**2 + st**2) / n + 1e-12)
        assert z2.mean() < 1.5  # E[z^2] = 1 when both estimate the same mean
        ratio = np.median(so / st)
        assert 0.85 < ratio < 1.15


def test_hashed_masks_drop_at_the_rate_and_sample_like_rand(exported):
    """The counter-hash masks of the compiled backends: uniform bits, new ones every call, and MC
    samples distributed as with torch.rand's masks."""
    torch.manual_seed(0)
    bits = hash_bits((4, 50_000))
    assert bits.min() >= 0 and bits.max() < 2**32
    for p in (0.1, 0.5):  # the share below p 2^32 is p (binomial sd 0.0007 for 200k bits)
        assert abs((bits < round(p * 2**32)).double().mean().item() - p) < 0.004
    assert (hash_bits((1000,)) != hash_bits((1000,))).float().mean() > 0.99
    model, _ = exported
    x = torch.from_numpy(observation())
    n = 256
    with torch.inference_mode():
        hashed = SamplingGraph(model, n, hashed_masks=True)(x)[3].numpy().reshape(2, n, T, -1)
        rand = SamplingGraph(model, n)(x)[3].numpy().reshape(2, n, T, -1)
    for m in range(2):
        sh, sr = hashed[m].std(0), rand[m].std(0)
        z2 = (hashed[m].mean(0) - rand[m].mean(0)) ** 2 / ((sh**2 + sr**2) / n + 1e-12)
        # z^2 averages correlated entries: rand against rand itself ranged 0.5-1.5 over seeds
        assert z2.mean() < 3.0 and 0.85 < np.median(sh / sr) < 1.15


@pytest.mark.parametrize("hashed", [False, True])
def test_row_dropout_scales_bf16_rows_without_bias(hashed):
    """Row 0 is untouched; kept bf16 values of a row at rate 0.1 are scaled by 1 / 0.9 up to
    unbiased rounding (a bf16 scale would make them 0.16 % low); whole channels drop when spatial."""
    torch.manual_seed(0)
    drop = RowDropout(torch.tensor([0.0, 0.1]), spatial=True, hashed=hashed)
    x = (1.0 + torch.rand(3, 1, 35, 4096)).to(torch.bfloat16)  # (M, 1 row broadcast, L, W)
    out = drop(x)
    assert out.dtype == torch.bfloat16 and out.shape == (3, 2, 35, 4096)
    assert torch.equal(out[:, 0], x[:, 0])
    kept = out[:, 1, 0] != 0  # (M, W): a channel is kept or dropped for all 35 steps
    assert torch.equal(out[:, 1] != 0, kept[:, None].expand(-1, 35, -1))
    assert abs(1.0 - kept.float().mean().item() - 0.1) < 0.01
    ratio = (out[:, 1].float() / x[:, 0].float())[kept[:, None].expand(-1, 35, -1)]
    assert abs(ratio.mean().item() * 0.9 - 1.0) < 3e-4


def test_predictor_onnx_backend_matches_torch_backend(exported):
    model, path = exported
    info = {"joints": list(NAMES)}
    fo = Predictor(model, info, PredictorConfig(backend="onnx", samples=S, onnx_path=path))
    ft = Predictor(model, info, PredictorConfig(backend="torch", samples=S))
    ro, rt = [p.step(pose(t), t) for t in grid(N) for p in (fo, ft)][-2:]
    assert ro.ok and rt.ok
    scale = np.abs(rt.forecast.mean).max()
    np.testing.assert_allclose(ro.forecast.mean, rt.forecast.mean, atol=1e-4 * scale, rtol=0)
    assert ro.forecast.samples.shape == (2 * S, T, len(NAMES), 3)
    assert ro.forecast.ellipsoids.shape == (T, len(NAMES))
    with pytest.raises(ValueError, match="S=64"):
        Predictor(model, info, PredictorConfig(backend="onnx", samples=8, onnx_path=path))


def test_cli_export(tmp_path):
    model = tiny_model(members=1, seed=2)
    save_ensemble(model, tmp_path / "run" / "best.safetensors", {"joints": list(NAMES)})
    out = tmp_path / "x.onnx"
    main(["export", "--model", str(tmp_path / "run"), "--onnx", str(out), "--samples", "3"])
    sampler = OnnxSampler(out)
    mean, _, _, samples = sampler.run(observation())
    assert mean.shape == (T, len(NAMES), 3) and samples.shape == (3, T, len(NAMES), 3)


def test_cli_export_of_a_shipped_name(tmp_path):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    from detgn.model.shipped import resolve_model

    out = tmp_path / "demo.onnx"
    main(["export", "--model", "cmu-demo-10-25", "--onnx", str(out)])
    model, info = load_ensemble(resolve_model("cmu-demo-10-25")[0])
    sampler = OnnxSampler(out)
    assert sampler.cfg == model.cfg and sampler.info["joints"] == info["joints"]
    mc = model.cfg
    observed = np.tile(np.linspace(-300.0, 300.0, mc.nodes, dtype=np.float32), (mc.input_frames, 1))
    mean, _, cov, samples = sampler.run(observed)
    joints = mc.human_nodes // 3
    assert mean.shape == (mc.output_frames, joints, 3) and cov.shape == (mc.output_frames, joints, 3, 3)
    assert samples.shape[1:] == mean.shape and np.isfinite(samples).all()


@pytest.mark.parametrize("backbone", BACKBONES)
@pytest.mark.parametrize("student_t", [False, True], ids=["gaussian", "student-t"])
def test_onnx_graph_of_a_heads_model_matches_torch(tmp_path, student_t, backbone):
    pytest.importorskip("onnxruntime")
    from detgn.export import OnnxSampler, export_onnx

    model = heads_model(student_t=student_t, backbone=backbone)
    path = export_onnx(model, tmp_path / "h.onnx", 0, {"joints": list(NAMES)}, draws=6)
    sampler = OnnxSampler(path)
    assert sampler.draws == 6 and sampler.cfg.covariance_heads and sampler.cfg.student_t == student_t
    x = observation()
    mean_o, _center_o, cov_o, samples_o = sampler.run(x)
    with torch.inference_mode():
        mean_t, _center_t, cov_t, _ = SamplingGraph(model, 0, 6)(torch.from_numpy(x))
    scale = np.abs(cov_t.numpy()).max()
    np.testing.assert_allclose(mean_o, mean_t.numpy(), atol=1e-4 * np.abs(mean_t.numpy()).max(), rtol=0)
    np.testing.assert_allclose(cov_o, cov_t.numpy(), atol=1e-4 * scale, rtol=0)
    assert samples_o.shape == (2 * 6, T, len(NAMES), 3)
    assert np.abs(samples_o - sampler.run(x)[3]).max() > 1e-3  # new draws every run


def test_onnx_graph_of_a_short_branch_model_matches_torch(tmp_path):
    pytest.importorskip("onnxruntime")
    base = heads_model()
    model = TGN(replace(base.cfg, short_branch=3))
    model.load_state_dict(base.state_dict(), strict=False)
    with torch.no_grad():
        model.fc_short.normal_(0.0, 0.5)
    model.eval()
    path = export_onnx(model, tmp_path / "s.onnx", 0, {"joints": list(NAMES)}, draws=2)
    x = observation()
    mean_o = OnnxSampler(path).run(x)[0]
    with torch.inference_mode():
        mean_t = SamplingGraph(model, 0, 2)(torch.from_numpy(x))[0].numpy()
        plain = SamplingGraph(base, 0, 2)(torch.from_numpy(x))[0].numpy()
    assert np.abs(mean_t - plain).max() > 1e-3  # the branch moves the forecast
    np.testing.assert_allclose(mean_o, mean_t, atol=1e-4 * np.abs(mean_t).max(), rtol=0)
