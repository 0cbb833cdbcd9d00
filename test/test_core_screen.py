"""Input screening and monitoring with an annulus sensor out of use (core, no DDS)."""

import numpy as np
from packoff_monitor.core.baseline import Baseline, learn_baseline
from packoff_monitor.core.detector import Detector
from packoff_monitor.core.observer import AdaptiveObserver, Estimate
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.core.screen import (FROZEN, IMPLAUSIBLE, InputScreen, merged_groups,
                                         MISSING, ScreenConfig, SPIKE)
from packoff_monitor.rig import RigSample, RigSeries
import pytest

PP, PD, QP = 0, 2, 3
A1, A2, A3 = 8, 9, 10


@pytest.fixture(scope='module')
def model(sweep_model):
    """Well model calibrated on the bundled flow sweep (conftest, shared)."""
    return sweep_model


@pytest.fixture(scope='module')
def packoff_series(paper_series):
    """Return the bundled three-pack-off bag (conftest, shared; copy before changing)."""
    return paper_series


def _rows(n, seed=1):
    rng = np.random.default_rng(seed)
    base = np.array([150e5, 10e5, 260e5, 1000 / 60e3, 0.0, 1000 / 60e3, 50.0, np.nan,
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


def _faulty_rows_close():
    """Return the faults of :func:`_faulty_rows` closer together: 240 s instead of 2000 s.

    Each sensor is back in use (30 s of good values) before the next one fails.
    """
    t, m = _rows(2400)
    m[300, PP] += 30e5                    # one spike, +30 bar
    m[400:405, QP] *= 1.5                 # a five-sample flow burst
    m[500:, QP] *= 1.1                    # a real step
    m[700:1000, A3] = m[700, A3]          # annulus sensor 3 frozen for 30 s
    m[1350:1450, A2] = np.nan             # sensor 2 silent for 10 s
    m[1800:2000, A1] /= 1e5               # sensor 1 in bar for 20 s
    m[2100, PD] = np.inf
    return t, m


def test_stream_equals_batch_masks_and_events():
    """update() per row and run() on all rows mask the same values and say the same."""
    t, m = _faulty_rows_close()
    clean_b, out_b, reasons, ev_b = InputScreen(4).run(t, m)
    assert {SPIKE, FROZEN, MISSING, IMPLAUSIBLE} <= set(np.unique(reasons))
    assert {'frozen', 'out', 'in'} <= {e.kind for e in ev_b} and out_b[-1] == 0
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
    # run() in two pieces (cut while sensor 3 is frozen) continues the state exactly
    s2 = InputScreen(4)
    a = s2.run(t[:850], m[:850])
    b = s2.run(t[850:], m[850:])
    np.testing.assert_array_equal(np.concatenate([a[1], b[1]]), out_b)
    assert a[3] + b[3] == ev_b


def test_mad_of_a_sorted_window_is_the_partition_value():
    """The spike test's MAD (a bisection in the sorted window) equals |w - med| partitioned."""
    from packoff_monitor.core.screen import _mad
    rng = np.random.default_rng(3)
    for k in range(20000):
        w = (3, 5, 31)[k % 3]
        x = (rng.standard_normal(w) if k % 2 else rng.integers(0, 4, w).astype(float)) * 1e5
        half = w // 2
        med = np.partition(x, half)[half]
        dev = np.abs(x - med)
        dev.partition(half)
        assert _mad(sorted(x.tolist()), half) == dev[half]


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


def _spiking(s):
    """Return the bag's matrix with spikes on p_p and p_a2, bar-for-Pa on p_d; and k(1500 s)."""
    m = s.matrix.copy()
    k = int(np.searchsorted(s.t_s, 1500.0))
    m[k, PP] += 30e5
    m[k + 500, A2] -= 20e5
    m[k + 900:k + 960, PD] /= 1e5
    return m, k


def test_spiking_sensors_raise_nothing_before_the_packoffs(model, packoff_series):
    """Spikes on p_p and p_a2, bar-for-Pa on p_d from 1500 s: nothing raised before 2500 s.

    The first 2500 s of the bag (the baseline interval 300-2400 s in); the whole bag, with
    the three pack-offs after the faults, is the next test's.
    """
    s = packoff_series
    m, k = _spiking(s)
    n = int(np.searchsorted(s.t_s, 2500.0))
    head = RigSeries(s.t_s[:n], m[:n], s.start_ns)
    d = diagnose(head, model)
    assert d.events == []
    assert d.reasons[k, PP] == SPIKE and d.reasons[k + 500, A2] == SPIKE
    assert np.all(d.reasons[k + 900:k + 960, PD] == IMPLAUSIBLE)
    # Without the spike test the +30 bar sample, inside the baseline interval, puts g_D far
    # above h for the window after and raises a false alarm (the null law's h, learned from
    # the window means, is not inflated by one sample as the Weibull fit of g was).
    off = ScreenConfig(spike_sigma=1e9, spike_floor_pa=1e12, spike_floor_m3_s=1e9)
    d_off = diagnose(head, model, screen_config=off)
    assert [e.event for e in d_off.events if e.t_s < s.t_s[k] + 30.0] == ['raised']
    assert d_off.baseline.h_d < 1.2 * d.baseline.h_d
    r, j = d_off.run, (d_off.run.t_s > s.t_s[k]) & (d_off.run.t_s < s.t_s[k] + 20.0)
    assert (r.g_d[j] / r.h_d).max() > 2.0
    r, j = d.run, (d.run.t_s > s.t_s[k]) & (d.run.t_s < s.t_s[k] + 20.0)
    assert (r.g_d[j] / r.h_d).max() < 1.0


# Slow (three diagnoses of the 95 min bag). Fast lane: the faults raise nothing in the first
# 2500 s, test_spiking_sensors_raise_nothing_before_the_packoffs, and a sensor out of use for
# the rest of the run with the pack-offs still raised,
#   test_frozen_annulus_sensor_merges_segments_and_diagnosis_goes_on
@pytest.mark.slow
def test_dead_and_spiking_sensors_raise_nothing_before_the_packoffs(model, packoff_series):
    """Sensor 2 silent, spikes on p_p and p_a2, bar-for-Pa on p_d: the same three alarms."""
    s = packoff_series
    m, k = _spiking(s)
    d = diagnose(RigSeries(s.t_s, m, s.start_ns), model)
    assert [x[:2] for x in _raised(d)] == [('pack_off', 1), ('pack_off', 2), ('pack_off', 3)]
    # without the spike test, the +30 bar sample raises a false alarm (as in the fast test
    # above) before the first pack-off
    off = ScreenConfig(spike_sigma=1e9, spike_floor_pa=1e12, spike_floor_m3_s=1e9)
    d_off = diagnose(RigSeries(s.t_s, m, s.start_ns), model, screen_config=off)
    first = [e for e in d.events if e.event == 'raised'][0].t_s
    assert [e for e in d_off.events if e.event == 'raised'][0].t_s < s.t_s[k] + 30.0 < first
    m[k + 1000:, A2] = np.nan                       # sensor 2 dead from 1600 s
    d = diagnose(RigSeries(s.t_s, m, s.start_ns), model)
    assert [x[:2] for x in _raised(d)] == [('pack_off', 1), ('pack_off', 1), ('pack_off', 3)]
    assert _raised(d)[0][2:] == (1230.0, 2530.0)


def _windows(out, level):
    """Stretches to stream: sensor 3 going out, the alarm raised, the sensor back and cleared."""
    k_out = int(np.argmax(out != 0))
    k_in = k_out + int(np.argmax(out[k_out:] == 0))
    k_raise = k_out + int(np.argmax(level[k_out:] != 'ok'))
    k_clear = k_raise + int(np.argmax(level[k_raise:] == 'ok'))
    # raised while sensor 3 is out, cleared once it is back
    assert k_out + 400 < k_raise < k_in - 400 < k_in + 400 < k_clear
    return ((k_out - 100, k_out + 200), (k_raise - 150, k_raise + 150),
            (k_in - 150, k_in + 150), (k_clear - 150, k_clear + 150))


def test_degraded_observer_and_detector_stream_equals_batch(model, packoff_series):
    """With a sensor going out and back, update() per sample equals run() exactly.

    run() carries the observer and the detector over the steady stretches;
    update() per sample takes the rest: sensor 3 going out, the first pack-off
    raised while it is out, the sensor back in use and the alarm cleared.
    """
    s = packoff_series.between(0, 40000)
    m = s.matrix.copy()
    m[20000:30000, A3] = np.nan
    screen = InputScreen(4)
    clean, out, _, _ = screen.run(s.t_s, m)
    assert out.any() and out[-1] == 0
    rows = RigSeries(s.t_s, clean, s.start_ns)
    batch = AdaptiveObserver(model).run(rows, sensors_out=out)
    base = learn_baseline(batch, 300.0, 1900.0, model=model)
    run = Detector(model, baseline=base).run(batch)
    windows = _windows(out, run.level)
    obs = AdaptiveObserver(model)
    done = 0
    for a, b in windows:
        obs.run(rows.between(done, a), sensors_out=out[done:a])
        for k in range(a, b):
            e = obs.update(RigSample.from_vector(s.t_s[k], clean[k]), int(out[k]))
            np.testing.assert_array_equal(e.values, batch.values[k])
            assert e.valid == batch.valid[k]
        done = b
    # merged segments publish one θ̂; out of use is in the estimates
    lab = batch.labels
    k = 25000
    assert batch.values[k, lab.index('theta_a2')] == batch.values[k, lab.index('theta_a3')]
    assert batch.values[k, lab.index('sensors_out')] == 4
    det = Detector(model, baseline=base)
    done = 0
    for a, b in windows:
        det.run(batch.between(done, a))
        for k in range(a, b):
            o = det.update(Estimate(float(batch.t_s[k]), batch.values[k],
                                    bool(batch.valid[k])))
            assert (o.level, o.incident, o.segment) == (
                run.level[k], run.incident[k], run.segment[k] or None), k
            assert o.g_i == pytest.approx(run.g_i[k], rel=1e-9, abs=1e-9)
        done = b


def test_baseline_file_keeps_the_merged_statistics(model, paper_diagnosis, tmp_path):
    """save/load round-trips degraded_i; a baseline without it still works (derived)."""
    d = paper_diagnosis                     # baseline learned over 300-2400 s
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
