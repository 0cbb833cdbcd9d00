"""Issue 13, problems 1 and 2: baselines a reviewer can trust, baselines from elsewhere.

Also the screen's spike test at a topic's own rate (problem 6) and the report's
first panels. Bags: a 12 min simulated run of the paper well with a 3 bar
pack-off in segment 2 from 480 s (the same as test_review_fleet.py) and a
10 min fault-free run of the same well, written as real MCAP bags.
"""

import json
from pathlib import Path

import numpy as np
from packoff_monitor.bag.write import write_rig_bag
from packoff_testbed.tools import run_tool
import pytest
from test_review_fleet import simulated, WELL

pytestmark = pytest.mark.subprocess


@pytest.fixture(scope='module')
def bags(tmp_path_factory):
    """Return (incident bag, fault-free bag, incident series)."""
    root = tmp_path_factory.mktemp('baseline')
    s = simulated()
    incident = write_rig_bag(root / 'incident', s)
    clean = write_rig_bag(root / 'clean', simulated(duration_s=600.0, packoff=False, seed=5))
    return incident, clean, s


@pytest.fixture(scope='module')
def model(calibration):
    from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
    from packoff_monitor.well import load_well

    well = load_well(WELL)
    return well, HydraulicsModel(well, Calibration.load(calibration, well=well))


@pytest.fixture(scope='module')
def estimates(bags, model):
    from packoff_monitor.core.observer import ObserverConfig
    from packoff_monitor.core.pipeline import screen_and_estimate

    est, _, _ = screen_and_estimate(bags[2], model[1], ObserverConfig())
    return est


def test_check_refuses_an_interval_that_holds_a_change(estimates):
    """Halves of a quiet interval agree; an interval over the pack-off's onset does not."""
    from packoff_monitor.core.baseline_check import check_baseline

    quiet = check_baseline(estimates, 60.0, 420.0)
    assert quiet.level == 'warn' and quiet.usable, quiet
    assert quiet.warnings == (quiet.reason,) and 'shorter than 35 min' in quiet.reason
    over = check_baseline(estimates, 300.0, 700.0)
    assert over.level == 'refuse' and 'holds a change' in over.reason, over
    assert over.held_over_h >= 10.0 and '\n' not in over.reason
    inside = check_baseline(estimates, 545.0, 720.0, min_s=60.0)   # a bag starting in it
    assert inside.level in ('warn', 'refuse') and any(
        'theta_a2' in w and 'far from the 1' in w for w in inside.warnings), inside
    short = check_baseline(estimates, 60.0, 230.0)
    assert short.level == 'refuse' and 'shorter than the 3 min' in short.reason
    assert short.warnings == (short.reason,)


def test_auto_picks_the_quiet_stretch_before_the_packoff(estimates):
    from packoff_monitor.core.baseline_check import quiet_stretches

    (start, end), *_ = quiet_stretches(estimates)
    assert start >= 60.0 and 360.0 <= end <= 480.0, (start, end)


def test_review_refuses_a_baseline_over_a_packoff(calibration, bags, tmp_path):
    """Today: exit 0 and a wrong diagnosis (issue 13: 'bit nozzle plugging')."""
    proc = run_tool('review', bags[0], '--well', WELL, '--calibration', calibration,
                    '--out', tmp_path, '--baseline', '300:700', '--quiet', '--no-plot',
                    '--no-bag')
    assert proc.returncode == 1 and 'Traceback' not in proc.stderr
    errors = [x for x in proc.stderr.splitlines() if ': error: ' in x]
    assert len(errors) == 1 and 'holds a change' in errors[0], proc.stderr
    assert '--baseline auto' in errors[0] and str(bags[0]) in errors[0]


def _review(bag, out, calibration, **kw):
    from packoff_monitor.review.job import review_one, ReviewOptions

    opts = ReviewOptions(well_path=str(WELL), calibration_path=str(calibration),
                         plot=False, write_bag=False, **kw)
    return review_one(str(bag), str(out), Path(bag).name, opts)


def _raised(result):
    return [(e['incident'], e['segment']) for e in result.events if e['event'] == 'raised']


def test_auto_baseline_reviews_the_incident(calibration, bags, tmp_path):
    r = _review(bags[0], tmp_path, calibration, baseline='auto')
    assert r.ok, r.error
    assert _raised(r) == [('pack_off', 2)]
    assert r.baseline['source'] == 'auto' and r.baseline['end_s'] <= 480.0
    head = json.loads((tmp_path / 'incident' / 'events.jsonl').read_text().splitlines()[0])
    assert head['baseline']['source'] == 'auto'
    assert any('shorter than 35 min' in w for w in head['warnings'])


