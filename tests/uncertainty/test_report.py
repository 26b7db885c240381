"""The uncertainty report (:mod:`detgn.uncertainty.report`): the smoothness of samples and truths."""

from __future__ import annotations

import numpy as np

from detgn.uncertainty.boundaries import Predictive


def test_report_compares_the_smoothness_of_samples_with_the_truths():
    """``lag1_correlation`` in the uncertainty report: random-walk samples of random-walk truths agree
    (about sqrt(t / (t + 1))); independent noise per frame is near 0."""
    from detgn.uncertainty.report import UncertaintyCollector

    rng = np.random.default_rng(3)
    w, t, j = 200, 12, 3
    center = rng.normal(scale=100.0, size=(w, t, j, 3))
    walk = center + 5.0 * rng.normal(size=(16, w, t, j, 3)).cumsum(axis=2)
    truth = center + 5.0 * rng.normal(size=(w, t, j, 3)).cumsum(axis=1)
    noise = center + 5.0 * rng.normal(size=(16, w, t, j, 3))
    cov = np.broadcast_to(25.0 * np.arange(1, t + 1)[:, None, None, None] * np.eye(3), (w, t, j, 3, 3))
    fold = np.arange(w) % 2
    reports = []
    for samples in (walk, noise):
        collector = UncertaintyCollector()
        collector.add(Predictive(center, center, cov, samples, "heads"), truth, fold)
        reports.append(collector.report(list(range(t))).lag1_correlation)
    expect = np.sqrt(np.arange(1, t) / np.arange(2, t + 1))
    np.testing.assert_allclose(reports[0]["samples"], expect, atol=0.03)
    np.testing.assert_allclose(reports[0]["truth"], expect, atol=0.08)
    assert np.abs(reports[1]["samples"]).max() < 0.05
