"""The observer and detector nodes as an operator runs them, over real DDS.

Node processes are started with ``python -m packoff_monitor NAME``; bags are
replayed with ``play --clock`` at 20x with ``use_sim_time``. Each test has
its own ROS_DOMAIN_ID and localhost discovery, and every wait has a
deadline (no sleeps to synchronise). The reference is the offline pipeline
(:func:`packoff_monitor.core.pipeline.diagnose`, what ``review`` runs) on
the same bag: same incidents and segments, confirmation within 2 s.

The 95 min paper bag through the nodes is a benchmark, not a test
(``bench/bench_soak.py --bag bags/paper_packoff``): on a loaded machine the
nodes fall behind a fast player, so it measures the machine.
"""

import json
import re
import signal
import subprocess
import sys
import time

import numpy as np
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.bag.write import write_rig_bag
from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
from packoff_monitor.core.pipeline import diagnose, screen_and_estimate
from packoff_monitor.rig import RigSeries
from packoff_monitor.well import load_well
from packoff_testbed import node_harness as harness
from packoff_testbed.tools import run_tool
import pytest
from std_srvs.srv import Trigger

pytestmark = [pytest.mark.dds, pytest.mark.subprocess]   # node processes over DDS
REPO = harness.REPO
WELL = REPO / 'bags' / 'paper_well.yaml'
#: Replay rate, x real time. The streaming core is the n = 1 case of the batch code now
#: (README, "Benchmarks"): 20x leaves the nodes headroom on a loaded 2-core machine.
RATE = 20.0


domain = harness.claim_test_domain


SHORT_SCENARIO = harness.short_packoff_scenario(WELL)
SHORT_BASELINE_S = [100.0, 700.0]


@pytest.fixture(scope='module')
def short_bag(tmp_path_factory):
    """Simulate a 1300 s bag with one pack-off in segment 2 at 800 s."""
    d = tmp_path_factory.mktemp('short')
    scenario = d / 'short.scenario.yaml'
    scenario.write_text(SHORT_SCENARIO, encoding='utf-8')
    proc = run_tool('simulate', scenario, '--out', d / 'short')
    assert proc.returncode == 0, proc.stderr
    return d / 'short'


def offline_diagnosis(bag, calibration, interval):
    """Return the offline diagnosis of ``bag`` (what ``review`` computes) and its end, s."""
    well = load_well(WELL)
    model = HydraulicsModel(well, Calibration.load(calibration))
    series = read_rig_series(bag, well.n_annulus)
    return diagnose(series, model, baseline_interval_s=tuple(interval)), series.t_s[-1]


