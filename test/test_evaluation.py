"""The evaluation suite's quick subset: headline properties of the diagnosis.

``bench/evaluate.py --quick`` runs the same subset. On the paper well
(noise 0.001): an abrupt 2 bar pack-off in segment 2, an incipient 1 bar
pack-off in segment 3 (300 s build-up), an abrupt 50 L/min lost circulation,
and 2 h of fault-free drilling with two connections (pump to 0 and back), a
pump rate step and a choke move. The bounds below are what the product is
required to meet; the measured values at the time of writing are in the
comments (docs/evaluation.md holds the full suite).

Simulating and diagnosing the suite takes more than a minute (4 h of
simulated data), so the tests on it are ``slow``: ``make test`` runs them,
``make test-fast`` does not. Each names the faster tests that hold its
property in the fast lane.
"""

import importlib.util
import math
from pathlib import Path

from packoff_monitor.well import load_well
from packoff_testbed import evaluation as ev
import pytest

REPO = Path(__file__).resolve().parent.parent

#: Confirmation delay bounds from the incident's start, s.
ABRUPT_DELAY_S = 30.0         # measured 15 s
INCIPIENT_DELAY_S = 90.0      # measured 30 s (300 s build-up of 1 bar)


@pytest.fixture(scope='module')
def suite():
    """Evaluate the quick suite once."""
    wells = {'paper': load_well(REPO / 'bags' / 'paper_well.yaml')}
    return ev.evaluate_suite(wells, quick=True)


def _outcome(suite, name, method='glrt'):
    hits = [o for o in suite.outcomes if o.name == name and o.method == method]
    assert len(hits) == 1, name
    return hits[0]


@pytest.mark.slow   # fast lane: test_quick_suite_specs (the same runs, from their scenarios)
def test_quick_suite_content(suite):
    """Two pack-offs (abrupt, incipient), one lost circulation, a 2 h nominal run."""
    kinds = sorted((o.incident, o.onset) for o in suite.outcomes if o.method == 'glrt')
    assert kinds == [('lost_circulation', 'abrupt'), ('pack_off', 'abrupt'),
                     ('pack_off', 'incipient')]
    nominal = [r for r in suite.runs if r.spec.kind == 'nominal']
    assert len(nominal) == 1 and nominal[0].duration_s >= 2 * 3600 - 1
    pump = [p[1] for p in nominal[0].spec.raw['pump_flow_l_min']]
    assert 0.0 in pump                                      # a pump stop and start
    assert len({u for _, u in nominal[0].spec.raw['choke']['opening_pct']}) > 1


def test_quick_suite_specs():
    """The quick subset's runs, as scenarios: the three incidents and 2 h of operations."""
    wells = {'paper': load_well(REPO / 'bags' / 'paper_well.yaml')}
    specs = ev.build_suite(wells, quick=True)
    incidents = [(i['type'], i['name']) for s in specs for i in s.raw['incidents']]
    assert incidents == [('pack_off', 'pack_off_2bar_abrupt'),
                         ('pack_off', 'pack_off_1bar_incipient'),
                         ('lost_circulation', 'lost_circulation_50_abrupt')]
    nominal = [s for s in specs if s.kind == 'nominal']
    assert len(nominal) == 1 and nominal[0].raw['duration_s'] >= 2 * 3600
    assert not nominal[0].raw['incidents']
    pump = [p[1] for p in nominal[0].raw['pump_flow_l_min']]
    assert 0.0 in pump                                      # a pump stop and start
    assert len({u for _, u in nominal[0].raw['choke']['opening_pct']}) > 1


