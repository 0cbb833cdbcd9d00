"""Zero-order-hold sampling of asynchronous channels on a regular grid (ROS-free).

The observer node receives the rig channels as independent topics and must
form the same samples as the offline review does from a bag's log times
(SPEC.md, "Sampling"): a sample at time t takes, for each channel, the
latest value received at or before t, NaN before the first.

Two ways of knowing "at or before t" are supported by :class:`Sampler`:

* **live** (wall or system time): each value is keyed by its receipt time
  on the node clock; sample t_k is formed once the clock reaches t_k.
* **sim** (``use_sim_time`` with a ``/clock`` publisher, i.e. a replayed
  bag): the clock and the data arrive on different topics, and the
  executor may process them in any order. Each value is therefore keyed by
  its DDS *source timestamp* (the publisher's wall time of writing it), and
  so is each clock message. A player publishes ``/clock`` = T just before
  the messages logged at T, so a value belongs to sample t_k exactly when it
  was written before the first clock message with a time beyond t_k (call
  its source time C_k). A reliable topic delivers one writer's messages in
  order, so once every channel has delivered a message written at or after
  C_k, nothing more can arrive for sample t_k and it is formed, however late
  the executor or a DDS retransmission delivered the messages. A channel
  that stays silent would hold every sample back; a sample is therefore
  also formed once the clock has passed t_k + ``delay_ns`` *and* every
  channel it still waits for has been silent for ``silence_ns`` of wall
  time (a channel that is merely late keeps delivering).
"""

from collections import deque
import math

import numpy as np


class ChannelHold:
    """The recent values of one channel, keyed by a non-decreasing integer key.

    Queries must come with non-decreasing bounds; entries no query can need
    any more are dropped, so memory stays bounded by the lag.
    """

    __slots__ = ('_items',)

    #: Entries kept at most (a channel that is never sampled cannot grow without bound).
    MAX_ITEMS = 100000

    def __init__(self):
        """Start empty."""
        self._items = deque(maxlen=self.MAX_ITEMS)

    def push(self, key: int, value: float) -> None:
        """Add ``value`` received with ``key`` (ns)."""
        items = self._items
        if items and key < items[-1][0]:
            # Out-of-order key (clock reset, reordered source times): keep order.
            key = items[-1][0]
        items.append((key, value))

    def value_before(self, bound: int, *, inclusive: bool) -> float:
        """Latest value with key <= ``bound`` (or < when not ``inclusive``); NaN if none."""
        items = self._items
        if inclusive:
            while len(items) > 1 and items[1][0] <= bound:
                items.popleft()
            if items and items[0][0] <= bound:
                return items[0][1]
        else:
            while len(items) > 1 and items[1][0] < bound:
                items.popleft()
            if items and items[0][0] < bound:
                return items[0][1]
        return math.nan

    def __len__(self) -> int:
        """Return the number of entries held."""
        return len(self._items)


