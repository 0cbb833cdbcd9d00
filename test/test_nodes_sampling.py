"""The pieces of the nodes that need no DDS: sampling, CDR decoding, messages, parameters.

The sampler is checked against the offline review's zero-order hold
(:func:`packoff_monitor.core.sampling.zero_order_hold`, the same rule) on random message times,
including deliveries reordered across channels as an executor under load
delivers them, a process starved in the middle of its callbacks, inputs that
really stop, and messages lost by a queue.
"""

from pathlib import Path

import numpy as np
from packoff_monitor.bag.codec import decode_float64, decode_fluid_pressure, decode_stamp_ns
from packoff_monitor.core.observer import estimate_labels
from packoff_monitor.core.sampling import ChannelHold, zero_order_hold
from packoff_monitor.ros.detector_node import parse_estimates
from packoff_monitor.ros.observer_node import estimates_message
from packoff_monitor.ros.params import DETECTOR, OBSERVER
from packoff_monitor.ros.sampling import Sampler, StampCheck, Tick
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64
import yaml

REPO = Path(__file__).resolve().parents[1]
SEED = 20261213
PERIOD_NS = 100_000_000


def random_log(rng, n_channels=4, n_msgs=400, start_ns=1_700_000_000_000_000_000):
    """Messages (log time ns, channel, value) at jittered times, in log-time order."""
    t = start_ns + np.cumsum(rng.integers(1, 60_000_000, size=n_msgs))
    t[0] = start_ns
    ch = rng.integers(0, n_channels, size=n_msgs)
    return [(int(a), int(c), float(v)) for a, c, v in zip(t, ch, rng.normal(size=n_msgs))]


