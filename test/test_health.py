"""packoff_monitor.health: the observer's /diagnostics statuses, built without ROS."""

import math
import subprocess
import sys

import numpy as np
from packoff_monitor.alarm import LEVEL_ERROR, LEVEL_OK, LEVEL_STALE, LEVEL_WARN, Status
from packoff_monitor.health import (input_status, input_status_name, InputHealth,
                                    OBSERVER_STATUS, observer_status, ObserverHealth,
                                    round_time, status_prefix, Updater)
from packoff_monitor.rig import channels
import pytest

TOPIC = '/rig/pump_pressure'


def level(h: InputHealth) -> tuple:
    rec = input_status('s', 'rig', h)
    return rec.level, rec.message


@pytest.mark.subprocess     # a fresh interpreter, to see what the import pulls in
def test_health_imports_no_ros():
    code = 'import sys, packoff_monitor.health; print("rclpy" in sys.modules)'
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60)
    assert out.stdout.strip() == 'False', out.stderr


def test_input_status_levels_worst_first():
    assert level(InputHealth(TOPIC)) == (LEVEL_ERROR, f'no message received on {TOPIC}')
    ok = InputHealth(TOPIC, messages=5, last_value=2e7, age_s=0.1)
    assert level(ok) == (LEVEL_OK, 'receiving')
    stale = InputHealth(TOPIC, messages=5, last_value=2e7, age_s=3.0, stale_timeout_s=1.0)
    assert level(stale) == (LEVEL_STALE, f'{TOPIC} stale for 3.0 s')
    nan = InputHealth(TOPIC, messages=5, last_value=math.nan, age_s=0.1)
    assert level(nan)[0] == LEVEL_ERROR
    spikes = InputHealth(TOPIC, messages=5, last_value=2e7, age_s=0.1, window={'spike': 2})
    assert level(spikes) == (LEVEL_WARN, f'{TOPIC}: 2 spike(s) held out')
    frozen = InputHealth(TOPIC, messages=5, last_value=2e7, age_s=0.1, reason='frozen')
    assert level(frozen)[0] == LEVEL_ERROR and 'frozen at 2e+07' in level(frozen)[1]
    out = InputHealth(TOPIC, messages=5, last_value=2e7, age_s=0.1, reason='frozen',
                      out_of_use=True, out_what='diagnosis suspended')
    assert level(out) == (LEVEL_ERROR, f'{TOPIC} out of use (frozen): diagnosis suspended')


def test_input_status_names_a_qos_problem():
    why = ('1 incompatible QoS publisher(s): publisher /drv (best effort, volatile) is '
           'incompatible: best effort, this subscription reliable: set input_best_effort: true')
    lvl, text = level(InputHealth(TOPIC, qos_problem=why))
    assert lvl == LEVEL_ERROR and text.endswith('set input_best_effort: true')
    rec = input_status('s', 'rig', InputHealth(TOPIC, qos_problem=why))
    assert dict(rec.values)['qos'] == why


def test_observer_status_and_record_type():
    rec = observer_status(OBSERVER_STATUS, 'rig', ObserverHealth(samples=10, valid_now=True,
                                                                 values=(('samples', 10),)))
    assert isinstance(rec, Status) and rec.level == LEVEL_OK and rec.message == 'estimating'
    assert rec.values == (('samples', '10'),) and rec.hardware_id == 'rig'
    rec = observer_status('o', 'rig', ObserverHealth(samples=10, valid_now=True,
                                                     sensors_out_text='3', merged_text='2-3'))
    assert rec.level == LEVEL_WARN and 'segments 2-3 monitored as one' in rec.message
    rec = observer_status('o', 'rig', ObserverHealth(samples=10, errors=2, last_error='x'))
    assert rec.level == LEVEL_ERROR


def test_updater_names_under_the_namespace_and_survives_a_broken_task():
    up = Updater('rig', status_prefix('/well7'))
    up.add(input_status_name(channels(1)[0].topic), lambda name: input_status(
        name, 'rig', InputHealth(TOPIC)))

    def broken(name):
        raise RuntimeError('boom')
    up.add(OBSERVER_STATUS, broken)
    first, second = up.run()
    assert first.name == 'well7/packoff_monitor/observer/input/rig/pump_pressure'
    assert second.name == 'well7/packoff_monitor/observer' and second.level == LEVEL_ERROR
    assert 'boom' in second.message
    assert status_prefix('/') == '' and status_prefix('') == ''


def test_round_time_to_the_sample_period():
    t_s = 2400100000000 * 1e-9          # a sample time as it is formed from ns
    assert repr(t_s) == '2400.1000000000004'
    assert repr(round_time(t_s, 10.0)) == '2400.1'
    assert round_time(None, 10.0) is None