class Rig:
    """Observer + detector processes and a watcher on one domain."""

    def __init__(self, tmp_path, calibration, **params):
        """Write the params file and start the watcher (nodes start with :meth:`start`)."""
        self.domain = domain()
        self.tmp = tmp_path
        values = {'well_file': str(WELL), 'calibration_file': str(calibration),
                  'use_sim_time': True, 'input_queue_depth': 100000}
        values.update(params)
        self.params = harness.write_params(tmp_path / f'params_{self.domain}.yaml', values)
        self.watcher = harness.Watcher(self.domain)
        self.procs = {}
        self._n = 0
        self._plays = 0

    def start(self, name, *extra):
        """Start node ``name`` ('observer' or 'detector') with the params file."""
        self._n += 1
        log = self.tmp / f'{name}_{self._n}.log'
        self.procs[name] = harness.start(name, ['--ros-args', '--params-file', self.params]
                                         + list(extra), domain_id=self.domain, log_path=log)
        return self.procs[name]

    def wait_ready(self, names=('observer', 'detector'), timeout_s=30.0):
        """Wait until each named node published its /diagnostics."""
        prefix = {'observer': 'packoff_monitor/observer', 'detector': 'packoff_monitor/detector'}

        def ready():
            seen = {s.name for s in self.watcher.diagnostics}
            return all(any(n.startswith(prefix[k]) for n in seen) for k in names)
        self.watcher.diagnostics.clear()
        assert self.watcher.spin_until(ready, timeout_s, self.procs.values()), self.logs()

    def start_play(self, bag, *extra):
        """Start playing ``bag`` at RATE with /clock (stopped by :meth:`close`); return it."""
        self._plays += 1
        log = self.tmp / f'play_{self.domain}_{self._plays}.log'
        proc = harness.start('play', [bag, '--rate', RATE, '--clock', '--wait-subscribers', 1,
                                      '--queue-depth', 100000] + list(extra),
                             domain_id=self.domain, log_path=log)
        self.procs['play'] = proc
        return proc

    def play(self, bag, *extra, timeout_s=600.0):
        """Play ``bag`` at RATE with /clock; wait for play to end; return it."""
        proc = self.start_play(bag, *extra)
        ok = self.watcher.spin_until(lambda: proc.poll() is not None, timeout_s)
        assert ok and proc.returncode == 0, proc.log_path.read_text()
        del self.procs['play']
        return proc

    def detector_time(self) -> float:
        """Return the latest estimate time the detector reported on /diagnostics (-1 if none)."""
        for s in reversed(self.watcher.diagnostics):
            if s.name == 'packoff_monitor/detector/estimates':
                v = harness.status_values(s).get('time_s')
                return float(v) if v else -1.0
        return -1.0

    def wait_time(self, t_s, stall_s=90.0, limit_s=1500.0):
        """Wait until the detector reached estimate time ``t_s``.

        The nodes may run slower than the player on a loaded machine (they fall
        behind without losing messages), so the deadline is on progress: fail if
        the detector's time stops advancing for ``stall_s``, or after ``limit_s``.
        """
        start = time.monotonic()
        best, best_at = self.detector_time(), time.monotonic()
        while self.detector_time() < t_s:
            now = time.monotonic()
            if self.detector_time() > best:
                best, best_at = self.detector_time(), now
            assert now - best_at < stall_s and now - start < limit_s, \
                f'detector stuck at t = {best} s\n' + self.logs()
            assert self.procs['detector'].poll() is None, self.logs()
            self.watcher.spin_until(lambda: False, 1.0)

    def stop(self, name, sig=signal.SIGINT):
        """Stop a node; return its exit code."""
        return harness.stop(self.procs.pop(name), sig)

    def logs(self) -> str:
        """Return the nodes' logs, for assertion messages."""
        return '\n'.join(p.read_text()[-3000:] for p in sorted(self.tmp.glob('*.log')))

    def close(self):
        """Stop every process and the watcher."""
        for name in list(self.procs):
            self.stop(name)
        self.watcher.close()


@pytest.fixture
def rig_factory(tmp_path, calibration):
    """Make :class:`Rig` objects that are torn down after the test."""
    made = []

    def make(**params):
        rig = Rig(tmp_path, calibration, **params)
        made.append(rig)
        return rig
    yield make
    for rig in made:
        rig.close()


def assert_same_diagnosis(online, offline, end_s):
    """Assert the same raised and cleared events (incident, segment), within 2 s of sim time."""
    differences = harness.compare_events(online, offline, end_s)
    assert not differences, (differences, online, offline)


def _part(bag, start_s, stop_s, out):
    """Write the samples of ``bag`` from ``start_s`` to ``stop_s`` as a bag of their own."""
    s = read_rig_series(bag, 4)
    write_rig_bag(out, s.between(int(np.searchsorted(s.t_s, start_s)),
                                 int(np.searchsorted(s.t_s, stop_s))))
    return out


@pytest.fixture(scope='module')
def short_tail(short_bag, tmp_path_factory):
    """Write the short bag from 400 s on (900 s; the pack-off at 400 s of it)."""
    return _part(short_bag, 400.0, 1.0e9, tmp_path_factory.mktemp('tail') / 'tail')


@pytest.fixture(scope='module')
def short_offline(short_bag, calibration):
    """Diagnose the short bag offline; return the diagnosis and its end time, s."""
    return offline_diagnosis(short_bag, calibration, SHORT_BASELINE_S)


#: Baseline interval of the short bag's tail: 300 s, fault-free.
TAIL_BASELINE_S = [100.0, 400.0]


