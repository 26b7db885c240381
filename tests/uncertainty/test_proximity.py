"""Partner-link proximity to the human's segment tubes over the horizon, against brute force."""

import numpy as np
import pytest

from detgn.uncertainty.distance import segment_to_tube_distance
from detgn.uncertainty.proximity import forecast_proximity, link_endpoints, link_proximity
from detgn.uncertainty.segment import skeleton_tubes
from uncertainty.conftest import brute_distance

SEGMENTS = ((0, 1), (1, 2), (1, 3))


def human_samples(steps: int = 4, k: int = 48, seed: int = 0) -> np.ndarray:
    """``(K, T, 4, 3)`` mm: an arm-like chain drifting along +x over the horizon, spread growing."""
    rng = np.random.default_rng(seed)
    rest = np.array([[0.0, 0.0, 1400.0], [0.0, 0.0, 1100.0], [250.0, 0.0, 1000.0], [-200.0, 50.0, 900.0]])
    drift = np.arange(steps)[:, None, None] * np.array([150.0, 0.0, 0.0])
    spread = (10.0 + 8.0 * np.arange(steps))[None, :, None, None]
    return rest + drift + spread * rng.normal(size=(k, steps, 4, 3))


def robot_links(steps: int = 4) -> np.ndarray:
    """``(T, 3, 3)`` mm: a 3-point robot arm approaching the human along -x."""
    base = np.array([[1300.0, 0.0, 800.0], [1100.0, 100.0, 1100.0], [950.0, -50.0, 1150.0]])
    return base - np.arange(steps)[:, None, None] * np.array([80.0, 0.0, 0.0])


def test_minimum_matches_a_loop_over_steps_links_and_segments():
    samples, partner = human_samples(), robot_links()
    links = ((0, 1), (1, 2))
    got = forecast_proximity(samples, SEGMENTS, partner, links)
    p0, p1 = link_endpoints(partner, links)  # (T, L, 3)
    best = {}
    per_step = np.full((4, 2), np.inf)
    for t in range(4):
        tubes_t = skeleton_tubes(samples[:, t], SEGMENTS)  # batch (S,)
        for link in range(2):
            d = segment_to_tube_distance(tubes_t, p0[t, link], p1[t, link])
            per_step[t, link] = d.distance.min()
            for s in range(len(SEGMENTS)):
                if link not in best or d.distance[s] < best[link][0]:
                    best[link] = (d.distance[s], t, s, d.on_link[s], d.on_tube[s])
    np.testing.assert_allclose(got.per_step, per_step, rtol=1e-9, atol=1e-9)
    for link, (dist, t, s, on_link, on_tube) in best.items():
        assert got.distance[link] == pytest.approx(dist, abs=1e-9)
        assert (got.step[link], got.segment[link]) == (t, s)
        np.testing.assert_allclose(got.on_link[link], on_link, atol=1e-9)
        np.testing.assert_allclose(got.on_tube[link], on_tube, atol=1e-9)
        # the points are consistent with the distance, and the distance with a dense brute force
        assert np.linalg.norm(got.on_link[link] - got.on_tube[link]) == pytest.approx(dist, abs=1e-6)
        a, b = samples[:, t, SEGMENTS[s][0]], samples[:, t, SEGMENTS[s][1]]
        brute = brute_distance(a, b, p0[t, link], p1[t, link])
        assert brute - 0.05 < dist <= brute + 1e-6
    assert got.distance.min() > 0 and not got.intersects.any()
    # the robot approaches while the human drifts towards it: the closest step is the last one
    assert (got.step == 3).all()


def test_held_links_and_intersection():
    samples = human_samples()
    tubes = skeleton_tubes(samples, SEGMENTS)
    mean = samples.mean(axis=0)  # (T, 4, 3)
    # link 0 crosses the mean upper arm (vertical) at step 2 only (the human drifts 150 mm a step
    # across it, the tube radius stays under 90 mm); link 1 stays 0.5 m away; both held at every step
    mid = 0.5 * (mean[2, 0] + mean[2, 1])
    across = np.array([0.0, 300.0, 0.0])
    cross = np.array([mid - across, mid + across])
    far = np.array([[0.0, 800.0, 1000.0], [0.0, 800.0, 1300.0]])
    held = link_proximity(tubes, np.stack([cross[0], far[0]]), np.stack([cross[1], far[1]]))
    assert held.intersects[0] and held.distance[0] == 0.0
    assert held.step[0] == 2 and held.segment[0] == 0
    assert (held.per_step[[0, 1, 3], 0] > 0).all()
    assert not held.intersects[1] and held.distance[1] > 400.0
    # held links equal the same links repeated per step
    moving = link_proximity(
        tubes, np.broadcast_to([cross[0], far[0]], (4, 2, 3)), np.broadcast_to([cross[1], far[1]], (4, 2, 3))
    )
    np.testing.assert_array_equal(moving.per_step, held.per_step)


def test_shape_errors():
    tubes = skeleton_tubes(human_samples(), SEGMENTS)
    with pytest.raises(ValueError, match="links given for 3 steps, the tubes have 4"):
        link_proximity(tubes, np.zeros((3, 2, 3)), np.ones((3, 2, 3)))
    with pytest.raises(ValueError, match="out of range"):
        link_endpoints(np.zeros((4, 3, 3)), [(0, 3)])


def test_predictor_reports_partner_proximity():
    import torch

    from detgn.config import PredictorConfig
    from detgn.model.tgn import TGN, preset
    from detgn.realtime.predictor import Predictor

    torch.manual_seed(0)
    cfg = preset("cpu", input_frames=6, output_frames=5, human_nodes=12, context_nodes=6, members=2,
                 gat_heads=2, gat_attention_features=8, tcn_width=16, tcn_blocks=2)  # fmt: skip
    model = TGN(cfg).eval()
    pred = Predictor(model, {"segments": [list(s) for s in SEGMENTS]}, PredictorConfig(samples=8))
    human, robot = human_samples(1, 1)[0, 0], robot_links(1)[0, :2]  # (4, 3), (2, 3) mm
    results = [pred.step(human + 10.0 * k, k / 25.0, robot) for k in range(6)]
    forecast = results[-1].forecast
    got = pred.proximity(forecast, robot_links(5), [(0, 1), (1, 2)])
    expected = forecast_proximity(forecast.samples, SEGMENTS, robot_links(5), [(0, 1), (1, 2)], forecast.p)
    np.testing.assert_array_equal(got.distance, expected.distance)
    assert got.per_step.shape == (5, 2)
    with pytest.raises(ValueError, match="no human segments"):
        Predictor(model, {}, PredictorConfig(samples=8)).proximity(forecast, robot_links(5), [(0, 1)])
