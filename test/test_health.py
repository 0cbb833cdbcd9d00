"""packoff_monitor.health: the observer's /diagnostics statuses, built without ROS."""

import math
import subprocess
import sys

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
