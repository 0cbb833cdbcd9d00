"""The sampling rule of the pipeline: zero-order hold on a regular grid (ROS-free).

docs/interface.md, "Sampling": the pipeline runs at ``sample_rate_hz``; a
sample at time t takes, for each channel, the latest value received at or
before t (zero-order hold), NaN before the first. Sample k is at
``start_ns + k * period_ns``.

One rule, two callers, the same code: the offline review samples a bag's
channels from their log times in one call over whole arrays
(:func:`zero_order_hold`, from :mod:`packoff_monitor.bag.series`); the
observer node's streaming sampler (:class:`packoff_monitor.ros.sampling.Sampler`)
keeps each channel's recent values in a :class:`ChannelHold` and forms the
samples that are due with the same function over the values it holds, the
way ``scipy.signal.lfilter`` goes on from a carried state. Which key a value
is held under (receipt time, log time, or the DDS source timestamp) and
when a sample is due are the callers' concerns.
"""

import math

import numpy as np


def period_ns(sample_rate_hz: float) -> int:
    """Return the grid period for ``sample_rate_hz`` (> 0), ns, rounded to the nanosecond."""
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ValueError('sample_rate_hz must be > 0')
    return int(round(1e9 / sample_rate_hz))


def grid_ns(start_ns: int, *, period_ns: int, first: int = 0, end_ns: int) -> np.ndarray:
    """Sample times ``start_ns + k * period_ns`` from sample ``first`` on, up to ``end_ns``.

    Parameters
    ----------
    start_ns : int
        Time of sample 0, ns.
    period_ns : int
        Grid period, ns (> 0).
    first : int
        Index of the first sample wanted.
    end_ns : int
        Last time a sample may have (inclusive), ns.

    Returns
    -------
    ndarray of int64, shape (n,)
        Empty when ``end_ns`` comes before sample ``first``.
    """
    last = (int(end_ns) - int(start_ns)) // int(period_ns) if end_ns >= start_ns else -1
    k = np.arange(int(first), last + 1, dtype=np.int64)
    return int(start_ns) + k * int(period_ns)


def hold_index(keys_ns, bounds_ns, *, inclusive: bool = True) -> np.ndarray:
    """Index of the latest key at or before each bound (before it if not ``inclusive``).

    Parameters
    ----------
    keys_ns : array-like of int, shape (m,)
        The times values were received (non-decreasing), ns.
    bounds_ns : array-like of int, shape (n,)
        Sample times (or other bounds), ns.
    inclusive : bool
        A value keyed exactly at a bound belongs to it (the interface's "at
        or before t"); False: strictly before.

    Returns
    -------
    ndarray of int, shape (n,)
        -1 where no key qualifies.
    """
    return np.asarray(keys_ns).searchsorted(bounds_ns, side='right' if inclusive else 'left') - 1


def zero_order_hold(keys_ns, values, bounds_ns, *, inclusive: bool = True) -> np.ndarray:
    """Return the latest value received at or before each bound; NaN before the first.

    ``keys_ns`` (shape (m,), non-decreasing) and ``values`` (shape (m,)) are
    one channel's values as received; ``bounds_ns`` (shape (n,)) the sample
    times. See :func:`hold_index`. Returns float, shape (n,).
    """
    return _held(keys_ns, values, bounds_ns, inclusive)[0]


def _held(keys_ns, values, bounds_ns, inclusive: bool) -> tuple:
    """:func:`zero_order_hold` and the :func:`hold_index` it took."""
    idx = hold_index(keys_ns, bounds_ns, inclusive=inclusive)
    if len(values) == 0:
        return np.full(len(idx), np.nan), idx
    out = np.asarray(values, dtype=float)[idx]   # a copy; idx -1 is masked next
    none = idx < 0
    if none.any():
        out[none] = np.nan
    return out, idx


class ChannelHold:
    """The recent values of one channel, for :func:`zero_order_hold` as they come.

    Values are pushed with non-decreasing keys (an earlier key is held at
    the latest one, so the order stays that of arrival); queries come with
    non-decreasing bounds, and entries no later query can need are dropped,
    so memory stays bounded by the lag. The values are kept in numpy
    buffers, so that a query is :func:`zero_order_hold` over them.
    """

    __slots__ = ('_keys', '_values', '_start', '_end')

    #: Entries kept at most (a channel that is never sampled cannot grow without bound).
    MAX_ITEMS = 100000
    _CAPACITY = 64

    def __init__(self):
        """Start empty."""
        self._keys = np.zeros(self._CAPACITY, dtype=np.int64)
        self._values = np.zeros(self._CAPACITY)
        self._start = self._end = 0     # the entries held are [_start, _end)

    def push(self, key_ns: int, value: float) -> None:
        """Add ``value`` received with ``key_ns``."""
        start, end = self._start, self._end
        if end > start and key_ns < self._keys[end - 1]:
            # Out-of-order key (clock reset, reordered source times): keep order.
            key_ns = self._keys[end - 1]
        if end == len(self._keys):
            self._make_room()
            start, end = self._start, self._end
        self._keys[end] = key_ns
        self._values[end] = value
        self._end = end + 1
        if self._end - start > self.MAX_ITEMS:
            self._start = self._end - self.MAX_ITEMS

    def _make_room(self) -> None:
        """Move the entries held to the front, in buffers twice as large if half full."""
        n = self._end - self._start
        size = len(self._keys) * (2 if 2 * n > len(self._keys) else 1)
        keys, values = np.zeros(size, dtype=np.int64), np.zeros(size)
        keys[:n] = self._keys[self._start:self._end]
        values[:n] = self._values[self._start:self._end]
        self._keys, self._values, self._start, self._end = keys, values, 0, n

    def values_at(self, bounds_ns, *, inclusive: bool) -> np.ndarray:
        """:func:`zero_order_hold` of the values held at ``bounds_ns`` (non-decreasing).

        Drops the entries before the one the last bound takes.
        """
        start, end = self._start, self._end
        out, idx = _held(self._keys[start:end], self._values[start:end], bounds_ns, inclusive)
        if len(idx) and idx[-1] > 0:
            self._start = start + int(idx[-1])
        return out

    def value_before(self, bound_ns: int, *, inclusive: bool) -> float:
        """Latest value with key <= ``bound_ns`` (< when not ``inclusive``); NaN if none."""
        return float(self.values_at([bound_ns], inclusive=inclusive)[0])

    def __len__(self) -> int:
        """Return the number of entries held."""
        return self._end - self._start
