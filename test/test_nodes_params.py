"""Parameters, QoS, namespaces, --help and signals as a rig integrator meets them, over DDS.

Node processes are started with ``python -m packoff_monitor NAME`` on their
own ROS_DOMAIN_ID; every wait has a deadline (no sleeps to synchronise).
"""

import signal
import subprocess
import sys
import time

from packoff_monitor.cli.common import invocation
from packoff_monitor.ros.params import DETECTOR, OBSERVER
from packoff_testbed import node_harness as harness
from packoff_testbed.tools import run_tool
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure
from std_srvs.srv import Trigger

REPO = harness.REPO
WELL = REPO / 'bags' / 'paper_well.yaml'


@pytest.fixture
def nodes(tmp_path):
    """Start node processes on a fresh domain with a watcher; stop them afterwards."""
    started = []
    state = {'domain': harness.claim_test_domain(), 'watchers': []}

    def start(name, params, *extra, namespace='/'):
        path = harness.write_params(tmp_path / f'{name}_{len(started)}.yaml', params)
        log = tmp_path / f'{name}_{len(started)}.log'
        proc = harness.start(name, ['--ros-args', '--params-file', path] + list(extra),
                             domain_id=state['domain'], log_path=log)
        started.append(proc)
        return proc

    def watcher(namespace='/'):
        w = harness.Watcher(state['domain'], namespace)
        state['watchers'].append(w)
        return w
    state['start'] = start
    state['watcher'] = watcher
    yield state
    for proc in started:
        harness.stop(proc)
    for w in state['watchers']:
        w.close()


def base_params(calibration, **more):
    """Return the parameters every node needs, plus ``more``."""
    values = {'well_file': str(WELL), 'calibration_file': str(calibration)}
    values.update(more)
    return values


def set_parameter(watcher, node_fqn: str, name: str, value, timeout_s: float = 20.0):
    """Call ``node_fqn/set_parameters`` with one double; return its SetParametersResult."""
    client = watcher.node.create_client(SetParameters, f'{node_fqn}/set_parameters')
    try:
        assert watcher.spin_until(client.service_is_ready, timeout_s), 'no set_parameters'
        req = SetParameters.Request()
        req.parameters = [Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=float(value)))]
        future = client.call_async(req)
        assert watcher.spin_until(future.done, timeout_s), 'set_parameters timed out'
        return future.result().results[0]
    finally:
        watcher.node.destroy_client(client)


def wait_diagnostics(watcher, name: str, procs, timeout_s: float = 30.0, predicate=None):
    """Wait for a /diagnostics status named ``name`` (that ``predicate`` accepts); return it."""
    def found():
        for s in reversed(watcher.diagnostics):
            if s.name == name and (predicate is None or predicate(s)):
                return s
        return None
    ok = watcher.spin_until(lambda: found() is not None, timeout_s, procs)
    assert ok, f'no status {name!r}; seen {sorted({s.name for s in watcher.diagnostics})}'
    return found()


@pytest.mark.dds            # node processes over DDS
@pytest.mark.subprocess
def test_parameter_set_is_applied_or_refused_with_the_reason(nodes, calibration):
    det = nodes['start']('detector', base_params(calibration))
    obs = nodes['start']('observer', base_params(calibration))
    w = nodes['watcher']()
    wait_diagnostics(w, 'packoff_monitor/detector/baseline', [det, obs])
    # Applied at run time: the learning duration that packoff/learn_baseline then uses.
    result = set_parameter(w, '/packoff_detector', 'baseline_learn_duration_s', 300.0)
    assert result.successful, result.reason
    response = w.call(Trigger, 'packoff/learn_baseline')
    assert response is not None and response.success
    assert 'for 300 s' in response.message, response.message
    # Read at start only: refused, saying why.
    result = set_parameter(w, '/packoff_detector', 'p_fa', 1.0e-4)
    assert not result.successful
    assert 'p_fa' in result.reason and 'restart the node' in result.reason
    result = set_parameter(w, '/packoff_observer', 'stale_timeout_s', 5.0)
    assert result.successful, result.reason
    result = set_parameter(w, '/packoff_observer', 'sample_rate_hz', 5.0)
    assert not result.successful and 'read at start' in result.reason
    # Out of range is refused too (the descriptor's range).
    result = set_parameter(w, '/packoff_observer', 'stale_timeout_s', -1.0)
    assert not result.successful
    text = open(obs.log_path, encoding='utf-8').read()
    assert 'parameter stale_timeout_s = 5.0 applied' in text, text


@pytest.mark.dds            # node processes over DDS
@pytest.mark.subprocess
def test_unknown_parameter_is_warned_with_the_nearest_known(nodes, calibration):
    obs = nodes['start']('observer', base_params(calibration, frozen_sec=5.0))
    w = nodes['watcher']()
    wait_diagnostics(w, 'packoff_monitor/observer', [obs])
    text = open(obs.log_path, encoding='utf-8').read()
    assert "unknown parameter 'frozen_sec' ignored; did you mean 'frozen_s'?" in text, text
    assert 'WARN' in text.split('frozen_sec')[0].splitlines()[-1]