def offline_samples(log, n_channels, start_ns, end_ns):
    """Form the review's samples of ``log`` (core.sampling.zero_order_hold), (n, n_channels)."""
    grid = start_ns + np.arange((end_ns - start_ns) // PERIOD_NS + 1) * PERIOD_NS
    cols = []
    for j in range(n_channels):
        times = np.array([t for t, c, _ in log if c == j], dtype=np.int64)
        vals = np.array([v for _, c, v in log if c == j])
        cols.append(zero_order_hold(times, vals, grid))
    return grid, np.column_stack(cols)


def test_channel_hold_is_a_zero_order_hold():
    h = ChannelHold()
    assert np.isnan(h.value_before(5, inclusive=True))
    h.push(10, 1.0)
    h.push(20, 2.0)
    assert np.isnan(h.value_before(9, inclusive=True))
    assert h.value_before(10, inclusive=True) == 1.0
    assert h.value_before(20, inclusive=False) == 1.0
    assert h.value_before(20, inclusive=True) == 2.0
    assert h.value_before(1000, inclusive=True) == 2.0
    assert len(h) == 1


@pytest.mark.parametrize('tick_s', [0.0, 0.5])
def test_live_sampler_matches_offline_zero_order_hold(tick_s):
    """Formed as each sample comes due, or once per tick (``tick_s``): the same samples."""
    rng = np.random.default_rng(SEED)
    log = random_log(rng)
    s = Sampler(4, PERIOD_NS, sim=False)
    tick = Tick(tick_s, PERIOD_NS)
    got = []
    next_tick = log[0][0]
    for t, c, v in log:
        if tick.per_sample:
            got += s.ready(t - 1)   # the timer fires just before each message...
            s.push(c, t, v)
            got += s.ready(t)       # ...and the message callback forms what is due
            continue
        while next_tick < t:        # or the timer, every tick_s only
            got += s.ready(next_tick)
            next_tick += tick.tick_ns
        s.push(c, t, v)
    got += s.ready(log[-1][0])
    grid, expected = offline_samples(log, 4, log[0][0], log[-1][0])
    assert [g for g, _ in got] == grid.tolist()
    np.testing.assert_array_equal(np.array([v for _, v in got]), expected)


@pytest.mark.parametrize('shuffle', [False, True])
def test_sim_sampler_matches_offline_even_when_deliveries_are_reordered(shuffle):
    """Clock before each new log time; deliveries reordered across topics, not within."""
    rng = np.random.default_rng(SEED + int(shuffle))
    log = random_log(rng)
    n = 4
    # What the player writes: (source time, kind, payload), source time strictly increasing.
    written = []
    src = 1_000
    last_clock = None
    for t, c, v in log:
        if last_clock is None or t > last_clock:
            written.append((src, 'clock', t))
            src += 1
            last_clock = t
        written.append((src, c, v))
        src += 1
    for k in range(1, 21):   # the tail: clock moved on after the last message
        written.append((src, 'clock', last_clock + k * PERIOD_NS))
        src += 1
    # What the executor delivers: per-topic order kept, topics interleaved at random.
    queues = {}
    for item in written:
        queues.setdefault(item[1], []).append(item)
    delivered = []
    if shuffle:
        while queues:
            key = list(queues)[rng.integers(len(queues))]
            delivered.append(queues[key].pop(0))
            if not queues[key]:
                del queues[key]
    else:
        delivered = written
    s = Sampler(n, PERIOD_NS, sim=True, delay_ns=2 * 10 ** 9, silence_ns=0)
    got = []
    for wall, (src_ns, kind, payload) in enumerate(delivered):
        if kind == 'clock':
            s.clock(src_ns, payload)
        else:
            s.push(kind, src_ns, payload, wall_ns=wall)
        got += s.ready(wall_ns=wall)
    grid, expected = offline_samples(log, n, log[0][0], log[-1][0])
    assert [g for g, _ in got][:len(grid)] == grid.tolist()
    np.testing.assert_array_equal(np.array([v for _, v in got])[:len(grid)], expected)


SILENCE_NS = 10 * 10 ** 9
DELAY_NS = 10 * 10 ** 9


def player_writes(log, tail_s=12.0, write_dt_ns=1_000_000):
    """Return what ``play --clock`` writes: (source time = wall ns, kind, payload), in order.

    ``/clock`` = t just before the first message of each log time t; the
    player writes one log time every ``write_dt_ns`` of wall time (100x for
    10 Hz), far faster than the node below follows.
    """
    written = []
    wall = 0
    last_clock = None
    for t, c, v in log:
        if last_clock is None or t > last_clock:
            wall += write_dt_ns
            written.append((wall, 'clock', t))
            last_clock = t
        wall += 1
        written.append((wall, c, v))
    for k in range(1, int(tail_s * 10) + 1):
        wall += write_dt_ns
        written.append((wall, 'clock', last_clock + k * PERIOD_NS))
    return written


def overloaded_node(written, n, rng, *, starve_p=0.02, starve_s=(11.0, 40.0),
                    stall_s=2.0, idle_s=40.0, tick_s=0.0):
    """Deliver ``written`` to a Sampler as an overloaded single-threaded executor would.

    Each topic is a reliable in-order queue; a message can be taken once written
    and, for data, after a random transport stall of up to ``stall_s`` (a DDS
    repair; ``play`` bounds the clock's lead, so a stall never exceeds it by much).
    Each round of the wait set runs the 0.2 s wall timer (as the observer does:
    :meth:`Sampler.touch` when it was late by more than 1 s) and then takes one
    message of every ready topic, data topics first, then ``/clock``; before any
    callback the process may get no CPU for ``starve_s`` seconds. After the last
    message the timer alone runs for ``idle_s``. With ``tick_s`` the samples are
    formed as the observer node forms them then: at a ``/clock`` or a timer
    round (which then :meth:`Sampler.touch` es) that :class:`Tick` finds due.
    Return the samples formed and the sampler.
    """
    s = Sampler(n, PERIOD_NS, sim=True, delay_ns=DELAY_NS, silence_ns=SILENCE_NS)
    queues = {kind: [] for kind in list(range(n)) + ['clock']}
    stall_until = {}
    for src, kind, payload in written:
        avail = src
        if kind != 'clock':
            if rng.random() < 0.01:
                stall_until[kind] = src + int(rng.uniform(0.0, stall_s) * 1e9)
            avail = max(src, stall_until.get(kind, 0))
        queues[kind].append((avail, src, payload))
    got = []
    wall = 0
    last_tick = None
    pending = sum(len(q) for q in queues.values())
    per_tick = Tick(tick_s, PERIOD_NS)

    def form():
        got.extend(s.ready(wall_ns=wall))
        per_tick.formed(s.clock_ns, wall)

    def starve():
        nonlocal wall
        if rng.random() < starve_p:
            wall += int(rng.uniform(*starve_s) * 1e9)

    def tick():
        nonlocal last_tick
        if (last_tick is not None and wall - last_tick > 1_000_000_000
                or not per_tick.per_sample):   # then the timer is what attends
            s.touch(wall)
        last_tick = wall
        if per_tick.due(wall_ns=wall):
            form()

    end = None
    while True:
        if pending == 0 and end is None:
            end = wall + int((idle_s + tick_s) * 1e9)   # formed up to a tick later
        if end is not None and wall > end:
            break
        if last_tick is None or wall - last_tick >= 200_000_000:
            starve()
            tick()
        ready = [k for k, q in queues.items() if q and q[0][0] <= wall]
        if not ready:
            heads = [q[0][0] for q in queues.values() if q]
            wall = max(wall, min(heads + [last_tick + 200_000_000]))
            continue
        for kind in ready:
            starve()
            _, src, payload = queues[kind].pop(0)
            pending -= 1
            if kind == 'clock':
                s.clock(src, payload)
                if per_tick.due(clock_ns=payload):
                    form()
            else:
                s.push(kind, src, payload, wall_ns=wall)
                if per_tick.per_sample:
                    form()
            wall += 200_000   # 0.2 ms a callback
    return got, s


def rig_log(rng, n_channels=3, n_times=600, start_ns=1_700_000_000_000_000_000):
    """Return a log with every channel at every 0.1 s log time, as a rig logger writes it."""
    log = []
    for i in range(n_times):
        for c in rng.permutation(n_channels):
            log.append((start_ns + i * PERIOD_NS, int(c), float(rng.normal())))
    return log


@pytest.mark.parametrize('tick_s', [0.0, 0.5])
@pytest.mark.parametrize('seed', range(6))
def test_overloaded_node_forms_exactly_the_offline_samples(seed, tick_s):
    """Starved mid-round, clock far ahead, stalled topics: every sample is the review's.

    Samples are held over (formed without proof) only at the end of the bag,
    where nothing newer is written: the last log times and the clock's tail. The
    same when they are formed once per tick (``tick_s``) only.
    """
    rng = np.random.default_rng(SEED + 100 + seed)
    log = rig_log(rng) if seed % 2 == 0 else random_log(rng, n_channels=3, n_msgs=1500)
    n = 3
    got, s = overloaded_node(player_writes(log), n, rng, tick_s=tick_s)
    grid, expected = offline_samples(log, n, log[0][0], log[-1][0])
    assert [g for g, _ in got][:len(grid)] == grid.tolist()
    np.testing.assert_array_equal(np.array([v for _, v in got])[:len(grid)], expected)
    tail = len(got) - len(grid)
    if seed % 2 == 0:
        assert s.held_samples == tail + 1
    else:   # jittered times: a channel's last message may come up to a second early
        assert tail < s.held_samples <= tail + 10
    assert s.late == [0] * n and s.lost == [0] * n and s.lost_clock == 0


def test_starved_before_the_timer_runs_forms_nothing_early():
    """The process is starved mid-round; a clock callback runs before the wall timer.

    The inputs' messages wait in the queues meanwhile: the gap is no silence.
    """
    s = Sampler(2, PERIOD_NS, sim=True, delay_ns=DELAY_NS, silence_ns=SILENCE_NS)
    t0 = 1_700_000_000_000_000_000
    wall = 0
    for i in range(400):   # the clock is delivered 40 s ahead; channel 1 only to 5 s
        s.clock(10 * i, t0 + i * PERIOD_NS)
    for i in range(400):
        s.push(0, 10 * i + 1, float(i), wall_ns=wall)
        if i <= 50:
            s.push(1, 10 * i + 2, float(-i), wall_ns=wall)
        wall += 100_000
    formed = s.ready(wall_ns=wall)
    assert len(formed) == 50   # up to 4.9 s: channel 1 delivered 5.0 s, written after
    wall += 30 * 10 ** 9       # no CPU for 30 s, then /clock's callback runs first
    s.clock(4000, t0 + 400 * PERIOD_NS)
    assert s.ready(wall_ns=wall) == []
    for i in range(51, 400):   # channel 1's queue is drained
        s.push(1, 10 * i + 2, float(-i), wall_ns=wall)
        formed += s.ready(wall_ns=wall)
    assert [t for t, _ in formed] == [t0 + k * PERIOD_NS for k in range(399)]
    assert [v[1] for _, v in formed] == [float(-k) for k in range(399)]
    assert s.held_samples == 0 and s.late == [0, 0]


def test_an_input_that_stops_holds_samples_for_a_bounded_time():
    """A sensor that stops while the others go on: samples wait, then keep its last value."""
    s = Sampler(2, PERIOD_NS, sim=True, delay_ns=DELAY_NS, silence_ns=SILENCE_NS)
    t0 = 1_700_000_000_000_000_000
    wall = 0
    formed = []
    first_held_wall = None
    for i in range(2000):   # 200 s of bag at 10x; channel 1 stops at 20 s (2 s of wall)
        s.clock(wall, t0 + i * PERIOD_NS, wall_ns=wall)
        s.push(0, wall + 1, float(i), wall_ns=wall)
        if i <= 200:
            s.push(1, wall + 2, float(-i), wall_ns=wall)
        formed += s.ready(wall_ns=wall)
        if s.held_samples and first_held_wall is None:
            first_held_wall = wall
        wall += 10_000_000
    assert first_held_wall <= 2 * 10 ** 9 + SILENCE_NS + 20_000_000
    assert len(formed) == 1900   # up to the clock (199.9 s) minus the delay
    assert [v[1] for _, v in formed[200:]] == [-200.0] * 1700   # held, as the review holds
    assert [v[0] for _, v in formed] == [float(k) for k in range(1900)]
    assert s.held_samples == 1700 and s.held == [0, 1700]
    assert s.silent_ns(1) >= SILENCE_NS


def test_a_stalled_topic_is_not_taken_for_a_silent_one():
    """One topic delivers nothing for 15 s (a repair) while the others run ahead: wait for it.

    The node is running all along (its wall timer ticks); what tells the stall from
    a stopped sensor is that the player wrote the other topics only a few seconds
    beyond the stalled one's last message.
    """
    s = Sampler(2, PERIOD_NS, sim=True, delay_ns=DELAY_NS, silence_ns=SILENCE_NS)
    t0 = 1_700_000_000_000_000_000
    write = 20_000_000   # the player wrote 300 log times at 5x, 6 s of its time
    for i in range(300):   # the node, behind, has /clock and works through channel 0
        s.clock(i * write, t0 + i * PERIOD_NS)
    for i in range(51):
        s.push(0, i * write + 1, float(i), wall_ns=0)
        s.push(1, i * write + 2, float(-i), wall_ns=0)
    formed = s.ready(wall_ns=0)
    assert len(formed) == 50
    wall = 0
    for i in range(51, 300):   # channel 1 stalled meanwhile, for 12.5 s of the node's time
        wall += 50_000_000
        s.push(0, i * write + 1, float(i), wall_ns=wall)
        formed += s.ready(wall_ns=wall)
    assert s.silent_ns(1) > SILENCE_NS
    assert len(formed) == 50 and s.held_samples == 0
    for i in range(51, 300):   # the repair delivers it
        s.push(1, i * write + 2, float(-i), wall_ns=wall)
        formed += s.ready(wall_ns=wall)
    assert [v[1] for _, v in formed] == [float(-k) for k in range(299)]
    assert s.held_samples == 0 and s.late == [0, 0]


def test_late_and_lost_messages_are_counted():
    """A guess that went wrong, and gaps in the publication sequence numbers, are counted."""
    s = Sampler(2, PERIOD_NS, sim=True, delay_ns=DELAY_NS, silence_ns=SILENCE_NS)
    t0 = 1_700_000_000_000_000_000
    for i in range(300):
        s.clock(10 * i, t0 + i * PERIOD_NS, seq=i + 1 + (i >= 100))   # one clock lost
        s.push(0, 10 * i + 1, float(i), wall_ns=0, seq=i + 1 if i < 50 else i + 4)
    s.push(1, 2, 0.0, wall_ns=0, seq=1)
    wall = 0
    while wall < 15 * 10 ** 9:   # channel 1 silent (a repair stalled it, ros2 bag play)
        wall += 200_000_000
        s.touch(wall)
        s.ready(wall_ns=wall)
    assert s.held_samples > 0 and s.held[1] == s.held_samples
    s.push(1, 12, 1.0, wall_ns=wall, seq=2)   # ...then its messages come after all
    s.push(1, 22, 2.0, wall_ns=wall, seq=3)
    assert s.late == [0, 2]
    assert s.lost == [3, 0] and s.lost_clock == 1 and s.lost_total == 4
    s.push(1, 10 ** 6, 3.0, wall_ns=wall, seq=1)   # a new writer: numbers restart, none lost
    assert s.lost == [3, 0]


def test_sim_sampler_restarts_when_the_clock_goes_back():
    s = Sampler(1, PERIOD_NS, sim=True)
    s.clock(1, 5 * PERIOD_NS)
    s.push(0, 2, 1.0)
    s.clock(3, 7 * PERIOD_NS)
    assert [t for t, _ in s.ready(wall_ns=10 ** 12)][:1] == [5 * PERIOD_NS]
    assert s.clock(4, 0) is True
    assert s.start_ns is None


@pytest.mark.parametrize('frame_id', ['', 'a', 'abc', 'abcd', 'sensor_frame_12'])
def test_cdr_decoding_agrees_with_rclpy(frame_id):
    m = FluidPressure(fluid_pressure=2.534e7, variance=4.0)
    m.header.frame_id = frame_id
    m.header.stamp.sec = 1_700_000_000
    m.header.stamp.nanosec = 123_456_789
    assert decode_fluid_pressure(serialize_message(m)) == 2.534e7
    assert decode_stamp_ns(serialize_message(m)) == 1_700_000_000_123_456_789
    assert decode_float64(serialize_message(Float64(data=-1.5e-3))) == -1.5e-3


def test_duplicate_and_out_of_order_stamps_are_counted():
    """Repeated and backward header stamps are counted; a reset starts afresh."""
    c = StampCheck()
    for t in (1, 2, 2, 3, 1, 4, 4, 4):
        c.push(t)
    assert (c.duplicates, c.backwards) == (3, 1)
    c.reset()
    c.push(0)                       # a new run's first stamp is not "backwards"
    assert (c.duplicates, c.backwards) == (3, 1)


def test_estimates_message_round_trip():
    labels = estimate_labels(4)
    values = np.arange(len(labels), dtype=float) * 0.5
    msg = estimates_message(labels, values, 12.3, True, 1.7e9)
    n = len(labels) + 3
    assert msg.layout.dim[0].size == msg.layout.dim[0].stride == n == len(msg.data)
    est, start = parse_estimates(msg, labels)
    assert est.t_s == 12.3 and est.valid and start == 1.7e9
    np.testing.assert_array_equal(est.values, values)
    with pytest.raises(ValueError, match='labels'):
        parse_estimates(msg, estimate_labels(3))


def test_params_file_lists_every_parameter_at_its_default():
    raw = yaml.safe_load((REPO / 'config' / 'packoff_monitor.params.yaml').read_text())
    values = raw['/**']['ros__parameters']
    specs = {s.name: s for s in OBSERVER + DETECTOR}
    assert set(values) == set(specs)
    for name, spec in specs.items():
        if spec.required or name in ('baseline_file', 'event_log_file', 'hardware_id'):
            continue
        assert values[name] == pytest.approx(spec.default), name
        assert type(values[name]) is type(spec.default), name
    for spec in specs.values():
        assert spec.description
        if spec.low is not None:
            assert spec.low <= spec.default <= spec.high, spec.name