@pytest.mark.slow   # fast lane: test_core_bags.py::test_paper_bag_three_packoffs_in_order and
#                     ::test_paper_bag_magnitude_at_peaks (raised within 60 s, segment, size)
def test_glrt_detects_abrupt_packoff_in_right_segment(suite):
    """2 bar abrupt pack-off: confirmed within 30 s, pack-off, segment 2."""
    o = _outcome(suite, 'pack_off_2bar_abrupt')
    assert o.detected and o.delay_s <= ABRUPT_DELAY_S
    assert o.isolated and o.segment_ok and o.reported == 'pack_off/2'
    assert abs(o.magnitude_rel_err) < 0.15                   # measured -1 %


@pytest.mark.slow   # fast lane: test_core_detector.py::test_packoff_detected_localised_and_sized
#                     (+1 bar ramping in over 60 s) and the paper bag's (90-120 s build-ups)
def test_glrt_detects_incipient_packoff(suite):
    """1 bar pack-off building up over 300 s: confirmed within 90 s."""
    o = _outcome(suite, 'pack_off_1bar_incipient')
    assert o.detected and o.delay_s <= INCIPIENT_DELAY_S


@pytest.mark.slow   # fast lane: test_core_detector.py::test_packoff_detected_localised_and_sized
#                     and test_core_bags.py::test_packoff_right_after_a_flow_change_is_raised
def test_glrt_isolates_incipient_packoff_in_right_segment(suite):
    """The incipient pack-off is reported as a pack-off in segment 3.

    The core once isolated this one as bit nozzle plugging: its first 10 s above
    threshold came before θ̂_a had moved significantly, and votes were taken
    on every sample. Isolation now votes only when an incident is plausible.
    """
    o = _outcome(suite, 'pack_off_1bar_incipient')
    assert o.isolated and o.segment_ok


@pytest.mark.slow   # fast lane: test_core_bags.py::test_short_incident_isolated_as_its_type
def test_glrt_isolates_lost_circulation(suite):
    """50 L/min lost circulation: confirmed within 30 s as lost circulation."""
    o = _outcome(suite, 'lost_circulation_50_abrupt')
    assert o.detected and o.delay_s <= 30.0 and o.isolated


@pytest.mark.slow   # fast lane: test_core_bags.py::test_pump_and_choke_moves_raise_nothing,
#                     ::test_paper_bag_no_alarm_at_flow_change, test_core_detector.py::
#                     test_no_chattering_one_alarm_for_an_interrupted_packoff
def test_no_false_alarm(suite):
    """No confirmed GLRT alarm on the nominal run, nor outside incidents; ISA-18.2 met."""
    s = ev.summarize(suite)['glrt']
    assert s['nominal_alarms'] == 0
    assert s['incident_run_false_alarms'] == 0
    assert s['chattering_all'] == 0 and s['max_alarms_per_incident'] == 1


@pytest.mark.slow   # a comparison of methods on the suite: only here and in bench/evaluate.py
def test_pump_pressure_band_against_the_glrt_on_the_small_packoff(suite):
    """Tuned to the GLRT's false-alarm rate, the band is about as early on the 1 bar one.

    Measured 34.0 s for the band, 38.1 s for the GLRT, which waits for half a
    confirmation of samples that fit an incident before it raises
    (``raise_explained``; 30 s without) and names the pack-off and its segment,
    which the band cannot.
    """
    s = ev.summarize(suite)
    assert s['pump_pressure_band']['nominal_alarms'] <= s['glrt']['nominal_alarms']
    glrt = _outcome(suite, 'pack_off_1bar_incipient')
    band = _outcome(suite, 'pack_off_1bar_incipient', 'pump_pressure_band')
    assert glrt.detected and glrt.isolated and glrt.segment_ok
    assert (not band.detected) or glrt.delay_s < 1.25 * band.delay_s


@pytest.mark.slow   # fast lane: test_core_detector.py::test_baseline_thresholds and
#                     test_core_bags.py::test_paper_bag_thresholds (Weibull h above the χ² one)
def test_chi2_thresholds_alarm_on_fault_free_data(suite):
    """With χ² instead of Weibull thresholds the GLRT alarms without an incident."""
    s = ev.summarize(suite)
    assert s['glrt_chi2']['nominal_alarms'] + s['glrt_chi2']['incident_run_false_alarms'] >= 1


