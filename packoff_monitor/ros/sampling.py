"""Zero-order-hold sampling of asynchronous channels on a regular grid (ROS-free).

The observer node receives the rig channels as independent topics and must
form the same samples as the offline review does from a bag's log times
(docs/interface.md, "Sampling"): a sample at time t takes, for each channel, the
latest value received at or before t, NaN before the first. That rule is
:mod:`packoff_monitor.core.sampling`'s, which the review calls over a bag's
whole arrays: :class:`Sampler` holds each channel's recent values in a
:class:`~packoff_monitor.core.sampling.ChannelHold` and forms the samples
that are due with the same function. What is the node's here is when a
sample is due and which key a value is held under, and the counting of
samples formed without proof (held over, late, lost).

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
  its source time C_k).

Sim mode: when is sample t_k complete?

1. *Exact.* A reliable topic delivers one writer's messages in order, so
   once every channel has delivered a message written at or after C_k,
   nothing more can arrive for sample t_k and it is formed, however late
   the executor or a DDS retransmission delivered the messages. This is the
   only rule that proves a sample is the offline review's.
2. *Held over.* A channel that stopped (a dead sensor, or the end of the
   bag: nothing is written after the last message) would hold every sample
   back for ever. A sample is therefore also formed once the clock has
   passed t_k + ``delay_ns`` *and* every channel it still waits for is
   *known silent*: it has delivered nothing for ``silence_ns`` of *attended*
   wall time (below), and either the writer's time says so too (another
   channel has delivered a message written ``silence_ns`` after the silent
   channel's last one: the player went on writing, and wrote nothing on it)
   or every channel has fallen silent (the end of the bag, or a stopped
   player: nothing at all is being delivered). Such a channel keeps its
   last value (the review's hold, when the bag really has no newer
   message), and the sample is counted in :attr:`Sampler.held_samples`.

Rule 2 is a guess, and a replay faster than the node can follow breaks
it in three ways; each is closed here or by the player:

* *A starved process.* A node that gets no CPU for a while (a loaded
  machine) sees, when it runs again, a long wall-time gap since every
  input's last message, although the messages are waiting in its queues;
  which callback runs first after the gap is up to the executor. Silence is
  therefore counted only over attended time: the sampler sees the wall
  clock on every call (each message, each clock message, the observer's
  0.2 s wall timer), and a gap between two calls counts for at most
  ``max_gap_ns``. A process that is not running accrues no silence.
* *Data far behind the clock.* Without flow control, a reader that falls
  behind its reliable writer is repaired by retransmission, topic by topic;
  one topic may then deliver nothing for many seconds of the node's time
  while ``/clock`` and the other topics are minutes ahead (seen at 50x: two
  inputs silent for 10 s with ``/clock`` 260 s of bag time ahead). Wall-time
  silence at the node cannot tell such a topic from a stopped one; the
  source timestamps can: a message of another topic written ``silence_ns``
  after the silent one's last message proves that the player went on
  writing for that long, and a stalled topic is only a few seconds of the
  player's time behind the others when it stalls. (The source timestamps of
  different topics are compared, so they must come from one clock: one
  player, or publishers on hosts with synchronised clocks.) The messages of
  a topic still pending when the player exits are lost for good, so
  ``play`` (:mod:`packoff_monitor.cli.play`) waits, before it exits, until
  every subscriber acknowledged every message; it can also bound the
  clock's lead over the acknowledgements while it plays (``--max-lead-s``).
* *Lost messages.* A subscription (or ``/clock``) queue shorter than the
  lag drops the oldest messages; they never arrive. The node passes each
  message's publication sequence number, and a gap is counted in
  :attr:`Sampler.lost` (and :attr:`Sampler.lost_clock`): the samples may
  then differ from the review's, and the node says so on ``/diagnostics``.
  A message that arrives after the sample it belonged to was held over
  (rule 2 guessed wrong) is counted in :attr:`Sampler.late`.

A stopped input thus holds samples for a bounded time only (``delay_ns`` of
clock and ``silence_ns`` of attended wall time), is reported stale by the
node, and every sample formed without proof is counted.
"""

from collections import deque
import math

