"""The review figure's reduction of long traces (packoff_monitor.report), without drawing."""

import numpy as np
from packoff_monitor.report import _changes, _envelope


def test_envelope_keeps_each_buckets_extremes_and_a_lone_spike():
    rng = np.random.default_rng(7)
    n, buckets = 864_000, 2000
    t = np.arange(n) * 0.1
    y = np.sin(t / 600.0) + 0.01 * rng.standard_normal(n)
    y[123_457] = 5.0                   # one sample: a stride of 144 would most likely drop it
    y[400_000:401_000] = np.nan        # a gap longer than a bucket
    tt, yy = _envelope(t, y, buckets)
    assert len(tt) <= 2 * buckets and np.all(np.diff(tt) >= 0)
    k = np.searchsorted(t, tt)
    np.testing.assert_array_equal(t[k], tt)         # real samples, at their own times
    np.testing.assert_array_equal(y[k], yy)
    assert 5.0 in yy and np.isnan(yy).any()
    assert np.nanmax(yy) == np.nanmax(y) and np.nanmin(yy) == np.nanmin(y)
    width = -(-n // buckets)
    for b in rng.integers(0, n // width, 20):        # each bucket's own min and max are kept
        seg = y[b * width:(b + 1) * width]
        if np.isfinite(seg).any():
            assert np.nanmin(seg) in yy and np.nanmax(seg) in yy
    short = np.arange(10.0)
    np.testing.assert_array_equal(_envelope(short, short, buckets)[1], short)


def test_changes_draw_the_same_steps():
    rng = np.random.default_rng(8)
    y = np.repeat(rng.integers(0, 6, 50), rng.integers(1, 400, 50))
    t = np.arange(len(y)) * 0.1
    tt, yy = _changes(t, y)
    assert len(tt) < len(t) and tt[-1] == t[-1]
    # where='post': the value at each sample time is that of the last kept sample before it
    np.testing.assert_array_equal(yy[np.searchsorted(tt, t, side='right') - 1], y)
