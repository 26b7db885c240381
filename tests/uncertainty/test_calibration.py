"""Calibration metrics and split-conformal recalibration (:mod:`detgn.uncertainty.calibration`) against
Monte-Carlo oracles; the equivalent radius and the geometric-mean volume."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import shared

from detgn.cli import main
from detgn.data.motion import DataError
from detgn.fileio import write_json
from detgn.uncertainty.boundaries import Predictive, gaussian_scores, joint_boundaries
from detgn.uncertainty.calibration import (
    LEVELS,
    Calibration,
    conformal_scale,
    coverage,
    energy_score,
    gaussian_nll,
    isotropic_energy_score,
    isotropic_scores,
    mean_radius_mm,
    mean_volume_mm3,
    stored_calibration,
)
from detgn.uncertainty.ellipsoid import chi2_threshold, volume


def _gaussian_problem(rng, w=400, t=3, j=2, k=200, true_scale=1.0, sigma=10.0):
    """Forecast samples N(mu, A A^T) per unit; truths from the same law, spread times true_scale."""
    a = sigma * (np.eye(3) + 0.4 * rng.normal(size=(w, t, j, 3, 3)))  # well conditioned, >> 1 mm
    mu = rng.normal(scale=100.0, size=(w, t, j, 3))
    z = rng.normal(size=(k, w, t, j, 3))
    samples = mu + np.einsum("wtjab,kwtjb->kwtja", a, z)
    truth = mu + true_scale * np.einsum("wtjab,wtjb->wtja", a, rng.normal(size=(w, t, j, 3)))
    return samples, truth


def test_coverage_of_a_calibrated_gaussian_forecast_is_p():
    rng = np.random.default_rng(0)
    samples, truth = _gaussian_problem(rng)
    d2, _ = gaussian_scores(Predictive.from_samples(samples.mean(axis=0), samples), truth)
    n = d2.shape[0] * d2.shape[2]
    for p, cov in coverage(d2).items():
        # sampling error of n units, plus the small bias of estimating Sigma from 200 samples
        assert np.all(np.abs(cov - p) < 4 * np.sqrt(p * (1 - p) / n) + 0.02), (p, cov)


def test_conformal_recalibration_restores_coverage_on_held_out_units():
    rng = np.random.default_rng(1)
    samples, truth = _gaussian_problem(rng, true_scale=2.0)  # overconfident forecast
    d2, _ = gaussian_scores(Predictive.from_samples(samples.mean(axis=0), samples), truth)
    raw = coverage(d2[200:])
    scale = conformal_scale(d2[:200])  # fit on the first half of the windows
    fixed = coverage(d2[200:], scale=scale)
    n = 200 * d2.shape[2]
    for p in LEVELS:
        assert np.all(raw[p] < p - 0.05)  # the raw ellipsoids are too small
        assert np.all(np.abs(fixed[p] - p) < 4 * np.sqrt(p * (1 - p) / n) + 0.01), (p, fixed[p])
        assert np.all(scale[p] > 2.5)  # about 2^2 = 4 for a 2x too-small standard deviation


def test_conformal_factor_is_the_finite_sample_quantile():
    d2 = np.arange(1, 11, dtype=float).reshape(10, 1, 1)  # 10 units with scores 1..10
    s = conformal_scale(d2, levels=(0.5, 0.95))
    assert s[0.5][0] == pytest.approx(6.0 / chi2_threshold(0.5, 3))  # ceil(11 * 0.5) = 6th
    assert np.isinf(s[0.95][0])  # ceil(11 * 0.95) = 11 > 10 units


def test_energy_score_by_hand_and_isotropic_closed_form():
    # two samples at +-1 along x around the truth: E||X - y|| = 1, E||X - X'|| = 2 -> ES = 0
    samples = np.zeros((2, 1, 1, 1, 3))
    samples[0, ..., 0], samples[1, ..., 0] = 1.0, -1.0
    assert energy_score(samples, np.zeros((1, 1, 1, 3)))[0] == pytest.approx(0.0)
    rng = np.random.default_rng(2)
    mean = rng.normal(scale=20.0, size=(50, 2, 3, 3))
    target = mean + rng.normal(scale=15.0, size=mean.shape)
    var = np.array([100.0, 400.0])
    noise = rng.normal(size=(2000, *mean.shape)) * np.sqrt(var)[None, None, :, None, None]
    np.testing.assert_allclose(
        isotropic_energy_score(mean, target, var), energy_score(mean + noise, target), rtol=0.02
    )


def test_nll_matches_scipy():
    from scipy.stats import multivariate_normal

    rng = np.random.default_rng(3)
    mean = rng.normal(size=(5, 1, 1, 3))
    target = mean + rng.normal(size=mean.shape) * 3.0
    d2, logdet = isotropic_scores(mean, target, np.array([9.0]))
    ref = np.mean(
        [-multivariate_normal(mean[i, 0, 0], 9.0 * np.eye(3)).logpdf(target[i, 0, 0]) for i in range(5)]
    )
    assert gaussian_nll(d2, logdet)[0] == pytest.approx(ref)


def test_eval_uncertainty_end_to_end(tmp_path):
    from detgn.train import TrainConfig, train

    root = shared("h36m")
    cfg = TrainConfig.from_flat(
        root=root, train_subjects=("S1",), val_subjects=("S11",), actions=("walking",), val_protocol="srnn8",
        output_frames=10, members=2, batch_size=8, samples_per_epoch=16, epochs=1, out=tmp_path / "run",
    )  # fmt: skip
    run = train(cfg).parent
    out = tmp_path / "u.json"
    args = f"--model {run} --root {root} --subjects S11 --actions walking --protocol srnn8 --output-frames 10"
    main(["eval", *args.split(), "--samples", "4", "--uncertainty", "--json", str(out)])
    u = json.loads(out.read_text())
    for block in (u, u["isotropic"]):
        for key in ("coverage", "coverage_recalibrated", "volume_mm3", "volume_mm3_recalibrated"):
            assert set(block[key]) == {str(p) for p in LEVELS} and len(block[key]["0.9"]) == 4
        assert len(block["nll"]) == 4 and all(v > 0 for v in block["energy_score_mm"])
    assert u["recalibration"] == "cross-fitted over 2 folds"
    # calibrate on S11; evaluating S11 again must not use that fit (it would be scored in-sample)
    main(["calibrate", "--model", str(run), "--root", str(root), "--protocol", "srnn8", "--samples", "4"])
    stored = json.loads((run / "calibration.json").read_text())
    assert stored["fitted_on"]["subjects"] == ["S11"] and len(stored["scale"]["0.9"]) == 10
    main(["eval", *args.split(), "--samples", "4", "--uncertainty", "--json", str(out)])
    assert json.loads(out.read_text())["recalibration"] == "cross-fitted over 2 folds"
    # a weights file's calibration is written beside it, where eval, viz and the Predictor look for it
    (run / "calibration.json").unlink()
    main(["calibrate", "--model", str(run / "best.safetensors"), "--root", str(root), "--protocol", "srnn8",
          "--samples", "4"])  # fmt: skip
    assert json.loads((run / "calibration.json").read_text())["fitted_on"]["subjects"] == ["S11"]


def test_stored_calibration_only_for_other_subjects_and_the_same_horizons(tmp_path):
    path = tmp_path / "calibration.json"
    assert stored_calibration(path, ("S5",), 5) is None  # none stored
    write_json(path, {"scale": {"0.95": [1.0, 1.5, 2.0, 2.5, 3.0]}, "output_frames": 5,
                      "fitted_on": {"subjects": ["S11"]}})  # fmt: skip
    stored = stored_calibration(path, ("S5",), 5)
    assert stored is not None and stored.fitted_on == ("S11",) and stored.path == path
    np.testing.assert_array_equal(stored.scale[0.95], [1.0, 1.5, 2.0, 2.5, 3.0])
    assert stored_calibration(path, ["S5", "S11"], 5) is None  # in-sample: cross-fit instead
    assert stored_calibration(path, ("S5",), 10) is None  # fitted for other horizons
    path.write_text('{"scale": {"0.95": [1.0, "x"]}}')
    with pytest.raises(DataError, match=r"calibration\.json: field scale\['0\.95'\]\[1\]"):
        stored_calibration(path, ("S5",), 2)  # malformed is an error, never silently skipped


def test_energy_score_kernel_matches_numpy():
    rng = np.random.default_rng(7)
    x, y = rng.normal(size=(9, 4, 3, 2, 3)) * 20.0, rng.normal(size=(4, 3, 2, 3)) * 20.0
    np.testing.assert_allclose(energy_score(x, y, "numba"), energy_score(x, y, "numpy"), rtol=1e-12)


def test_equivalent_radius_and_geometric_mean_volume():
    rng = np.random.default_rng(0)
    cov = rng.normal(size=(50, 2, 3, 3, 3))
    cov = cov @ np.swapaxes(cov, -1, -2) * 100.0 + np.eye(3)  # (W, T, J, 3, 3)
    pred = Predictive(
        np.zeros((50, 2, 3, 3)), np.zeros((50, 2, 3, 3)), cov, np.zeros((0, 50, 2, 3, 3)), "heads"
    )
    ell = joint_boundaries(pred, 0.95)
    logdet = np.log(ell.eigenvalues).sum(-1)
    vol = volume(ell)  # (W, T, J) from the half axes
    np.testing.assert_allclose(mean_volume_mm3(logdet, (0.95,))[0.95], vol.mean(axis=(0, 2)), rtol=1e-9)
    geo = mean_volume_mm3(logdet, (0.95,), geometric=True)[0.95]
    np.testing.assert_allclose(geo, np.exp(np.log(vol).mean(axis=(0, 2))), rtol=1e-9)
    radius = mean_radius_mm(logdet, (0.95,))[0.95]
    np.testing.assert_allclose(radius, np.cbrt(3.0 * vol / (4.0 * math.pi)).mean(axis=(0, 2)), rtol=1e-9)
    ball = mean_radius_mm(np.full((1, 1, 1), 3 * math.log(4.0)), (0.5,))[0.5]  # sigma = 2 mm per axis
    assert ball[0] == pytest.approx(2.0 * math.sqrt(chi2_threshold(0.5, 3)))


def test_the_factor_is_the_stored_one_else_the_forecasts_own_level():
    """One rule for ellipsoids, tubes, the stream and the volume: the stored factor of the horizon and level,
    else the distribution's own level (Student-t: not 1; Gaussian: None, factor 1)."""
    t, dof = 3, np.array([4.0, 5.0, 6.0])
    cal = Calibration(scale={0.95: np.array([1.5, 2.0, 2.5])})
    gaussian = Predictive(np.zeros((t, 2, 3)), np.zeros((t, 2, 3)), np.tile(np.eye(3), (t, 2, 1, 1)),
                          np.zeros((0, t, 2, 3)), "heads")  # fmt: skip
    student = replace(gaussian, dof=dof)
    np.testing.assert_array_equal(cal.factor(gaussian, 0.95), [1.5, 2.0, 2.5])
    np.testing.assert_array_equal(cal.factor(student, 0.95, dim=2), [1.5, 2.0, 2.5])  # stored: both dims
    assert cal.factor(gaussian, 0.9) is None and Calibration().factor(gaussian, 0.95) is None
    own = Calibration().factor(student, 0.9)
    np.testing.assert_allclose(own, student.level_factor(0.9))
    assert not np.allclose(own, 1.0) and not np.allclose(own, Calibration().factor(student, 0.9, dim=2))
    with pytest.raises(ValueError, match="calibration has 3 horizons, the forecast 4 frames"):
        cal.stored(0.95, 4)
    assert cal.require(0.95, 3) is cal
    with pytest.raises(ValueError, match=r"no factors for p=0\.9"):
        cal.require(0.9, 3)
    with pytest.raises(ValueError, match="is not finite"):
        Calibration(scale={0.95: np.array([1.0, np.inf, 1.0])}).require(0.95, 3)
