"""The pieces of the nodes that need no DDS: sampling, CDR decoding, messages, parameters.

The sampler is checked against the offline review's zero-order hold
(:func:`packoff_monitor.bagio.zero_order_hold`) on random message times,
including deliveries reordered across channels as an executor under load
delivers them.
"""

from pathlib import Path

import numpy as np
from packoff_monitor import bagio
from packoff_monitor.core.observer import estimate_labels
from packoff_monitor.ros.cdr import decode_float64, decode_fluid_pressure
from packoff_monitor.ros.detector_node import parse_estimates
from packoff_monitor.ros.observer_node import estimates_message
from packoff_monitor.ros.params import DETECTOR, OBSERVER
from packoff_monitor.ros.sampling import ChannelHold, Sampler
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
    """Form the review's samples of ``log`` (bagio.zero_order_hold), (n, n_channels)."""
    grid = start_ns + np.arange((end_ns - start_ns) // PERIOD_NS + 1) * PERIOD_NS
    cols = []
    for j in range(n_channels):
        times = np.array([t for t, c, _ in log if c == j], dtype=np.int64)
        vals = np.array([v for _, c, v in log if c == j])
        cols.append(bagio.zero_order_hold(bagio.ChannelData(times, vals), grid))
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


def test_live_sampler_matches_offline_zero_order_hold():
    rng = np.random.default_rng(SEED)
    log = random_log(rng)
    s = Sampler(4, PERIOD_NS, sim=False)
    got = []
    for t, c, v in log:
        got += s.ready(t - 1)   # the timer fires just before each message...
        s.push(c, t, v)
        got += s.ready(t)       # ...and the message callback forms what is due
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
    assert decode_fluid_pressure(serialize_message(m)) == 2.534e7
    assert decode_float64(serialize_message(Float64(data=-1.5e-3))) == -1.5e-3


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
