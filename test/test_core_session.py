"""DetectorSession: what the detector node does beyond plumbing, tested without DDS.

Data come from the core's own model (:mod:`packoff_monitor.core.synthetic`) at 0.1 %
noise: a fault-free stretch and a +2 bar pack-off in segment 2 starting at 150 s.
"""

import json

import numpy as np
from packoff_monitor.core.baseline import Baseline, learn_baseline
from packoff_monitor.core.detector import Detector, DetectorConfig
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver, EstimateSeries, ObserverConfig
from packoff_monitor.core.session import changes_alarm, DetectorSession, SessionSettings
from packoff_monitor.core.synthetic import example_calibration, paper_well, synthetic_series
import pytest

SEED = 4321
L_MIN = 1.0e-3 / 60.0
Q0 = 1000 * L_MIN
START = 1.7e9            # the observer run's start time, s since the epoch

#: The synthetic series satisfy eq. (1e-1h) at q_b = q_p at every sample: pressures
#: that step without the volume a real well would need to compress. The observer's
#: local flows (``local_flow``) read such steps as storage, so they are off here; the
#: simulator's bags (test_core_bags) run the default observer.
SYNTHETIC = ObserverConfig(local_flow=False)


@pytest.fixture(scope='module')
def model():
    """Return the paper well's model with the example calibration."""
    well = paper_well()
    return HydraulicsModel(well, example_calibration(well))


@pytest.fixture(scope='module')
def packoff(model):
    """300 s: fault-free to 150 s, then a pack-off in segment 2 ramping to +2 bar in 30 s.

    The observer's estimates are valid from 60 s on.
    """
    t = np.arange(0.0, 300.0, 0.1)
    th = np.ones((len(t), len(model.terms)))
    env = np.clip((t - 150.0) / 30.0, 0, 1)
    f = model.friction_pa(Q0)
    th[:, 4] += 2.0e5 * env / f[4]
    th[:, 2] += 2.0e5 * env / f[2]
    return AdaptiveObserver(model, SYNTHETIC).run(synthetic_series(model, t, Q0, th, seed=SEED))


@pytest.fixture(scope='module')
def baseline(model, packoff):
    """Learned over 20-140 s of the pack-off series (fault-free there)."""
    return learn_baseline(packoff, 20.0, 140.0, model=model)


def _feed(session, est, start_time_s=START, begin_s=0.0, end_s=np.inf):
    """Feed the estimates with begin_s <= t < end_s; return every emitted output."""
    outs = []
    for k in np.flatnonzero((est.t_s >= begin_s) & (est.t_s < end_s)):
        outs += [e.output for e in session.on_estimate(est.estimate(k), start_time_s)]
    return outs


def _log(path):
    """Return the event log's readable records."""
    out = []
    for line in path.read_text().splitlines() if path.exists() else []:
        try:
            out.append(json.loads(line))
        except ValueError:
            pass
    return out


def _raised_record(incident='pack_off', segment=2, start_time_s=START):
    return {'event': 'raised', 't_s': 165.0, 'onset_s': 155.0, 'incident': incident,
            'segment': segment, 'segment_top_m': 1230.0, 'segment_bottom_m': 1980.0,
            'magnitude_pa': 1.5e5, 'incident_message': 'PACK-OFF in annulus segment 2',
            'start_time_s': start_time_s}


def test_learns_on_start_saves_and_diagnoses_as_the_review(model, packoff, tmp_path):
    """Learning on start: learned as learn_baseline does, saved, then the review's events."""
    path = tmp_path / 'baseline.yaml'
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        learn_on_start=True, learn_interval_s=(20.0, 140.0), baseline_file=path))
    assert s.learning and s.output.message == 'No estimates received yet'
    outs = _feed(s, packoff, end_s=140.0)
    assert all(o.learning and o.level == 'ok' for o in outs) and not path.exists()
    outs = _feed(s, packoff, begin_s=140.0)
    assert path.exists() and not s.learning
    offline = learn_baseline(packoff, 20.0, 140.0, model=model)
    assert Baseline.load(path).h_d == pytest.approx(offline.h_d, rel=1e-9)
    run = Detector(model, DetectorConfig(), offline).run(packoff)
    want = [(e.event, e.t_s, e.incident, e.segment) for e in run.events]
    got = [(o.event, o.t_s, o.incident, o.segment) for o in outs if o.event]
    assert got == want and want[0][:1] == ('raised',) and want[0][2:] == ('pack_off', 2)