import numpy as np
from packoff_monitor.core.sampling import ChannelHold, grid_ns


#: The newest key of a channel that is not subscribed: later than any bound.
_NEVER_BEHIND = 1 << 62


class Sampler:
    """Forms zero-order-hold samples of ``n_channels`` channels on a grid.

    Parameters
    ----------
    n_channels : int
        Number of channels (8 + N_a for the rig).
    period_ns : int
        Grid period, ns (1e9 / sample_rate_hz, rounded).
    sim : bool
        Sim-time mode (see the module docstring); else live mode.
    silence_ns : int
        Sim mode only: attended wall time without a message after which a
        channel no longer holds samples back (with ``delay_ns``), ns.
    delay_ns : int
        Sim mode only: a sample waiting for a silent channel is formed once
        the clock has passed its time by this much, ns.
    max_gap_ns : int
        Sim mode only: a gap between two calls longer than this (the process
        was starved or busy) counts as this much attended time, ns.
    absent : collection of int
        Channels the node does not subscribe to (a rig without them): never
        waited for; their values are NaN.

    Attributes
    ----------
    held_samples : int
        Samples formed while at least one channel was held over (rule 2 of
        the module docstring): without proof that they are the review's.
    held : list of int
        Per channel, the samples formed while it was held over.
    late : list of int
        Per channel, messages that arrived after a sample they belonged to
        was formed without them (those samples differ from the review's).
    lost : list of int
        Per channel, messages missing from the publication sequence numbers
        (a queue overflowed): the samples around them may differ.
    lost_clock : int
        Clock messages missing from their sequence numbers.

    Notes
    -----
    The grid is anchored at the time of the first value received
    (``t_0``), as the offline review anchors it at the bag's first message:
    t_k = t_0 + k ``period_ns``. In sim mode t_0 is the clock time at which
    the first value was written (the latest clock written before it). The
    counters survive :meth:`reset`.
    """

    #: Default of ``max_gap_ns``: the observer calls at least every 0.2 s while it runs.
    MAX_GAP_NS = 500_000_000

    def __init__(self, n_channels: int, period_ns: int, *, sim: bool, delay_ns: int = 0,
                 silence_ns: int = 0, max_gap_ns: int = MAX_GAP_NS, absent=()):
        """Set up an empty sampler."""
        self.absent = frozenset(int(j) for j in absent)
        if period_ns <= 0:
            raise ValueError('period_ns must be > 0')
        self.silence_ns = int(silence_ns)
        self.n_channels = int(n_channels)
        self.period_ns = int(period_ns)
        self.sim = bool(sim)
        self.delay_ns = int(delay_ns)
        self.max_gap_ns = int(max_gap_ns)
        self.held_samples = 0
        self.held = [0] * self.n_channels
        self.late = [0] * self.n_channels
        self.lost = [0] * self.n_channels
        self.lost_clock = 0
        self._seq = [None] * self.n_channels    # last publication sequence number per channel
        self._clock_seq = None
        self._wall = None                       # latest wall time seen, ns
        self.attended_ns = 0                    # attended wall time so far, ns
        self.reset()

    def reset(self) -> None:
        """Forget every value, the clock and the grid (not the counters)."""
        self._holds = [ChannelHold() for _ in range(self.n_channels)]
        # Newest key received per channel (an absent channel is never behind).
        self._last_key = [_NEVER_BEHIND if j in self.absent else -1
                          for j in range(self.n_channels)]
        self._newest_key = -1                      # newest key received on any channel
        # Attended time of each channel's last message (of the reset for none yet).
        self._last_att = [self.attended_ns] * self.n_channels
        self._held_bound = [-1] * self.n_channels  # bound of the last sample held over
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

    def _attend(self, wall_ns) -> None:
        """Count the wall time since the previous call, at most ``max_gap_ns``."""
        if wall_ns is None:
            return
        wall_ns = int(wall_ns)
        if self._wall is not None and wall_ns > self._wall:
            self.attended_ns += min(wall_ns - self._wall, self.max_gap_ns)
        if self._wall is None or wall_ns > self._wall:
            self._wall = wall_ns

    @staticmethod
    def _gap(last, seq) -> int:
        """Return the messages missing between sequence numbers ``last`` and ``seq``."""
        if last is None or seq is None or seq <= last:
            return 0   # first message, no number, or a new writer (numbers restart)
        return seq - last - 1

    def push(self, channel: int, key_ns: int, value: float, wall_ns: int = None,
             seq: int = None) -> None:
        """Record ``value`` of ``channel``.

        ``key_ns`` is the receipt time on the node clock (live mode) or the
        DDS source timestamp (sim mode), ns; ``wall_ns`` the receipt time on
        a monotonic wall clock (sim mode), ns; ``seq`` the message's
        publication sequence number, if known.
        """
        key_ns = int(key_ns)
        self._attend(wall_ns)
        if seq is not None:
            seq = int(seq)
            self.lost[channel] += self._gap(self._seq[channel], seq)
            self._seq[channel] = seq
        if key_ns < self._held_bound[channel]:
            self.late[channel] += 1
        self._holds[channel].push(key_ns, float(value))
        self._last_att[channel] = self.attended_ns
        if key_ns > self._last_key[channel]:
            self._last_key[channel] = key_ns
            if key_ns > self._newest_key:
                self._newest_key = key_ns
        if self._first_key is None:
            self._first_key = key_ns
            if not self.sim:
                self.start_ns = key_ns

    def clock(self, source_ns: int, clock_ns: int, seq: int = None,
              wall_ns: int = None) -> bool:
        """Record a ``/clock`` message (sim mode); ``seq`` its publication sequence number.

        Returns
        -------
        bool
            True when the clock went backwards and the sampler was reset
            (a bag replayed again from its start).
        """
        source_ns, clock_ns = int(source_ns), int(clock_ns)
        self._attend(wall_ns)
        if seq is not None:
            seq = int(seq)
            self.lost_clock += self._gap(self._clock_seq, seq)
            self._clock_seq = seq
        went_back = self.clock_ns is not None and clock_ns < self.clock_ns
        if went_back:
            self.reset()
        self._clocks.append((source_ns, clock_ns))
        self.clock_ns = clock_ns
        return went_back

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
        """Note the wall time ``wall_ns`` (the observer's timer); see :meth:`silent_ns`.

        A gap before it longer than ``max_gap_ns`` (a starved process) counts
        as ``max_gap_ns`` only: the inputs' messages were waiting in the
        queues meanwhile, so it is no silence of theirs.
        """
        self._attend(wall_ns)

    def silent_ns(self, channel: int) -> int:
        """Return the attended wall time since ``channel``'s last message (or the start), ns."""
        return self.attended_ns - self._last_att[channel]

    def _behind(self, bound: int) -> list:
        """Channels that have not yet delivered a message written at or after ``bound``."""
        return [j for j, key in enumerate(self._last_key) if key < bound]

    def _may_hold_over(self, behind) -> bool:
        """Tell whether every channel in ``behind`` is known silent, not merely behind.

        Each must have been silent for ``silence_ns`` of attended time, and
        either the writer's own time says so too (another channel delivered a
        message written ``silence_ns`` after its last one), or every channel
        has fallen silent (the end of the bag: nothing is being delivered).
        """
        if any(self.silent_ns(j) < self.silence_ns for j in behind):
            return False
        newest = self._newest_key
        if all(newest - self._last_key[j] >= self.silence_ns for j in behind):
            return True
        return all(self.silent_ns(j) >= self.silence_ns for j in range(self.n_channels))

    @property
    def lost_total(self) -> int:
        """Return every lost message, rig inputs and clock."""
        return sum(self.lost) + self.lost_clock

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
        if self.sim:
            self._attend(wall_ns)
            if not self._anchor_sim():
                return []
            times, bounds = self._due_sim()
            inclusive = False
        else:
            if self.start_ns is None or now_ns is None or self.next_sample_ns > now_ns:
                return []
            times = bounds = grid_ns(self.start_ns, period_ns=self.period_ns, first=self._k,
                                     end_ns=now_ns).tolist()
            inclusive = True
        if not times:
            return []
        self._k += len(times)
        bounds = np.asarray(bounds, dtype=np.int64)
        columns = np.column_stack([h.values_at(bounds, inclusive=inclusive)
                                   for h in self._holds])
        return list(zip(times, columns))

    def _due_sim(self) -> tuple:
        """Sim mode: times and source-time bounds of the samples that can be formed now."""
        times, bounds = [], []
        limit = self.clock_ns - self.delay_ns
        k = self._k
        while True:
            t = self.start_ns + k * self.period_ns
            bound = self._bound_sim(t)
            if bound is None:
                break
            if min(self._last_key) < bound:
                # Rule 2: only past the delay, and only if every channel waited for is
                # silent over attended time.
                if t > limit:
                    break
                behind = self._behind(bound)
                if not self._may_hold_over(behind):
                    break
                self.held_samples += 1
                for j in behind:
                    self.held[j] += 1
                    self._held_bound[j] = bound
            times.append(t)
            bounds.append(bound)
            k += 1
        return times, bounds


