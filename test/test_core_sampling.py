"""The sampling rule (core.sampling): batch over arrays and streaming hold agree."""

import numpy as np
from packoff_monitor.core.sampling import (ChannelHold, grid_ns, hold_index, period_ns,
                                           zero_order_hold)
import pytest

SEED = 20261216


def test_grid_and_period():
    assert period_ns(10.0) == 100_000_000
    assert period_ns(3.0) == 333_333_333
    with pytest.raises(ValueError, match='sample_rate_hz'):
        period_ns(0.0)
    np.testing.assert_array_equal(grid_ns(1000, period_ns=100, end_ns=1250), [1000, 1100, 1200])
    np.testing.assert_array_equal(grid_ns(1000, period_ns=100, first=2, end_ns=1300),
                                  [1200, 1300])
    assert len(grid_ns(1000, period_ns=100, end_ns=999)) == 0


def test_at_or_before_and_strictly_before():
    keys = np.array([100, 200, 200, 300])
    np.testing.assert_array_equal(hold_index(keys, [99, 100, 200, 299, 300]), [-1, 0, 2, 2, 3])
    np.testing.assert_array_equal(hold_index(keys, [100, 200, 301], inclusive=False),
                                  [-1, 0, 3])


@pytest.mark.parametrize('inclusive', [True, False])
def test_streaming_hold_in_any_chunks_equals_one_batch_call(inclusive):
    """Pushing values and querying sample times chunk by chunk gives the batch result."""
    rng = np.random.default_rng(SEED + inclusive)
    keys = np.sort(rng.integers(0, 10**6, size=3000))
    values = rng.normal(size=len(keys))
    bounds = np.sort(rng.integers(-1000, 10**6 + 1000, size=800))
    expected = zero_order_hold(keys, values, bounds, inclusive=inclusive)
    hold = ChannelHold()
    got, i = [], 0
    for cut in np.array_split(np.arange(len(bounds)), 37):
        chunk = bounds[cut]
        if not len(chunk):
            continue
        # every value received up to this chunk's last bound, as a node would have them
        while i < len(keys) and keys[i] <= chunk[-1]:
            hold.push(int(keys[i]), float(values[i]))
            i += 1
        got.append(hold.values_at(chunk, inclusive=inclusive))
    np.testing.assert_array_equal(np.concatenate(got), expected)
    assert len(hold) <= len(keys) - i + 2    # entries no later query needs were dropped


def test_hold_keeps_arrival_order_and_bounded_memory():
    h = ChannelHold()
    h.push(10, 1.0)
    h.push(5, 2.0)                  # an earlier key is held at the latest one
    assert h.value_before(10, inclusive=True) == 2.0
    for k in range(ChannelHold.MAX_ITEMS + 10):
        h.push(20 + k, float(k))
    assert len(h) == ChannelHold.MAX_ITEMS
    assert h.value_before(10**9, inclusive=True) == float(ChannelHold.MAX_ITEMS + 9)