def test_learning_on_start_counts_from_the_run_when_the_first_estimates_are_missed(
        model, packoff):
    """A detector that missed the run's first 5 s learns over the review's interval.

    One that joins the run after the interval's start counts from its first estimate.
    """
    cfg = DetectorConfig()
    offline = learn_baseline(packoff, 20.0, 140.0, model=model)
    run = Detector(model, cfg, offline).run(packoff)
    want = [(e.event, e.incident, e.segment) for e in run.events]
    s = DetectorSession(model, cfg, SessionSettings(learn_on_start=True,
                                                    learn_interval_s=(20.0, 140.0)))
    outs = _feed(s, packoff, begin_s=5.0)
    assert s.learn_origin_s() == 0.0
    assert s.baseline_source.startswith('learned over 20-140 s of the run')
    assert s.detector.baseline.h_d == pytest.approx(offline.h_d, rel=1e-9)
    assert s.detector.baseline.start_s == pytest.approx(offline.start_s)
    got = [(o.event, o.incident, o.segment) for o in outs if o.event]
    assert got == want
    assert abs(outs[[o.event for o in outs].index('raised')].t_s - run.events[0].t_s) < 1e-9
    late = DetectorSession(model, cfg, SessionSettings(learn_on_start=True,
                                                       learn_interval_s=(20.0, 100.0)))
    _feed(late, packoff, begin_s=30.0)
    assert late.learn_origin_s() == pytest.approx(30.0)
    assert late.detector.baseline.h_d == pytest.approx(
        learn_baseline(packoff, 50.0, 130.0, model=model).h_d, rel=1e-9)


def test_restarted_session_says_the_open_alarm_at_once_and_re_raises(
        model, packoff, baseline, tmp_path):
    """An alarm raised and not cleared in the log: WARN before any estimate, then re-raised."""
    bfile, log = tmp_path / 'baseline.yaml', tmp_path / 'events.jsonl'
    baseline.save(bfile)
    log.write_text(json.dumps(_raised_record()) + '\n{"event": "rai\n')    # a cut last line
    lines = []
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        baseline_file=bfile, event_log_file=log), log=lambda lv, text: lines.append(text),
        clock=lambda: 42.0)
    out = s.output
    assert (out.level, out.incident, out.segment) == ('warn', 'pack_off', 2)
    assert 'restarted' in out.message and out.onset_s == 155.0
    assert any('line 2 unreadable' in x for x in lines)
    assert any('was active' in x for x in lines)
    outs = _feed(s, packoff, begin_s=250.0, end_s=262.0)
    raised = [o for o in outs if o.event == 'raised']
    assert len(raised) == 1 and raised[0].t_s <= 250.0 + 10.0 + 0.05
    assert (raised[0].incident, raised[0].segment, raised[0].onset_s) == ('pack_off', 2, 155.0)
    assert [r['event'] for r in _log(log)] == ['raised', 'raised']
    assert _log(log)[-1]['logged_ros_time_s'] == 42.0
    assert any('first estimate after the restart at t = 250.0 s' in x for x in lines)


def test_an_alarm_whose_last_event_is_its_peak_is_restored(model, packoff, baseline, tmp_path):
    """A ``peak`` event belongs to the standing alarm: a log ending in one restores it."""
    bfile, log = tmp_path / 'baseline.yaml', tmp_path / 'events.jsonl'
    baseline.save(bfile)
    peak = {**_raised_record(), 'event': 'peak', 't_s': 240.0, 'magnitude_pa': 2.0e5}
    log.write_text(json.dumps(_raised_record()) + '\n' + json.dumps(peak) + '\n')
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        baseline_file=bfile, event_log_file=log))
    assert (s.output.level, s.output.incident, s.output.segment) == ('warn', 'pack_off', 2)
    assert s.detector.restoring


def test_restored_alarm_clears_on_fault_free_data(model, packoff, baseline, tmp_path):
    """The restored alarm is cleared (and logged so) when the first full window is quiet."""
    bfile, log = tmp_path / 'baseline.yaml', tmp_path / 'events.jsonl'
    baseline.save(bfile)
    log.write_text(json.dumps(_raised_record()) + '\n')
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        baseline_file=bfile, event_log_file=log))
    outs = _feed(s, packoff, begin_s=80.0, end_s=100.0)     # valid from 60 s on
    assert [o.event for o in outs if o.event] == ['cleared']
    assert [r['event'] for r in _log(log)] == ['raised', 'cleared']
    assert s.output.level == 'ok'


@pytest.mark.parametrize('records', [
    [_raised_record(start_time_s=START - 3600.0)],                           # another run
    [_raised_record(), {**_raised_record(), 'event': 'cleared'}],            # closed
])
def test_no_restore_of_another_run_or_a_closed_alarm(model, packoff, baseline, tmp_path,
                                                     records):
    bfile, log = tmp_path / 'baseline.yaml', tmp_path / 'events.jsonl'
    baseline.save(bfile)
    log.write_text(''.join(json.dumps(r) + '\n' for r in records))
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        baseline_file=bfile, event_log_file=log))
    outs = _feed(s, packoff, begin_s=20.0, end_s=40.0)
    assert not s.detector.restoring
    assert all(o.level == 'ok' and o.event is None for o in outs)