def test_replay_gives_the_offline_diagnosis(rig_factory, short_tail, calibration, tmp_path):
    diag, end_s = offline_diagnosis(short_tail, calibration, TAIL_BASELINE_S)
    offline = [(e.event, e.t_s, e.incident, e.segment) for e in diag.events]
    offline_est = diag.estimates
    event_log = tmp_path / 'log' / 'events.jsonl'
    rig = rig_factory(baseline_learn_s=TAIL_BASELINE_S, event_log_file=str(event_log))
    rig.watcher.watch_estimates()
    rig.start('observer')
    rig.start('detector')
    rig.wait_ready()
    rig.play(short_tail)
    rig.wait_time(end_s)
    w = rig.watcher
    # Both nodes at the default tick_s: the samples and estimates of 1 s as one block.
    for name, says in (('observer', 'publishing /packoff/estimates every 1 s'),
                       ('detector', 'estimates every 1 s')):
        assert says in rig.procs[name].log_path.read_text(), rig.logs()
    assert_same_diagnosis(w.events(), offline, end_s)
    assert [e[2:4] for e in w.events() if e[0] == 'raised'] == [('pack_off', 2)]
    # The durable alarm log holds every event as it happened.
    logged = [json.loads(line) for line in event_log.read_text().splitlines()]
    until_end = [e for e in offline if e[1] <= end_s]
    assert [(r['event'], r['incident'], r['segment']) for r in logged] == \
        [(e[0], e[2], e[3]) for e in until_end]
    assert all(abs(r['t_s'] - e[1]) <= 2.0 for r, e in zip(logged, until_end))
    # Estimates: the layout names every element; one per sample, none lost.
    msg = w.estimates[-1][1]
    labels = msg.layout.dim[0].label.split(',')
    assert labels[-3:] == ['time_s', 'valid', 'start_time_s']
    assert msg.layout.dim[0].size == msg.layout.dim[0].stride == len(msg.data) == len(labels)
    times = [m.data[-3] for _, m in w.estimates]
    assert times[0] == 0.0 and len(times) >= 9000
    assert all(abs(b - a - 0.1) < 1e-6 for a, b in zip(times, times[1:]))
    # ... and they are the offline observer's, bit for bit (same samples, same order).
    n = len(labels) - 3
    online = np.array([m.data[:n] for _, m in w.estimates[:len(offline_est)]])
    np.testing.assert_array_equal(online, offline_est.values[:len(online)])
    # Location: segment 2 with its depths while the pack-off was active.
    located = [harness.status_values(s) for _, s in w.locations
               if harness.status_values(s)['segment'] == '2']
    assert located, [s.message for _, s in w.locations]
    assert float(located[0]['segment_bottom_m']) == 1980.0
    assert float(located[0]['segment_top_m']) == 1230.0
    assert w.magnitudes and max(m for _, m in w.magnitudes) > 1.0e5
    # Alarm content (docs/interface.md).
    raised = [s for _, s in w.alarms if s.level == b'\x02']
    assert raised, 'no ERROR alarm seen'
    v = harness.status_values(raised[0])
    for key in ('incident', 'segment', 'segment_top_m', 'segment_bottom_m', 'magnitude_pa',
                'g', 'h', 'onset_time', 'acknowledged'):
        assert key in v
    assert raised[0].name == 'packoff_monitor/incident'
    assert raised[0].message.startswith('PACK-OFF in annulus segment 2 (1980-1230 m)')
    assert '\n' not in raised[0].message
    # Health: one status per concern, hardware_id set.
    names = {s.name for s in w.diagnostics}
    assert 'packoff_monitor/observer' in names
    assert 'packoff_monitor/observer/input/rig/pump_pressure' in names
    # Without mpd_setpoint the MPD set point is not an input (test below: with it).
    assert not any('mpd' in n for n in names)
    assert 'packoff_monitor/detector/baseline' in names
    assert all(s.hardware_id for s in w.diagnostics)
    # A late subscriber gets the current state at once (transient local).
    late = harness.Watcher(rig.domain)
    try:
        assert late.spin_until(lambda: late.alarms and late.locations, 10.0)
        assert late.alarms[0][1].name == 'packoff_monitor/incident'
    finally:
        late.close()