@pytest.mark.slow   # needs an evaluated suite; bench/evaluate.py --quick writes the same report
def test_report_written(suite, tmp_path):
    """The bench script writes the report and the delay figure from the suite."""
    spec = importlib.util.spec_from_file_location('evaluate', REPO / 'bench' / 'evaluate.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    summary = ev.summarize(suite)
    mod.plot_delay(suite, tmp_path / 'evaluation_delay.png')
    mod.write_markdown(suite, summary, [ev.core_cost(4, 10.0, duration_s=150.0)],
                       tmp_path / 'evaluation.md', command='python bench/evaluate.py --quick',
                       wall_s=1.0, quick=True)
    text = (tmp_path / 'evaluation.md').read_text(encoding='utf-8')
    assert '## Headline' in text and 'python bench/evaluate.py --quick' in text
    for name in ev.METHOD_NAMES.values():
        assert name in text
    assert (tmp_path / 'evaluation_delay.png').stat().st_size > 1000
    assert math.isfinite(summary['glrt']['median_delay_s'])


def test_the_report_repeats_the_test_seeds_headline_from_their_page(tmp_path):
    """evaluation.md carries the random suite's test-seed tables when their page is beside it."""
    spec = importlib.util.spec_from_file_location('evaluate', REPO / 'bench' / 'evaluate.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod._random_suite_section(tmp_path) == []
    (tmp_path / mod.RANDOM_TEST_PAGE).write_text(
        '# Random suite\n\n`python bench/evaluate.py --suite random --seeds test`: 6 min.\n\n'
        '## Wells\n\n- r7301\n\n## Headline\n\n| a |\n|---|\n| 6 |\n\n'
        '## By incident type (the product)\n\n| pack_off | 71/72 |\n\n## Runs\n\n| r |\n',
        encoding='utf-8')
    text = '\n'.join(mod._random_suite_section(tmp_path))
    assert '--seeds test`: 6 min.' in text and '### Headline' in text and '| 6 |' in text
    assert '### By incident type' in text and '| pack_off | 71/72 |' in text
    assert '- r7301' not in text and '## Runs' not in text


def test_an_alarm_raised_on_top_of_another_is_scored_as_its_own():
    """Raised A, B raised on top, reclassified, cleared: two alarms, both ended by the clear."""
    from dataclasses import replace

    from packoff_monitor.core.outputs import idle_output

    base = idle_output('x', 0.0)

    def event(kind, t, incident, segment=None):
        return replace(base, t_s=t, onset_s=t - 10.0, event=kind, incident=incident,
                       segment=segment)

    events = [event('raised', 100.0, 'pack_off', 1), event('raised', 300.0, 'gas_influx'),
              event('reclassified', 320.0, 'lost_circulation'),
              event('cleared', 500.0, 'none'), event('raised', 700.0, 'drillstring_washout')]
    alarms = ev.alarms_from_events(events)
    assert [(a.raised_s, a.incident, a.segment, a.cleared_s) for a in alarms] == [
        (100.0, 'pack_off', 1, 500.0), (300.0, 'gas_influx', None, 500.0),
        (700.0, 'drillstring_washout', None, math.inf)]


def test_a_raise_on_top_is_not_chattering_a_raise_soon_after_a_clear_is():
    """Chattering counts raises within 60 s after the previous clear, not raises on top."""
    on_top = [ev.Alarm(100.0, 90.0, 500.0), ev.Alarm(300.0, 290.0, 500.0)]
    assert ev.isa_counts(on_top)['chattering'] == 0
    soon = on_top + [ev.Alarm(530.0, 520.0, 900.0), ev.Alarm(1000.0, 990.0, math.inf)]
    assert ev.isa_counts(soon)['chattering'] == 1