def test_new_run_resets_the_detection_state(model, packoff, baseline, tmp_path):
    """The observer's start time changes (a new run): the alarm in force is dropped."""
    bfile = tmp_path / 'baseline.yaml'
    baseline.save(bfile)
    lines = []
    s = DetectorSession(model, DetectorConfig(), SessionSettings(baseline_file=bfile),
                        log=lambda lv, text: lines.append(text))
    _feed(s, packoff, end_s=250.0)
    assert s.output.level == 'error' and s.detector.alarm_active
    out = _feed(s, packoff, start_time_s=START + 1000.0, begin_s=0.0, end_s=1.0)[-1]
    assert out.level == 'ok' and not s.detector.alarm_active
    assert s.detector.baseline is not None
    assert any('new run' in x for x in lines)


def test_learning_on_request_goes_on_detecting_and_an_alarm_voids_it(
        model, packoff, baseline, tmp_path):
    bfile, log = tmp_path / 'baseline.yaml', tmp_path / 'events.jsonl'
    baseline.save(bfile)
    saved = bfile.read_text()
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        learn_duration_s=250.0, baseline_file=bfile, event_log_file=log))
    reply = s.request_learning()
    assert reply.success and 'first estimate' in reply.message
    assert 'detection goes on' in reply.message
    outs = _feed(s, packoff)
    assert [(o.event, o.incident, o.segment) for o in outs if o.event] == [
        ('raised', 'pack_off', 2)]
    assert 'not fault-free' in s.baseline_error and bfile.read_text() == saved
    assert s.baseline_status()[0] == 'warn'
    rec = [r for r in _log(log) if r['event'] == 'learn_baseline']
    assert len(rec) == 1 and rec[0]['accepted'] and rec[0]['t_s'] is None


def test_learning_on_request_fault_free_replaces_the_baseline(model, packoff, baseline,
                                                              tmp_path):
    bfile = tmp_path / 'baseline.yaml'
    baseline.save(bfile)
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        learn_duration_s=60.0, baseline_file=bfile))
    _feed(s, packoff, end_s=80.0)
    reply = s.request_learning()
    assert reply.success and 'learning from t = 79.9 s' in reply.message
    assert s.learning and 'learning a new one' in s.baseline_text()
    _feed(s, packoff, begin_s=80.0, end_s=145.0)
    assert not s.learning and s.baseline_error == ''
    assert 'learned from t = 80 s' in s.baseline_source
    assert Baseline.load(bfile).start_s == pytest.approx(80.0)


def test_acknowledge_requests_are_logged_with_their_time(model, packoff, baseline, tmp_path):
    bfile, log = tmp_path / 'baseline.yaml', tmp_path / 'events.jsonl'
    baseline.save(bfile)
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        baseline_file=bfile, event_log_file=log), clock=lambda: 7.0)
    _feed(s, packoff, end_s=100.0)
    reply = s.acknowledge()
    assert not reply.success and reply.message == 'no active alarm' and not s.acknowledged
    _feed(s, packoff, begin_s=100.0, end_s=250.0)
    reply = s.acknowledge()
    assert reply.success and 'PACK-OFF' in reply.message and s.acknowledged
    acks = [r for r in _log(log) if r['event'] == 'acknowledged']
    assert [(r['accepted'], r['t_s']) for r in acks] == [(False, 99.9), (True, 249.9)]
    assert acks[1]['incident'] == 'pack_off' and acks[1]['logged_ros_time_s'] == 7.0


def test_learning_on_start_over_an_incident_is_refused(model, packoff, tmp_path):
    """Without a baseline no alarm can void it: the review's check refuses the interval.

    60-260 s holds the pack-off that starts at 150 s; before the check the rig took
    it as fault-free and never raised the pack-off.
    """
    s = DetectorSession(model, DetectorConfig(), SessionSettings(
        learn_on_start=True, learn_interval_s=(60.0, 260.0),
        baseline_file=tmp_path / 'baseline.yaml'))
    _feed(s, packoff)
    assert s.detector.baseline is None
    assert s.baseline_error.startswith('baseline refused: ')
    assert s.baseline_status()[0] == 'error'
    assert not (tmp_path / 'baseline.yaml').exists()
    # the same session with a fault-free interval learns and uses it
    ok = DetectorSession(model, DetectorConfig(), SessionSettings(
        learn_on_start=True, learn_interval_s=(20.0, 140.0)))
    outs = _feed(ok, packoff)
    assert ok.detector.baseline is not None and ok.baseline_error == ''
    assert [(o.event, o.incident) for o in outs if o.event] == [('raised', 'pack_off')]


