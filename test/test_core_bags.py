"""The core on simulated wells: the bundled paper bag and short incident runs.

Golden results (SPEC targets): on ``bags/paper_packoff`` (the paper's Sec. 4
run) three pack-off alarms, segments 1, 2, 3 in order, each raised within
60 s of the restriction starting, no other alarm (the flow change at
4200 s included), magnitude within 15 % of the simulator's noise-free
pressure drop at each peak. Short simulated runs of the other four incidents
(in memory, no bag I/O) are each raised and isolated as their own type.
"""

from pathlib import Path

import numpy as np
from packoff_monitor.core.detector_config import DetectorConfig
from packoff_monitor.core.pipeline import diagnose
import pytest

BAGS = Path(__file__).resolve().parent.parent / 'bags'

sim = pytest.importorskip('packoff_monitor.sim')


@pytest.fixture(scope='module')
def model(sweep_model):
    """Calibrated on the bundled fault-free flow sweep (or its scenario, simulated; conftest)."""
    assert min(sweep_model.calibration.r_squared.values()) > 0.99
    return sweep_model


@pytest.fixture(scope='module')
def paper(paper_diagnosis):
    """Diagnosis of bags/paper_packoff with the default tuning (conftest), and its truth."""
    return paper_diagnosis, sim.load_truth(BAGS / 'paper_packoff')


def test_paper_bag_three_packoffs_in_order(paper):
    """Exactly three alarms: pack_off in segments 1, 2, 3, each within 60 s of onset."""
    d, truth = paper
    raised = [e for e in d.events if e.event == 'raised']
    incidents = [i for i in truth.incidents if i.type == 'pack_off']
    expected = [('pack_off', 1), ('pack_off', 2), ('pack_off', 3)]
    assert [(e.incident, e.segment) for e in raised] == expected
    for e, inc in zip(raised, incidents):
        assert inc.segment == e.segment
        assert inc.start_s < e.t_s <= inc.start_s + 60.0
        assert inc.start_s <= e.onset_s < e.t_s
    # every alarm is cleared once the restriction is gone, before the next one
    cleared = [e for e in d.events if e.event == 'cleared']
    assert len(cleared) == 3
    for c, inc in zip(cleared, incidents):
        assert inc.end_s < c.t_s < inc.end_s + 300.0


def test_paper_bag_no_alarm_at_flow_change(paper):
    """The pump goes 1000 → 1100 L/min at 4200 s: confirmation is held, nothing raised."""
    d, _ = paper
    run = d.run
    sel = (run.t_s > 4150.0) & (run.t_s < 4700.0)
    assert set(run.level[sel]) == {'ok'}
    assert np.any(run.holding[sel])


def test_paper_bag_magnitude_at_peaks(paper):
    """F̂_po (eq. 15) within 15 % of the simulator's noise-free pressure drop at each peak."""
    d, truth = paper
    for inc in (i for i in truth.incidents if i.type == 'pack_off'):
        sel = (truth.t_s >= inc.start_s) & (truth.t_s < inc.end_s)
        k = np.flatnonzero(sel)[np.argmax(truth.packoff_pressure_drop_pa[sel])]
        t_peak, peak = truth.t_s[k], truth.packoff_pressure_drop_pa[k]
        j = np.searchsorted(d.run.t_s, t_peak)
        assert d.run.magnitude_pa[j] == pytest.approx(peak, rel=0.15), inc.name


def test_paper_bag_thresholds(paper):
    """Weibull thresholds above the χ² ones (estimates are filtered, not IID; paper Table 2)."""
    d, _ = paper
    b = d.baseline
    assert b.h_d > b.chi2_d and b.h_i > b.chi2_i
    assert b.chi2_d == pytest.approx(16.688, abs=1e-3)   # chi2.isf(1e-6, 4) / 2


SHORT = {
    'lost_circulation': {'depth_m': 800.0, 'loss_flow_l_min': 20.0},     # shallow, small
    'drillstring_washout': {'depth_m': 1500.0, 'leak_flow_l_min': 30.0},
    'gas_influx': {'depth_m': 2530.0, 'influx_kg_s': 0.03},
    'bit_nozzle_plugging': {'depth_m': 2530.0, 'plugged_area_fraction': 0.1},
}
START_S = 650.0