MPD_SCENARIO = f"""\
description: automatic choke control holding 15 bar, the set point moved to 17 bar at 150 s
well: {WELL}
duration_s: 300.0
sample_rate_hz: 10.0
seed: 11
noise: {{relative_std: 0.001}}
pump_flow_l_min: 1000.0
choke: {{pressure_setpoint_pa: [[0, 15.0e+5], [150, 15.0e+5], [151, 17.0e+5]]}}
"""


def test_the_mpd_set_point_is_an_input_with_mpd_setpoint(rig_factory, calibration, tmp_path):
    """With ``mpd_setpoint`` the observer takes the MPD set point as the review does.

    ``tick_s`` 0: each sample formed as it comes due (the default forms a block per tick).
    """
    scenario = tmp_path / 'mpd.scenario.yaml'
    scenario.write_text(MPD_SCENARIO, encoding='utf-8')
    proc = run_tool('simulate', scenario, '--out', tmp_path / 'mpd')
    assert proc.returncode == 0, proc.stderr
    well = load_well(WELL)
    series = read_rig_series(tmp_path / 'mpd', well.n_annulus)
    offline, _, _ = screen_and_estimate(
        series, HydraulicsModel(well, Calibration.load(calibration)))
    sp = offline.column('mpd_setpoint_pa')
    assert sp[0] == 15.0e5 and sp[-1] == 17.0e5
    rig = rig_factory(mpd_setpoint=True, tick_s=0.0)
    rig.watcher.watch_estimates()
    rig.start('observer')
    rig.wait_ready(names=('observer',))
    rig.play(tmp_path / 'mpd')
    w = rig.watcher
    assert w.spin_until(lambda: len(w.estimates) >= len(offline.t_s), 60.0), len(w.estimates)
    labels = w.estimates[-1][1].layout.dim[0].label.split(',')
    n = len(labels) - 3
    online = np.array([m.data[:n] for _, m in w.estimates[:len(offline.t_s)]])
    np.testing.assert_array_equal(online, offline.values)
    names = {s.name for s in w.diagnostics}
    assert 'packoff_monitor/observer/input/rig/mpd/pressure_setpoint' in names


def _final_call(events):
    """(incident, segment) of the last alarm as last called: raised, then any reclassification.

    A node that falls behind the player under load may form a few samples from other values
    than the review (README Known limits), so the first location vote of a pack-off near a
    segment boundary can differ; the call it settles on is what this test holds it to.
    """
    calls = [e[2:4] for e in events if e[0] in ('raised', 'reclassified')]
    return calls[-1] if calls else None


def test_learn_baseline_service_acknowledge_and_restart(rig_factory, short_bag, tmp_path):
    baseline = tmp_path / 'baseline.yaml'
    rig = rig_factory(baseline_file=str(baseline), learn_baseline_on_start=False,
                      baseline_learn_duration_s=300.0)
    rig.start('observer')
    rig.start('detector')
    rig.wait_ready()
    resp = rig.watcher.call(Trigger, 'packoff/learn_baseline')
    assert resp is not None and resp.success, resp
    # From 400 s of the bag: the baseline is learned over 400-700 s (run time 0-300 s).
    rig.play(short_bag, '--start', 400)
    # The bag's end (1300 s, run time 900 s): the pack-off (800-1120 s) has cleared by
    # then. The detector may lag the player, so wait on its own time, not the player's.
    rig.wait_time(899.0)
    assert baseline.exists(), rig.logs()
    raised = [e for e in rig.watcher.events() if e[0] == 'raised']
    assert [e[2] for e in raised] == ['pack_off'], rig.watcher.events()
    assert _final_call(rig.watcher.events()) == ('pack_off', 2), rig.watcher.events()
    # No active alarm at the end: acknowledge refuses.
    resp = rig.watcher.call(Trigger, 'packoff/acknowledge')
    assert resp is not None and not resp.success
    # Restart both nodes: the persisted baseline is used, no new learning.
    assert rig.stop('detector') == 0
    assert rig.stop('observer') == 0
    rig.watcher.alarms.clear()
    rig.start('observer')
    rig.start('detector')
    rig.wait_ready()
    base = [s for s in rig.watcher.diagnostics if s.name == 'packoff_monitor/detector/baseline']
    assert base and base[-1].level == b'\x00' and 'loaded from' in base[-1].message
    # Learning a new baseline over the next 300 s, which hold the pack-off: the loaded one
    # goes on detecting, and at the end the new one is refused as not fault-free.
    saved = baseline.read_text()
    resp = rig.watcher.call(Trigger, 'packoff/learn_baseline')
    assert resp is not None and resp.success and 'detection goes on' in resp.message, resp
    # The part runs 360 s (its run time 0-360 s): learning, which starts with the first
    # estimate the detector receives (a few may be lost while its subscription matches the
    # new observer's publisher), has ended before the part's end.
    rig.play(_part(short_bag, 700.0, 1060.0, tmp_path / 'part'))
    rig.wait_time(359.0)
    raised = [e for e in rig.watcher.events() if e[0] == 'raised']
    assert [e[2] for e in raised] == ['pack_off'], rig.watcher.events()
    assert _final_call(rig.watcher.events()) == ('pack_off', 2), rig.watcher.events()
    assert raised[0][1] < 300.0
    assert 'baseline not fault-free: an alarm was active' in rig.logs(), rig.logs()
    assert baseline.read_text() == saved

    def refused():
        base = [s for s in rig.watcher.diagnostics
                if s.name == 'packoff_monitor/detector/baseline']
        return bool(base) and base[-1].level == b'\x01' and 'not fault-free' in base[-1].message
    assert rig.watcher.spin_until(refused, 10.0), 'baseline status is not WARN, not fault-free'