class Tick:
    """When the observer forms the samples due: as each comes due, or a block per tick.

    ``tick_s`` up to one sample period (0 included): at every call, as each
    sample comes due. Longer: the samples due are formed once per tick, as one
    block through the screen's and the observer's array path (docs/interface.md,
    "Sampling"): once the node clock (``/clock`` in sim mode) has moved on by
    ``tick_s`` since the last block, or gone back, or (sim mode) the wall clock
    has moved on by ``tick_s`` (``/clock`` stopped: the last samples of a
    replay, or samples held over). When a sample is formed does not change its
    values: a value belongs to a sample by its key, whatever the call that
    forms it (:meth:`Sampler.ready`); only a sample that waits for a silent
    input (sim mode, rule 2) is formed at the tick after its wait, no sooner,
    so it is proved the review's at least as often as per sample.
    """

    __slots__ = ('tick_ns', '_clock_ns', '_wall_ns')

    def __init__(self, tick_s: float, period_ns: int):
        """Form a block every ``tick_s`` s; per sample if that is at most ``period_ns``."""
        if not (math.isfinite(tick_s) and tick_s >= 0.0):
            raise ValueError(f'tick_s must be >= 0, got {tick_s!r}')
        ticks = int(round(tick_s * 1e9))
        self.tick_ns = ticks if ticks > period_ns else None
        self._clock_ns = None
        self._wall_ns = None

    @property
    def per_sample(self) -> bool:
        """Tell whether samples are formed as each comes due (no tick)."""
        return self.tick_ns is None

    def due(self, clock_ns: int = None, wall_ns: int = None) -> bool:
        """Tell whether a block is due at node clock ``clock_ns`` or wall clock ``wall_ns``."""
        tick = self.tick_ns
        if tick is None:
            return True
        last = self._clock_ns
        if clock_ns is not None and (last is None or clock_ns < last
                                     or clock_ns - last >= tick):
            return True
        return wall_ns is not None and (self._wall_ns is None or wall_ns - self._wall_ns >= tick)

    def formed(self, clock_ns: int = None, wall_ns: int = None) -> None:
        """Note that the samples due were formed at ``clock_ns`` / ``wall_ns``."""
        if clock_ns is not None:
            self._clock_ns = int(clock_ns)
        if wall_ns is not None:
            self._wall_ns = int(wall_ns)


class StampCheck:
    """Counts duplicate and out-of-order header stamps of one topic.

    Samples are formed from receipt (or, replayed, log) times, never from
    header stamps, so neither changes a sample; they are counted because
    they say something is wrong upstream (a driver that repeats or reorders
    its messages, a clock stepped back).
    """

    __slots__ = ('last_ns', 'duplicates', 'backwards')

    def __init__(self):
        """Start with no stamp seen."""
        self.last_ns = None
        self.duplicates = 0
        self.backwards = 0

    def push(self, stamp_ns: int) -> None:
        """Record the stamp of the next message received."""
        last = self.last_ns
        if last is not None:
            if stamp_ns == last:
                self.duplicates += 1
            elif stamp_ns < last:
                self.backwards += 1
        self.last_ns = stamp_ns

    def reset(self) -> None:
        """Forget the last stamp (a new run: its stamps start again)."""
        self.last_ns = None