@pytest.mark.subprocess     # the observer, started to refuse its parameters file
def test_params_file_keyed_for_another_node_name_says_which(calibration, tmp_path):
    import yaml

    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump({'observer': {'ros__parameters': base_params(calibration)}}))
    proc = subprocess.run([sys.executable, '-m', 'packoff_monitor', 'observer', '--ros-args',
                           '--params-file', path], cwd=str(REPO),
                          env=harness.node_env(harness.claim_test_domain()),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    errors = [x for x in proc.stderr.splitlines() if 'error' in x]
    assert len(errors) == 1, proc.stderr
    assert "'well_file' is required" in errors[0]
    assert "holds 'observer'" in errors[0] and "'packoff_observer:'" in errors[0]


@pytest.mark.dds            # node processes over DDS
@pytest.mark.subprocess
def test_best_effort_publisher_is_named_with_the_parameter_that_fixes_it(nodes, calibration):
    # A reliable observer in namespace /well7; a sensor driver publishing best effort.
    obs = nodes['start']('observer', base_params(calibration, input_best_effort=False),
                         '-r', '__ns:=/well7')
    w = nodes['watcher']('/well7')
    pub = w.node.create_publisher(FluidPressure, 'rig/pump_pressure',
                                  QoSProfile(depth=10,
                                             reliability=ReliabilityPolicy.BEST_EFFORT))
    name = 'well7/packoff_monitor/observer/input/rig/pump_pressure'

    def names_it(s):
        return 'best effort' in s.message and 'input_best_effort: true' in s.message
    end = time.monotonic() + 30.0
    status = None
    while status is None and time.monotonic() < end:
        pub.publish(FluidPressure(fluid_pressure=2.0e7))
        w.spin_until(lambda: False, 0.2)
        status = next((s for s in w.diagnostics if s.name == name and names_it(s)), None)
    assert status is not None, [(s.name, s.message) for s in w.diagnostics[-12:]]
    assert status.level == b'\x02'     # nothing received: ERROR
    assert '/well7/rig/pump_pressure' in status.message
    # Status names carry the namespace; a topic with no publisher says so.
    other = wait_diagnostics(w, 'well7/packoff_monitor/observer/input/rig/choke_pressure', [obs])
    assert 'no publisher' in other.message
    text = open(obs.log_path, encoding='utf-8').read()
    assert '/well7/rig/pump_pressure: 1 incompatible QoS publisher(s)' in text, text


@pytest.mark.dds            # node processes over DDS
@pytest.mark.subprocess
def test_input_best_effort_receives_a_best_effort_publisher(nodes, calibration):
    # Reliable stays the default: best effort lost 23 % of the input messages of a 40x
    # replay here (docs/deployment.md, "Input QoS"); the setting the status names works.
    obs = nodes['start']('observer', base_params(calibration, input_best_effort=True))
    w = nodes['watcher']()
    pub = w.node.create_publisher(FluidPressure, 'rig/pump_pressure',
                                  QoSProfile(depth=10,
                                             reliability=ReliabilityPolicy.BEST_EFFORT))
    name = 'packoff_monitor/observer/input/rig/pump_pressure'
    end = time.monotonic() + 30.0
    status = None
    while status is None and time.monotonic() < end:
        pub.publish(FluidPressure(fluid_pressure=2.0e7))
        w.spin_until(lambda: False, 0.2)
        status = next((s for s in w.diagnostics if s.name == name
                       and int(harness.status_values(s)['messages']) > 0), None)
        assert obs.poll() is None
    assert status is not None, [(s.name, s.message) for s in w.diagnostics[-12:]]


@pytest.mark.subprocess
@pytest.mark.parametrize('name, specs', [('observer', OBSERVER), ('detector', DETECTOR)])
def test_node_help_lists_every_parameter_with_default_and_unit(name, specs):
    proc = run_tool(name, '--help', timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f'usage: python -m packoff_monitor {name} [--ros-args')
    for spec in specs:
        mark = '*' if spec.runtime else ' '
        assert f'\n {mark}{spec.name} ' in proc.stdout, spec.name
    assert '* = applied by ros2 param set at run time' in proc.stdout
    assert '10.0 [0.1, 1000]' in proc.stdout          # sample_rate_hz: default and range


def test_usage_lines_name_how_a_tool_was_started():
    assert invocation('review', 'packoff_monitor review') == 'python -m packoff_monitor review'
    assert invocation('review', '/ws/install/packoff_monitor/lib/packoff_monitor/review') == \
        'ros2 run packoff_monitor review'


@pytest.mark.subprocess
def test_usage_lines_of_the_tools_started_with_python_m():
    for tool in ('review', 'calibrate', 'play', 'simulate'):
        proc = run_tool(tool, '--help', timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.startswith(f'usage: python -m packoff_monitor {tool}'), proc.stdout


@pytest.mark.dds            # node processes over DDS
@pytest.mark.subprocess
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_play_ends_0_on_a_signal(nodes, sig):
    w = nodes['watcher']()
    proc = harness.start('play', [REPO / 'bags' / 'paper_packoff', '--wait-subscribers', 5,
                                  '--wait-s', 120], domain_id=nodes['domain'])
    try:
        assert w.spin_until(lambda: w.node.count_publishers('/rig/pump_pressure') > 0, 60.0,
                            [proc])
    finally:
        code = harness.stop(proc, sig)
    assert code == 0
