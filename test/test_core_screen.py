"""Input screening and monitoring with an annulus sensor out of use (core, no DDS)."""

from pathlib import Path

import numpy as np
from packoff_monitor.bag.series import read_rig_series
from packoff_monitor.core.baseline import Baseline, learn_baseline
from packoff_monitor.core.detector import Detector
from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver, Estimate
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.core.screen import (FROZEN, IMPLAUSIBLE, InputScreen, merged_groups,
                                         MISSING, ScreenConfig, SPIKE)
from packoff_monitor.rig import RigSample, RigSeries
from packoff_monitor.well import load_well
import pytest

REPO = Path(__file__).resolve().parent.parent
WELL = REPO / 'bags' / 'paper_well.yaml'
PP, PD, QP = 0, 2, 3
A1, A2, A3 = 7, 8, 9


@pytest.fixture(scope='module')
def model():
    """Well model calibrated on the bundled flow sweep."""
    well = load_well(WELL)
    sweep = read_rig_series(REPO / 'bags' / 'calibration_sweep', well.n_annulus)
    return HydraulicsModel(well, fit_calibration(sweep, well))


@pytest.fixture(scope='module')
def packoff_series():
    """Read the bundled three-pack-off bag (segments 1, 2, 3 at 2700, 3600, 4800 s)."""
    return read_rig_series(REPO / 'bags' / 'paper_packoff', 4)


def _rows(n, seed=1):
    rng = np.random.default_rng(seed)
    base = np.array([150e5, 10e5, 260e5, 1000 / 60e3, 0.0, 1000 / 60e3, 50.0,
                     250e5, 200e5, 130e5, 40e5])
    m = base * (1 + 0.001 * rng.standard_normal((n, len(base))))
    m[:, 4], m[:, 6] = 0.0, 50.0          # set points: exact repeats are normal
    return np.arange(n) * 0.1, m


def _faulty_rows():
    t, m = _rows(20000)
    m[5000, PP] += 30e5                   # one spike, +30 bar
    m[6000:6005, QP] *= 1.5               # a five-sample flow burst
    m[8000:, QP] *= 1.1                   # a real step: accepted after half a window
    m[9000:12000, A3] = m[9000, A3]       # annulus sensor 3 frozen for 300 s
    m[13000:13100, A2] = np.nan           # sensor 2 silent for 10 s
    m[14000:14200, A1] /= 1e5             # sensor 1 in bar for 20 s
    m[15000, PD] = np.inf
    return t, m


def test_stream_equals_batch_masks_and_events():
    """update() per row and run() on all rows mask the same values and say the same."""
    t, m = _faulty_rows()
    clean_b, out_b, reasons, ev_b = InputScreen(4).run(t, m)
    s = InputScreen(4)
    clean_s = np.empty_like(m)
    out_s = np.zeros(len(m), dtype=int)
    ev_s = []
    for k in range(len(m)):
        clean_s[k], out_s[k], ev = s.update(t[k], m[k])
        ev_s += ev
    np.testing.assert_array_equal(np.isnan(clean_b), np.isnan(clean_s))
    np.testing.assert_array_equal(np.nan_to_num(clean_b), np.nan_to_num(clean_s))
    np.testing.assert_array_equal(out_b, out_s)
    assert ev_b == ev_s
    # run() in two pieces continues the state exactly
    s2 = InputScreen(4)
    a = s2.run(t[:9500], m[:9500])
    b = s2.run(t[9500:], m[9500:])
    np.testing.assert_array_equal(np.concatenate([a[1], b[1]]), out_b)
    assert a[3] + b[3] == ev_b