def test_baseline_file_of_the_rig_detector(calibration, bags, model, tmp_path):
    """Today: 'bag lasts 720 s, shorter than the baseline interval', no --baseline-file."""
    from packoff_monitor.core.baseline import Baseline, learn_baseline
    from packoff_monitor.core.detector import DetectorConfig
    from packoff_monitor.core.observer import ObserverConfig
    from packoff_monitor.core.pipeline import screen_and_estimate
    from packoff_monitor.bag.series import read_rig_series

    clean = read_rig_series(bags[1], 4)
    est, _, _ = screen_and_estimate(clean, model[1], ObserverConfig())
    path = tmp_path / 'baseline.json'     # as the detector node persists it (Baseline.save)
    learn_baseline(est, 60.0, 590.0, DetectorConfig(), model=model[1]).save(path)
    proc = run_tool('review', bags[0], '--well', WELL, '--calibration', calibration,
                    '--out', tmp_path / 'o', '--baseline-file', path, '--quiet', '--no-plot',
                    '--no-bag')
    assert proc.returncode == 0, proc.stderr
    events = [json.loads(x) for x in
              (tmp_path / 'o' / 'incident' / 'events.jsonl').read_text().splitlines()]
    assert events[0]['baseline']['source'] == 'file'
    assert events[0]['baseline']['from'] == str(path)
    assert [(e['incident'], e['segment']) for e in events if e['event'] == 'raised'] == \
        [('pack_off', 2)]
    r = Baseline.load(path)
    assert r.n_samples == events[0]['baseline']['n_samples']


def test_baseline_bag_of_the_same_well(calibration, bags, tmp_path):
    from packoff_monitor.cli.review import main

    code = main([str(bags[0]), '--well', str(WELL), '--calibration', str(calibration),
                 '--out', str(tmp_path), '--baseline-bag', str(bags[1]), '--quiet',
                 '--no-plot', '--no-bag'])
    assert code == 0
    doc = json.loads((tmp_path / 'summary.json').read_text())
    (r,) = doc['results']
    assert r['baseline']['source'] == 'bag' and r['baseline']['from'] == str(bags[1])
    assert [(a['incident'], a['segment']) for a in r['alarms']] == [('pack_off', 2)]


# ------------------------------------------------------------------ the screen at 1 Hz

def test_spike_test_at_a_topics_own_rate():
    """A pressure logged at 1 Hz and sampled at 10 Hz: its readings are not spikes.

    Today the Hampel window of 31 samples holds 3 readings, its MAD is 0, and every
    step of the transmitter's noise above the 0.5 bar floor was held out.
    """
    from packoff_monitor.core.screen import InputScreen, SPIKE

    rng = np.random.default_rng(13)
    n = 6000
    t = np.arange(n) * 0.1
    m = np.tile([50e5, 10e5, 250e5, 0.0167, 0.0, 0.0167, 50.0, np.nan, 250e5, 200e5, 120e5,
                 30e5], (n, 1))
    m = m * (1 + 0.001 * rng.standard_normal(m.shape))
    m[:, 4] = 0.0
    readings = 250e5 * (1 + 0.001 * rng.standard_normal(n // 10))     # 0.25 bar noise
    readings[300] += 30e5                                              # one real spike
    m[:, 8] = np.repeat(readings, 10)                                  # held at 10 Hz
    _, _, reasons, _ = InputScreen(4).run(t, m)
    spikes = np.flatnonzero(reasons[:, 8] == SPIKE)
    assert list(spikes) == list(range(3000, 3010)), spikes      # the one spike, held
    stream = InputScreen(4)
    one = np.array([stream.update(t[k], m[k])[0][8] for k in range(n)])
    assert np.array_equal(np.isnan(one), reasons[:, 8] != 0)


# ------------------------------------------------------------------- the report's answer

def test_report_timeline_and_deviations(calibration, bags, model, tmp_path):
    """The first panels: the alarm with its segment, depths, peak and clock; 3 bar visible."""
    from packoff_monitor.review.figure import alarm_spans, friction_deviations

    well, m = model
    s = bags[2]
    dev = friction_deviations(m, well, s)
    name = 'segment 2 (1980-1230 m)'
    hold = (s.t_s >= 560.0) & (s.t_s <= 620.0)
    quiet = (s.t_s >= 100.0) & (s.t_s <= 400.0)
    assert abs(np.median(dev[name][hold]) - 3.0e5) < 0.6e5, np.median(dev[name][hold])
    for k, v in dev.items():
        assert abs(np.median(v[quiet])) < 0.3e5, (k, np.median(v[quiet]))
    from packoff_monitor.review.job import review_one, ReviewOptions
    opts = ReviewOptions(well_path=str(WELL), calibration_path=str(calibration),
                         baseline='60:420', plot=True, write_bag=False)
    r = review_one(str(bags[0]), str(tmp_path), 'plotted', opts)
    (span,) = alarm_spans(r.events, r.duration_s)
    assert span.incident == 'pack_off' and 'seg 2 (1980-1230 m)' in span.label
    assert 'peak +3.' in span.label and span.label.endswith('Z')
    assert (tmp_path / 'plotted' / 'report.png').stat().st_size > 100_000
