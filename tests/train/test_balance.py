"""``--balance actions``: every action label gets the same share of an epoch's draws."""

import numpy as np

from detgn.config import TrainConfig
from detgn.train.windows import action_weights, epoch_order


def test_action_weights_give_every_action_one_share():
    starts = [np.arange(90), np.arange(10), np.arange(50)]  # 90 + 50 windows of one action, 10 of another
    w = action_weights(starts, ["walking", "running", "walking"])
    assert w.shape == (150,) and np.isclose(w.sum(), 1.0)
    assert np.isclose(w[:90].sum() + w[100:].sum(), 0.5) and np.isclose(w[90:100].sum(), 0.5)


def test_weighted_epoch_order_draws_the_rare_action_as_often():
    cfg = TrainConfig.from_flat(samples_per_epoch=6400, batch_size=32, member=0)
    w = action_weights([np.arange(990), np.arange(10)], ["a", "b"])
    order = epoch_order(cfg, 1000, 0, [0], w)
    assert order.shape == (200, 32, 1)
    share = (order >= 990).mean()
    assert 0.45 < share < 0.55  # unweighted it would be 1 %
    again = epoch_order(cfg, 1000, 0, [0], w)
    assert np.array_equal(order, again)  # the same (seed, member, epoch), the same draws