# Each simulated run takes seconds: lost circulation stands for the four in the fast lane,
# where test_core_detector.py::test_isolation_picks_each_column isolates each type's change.
SLOW_KINDS = ('bit_nozzle_plugging', 'drillstring_washout', 'gas_influx')


@pytest.mark.parametrize('kind', [pytest.param(k, marks=pytest.mark.slow) if k in SLOW_KINDS
                                  else k for k in sorted(SHORT)])
def test_short_incident_isolated_as_its_type(model, kind):
    """900 s at 1000 L/min, baseline 100-600 s, the incident ramps in from 650 s over 60 s."""
    raw = {'description': kind, 'well': 'paper_well.yaml', 'duration_s': 900.0,
           'sample_rate_hz': 10.0, 'seed': 11,
           'noise': {'relative_std': 0.001, 'reference_s': [100.0, 600.0]},
           'pump_flow_l_min': 1000.0, 'backpressure_pump_flow_l_min': 0.0,
           'choke': {'opening_pct': 50.0},
           'incidents': [dict(type=kind, start_s=START_S, ramp_s=60.0, hold_s=150.0,
                              release_s=30.0, **SHORT[kind])]}
    result = sim.simulate(sim.scenario_from_dict(raw, base_dir=BAGS))
    d = diagnose(result.series, model, baseline_interval_s=(100.0, 600.0))
    raised = [e for e in d.events if e.event == 'raised']
    assert [e.incident for e in raised] == [kind]
    assert START_S < raised[0].t_s < START_S + 60.0
    assert raised[0].segment is None


def _ops_run(model, pump, choke, incidents=()):
    raw = {'description': 'operational changes', 'well': 'paper_well.yaml',
           'duration_s': 1150.0, 'sample_rate_hz': 10.0, 'seed': 5,
           'noise': {'relative_std': 0.001, 'reference_s': [100.0, 600.0]},
           'pump_flow_l_min': pump, 'backpressure_pump_flow_l_min': 0.0, 'choke': choke,
           'incidents': list(incidents)}
    result = sim.simulate(sim.scenario_from_dict(raw, base_dir=BAGS))
    d = diagnose(result.series, model, baseline_interval_s=(100.0, 600.0))
    return [e for e in d.events if e.event == 'raised']


def test_pump_and_choke_moves_raise_nothing(model):
    """Pump 1000 → 1100 → 900 L/min and choke 50 → 45 → 55 % (known changes): no alarm."""
    pump = {'steps': [[0, 1000], [650, 1100], [880, 900]], 'ramp_s': 30.0}
    choke = {'opening_pct': {'steps': [[0, 50], [700, 45], [950, 55]], 'ramp_s': 5.0}}
    assert _ops_run(model, pump, choke) == []


# Slow. Fast lane: test_paper_bag_no_alarm_at_flow_change and the same on the core's model
# (a pump step raises nothing, a pack-off after it is raised in its segment):
#   test_core_detector.py::test_flow_step_is_not_an_alarm_and_incident_after_it_is
@pytest.mark.slow
def test_packoff_right_after_a_flow_change_is_raised(model):
    """A pack-off (2 bar, segment 2) starting 30 s after a pump ramp ends is still raised.

    Confirmation is held for ``settle_s`` = 90 s after the ramp (650-680 s), so the
    alarm comes at most ~90 + 10 s + the confirmation after the onset.
    """
    pump = {'steps': [[0, 1000], [650, 1100]], 'ramp_s': 30.0}
    inc = {'type': 'pack_off', 'depth_m': 1600.0, 'start_s': 710.0, 'ramp_s': 90.0,
           'hold_s': 200.0, 'release_s': 60.0, 'pressure_drop_pa': 2.0e5}
    raised = _ops_run(model, pump, {'opening_pct': 50.0}, [inc])
    assert [(e.incident, e.segment) for e in raised] == [('pack_off', 2)]
    assert 770.0 < raised[0].t_s < 800.0