class Sampler:
    """Forms zero-order-hold samples of ``n_channels`` channels on a grid.

    Parameters
    ----------
    n_channels : int
        Number of channels (7 + N_a for the rig).
    period_ns : int
        Grid period, ns (1e9 / sample_rate_hz, rounded).
    sim : bool
        Sim-time mode (see the module docstring); else live mode.
    silence_ns : int
        Sim mode only: wall time without a message after which a channel
        no longer holds samples back (with ``delay_ns``), ns.
    delay_ns : int
        Sim mode only: a sample is formed at the latest once the clock has
        passed its time by this much, even if a channel has not delivered a
        newer message, ns.

    Notes
    -----
    The grid is anchored at the time of the first value received
    (``t_0``), as the offline review anchors it at the bag's first message:
    t_k = t_0 + k ``period_ns``. In sim mode t_0 is the clock time at which
    the first value was written (the latest clock written before it).
    """

    def __init__(self, n_channels: int, period_ns: int, *, sim: bool, delay_ns: int = 0,
                 silence_ns: int = 0):
        """Set up an empty sampler."""
        if period_ns <= 0:
            raise ValueError('period_ns must be > 0')
        self.silence_ns = int(silence_ns)
        self.n_channels = int(n_channels)
        self.period_ns = int(period_ns)
        self.sim = bool(sim)
        self.delay_ns = int(delay_ns)
        self.reset()

    def reset(self) -> None:
        """Forget every value, the clock and the grid."""
        self._holds = [ChannelHold() for _ in range(self.n_channels)]
        self._last_key = [-1] * self.n_channels   # newest key received per channel
        self._last_wall = [None] * self.n_channels  # wall time of the last message, ns
        self._clocks = deque(maxlen=ChannelHold.MAX_ITEMS)   # (source_ns, clock_ns)
        self._first_key = None          # key of the first value received
        self.start_ns = None            # t_0
        self._k = 0                     # index of the next sample to form
        self.clock_ns = None            # latest clock time (sim mode)

    @property
    def next_sample_ns(self):
        """Time of the next sample to be formed, ns (None before t_0 is known)."""
        if self.start_ns is None:
            return None
        return self.start_ns + self._k * self.period_ns

    def push(self, channel: int, key_ns: int, value: float, wall_ns: int = 0) -> None:
        """Record ``value`` of ``channel``.

        ``key_ns`` is the receipt time on the node clock (live mode) or the
        DDS source timestamp (sim mode), ns; ``wall_ns`` the receipt time on
        a monotonic wall clock (sim mode), ns.
        """
        self._holds[channel].push(int(key_ns), float(value))
        self._last_wall[channel] = wall_ns
        if key_ns > self._last_key[channel]:
            self._last_key[channel] = int(key_ns)
        if self._first_key is None:
            self._first_key = int(key_ns)
            if not self.sim:
                self.start_ns = int(key_ns)

    def clock(self, source_ns: int, clock_ns: int) -> bool:
        """Record a ``/clock`` message (sim mode).

        Returns
        -------
        bool
            True when the clock went backwards and the sampler was reset
            (a bag replayed again from its start).
        """
        source_ns, clock_ns = int(source_ns), int(clock_ns)
        if self.clock_ns is not None and clock_ns < self.clock_ns:
            self.reset()
            self._clocks.append((source_ns, clock_ns))
            self.clock_ns = clock_ns
            return True
        self._clocks.append((source_ns, clock_ns))
        self.clock_ns = clock_ns
        return False

    def _anchor_sim(self) -> bool:
        """Fix t_0 in sim mode once a value and a clock are known."""
        if self.start_ns is not None:
            return True
        if self._first_key is None or not self._clocks:
            return False
        start = None
        for src, t in self._clocks:
            if src <= self._first_key:
                start = t
            else:
                break
        if start is None:
            start = self._clocks[0][1]
        self.start_ns = start
        return True

    def _bound_sim(self, t_ns: int):
        """Source time of the first clock beyond ``t_ns`` (None if not yet seen)."""
        clocks = self._clocks
        while clocks and clocks[0][1] <= t_ns:
            clocks.popleft()
        return clocks[0][0] if clocks else None

    def touch(self, wall_ns: int) -> None:
        """Restart every channel's silence at ``wall_ns`` (after this process was starved).

        A node that got no CPU for a while must not take the resulting gap for
        silent inputs: their messages are still waiting in its queues.
        """
        self._last_wall = [None if w is None else int(wall_ns) for w in self._last_wall]

    def _silent(self, bound: int, wall_ns) -> bool:
        """Tell whether every channel not yet past ``bound`` has been silent long enough."""
        for key, wall in zip(self._last_key, self._last_wall):
            if key < bound and wall is not None and (
                    wall_ns is None or wall_ns - wall < self.silence_ns):
                return False
        return True

    def ready(self, now_ns: int = None, wall_ns: int = None) -> list:
        """Form every sample that can be formed now.

        Parameters
        ----------
        now_ns : int
            Live mode: the node clock now, ns. Ignored in sim mode (the
            latest clock message is used).
        wall_ns : int
            Sim mode: the monotonic wall clock now, ns (for ``silence_ns``).

        Returns
        -------
        list of (int, ndarray)
            ``(t_ns, values)`` per sample, values shape (n_channels,), in
            time order.
        """
        out = []
        if self.sim:
            if not self._anchor_sim():
                return out
            limit = self.clock_ns - self.delay_ns
            while True:
                t = self.start_ns + self._k * self.period_ns
                bound = self._bound_sim(t)
                if bound is None:
                    break
                if min(self._last_key) < bound and (
                        t > limit or not self._silent(bound, wall_ns)):
                    break
                values = np.array([h.value_before(bound, inclusive=False)
                                   for h in self._holds])
                out.append((t, values))
                self._k += 1
        else:
            if self.start_ns is None or now_ns is None:
                return out
            while True:
                t = self.start_ns + self._k * self.period_ns
                if t > now_ns:
                    break
                values = np.array([h.value_before(t, inclusive=True) for h in self._holds])
                out.append((t, values))
                self._k += 1
        return out