def _stream(packoff):
    """Two observer runs of the pack-off series, some estimates spoilt: (estimates, starts).

    A few estimates are invalid or NaN after the warm-up, some at the ends of blocks.
    """
    rng = np.random.default_rng(SEED)
    values = np.concatenate([packoff.values, packoff.values])
    valid = np.concatenate([packoff.valid, packoff.valid])
    n = len(packoff)
    bad = rng.choice(np.arange(600, 2 * n), size=40, replace=False)
    valid[bad[:20]] = False
    values[bad[20:], 0] = np.nan
    est = EstimateSeries(np.concatenate([packoff.t_s, packoff.t_s]), values, packoff.labels,
                         valid)
    return est, np.where(np.arange(2 * n) < n, START, START + 1000.0)


def _session(model, tmp_path, name):
    """Start a session learning on start (20-140 s), its own baseline file and event log."""
    return DetectorSession(model, DetectorConfig(), SessionSettings(
        learn_on_start=True, learn_interval_s=(20.0, 140.0), learn_duration_s=60.0,
        baseline_file=tmp_path / f'{name}.yaml', event_log_file=tmp_path / f'{name}.jsonl'))


#: What the operator does between two estimates (index of the next estimate): acknowledge
#: the pack-off of the first run, learn a baseline in the second (90-150 s, then used).
_REQUESTS = {2000: 'acknowledge', 3900: 'request_learning'}


def _published(session, out, seen):
    """Record what a node publishes with an output: the output and the alarm's state."""
    seen.append((repr(out), session.acknowledged, session.last_event))


def test_blocks_of_estimates_give_the_loop_of_one_at_a_time(model, packoff, tmp_path):
    """on_estimates over blocks of random sizes: on_estimate's outputs, events and log lines.

    Across learning on start (its catch-up), an alarm raised and acknowledged, a new
    observer run (reset), learning on request (started and refused), invalid and NaN
    estimates; the state a node publishes with each change is the loop's too.
    """
    est, starts = _stream(packoff)
    n = len(est)
    loop = _session(model, tmp_path, 'loop')
    rows, seen = [], []
    for k in range(n):
        if k in _REQUESTS:
            getattr(loop, _REQUESTS[k])()
        before = loop.output
        outs = loop.on_estimate(est.estimate(k), float(starts[k]))
        for e in outs:
            if changes_alarm(e.output, before):
                _published(loop, e.output, seen)
            before = e.output
        o = outs[-1].output
        rows.append((o.level, o.incident, o.segment or 0, o.magnitude_pa))
    events = (tmp_path / 'loop.jsonl').read_text().splitlines()
    assert [json.loads(x)['event'] for x in events] == [
        'raised', 'acknowledged', 'learn_baseline', 'raised']
    assert 'learned from t = 90 s' in loop.baseline_source
    rng = np.random.default_rng(SEED + 1)
    for trial in range(2):
        sizes = rng.integers(1, 13 if trial == 0 else 60, size=n)
        cuts = set(np.cumsum(sizes).tolist()) | set(_REQUESTS) | {n // 2}
        cuts = sorted(c for c in cuts if c < n) + [n]
        name = f'blocks{trial}'
        s = _session(model, tmp_path, name)
        got_rows, got_seen = [], []
        a = 0
        for z in cuts:
            if a in _REQUESTS:
                getattr(s, _REQUESTS[a])()
            out = s.on_estimates(est.between(a, z), float(starts[a]),
                                 emit=lambda e: _published(s, e.output, got_seen))
            assert len(out.t_s) == z - a
            got_rows += zip(out.level.tolist(), out.incident.tolist(), out.segment.tolist(),
                            out.magnitude_pa.tolist())
            a = z
        assert got_seen == seen
        assert len(got_rows) == len(rows)
        for k, (x, y) in enumerate(zip(got_rows, rows)):
            assert x[:3] == y[:3] and (x[3] == y[3] or (np.isnan(x[3]) and y[3] is None)), k
        assert (tmp_path / f'{name}.jsonl').read_text().splitlines() == events
        assert (tmp_path / f'{name}.yaml').read_text() == (tmp_path / 'loop.yaml').read_text()
        assert repr(s.output) == repr(loop.output) and s.last_t_s == loop.last_t_s
        assert (s.acknowledged, s.last_event, s.baseline_error) == (
            loop.acknowledged, loop.last_event, loop.baseline_error)
