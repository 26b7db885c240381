"""Members (:mod:`detgn.train.members`): initialised as single-member jobs would be, and covariance heads
(Gaussian or Student-t) fitted onto a trained paper ensemble."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import tiny_config

from detgn.model.ensemble import EnsembleForecaster
from detgn.model.io import load_ensemble
from detgn.model.tgn import TGN
from detgn.skeleton import H36M_EVAL
from detgn.train import init_members
from detgn.uncertainty.boundaries import boundaries
from detgn.uncertainty.ellipsoid import student_level_factor


def test_init_members_matches_single_member_jobs():
    cfg = tiny_config(members=3)
    batched = init_members(cfg, seed=5, members=[0, 1, 2])
    alone = init_members(tiny_config(members=1), seed=5, members=[2])
    for k, v in alone.state_dict().items():
        torch.testing.assert_close(batched.state_dict()[k][2:3], v)


def test_heads_fitted_onto_a_trained_paper_ensemble_leave_its_means_alone(tmp_path):
    from conftest import shared, tiny_train_config

    from detgn.train import train

    root = shared("h36m")
    paper = train(tiny_train_config(root, tmp_path / "paper", uncertainty="paper", epochs=1))
    fitted = train(
        tiny_train_config(root, tmp_path / "heads", heads_from=str(paper.parent), member=1, epochs=1)
    )
    source, _ = load_ensemble(paper)
    model, info = load_ensemble(fitted)
    assert model.cfg.covariance_heads and model.cfg.members == 1 and info["heads_from"] == str(paper.parent)
    heads = model.state_dict()
    for name, value in source.state_dict().items():  # every non-head weight is member 1's, unchanged
        torch.testing.assert_close(heads[name], value[1:], rtol=0, atol=0, msg=name)
    fresh = TGN(model.cfg).state_dict()
    assert not torch.equal(heads["fc_cov_w"], fresh["fc_cov_w"])  # the heads trained
    with pytest.raises(SystemExit, match="already has covariance heads"):
        train(tiny_train_config(root, tmp_path / "again", heads_from=str(fitted.parent), epochs=1))
    # without --member every member of the ensemble gets heads, whatever --members says
    every = tiny_train_config(root, tmp_path / "every", heads_from=str(paper.parent), members=3, epochs=1)
    assert load_ensemble(train(every))[0].cfg.members == 2


def test_student_heads_train_and_report_their_own_levels(tmp_path):
    from conftest import shared, tiny_train_config

    from detgn.cli import main
    from detgn.train import train

    root = shared("h36m")
    paper = train(tiny_train_config(root, tmp_path / "paper", uncertainty="paper", epochs=1))
    fitted = train(
        tiny_train_config(root, tmp_path / "t", heads_from=str(paper.parent), tails="student", epochs=1)
    )
    model, _ = load_ensemble(fitted)
    assert model.cfg.student_t and not torch.equal(model.dof(), TGN(model.cfg).dof())  # nu trained
    out = tmp_path / "eval.json"
    args = f"--model {fitted.parent} --root {root} --subjects S11 --actions walking --protocol srnn8"
    main(["eval", *args.split(), "--output-frames", "10", "--uncertainty", "--json", str(out)])
    result = json.loads(out.read_text())
    nu = np.array(result["student_t_dof"])  # at the report's horizons
    assert (nu > 2).all() and (np.diff(nu) >= 0).all()
    rest = H36M_EVAL.skeleton.rest_positions_mm()[list(H36M_EVAL.predicted)]  # a body, in mm
    pred = EnsembleForecaster(model).predictive(np.tile(rest, (1, 10, 1, 1)).astype(np.float32), 10, 0)
    np.testing.assert_allclose(pred.dof, model.dof().detach().mean(dim=0).numpy(), rtol=1e-6)
    plain = boundaries(replace(pred.window(0), dof=None), 0.5).ellipsoids.covariance
    own = boundaries(pred.window(0), 0.5).ellipsoids.covariance
    factor = student_level_factor(0.5, pred.dof)[:, None, None, None]  # (T, 1, 1, 1) against (T, J, 3, 3)
    np.testing.assert_allclose(own, plain * factor, rtol=1e-5)


def test_heads_start_at_the_size_of_the_means_errors():
    from detgn.train.members import start_heads_at_errors

    torch.manual_seed(0)
    model = init_members(tiny_config(members=2, covariance_heads=True), seed=1, members=[0, 1]).eval()
    cfg = model.cfg
    # windows whose future drifts away from the last observed pose, faster in later frames
    steps = torch.randn(64, 1, cfg.human_nodes) * 0.01
    time = torch.arange(cfg.padded_frames, dtype=torch.float32)[None, :, None]
    windows = torch.randn(64, 1, cfg.nodes) + steps * time.clamp_min(0)
    sigma = start_heads_at_errors(model, windows, chunk=16)
    obs, fut = windows[:, : cfg.input_frames], windows[:, cfg.input_frames :, : cfg.human_nodes]
    with torch.no_grad():
        mean, tril = model.predict(obs)
    rms = ((mean - fut[:, None]) ** 2).mean(dim=(0, 3)).sqrt()  # (M, T) metres per axis
    torch.testing.assert_close(sigma.float(), rms, rtol=1e-4, atol=0)
    assert float(rms[:, -1].min()) > 2 * float(rms[:, 0].max())  # the test's errors grow with t
    # an untrained head now predicts that standard deviation on every axis of every joint
    diag = torch.diagonal(tril, dim1=-2, dim2=-1)  # (B, M, T, J, 3)
    torch.testing.assert_close(diag, rms[None, :, :, None, None].expand_as(diag), rtol=1e-4, atol=0)


def test_heads_saved_before_sigma_offset_load_with_the_scale_they_were_trained_with(tmp_path):
    from detgn.model.io import save_ensemble

    model = init_members(tiny_config(members=2, covariance_heads=True), seed=1, members=[0, 1]).eval()
    obs = torch.randn(3, model.cfg.input_frames, model.cfg.nodes) * 0.1
    with torch.no_grad():
        before = model.predict(obs)[1]
    old = {k: v for k, v in model.state_dict().items() if k != "sigma_offset"}  # as saved before it
    save_ensemble(model, tmp_path / "old.safetensors", info={}, state=old)
    loaded, _ = load_ensemble(tmp_path / "old.safetensors")
    assert torch.equal(loaded.sigma_offset, torch.zeros_like(loaded.sigma_offset))
    with torch.no_grad():
        torch.testing.assert_close(loaded.predict(obs)[1], before, rtol=0, atol=0)
