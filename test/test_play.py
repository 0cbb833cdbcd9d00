"""``play``: a bag's messages reach a subscriber intact, in order, with /clock before them."""

import subprocess
import sys

import numpy as np
from packoff_monitor.bag.codec import decode_float64, decode_fluid_pressure
from packoff_monitor.bag.write import write_rig_bag
from packoff_monitor.rig import RigSeries
from packoff_testbed import node_harness as harness
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure
from std_msgs.msg import Float64

pytestmark = [pytest.mark.dds, pytest.mark.subprocess]   # `play` publishes over DDS
REPO = harness.REPO
START_NS = 1_700_000_000_000_000_000
N = 60


domain = harness.claim_test_domain


@pytest.fixture(scope='module')
def tiny_bag(tmp_path_factory):
    """Write a 6 s, 10 Hz rig bag with 2 annulus sensors and recognisable values."""
    k = np.arange(N)
    matrix = np.column_stack([1.0e7 + k, 2.0e6 + k, 3.0e7 + k, 0.016 + 1e-6 * k,
                              np.zeros(N), 0.016 + 2e-6 * k, np.full(N, 50.0),
                              2.5e7 + k, 1.9e7 + k])
    path = tmp_path_factory.mktemp('bag') / 'tiny'
    write_rig_bag(path, RigSeries(k * 0.1, matrix, START_NS))
    return path


def run_play(args, domain, timeout=60):
    """Run ``play`` as a process."""
    return subprocess.Popen([sys.executable, '-m', 'packoff_monitor', 'play']
                            + [str(a) for a in args], cwd=str(REPO),
                            env=harness.node_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_play_publishes_every_message_after_its_clock(tiny_bag):
    domain_id = domain()
    w = harness.Watcher(domain_id)
    got = []   # (kind, value) in arrival order per topic
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    try:
        w.node.create_subscription(
            FluidPressure, '/rig/pump_pressure',
            lambda raw, info: got.append(('pp', decode_fluid_pressure(raw),
                                          info['source_timestamp'])), qos, raw=True)
        w.node.create_subscription(
            Float64, '/well7/pump_flow',
            lambda raw, info: got.append(('qp', decode_float64(raw),
                                          info['source_timestamp'])), qos, raw=True)
        w.node.create_subscription(
            Clock, '/clock',
            lambda m, info: got.append(('clock', m.clock.sec * 10 ** 9 + m.clock.nanosec,
                                        info['source_timestamp'])), qos)
        proc = run_play([tiny_bag, '--rate', 20, '--clock', '--tail-s', 0.5,
                         '--remap', 'rig/pump_flow:=/well7/pump_flow',
                         '--wait-subscribers', 1, '--wait-s', 20,
                         '--wait-topic', '/rig/pump_pressure', '--wait-topic', '/rig/pump_flow'],
                        domain_id)
        assert w.spin_until(lambda: proc.poll() is not None, 60.0)
        _, err = proc.communicate()
        assert proc.returncode == 0, err
        assert w.spin_until(lambda: sum(k == 'pp' for k, _, _ in got) == N
                            and sum(k == 'qp' for k, _, _ in got) == N, 10.0)
    finally:
        w.close()
    pp = [v for k, v, _ in got if k == 'pp']
    qp = [v for k, v, _ in got if k == 'qp']
    assert pp == [1.0e7 + i for i in range(N)]
    np.testing.assert_allclose(qp, 0.016 + 1e-6 * np.arange(N), rtol=0, atol=1e-15)
    clocks = sorted((src, t) for k, t, src in got if k == 'clock')
    times = [t for _, t in clocks]
    assert times[0] == START_NS and times == sorted(times)
    assert times[N - 1] == START_NS + (N - 1) * 100_000_000
    assert times[-1] == START_NS + (N - 1) * 100_000_000 + 500_000_000
    # Each message was written after the clock of its log time and before the next one.
    pp_src = sorted(src for k, _, src in got if k == 'pp')
    for i, src in enumerate(pp_src):
        assert clocks[i][0] < src < clocks[i + 1][0]
    assert 'play: ' in err and f'{N * 9} messages' in err


def test_play_waits_for_subscribers_with_a_deadline(tiny_bag):
    proc = run_play([tiny_bag, '--wait-subscribers', 1, '--wait-s', 1], domain())
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert 'Traceback' not in err
    assert 'subscriber' in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize('args, text', [
    (['{tmp}/absent'], 'absent'),
    (['{bag}', '--rate', '0'], '--rate'),
    (['{bag}', '--remap', 'rig/nothing:=/x'], '/rig/nothing'),
])
def test_play_bad_input_is_one_line(tiny_bag, tmp_path, args, text):
    args = [a.format(tmp=tmp_path, bag=tiny_bag) for a in args]
    proc = run_play(args, domain())
    _, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert 'Traceback' not in err and text in err
    assert len(err.strip().splitlines()) == 1, err