def test_each_fault_is_masked_for_its_reason():
    """Spike, burst, frozen, missing, bar-for-Pa and inf: masked; a real step passes."""
    t, m = _faulty_rows()
    _, out, reasons, events = InputScreen(4).run(t, m)
    assert reasons[5000, PP] == SPIKE
    assert np.all(reasons[6000:6005, QP] == SPIKE)
    assert np.all(reasons[8020:, QP] == 0)                   # the step is the new level
    assert np.count_nonzero(reasons[8000:8020, QP]) <= 16
    assert reasons[9100, A3] == FROZEN and reasons[12010, A3] == 0
    assert np.all(reasons[13000:13100, A2] == MISSING)
    assert np.all(reasons[14000:14200, A1] == IMPLAUSIBLE)
    assert reasons[15000, PD] == IMPLAUSIBLE
    # Gaussian noise alone is (almost) never a spike: at most 1 in 10^5 values
    clean = np.ones(m.shape, dtype=bool)
    clean[4990:15100] = False
    assert np.count_nonzero(reasons[clean] == SPIKE) <= clean.sum() * 1e-5
    kinds = [(e.kind, e.topic) for e in events]
    assert ('frozen', 'rig/downhole/annulus_pressure_3') in kinds
    assert ('out', 'rig/downhole/annulus_pressure_3') in kinds
    assert ('in', 'rig/downhole/annulus_pressure_3') in kinds
    assert ('out', 'rig/downhole/annulus_pressure_2') in kinds     # 10 s > out_after_s
    k_out = np.searchsorted(t, [e.t_s for e in events if e.kind == 'out'][0])
    assert out[k_out] == 1 << 2 and out[k_out - 1] == 0
    assert out[-1] == 0                                            # all back in the end


def test_short_dropout_does_not_take_a_sensor_out():
    """A sensor masked for less than out_after_s stays in use (the samples are held)."""
    t, m = _rows(3000)
    m[1000:1040, A2] = np.nan             # 4 s
    _, out, _, events = InputScreen(4, ScreenConfig(out_after_s=5.0)).run(t, m)
    assert not out.any() and events == []


def test_merged_groups():
    """Sensor i >= 2 out joins segments i - 1 and i; sensor 1 joins nothing."""
    assert merged_groups(4, 0) == [[1], [2], [3], [4]]
    assert merged_groups(4, 1 << 2) == [[1], [2, 3], [4]]
    assert merged_groups(4, (1 << 1) | (1 << 2)) == [[1, 2, 3], [4]]
    assert merged_groups(4, 1) == [[1], [2], [3], [4]]


def _raised(diag):
    return [(e.incident, e.segment, e.segment_top_m, e.segment_bottom_m)
            for e in diag.events if e.event == 'raised']