def test_acknowledge_active_alarm(rig_factory, short_bag, short_offline, tmp_path):
    """Acknowledge while the pack-off is confirmed: the alarm says so.

    ``tick_s`` 0: each estimate detected as it comes (the default: a block per tick).
    """
    path = tmp_path / 'offline_baseline.yaml'
    short_offline[0].baseline.save(path)
    rig = rig_factory(baseline_file=str(path), tick_s=0.0)
    rig.start('observer')
    rig.start('detector')
    rig.wait_ready()
    rig.start_play(short_bag, '--start', 700)
    w = rig.watcher
    assert w.spin_until(lambda: any(s.level == b'\x02' for _, s in w.alarms), 600.0,
                        [rig.procs['detector']]), rig.logs()
    resp = w.call(Trigger, 'packoff/acknowledge')
    assert resp is not None and resp.success and 'PACK-OFF' in resp.message
    assert w.spin_until(lambda: harness.status_values(w.alarms[-1][1])['acknowledged']
                        == 'true', 10.0)


@pytest.mark.parametrize('name', ['observer', 'detector'])
@pytest.mark.parametrize('args, expect', [
    (None, None),
    (['-p', 'calibration_file:=/nonexistent/cal.yaml'], '/nonexistent/cal.yaml'),
    ([], "'well_file' is required"),
    (['-p', 'sample_rate_hz:=10'], "'sample_rate_hz' must be a floating-point number"),
    (['-p', 'tick_s:=-0.5'], "'tick_s' = -0.5 is out of range"),
])
def test_bad_parameters_are_refused_in_one_line(name, args, expect, calibration, tmp_path):
    domain_id = domain()
    base = [] if expect == "'well_file' is required" else [
        '-p', f'well_file:={WELL}', '-p', f'calibration_file:={calibration}']
    if args is None:
        # Out of range: sample_rate_hz (both nodes), p_fa (the detector's).
        args, expect = ((['-p', 'sample_rate_hz:=0.0'], "'sample_rate_hz' = 0.0 is out of range")
                        if name == 'observer' else
                        (['-p', 'p_fa:=2.0'], "'p_fa' = 2.0 is out of range"))
    proc = subprocess.run([sys.executable, '-m', 'packoff_monitor', name, '--ros-args']
                          + base + args, cwd=str(REPO), env=harness.node_env(domain_id),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0
    assert 'Traceback' not in proc.stderr + proc.stdout
    lines = [x for x in proc.stderr.splitlines() if 'error' in x]
    assert len(lines) == 1 and expect in lines[0], proc.stderr


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_signal_ends_nodes_cleanly(rig_factory, sig):
    rig = rig_factory()
    obs = rig.start('observer')
    det = rig.start('detector')
    rig.wait_ready()
    assert rig.stop('observer', sig) == 0
    assert rig.stop('detector', sig) == 0
    for proc in (obs, det):
        text = open(proc.log_path, encoding='utf-8').read()
        assert 'Traceback' not in text, text


def test_detector_killed_mid_incident_re_raises_within_confirmation(
        rig_factory, short_bag, short_offline, tmp_path):
    """SIGKILL the detector while the pack-off is confirmed; restarted, it is back in <= 10 s.

    The restarted detector reads the persisted baseline and the durable event log, which
    shows the alarm raised and not cleared; it re-raises on its first full GLRT window
    (100 estimates = the confirmation time) instead of window + confirmation.
    """
    path = tmp_path / 'baseline.yaml'
    short_offline[0].baseline.save(path)
    log = tmp_path / 'events.jsonl'
    rig = rig_factory(baseline_file=str(path), event_log_file=str(log))
    rig.start('observer')
    rig.start('detector')
    rig.wait_ready()
    rig.start_play(short_bag, '--start', 700)
    w = rig.watcher

    def logged():
        return [json.loads(x) for x in log.read_text().splitlines()] if log.exists() else []
    assert w.spin_until(lambda: any(r['event'] == 'raised' for r in logged()), 300.0,
                        [rig.procs['detector']]), rig.logs()
    det = rig.procs.pop('detector')
    det.kill()
    det.wait(10)
    n_before = len(w.alarms)
    rig.start('detector')
    assert w.spin_until(lambda: [r['event'] for r in logged()].count('raised') == 2, 300.0,
                        [rig.procs['detector']]), rig.logs()
    first, again = [r for r in logged() if r['event'] == 'raised']
    assert (again['incident'], again['segment']) == (first['incident'], first['segment']) \
        == ('pack_off', 2)
    assert again['onset_s'] == first['onset_s']
    # The re-raise comes within the confirmation time (100 samples at 10 Hz) of the
    # restarted detector's first estimate, which it logs.
    found = re.findall(r'first estimate after the restart at t = ([0-9.]+) s', rig.logs())
    assert len(found) == 1, rig.logs()
    t_first = float(found[0])
    assert t_first < again['t_s'] <= t_first + 10.0 + 0.05, (t_first, again)
    assert n_before <= len(w.alarms)
    # ... and the alarm is ERROR again on packoff/alarm
    assert w.spin_until(lambda: w.alarms[-1][1].level == b'\x02', 30.0), rig.logs()
    assert 'was active' in rig.logs()


def test_restarted_detector_says_the_open_alarm_at_once_and_logs_requests(
        rig_factory, short_offline, tmp_path):
    """An open alarm in the event log is WARN in the detector's first alarm message.

    No estimate is needed for it (the operator sees the alarm from the first
    heartbeat on); acknowledge and learn_baseline requests are appended to the
    log with their time; the statuses carry the ``hardware_id`` parameter.
    """
    path = tmp_path / 'baseline.yaml'
    short_offline[0].baseline.save(path)
    log = tmp_path / 'events.jsonl'
    log.write_text(json.dumps({
        'event': 'raised', 't_s': 820.0, 'onset_s': 810.0, 'incident': 'pack_off',
        'segment': 2, 'segment_top_m': 1230.0, 'segment_bottom_m': 1980.0,
        'magnitude_pa': 1.0e5, 'incident_message': 'PACK-OFF in annulus segment 2',
        'start_time_s': 1.0}) + '\n')
    rig = rig_factory(baseline_file=str(path), event_log_file=str(log), hardware_id='rig-7')
    rig.start('detector')
    rig.wait_ready(('detector',), timeout_s=120.0)
    w = rig.watcher
    assert w.spin_until(lambda: w.alarms, 10.0), rig.logs()
    first = w.alarms[0][1]
    values = harness.status_values(first)
    assert first.level == b'\x01', first.message
    assert (values['incident'], values['segment']) == ('pack_off', '2')
    assert 'restarted' in first.message and first.hardware_id == 'rig-7'
    resp = w.call(Trigger, 'packoff/acknowledge')
    assert resp is not None and resp.success, resp
    resp = w.call(Trigger, 'packoff/learn_baseline')
    assert resp is not None and resp.success, resp
    records = [json.loads(x) for x in log.read_text().splitlines()]
    assert [r['event'] for r in records] == ['raised', 'acknowledged', 'learn_baseline']
    assert records[1]['accepted'] and records[1]['incident'] == 'pack_off'
    assert all('t_s' in r and r['logged_ros_time_s'] is not None for r in records[1:])


def _faulty_bag(short_bag, out):
    """Write ``short_bag`` with faults on several topics before the pack-off (800 s)."""
    s = read_rig_series(short_bag, 4)
    m = s.matrix.copy()
    k = {t: int(np.searchsorted(s.t_s, t)) for t in (720, 725, 727, 730, 731, 735, 740)}
    m[k[720], 0] += 30e5                      # pump pressure: a +30 bar spike
    m[k[725]:k[727], 2] /= 1e5                # drillstring pressure sent in bar
    m[k[730], 5] = np.nan                     # choke flow: NaN
    m[k[731], 1] = np.inf                     # choke pressure: +inf
    m[k[735], 3] = -1.0                       # pump flow: absurd
    m[k[740]:, 10] = m[k[740], 10]            # annulus sensor 3 frozen from 740 s on
    series = RigSeries(s.t_s, m, s.start_ns)
    # Header stamps of the pump pressure at 745 s: four repeated, one stepping back.
    stamp = s.start_ns + np.round(s.t_s * 1e9).astype(np.int64)
    p_stamp = stamp.copy()
    j = int(np.searchsorted(s.t_s, 745.0))
    p_stamp[j + 1:j + 4] = p_stamp[j]
    p_stamp[j + 10:j + 12] = p_stamp[j - 50]
    write_rig_bag(out, series, header_stamps_ns={0: p_stamp})
    assert len(read_rig_series(out, 4)) == len(series)
    return out


def test_bad_values_are_named_on_diagnostics_and_raise_no_alarm(
        rig_factory, short_bag, short_offline, calibration, tmp_path):
    """Spike, bar-for-Pa, NaN, inf, absurd flow, frozen sensor: each named; no false alarm.

    The pack-off that follows is raised in the merged segments 2-3 (sensor 3 is out of
    use), as the offline review of the same bag says. Replayed again (``/clock`` jumps
    back), the nodes start a new run and say the same.
    """
    bag = _faulty_bag(short_bag, tmp_path / 'faulty')
    path = tmp_path / 'baseline.yaml'
    short_offline[0].baseline.save(path)
    well = load_well(WELL)
    series = read_rig_series(bag, 4)
    model = HydraulicsModel(well, Calibration.load(calibration))
    sub = series.between(int(np.searchsorted(series.t_s, 700.0)), len(series))
    diag = diagnose(RigSeries(sub.t_s - sub.t_s[0], sub.matrix, sub.start_ns), model,
                    baseline=short_offline[0].baseline)
    offline = [(e.event, e.t_s, e.incident, e.segment) for e in diag.events]
    assert [e[2:] for e in offline if e[0] == 'raised'] == [('pack_off', 2)]
    rig = rig_factory(baseline_file=str(path))
    rig.start('observer')
    rig.start('detector')
    rig.wait_ready()
    rig.play(bag, '--start', 700)
    end_s = sub.t_s[-1] - sub.t_s[0]
    rig.wait_time(end_s)
    assert_same_diagnosis(rig.watcher.events(), offline, end_s)
    raised = [s for _, s in rig.watcher.alarms if s.level == b'\x02']
    assert raised[0].message.startswith('PACK-OFF in annulus segments 2-3 (1980-330 m)')
    assert harness.status_values(raised[0])['annulus_sensors_out'] == '3'
    said, counts = {}, {}
    for s in rig.watcher.diagnostics:
        if s.level != b'\x00':
            said.setdefault(s.name, []).append(s.message)
        for k, v in harness.status_values(s).items():
            if (k.endswith(('_samples', '_stamps')) or k == 'bad_values') and v:
                c = counts.setdefault(s.name, {})
                c[k] = max(c.get(k, 0), int(v))

    def held(topic, reason):
        name = f'packoff_monitor/observer/input/{topic}'
        return counts.get(name, {}).get(f'{reason}_samples', 0)
    # Each topic's status counts what was held out of it (what its message says at the
    # time depends on the 1 Hz period it falls in; a loaded node may be stale then).
    assert held('rig/pump_pressure', 'spike') >= 1, counts
    assert held('rig/downhole/drillstring_pressure', 'implausible') >= 10, counts
    assert held('rig/choke_pressure', 'implausible') == 1, counts
    assert held('rig/pump_flow', 'implausible') == 1, counts
    assert held('rig/choke_flow', 'implausible') == 0, counts     # NaN: missing, not absurd
    assert counts['packoff_monitor/observer/input/rig/choke_flow']['bad_values'] == 1, counts
    pp = counts['packoff_monitor/observer/input/rig/pump_pressure']
    assert (pp['duplicate_stamps'], pp['out_of_order_stamps']) == (4, 1), counts
    assert held('rig/downhole/annulus_pressure_3', 'frozen') > 1000, counts
    name = 'packoff_monitor/observer/input/rig/downhole/annulus_pressure_3'
    assert any('/rig/downhole/annulus_pressure_3 out of use (frozen)' in m
               for m in said[name]), said
    assert any('segments 2-3' in m for m in said['packoff_monitor/detector/sensors']), said
    assert rig.procs['observer'].poll() is None and rig.procs['detector'].poll() is None
    # The review writes what the nodes publish: the same alarm (message text, keys,
    # segments, sensors out) and the same /diagnostics status names and keys.
    from packoff_monitor.cli.review import alarm_messages, health_messages
    offline_series = RigSeries(sub.t_s - sub.t_s[0], sub.matrix, sub.start_ns)
    reviewed = diagnose(offline_series, model, baseline=short_offline[0].baseline,
                        heartbeat_samples=10)
    alarms, _ = alarm_messages(reviewed.run)
    first = next(rec for _, rec in alarms if rec.level == 2)
    online = harness.status_values(raised[0])
    offline_values = dict(first.values)
    assert first.name == raised[0].name
    assert first.message.split(', +')[0] == raised[0].message.split(', +')[0]
    assert list(offline_values) == list(online)
    for key in ('incident', 'segment', 'segment_top_m', 'segment_bottom_m',
                'annulus_sensors_out', 'acknowledged'):
        assert offline_values[key] == online[key], key
    online_names = {s.name: set(harness.status_values(s)) for s in rig.watcher.diagnostics}
    offline_names = {rec.name: {k for k, _ in rec.values}
                     for _, recs in health_messages(reviewed, offline_series, 10.0, well, model)
                     for rec in recs}
    assert offline_names == online_names
    # The bag replayed again: /clock jumps back, both nodes start a new run, same verdict.
    n_before = len(rig.watcher.events())
    rig.start_play(bag, '--start', 700)

    def raised_again():
        return any(e[0] == 'raised' for e in rig.watcher.events()[n_before:])
    assert rig.watcher.spin_until(raised_again, 300.0, [rig.procs['observer'],
                                                        rig.procs['detector']]), rig.logs()
    again = rig.watcher.events()[n_before:]
    assert [e[2:4] for e in again if e[0] == 'raised'] == [('pack_off', 2)], again
    assert '/clock went backwards' in rig.logs()


def test_a_node_left_running_keeps_its_domain_claimed(tmp_path):
    """A session that dies leaves its node processes on the domain: nobody else may claim it.

    The node processes inherit the domain's lock (node_harness.start), so the
    domain stays claimed after the test's own lock is closed, until they end.
    """
    domain_id, lock = harness.claim_domain()
    proc = harness.start('play', [REPO / 'bags' / 'paper_packoff', '--wait-subscribers', 1,
                                  '--wait-s', 60], domain_id=domain_id,
                         log_path=tmp_path / 'play.log')
    try:
        lock.close()                                   # the session is gone; its node is not
        with pytest.raises(RuntimeError, match='no free ROS_DOMAIN_ID'):
            harness.claim_domain(domain_id, domain_id + 1)
    finally:
        harness.stop(proc, signal.SIGKILL)
    # (Not re-claimed here: under pytest-xdist another worker may take the freed id at once.)