def _standing_run(model, first, second, duration_s=1200.0):
    raw = {'description': 'an incident while an alarm stands', 'well': 'paper_well.yaml',
           'duration_s': duration_s, 'sample_rate_hz': 10.0, 'seed': 23,
           'noise': {'relative_std': 0.001, 'reference_s': [100.0, 600.0]},
           'pump_flow_l_min': 1000.0, 'backpressure_pump_flow_l_min': 0.0,
           'choke': {'opening_pct': 50.0}, 'incidents': [first, second]}
    result = sim.simulate(sim.scenario_from_dict(raw, base_dir=BAGS))
    return diagnose(result.series, model, baseline_interval_s=(100.0, 600.0))


STANDING = {'type': 'pack_off', 'depth_m': 2250.0, 'start_s': 650.0, 'ramp_s': 60.0,
            'hold_s': 3600.0, 'release_s': 60.0, 'pressure_drop_pa': 3.0e5}


# Slow (five simulated 20 min runs). Fast lane: the same on the core's model, a second
# pack-off raised in its own segment while the first stands,
#   test_core_detector.py::test_a_second_packoff_while_an_alarm_stands_is_raised
# and each type isolated alone, test_short_incident_isolated_as_its_type.
@pytest.mark.slow
@pytest.mark.parametrize('second,expected', [
    ({'type': 'pack_off', 'depth_m': 800.0, 'pressure_drop_pa': 3.0e5}, ('pack_off', 3)),
    ({**SHORT['drillstring_washout'], 'type': 'drillstring_washout'},
     ('drillstring_washout', None)),
    ({**SHORT['gas_influx'], 'type': 'gas_influx'}, ('gas_influx', None)),
    ({**SHORT['lost_circulation'], 'type': 'lost_circulation'}, ('lost_circulation', None)),
    ({**SHORT['bit_nozzle_plugging'], 'type': 'bit_nozzle_plugging'},
     ('bit_nozzle_plugging', None)),
])
def test_an_incident_while_an_alarm_stands_is_raised(model, second, expected):
    """A pack-off in segment 1 stands (never released); a second incident at 1000 s is raised.

    The standing alarm is anchored 30 s after it was raised; the second
    change is detected against that anchor, with the window, threshold and
    confirmation of a quiet state: raised within 75 s of its onset (the
    incidents ramp in over 60 s, as in test_short_incident_isolated_as_its_type),
    as its own type (and segment), and nothing else is raised or cleared.
    """
    d = _standing_run(model, STANDING, dict(start_s=1000.0, ramp_s=60.0, hold_s=3600.0,
                                            release_s=60.0, **second))
    raised = [e for e in d.events if e.event == 'raised']
    assert [(e.incident, e.segment) for e in raised] == [('pack_off', 1), expected]
    assert 1000.0 < raised[1].t_s < 1075.0
    # Nothing cleared or reclassified; each pack-off reports its peak when its growth stops.
    assert [e.event for e in d.events if e.event != 'peak'] == ['raised', 'raised']
    assert all(e.incident == 'pack_off' for e in d.events if e.event == 'peak')


@pytest.mark.slow   # fast lane: test_core_detector.py::test_a_standing_alarm_says_it_is_steady
def test_a_standing_alarm_says_when_it_is_steady(model):
    """An alarm with no further change for steady_after_s says so in its message.

    The simulated pack-off's estimates still wander by a few per cent for
    minutes after its ramp (taken as growth, which restarts the count), so
    the message is looked for 10 min after the last such move could be.
    """
    config = DetectorConfig(steady_after_s=300.0)
    raw = {'description': 'standing pack-off', 'well': 'paper_well.yaml',
           'duration_s': 1700.0, 'sample_rate_hz': 10.0, 'seed': 24,
           'noise': {'relative_std': 0.001, 'reference_s': [100.0, 600.0]},
           'pump_flow_l_min': 1000.0, 'backpressure_pump_flow_l_min': 0.0,
           'choke': {'opening_pct': 50.0}, 'incidents': [STANDING]}
    series = sim.simulate(sim.scenario_from_dict(raw, base_dir=BAGS)).series
    d = diagnose(series, model, detector_config=config, baseline_interval_s=(100.0, 600.0),
                 heartbeat_samples=10)
    msgs = {round(o.t_s): o.message for o in d.run.outputs if o.level == 'error'}
    early = [m for t, m in msgs.items() if t < 1000]
    late = [m for t, m in msgs.items() if t > 1650]
    assert early and not any('steady for' in m for m in early)
    assert late and all('steady for' in m and 're-learn the baseline' in m for m in late)