def test_frozen_annulus_sensor_merges_segments_and_diagnosis_goes_on(model, packoff_series):
    """Sensor 3 frozen from 1500 s: no alarm for it; later pack-offs raised in segments 2-3."""
    s = packoff_series
    m = s.matrix.copy()
    k = int(np.searchsorted(s.t_s, 1500.0))
    m[k:, A3] = m[k, A3]
    d = diagnose(RigSeries(s.t_s, m, s.start_ns), model)
    assert [(e.kind, e.topic) for e in d.sensor_events] == [
        ('frozen', 'rig/downhole/annulus_pressure_3'), ('out', 'rig/downhole/annulus_pressure_3')]
    assert 1500.0 < d.sensor_events[1].t_s < 1520.0
    assert _raised(d) == [('pack_off', 1, 1980.0, 2530.0), ('pack_off', 2, 330.0, 1980.0),
                          ('pack_off', 2, 330.0, 1980.0)]
    raised = [e for e in d.events if e.event == 'raised']
    assert [round(e.t_s) // 100 for e in raised] == [27, 36, 48]
    assert raised[1].message.startswith('PACK-OFF in annulus segments 2-3 (1980-330 m)')
    assert raised[1].sensors_out == 1 << 2
    # the baseline knew the merged case: learned statistics, not derived ones
    assert (1 << 2) in d.baseline.degraded_i


def test_dead_and_spiking_sensors_raise_nothing_before_the_packoffs(model, packoff_series):
    """Sensor 2 silent, spikes on p_p and p_a2, bar-for-Pa on p_d: the same three alarms."""
    s = packoff_series
    m = s.matrix.copy()
    k = int(np.searchsorted(s.t_s, 1500.0))
    m[k, PP] += 30e5
    m[k + 500, A2] -= 20e5
    m[k + 900:k + 960, PD] /= 1e5
    d = diagnose(RigSeries(s.t_s, m, s.start_ns), model)
    assert [x[:2] for x in _raised(d)] == [('pack_off', 1), ('pack_off', 2), ('pack_off', 3)]
    # without the spike test, the +30 bar sample alone raises a false alarm
    off = ScreenConfig(spike_sigma=1e9, spike_floor_pa=1e12, spike_floor_m3_s=1e9)
    d_off = diagnose(RigSeries(s.t_s, m, s.start_ns), model, screen_config=off)
    assert [e for e in d_off.events if e.event == 'raised'][0].t_s < 2000.0
    m[k + 1000:, A2] = np.nan                       # sensor 2 dead from 1600 s
    d = diagnose(RigSeries(s.t_s, m, s.start_ns), model)
    assert [x[:2] for x in _raised(d)] == [('pack_off', 1), ('pack_off', 1), ('pack_off', 3)]
    assert _raised(d)[0][2:] == (1230.0, 2530.0)


def test_degraded_observer_and_detector_stream_equals_batch(model, packoff_series):
    """With a sensor going out and back, update() per sample equals run() exactly."""
    s = packoff_series.between(0, 40000)
    m = s.matrix.copy()
    m[20000:30000, A3] = np.nan
    screen = InputScreen(4)
    clean, out, _, _ = screen.run(s.t_s, m)
    assert out.any() and out[-1] == 0
    batch = AdaptiveObserver(model).run(RigSeries(s.t_s, clean, s.start_ns), sensors_out=out)
    obs = AdaptiveObserver(model)
    for k in range(len(m)):
        e = obs.update(RigSample.from_vector(s.t_s[k], clean[k]), int(out[k]))
        np.testing.assert_array_equal(e.values, batch.values[k])
        assert e.valid == batch.valid[k]
    # merged segments publish one θ̂; out of use is in the estimates
    lab = batch.labels
    k = 25000
    assert batch.values[k, lab.index('theta_a2')] == batch.values[k, lab.index('theta_a3')]
    assert batch.values[k, lab.index('sensors_out')] == 4
    base = learn_baseline(batch, 300.0, 1900.0, model=model)
    run = Detector(model, baseline=base).run(batch)
    det = Detector(model, baseline=base)
    for k in range(len(batch)):
        o = det.update(Estimate(float(batch.t_s[k]), batch.values[k], bool(batch.valid[k])))
        assert (o.level, o.incident, o.segment) == (
            run.level[k], run.incident[k], run.segment[k] or None), k
        assert o.g_i == pytest.approx(run.g_i[k], rel=1e-9, abs=1e-9)


def test_baseline_file_keeps_the_merged_statistics(model, packoff_series, tmp_path):
    """save/load round-trips degraded_i; a baseline without it still works (derived)."""
    d = diagnose(packoff_series.between(0, 30000), model, baseline_interval_s=(300, 2400))
    path = tmp_path / 'baseline.yaml'
    d.baseline.save(path)
    back = Baseline.load(path)
    assert set(back.degraded_i) == set(d.baseline.degraded_i)
    key = 1 << 2
    assert back.degraded_i[key]['h_i'] == pytest.approx(d.baseline.degraded_i[key]['h_i'])
    old = Baseline(**{**back.__dict__, 'degraded_i': None})
    det = Detector(model, baseline=old)
    est = d.estimates
    v = est.values[26000].copy()
    v[-1] = key
    o = det.update(Estimate(float(est.t_s[26000]), v, True))
    assert o.sensors_out == key and np.isfinite(o.h_i) and o.h_i > 0