def test_fmt_renders_one_value_as_its_column():
    from packoff_monitor.health import fmt, fmt_column
    values = [True, False, 3, -7, 2 ** 70, 0.1, 2e7, 1e16, math.nan, None, '', 'µ',
              np.float64(1.5), np.int64(4), np.bool_(True)]
    assert [fmt(v) for v in values] == ['true', 'false', '3', '-7', str(2 ** 70), '0.1',
                                        '20000000.0', '1e+16', '', '', '', 'µ', '1.5', '4',
                                        'true']
    for column in (np.array([0.1, math.nan, 2e7]), np.arange(5) * 10**6, np.zeros(4, int),
                   np.array([True, False]), np.array(['a', 'bc'], dtype=object),
                   np.array([1.0, 1.0, 1.0]), np.array([None, 2.5, 'x'], dtype=object)):
        assert fmt_column(column) == [fmt(v) for v in column.tolist()]


def test_statuses_of_many_instants_are_those_of_each_instant_alone():
    """The review's call over a bag's seconds gives at each second the node's call's status.

    The instants are chosen to take the rules through their branches (no
    message yet, non-finite, stale, frozen, implausible, spikes, out of use).
    """
    from packoff_monitor.health import input_statuses, observer_statuses
    last = np.array([2e7, math.nan, 1.5e6, 3.0e6, 4.0e6, -1.0, 6.0e6, 7.0e6, 8.0e6])
    age = np.array([0.1, 0.2, math.nan, 3.0, 0.1, 0.1, 0.1, 0.1, 0.2])
    reason = np.array(['ok', 'ok', 'ok', 'ok', 'frozen', 'implausible', 'ok', 'spike', 'ok'])
    spikes = np.array([0, 0, 0, 0, 0, 0, 2, 1, 0])
    out = np.array([False] * 7 + [True, False])
    n = len(last)
    many = input_statuses('s', 'rig', InputHealth(
        TOPIC, messages=np.arange(n), last_value=last, age_s=age, reason=reason,
        window={'spike': spikes}, masked={'spike': np.cumsum(spikes)}, out_of_use=out,
        out_what='diagnosis suspended', counters=(('held_samples', 0),)), n)
    seen = set()
    for k in range(n):
        one = input_status('s', 'rig', InputHealth(
            TOPIC, messages=k, last_value=float(last[k]),
            age_s=None if math.isnan(age[k]) else float(age[k]), reason=str(reason[k]),
            window={'spike': int(spikes[k])}, masked={'spike': int(np.cumsum(spikes)[k])},
            out_of_use=bool(out[k]), out_what='diagnosis suspended',
            counters=(('held_samples', 0),)))
        assert many.status(k) == one, k
        seen.add(one.message.split(' ')[-1])
    assert len(seen) >= 6, seen
    assert 'age_s' not in dict(many.status(2).values)
    samples = np.array([0, 5, 6, 7])
    text = np.array(['', '', '3', ''], dtype=object)
    many = observer_statuses(OBSERVER_STATUS, 'rig', ObserverHealth(
        samples=samples, valid_now=np.array([False, False, True, True]),
        sensors_out_text=text, merged_text=np.array(['', '', '2-3', ''], dtype=object),
        sensor_1_out=np.array([False, False, False, True]),
        values=(('samples', samples), ('time_mode', 'bag'))), 4)
    for k in range(4):
        assert many.status(k) == observer_status(OBSERVER_STATUS, 'rig', ObserverHealth(
            samples=int(samples[k]), valid_now=k >= 2, sensors_out_text=text[k],
            merged_text=['', '', '2-3', ''][k], sensor_1_out=k == 3,
            values=(('samples', int(samples[k])), ('time_mode', 'bag'))))
    levels = [many.status(k).level for k in range(4)]
    assert levels == [LEVEL_WARN, LEVEL_WARN, LEVEL_WARN, LEVEL_ERROR]


class _Sweep:
    """The calibrated flow range of a sweep over 300-1100 L/min (what the status reads)."""

    flow_range_m3_s = (0.005, 0.018)

    def outside_flow_range(self, q):
        """Tell which flows lie more than 2 % outside the range."""
        q = np.asarray(q, dtype=float)
        return (q < 0.005 * 0.98) | (q > 0.018 * 1.02)


def test_flow_range_statuses_are_those_of_each_instant_alone():
    from packoff_monitor.health import flow_range_status, flow_range_statuses
    flows = np.array([math.nan, 0.01, 0.03, 0.001, 0.0181])
    outside_s = np.array([0.0, 0.0, 0.5, 1.5, 1.5])
    many = flow_range_statuses('f', 'rig', _Sweep(), flows, outside_s, len(flows))
    for k, q in enumerate(flows.tolist()):
        one = flow_range_status('f', 'rig', _Sweep(), None if math.isnan(q) else q,
                                float(outside_s[k]))
        assert many.status(k) == one, k
    where = [many.status(k).message.split(' L/min ')[1][:5] for k in (2, 3)]
    assert where == ['above', 'below']
