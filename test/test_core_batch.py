"""Batch twins: ``run()`` of the observer and the detector equals a loop of ``update()``.

The batch paths are vectorised (blocks of cumulative products, lfilter, a
state machine that skips quiet stretches); these tests hold them to the
streaming reference on a simulated run with a pack-off, a pump-rate step,
a choke move and a pump stop, on series with NaN samples, and chunked.

Tolerance: 1e-9 relative to each column's scale (max |value|), so that
components crossing zero (Δq̂, g, the magnitude) are compared on their
own scale; labels, segments, holding flags and events are compared exactly.
"""

from pathlib import Path

import numpy as np
from packoff_monitor.core.baseline import learn_baseline
from packoff_monitor.core.detector import Detector, DetectorConfig
from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver, Estimate, ObserverConfig
from packoff_monitor.errors import DataError
from packoff_monitor.rig import RigSeries
from packoff_monitor.well import load_well
import pytest

BAGS = Path(__file__).resolve().parent.parent / 'bags'
RTOL = 1e-9

sim = pytest.importorskip('packoff_monitor.sim')

SCENARIO = {
    'description': 'batch twins: pack-off, pump step, choke move, pump stop',
    'well': 'paper_well.yaml',
    'duration_s': 900.0,
    'sample_rate_hz': 10.0,
    'seed': 4711,
    'noise': {'relative_std': 0.001, 'reference_s': [60.0, 240.0]},
    'pump_flow_l_min': {'steps': [[0.0, 1000.0], [430.0, 1100.0], [760.0, 0.0],
                                  [800.0, 1000.0]], 'ramp_s': 10.0},
    'backpressure_pump_flow_l_min': 0.0,
    'choke': {'opening_pct': {'steps': [[0.0, 50.0], [600.0, 45.0]], 'ramp_s': 5.0}},
    'incidents': [{'name': 'pack_off_1', 'type': 'pack_off', 'depth_m': 2250.0,
                   'start_s': 260.0, 'ramp_s': 40.0, 'hold_s': 60.0, 'release_s': 20.0,
                   'pressure_drop_pa': 3.0e5}],
}


@pytest.fixture(scope='module')
def model():
    """Paper well calibrated on the bundled sweep (or its scenario, simulated)."""
    well = load_well(BAGS / 'paper_well.yaml')
    if (BAGS / 'calibration_sweep' / 'metadata.yaml').exists():
        bag_series = pytest.importorskip('packoff_monitor.bag.series')
        series = bag_series.read_rig_series(BAGS / 'calibration_sweep', well.n_annulus)
    else:
        series = sim.simulate(sim.load_scenario(BAGS / 'calibration_sweep.scenario.yaml')).series
    return HydraulicsModel(well, fit_calibration(series, well))


@pytest.fixture(scope='module')
def bag(model):
    """15 min simulated: the series, its estimates (streamed) and a baseline."""
    scen = sim.scenario_from_dict(SCENARIO, base_dir=BAGS)
    series = sim.simulate(scen).series
    est = _stream_observer(AdaptiveObserver(model), series)
    return series, est, learn_baseline(est, 70.0, 250.0)


@pytest.fixture(scope='module')
def streamed(model, bag):
    """Stream the default detector over the bag's estimates; return its outputs and itself.

    The reference that several tests compare run() with; read, never fed again.
    """
    _, est, base = bag
    det = Detector(model, DetectorConfig(), base)
    return _stream_detector(det, est), det


@pytest.fixture(scope='module')
def nan_est(model, bag):
    """Run the observer on the bag with NaN samples, a gap and pumps off."""
    series, _, _ = bag
    return AdaptiveObserver(model).run(_with_nans(series))


@pytest.fixture(scope='module')
def streamed_nans(model, bag, nan_est):
    """Stream the default detector over ``nan_est``; return its outputs and itself."""
    _, _, base = bag
    det = Detector(model, DetectorConfig(), base)
    return _stream_detector(det, nan_est), det


def _stream_observer(obs, series):
    vals, valid = [], []
    for s in series:
        e = obs.update(s)
        vals.append(e.values)
        valid.append(e.valid)
    from packoff_monitor.core.observer import EstimateSeries
    return EstimateSeries(np.asarray(series.t_s, dtype=float).copy(), np.array(vals),
                          obs.labels, np.array(valid))


def _stream_detector(det, est):
    outs = [det.update(Estimate(float(est.t_s[k]), est.values[k], bool(est.valid[k])))
            for k in range(len(est))]
    return outs


def _close(a, b, rtol=RTOL):
    """Assert a ≈ b column by column, relative to each column's scale."""
    a, b = np.atleast_2d(np.asarray(a, dtype=float).T).T, np.atleast_2d(
        np.asarray(b, dtype=float).T).T
    assert a.shape == b.shape
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    scale = np.max(np.abs(np.where(np.isfinite(b), b, 0.0)), axis=0, initial=0.0)
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    err = np.abs(np.where(np.isnan(a), 0.0, a - np.where(np.isnan(b), 0.0, b)))
    assert np.all(err <= rtol * scale), float(np.max(err / scale))


def _same_run(run, outs):
    """Assert that a DetectorRun equals the list of streamed DetectorOutputs."""
    assert list(run.level) == [o.level for o in outs]
    assert list(run.incident) == [o.incident for o in outs]
    assert list(run.segment) == [o.segment or 0 for o in outs]
    assert list(run.holding) == [o.holding for o in outs]
    _close(np.column_stack([run.g_d, run.g_i]),
           np.array([[o.g_d, o.g_i] for o in outs]))
    mag = np.array([np.nan if o.magnitude_pa is None else o.magnitude_pa for o in outs])
    _close(run.magnitude_pa, mag)
    ev = [o for o in outs if o.event is not None]
    assert len(run.events) == len(ev)
    for a, b in zip(run.events, ev):
        for name in ('t_s', 'level', 'incident', 'segment', 'segment_top_m',
                     'segment_bottom_m', 'onset_s', 'event', 'message', 'learning',
                     'holding', 'h_d', 'h_i'):
            assert getattr(a, name) == getattr(b, name), name
        for name in ('g_d', 'g_i'):
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=RTOL)
        if b.magnitude_pa is None:
            assert a.magnitude_pa is None
        else:
            assert a.magnitude_pa == pytest.approx(b.magnitude_pa, rel=RTOL, abs=1e-3)


def _with_nans(series, seed=3):
    """Return a copy with NaN in needed channels and in q_p, a short gap and pumps off."""
    m = np.array(series.matrix, dtype=float)
    rng = np.random.default_rng(seed)
    rows = rng.choice(np.arange(700, len(m)), size=60, replace=False)
    cols = rng.choice([0, 1, 2, 3, 7, 8, 9, 10], size=len(rows))
    m[rows, cols] = np.nan
    m[3000:3050, :] = np.nan                    # a gap of 5 s
    m[5000:5020, 3] = 0.0                       # pumps off for 2 s
    return RigSeries(np.asarray(series.t_s, dtype=float).copy(), m)


# ----------------------------------------------------------------- observer
def test_observer_run_equals_update_on_simulated_bag(model, bag):
    """Pack-off, pump step, choke move, pump stop: run() = loop of update()."""
    series, est, _ = bag
    qp = series.matrix[:, 3]
    assert np.any(qp < ObserverConfig().min_flow_m3_s)        # the pump stop is in
    out = AdaptiveObserver(model).run(series)
    np.testing.assert_array_equal(out.valid, est.valid)
    np.testing.assert_array_equal(out.values, est.values)      # one step: bit for bit
    assert not np.all(est.valid[7700:8000])


def test_observer_run_equals_update_with_nans(model, bag):
    """Hold over NaN samples, a gap and pumps off in run() as in a loop of update()."""
    series, _, _ = bag
    s = _with_nans(series)
    ref = _stream_observer(AdaptiveObserver(model), s)
    out = AdaptiveObserver(model).run(s)
    np.testing.assert_array_equal(out.valid, ref.valid)
    np.testing.assert_array_equal(out.values, ref.values)


def test_observer_missing_choke_flow_falls_back(model, bag):
    """A NaN choke flow (the sample stays good) gives the reference's values too."""
    series, _, _ = bag
    m = np.array(series.matrix[:1500], dtype=float)
    m[1200, 5] = np.nan
    s = RigSeries(np.asarray(series.t_s[:1500], dtype=float).copy(), m)
    ref = _stream_observer(AdaptiveObserver(model), s)
    out = AdaptiveObserver(model).run(s)
    np.testing.assert_array_equal(out.valid, ref.valid)
    np.testing.assert_array_equal(out.values, ref.values)


@pytest.mark.parametrize('cuts', [(1, 2, 600, 601, 4000), (7650, 7700, 7800, 8100)])
def test_observer_chunks_equal_one_pass(model, bag, cuts):
    """Chunked run() (state carried, also across the pump stop) equals one pass."""
    series, _, _ = bag
    s = _with_nans(series)
    one = AdaptiveObserver(model).run(s)
    obs = AdaptiveObserver(model)
    edges = [0, *cuts, len(s)]
    parts = [obs.run(s.between(a, b)) for a, b in zip(edges[:-1], edges[1:])]
    np.testing.assert_array_equal(np.concatenate([p.valid for p in parts]), one.valid)
    np.testing.assert_array_equal(np.vstack([p.values for p in parts]), one.values)
    ref = AdaptiveObserver(model)
    ref.run(s)
    st_a, st_b = obs.state(), ref.state()
    np.testing.assert_array_equal(st_a.theta, st_b.theta)
    assert st_a.n_good == st_b.n_good


def test_observer_run_then_update(model, bag):
    """update() after run() continues as after a loop of update()."""
    series, est, _ = bag
    obs = AdaptiveObserver(model)
    obs.run(series.between(0, 5000))
    tail = [obs.update(s).values for s in series.between(5000, 5200)]
    np.testing.assert_array_equal(np.array(tail), est.values[5000:5200])


# ----------------------------------------------------------------- detector
def _detector_state(det):
    """Return the detector's memory as comparable plain values."""
    g_d, g_i = det._glrt_d, det._glrt_i
    c, h, r, st = det._confirm, det._holds, det._ref_state, det._settle_state
    return {'run': c.run, 'onset': c.onset_s, 'counts': dict(c.counts),
            'seg_counts': dict(c.seg_counts), 'active': c.active, 'quiet': c.quiet,
            'restore': c.restore_pending, 'holding': h.holding,
            'hold_until': h.inputs.hold_until_s, 'raw_n': h.inputs.n_raw,
            'mean_n': h.inputs.n_means, 'mpd': h.mpd is None, 'extend': h.extend,
            'settle': (st.active, st.last_end_s, tuple(r.offset_d), tuple(r.offset_i)),
            'glrt': (g_d._i, g_d._n, g_i._i, g_i._n),
            'corr_q': r.corr_q_m3_s, 'q_level': r.q_level_m3_s,
            'mag': det._mag_state.fast, 'mag_slow': det._mag_state.slow,
            'peak': (det._peak.call, det._peak.growing),
            'peak_pa': (det._peak.peak_pa, det._peak.reported_pa),
            'last': (det._last.level, det._last.incident, det._last.segment,
                     det._last.onset_s, det._last.holding) if det._last else None}


def _same_state(a, b):
    sa, sb = _detector_state(a), _detector_state(b)
    for key in ('mag', 'mag_slow', 'peak_pa', 'q_level', 'corr_q', 'hold_until'):
        assert sa.pop(key) == pytest.approx(sb.pop(key), rel=RTOL, nan_ok=True), key
    assert sa == sb
    np.testing.assert_allclose(a._glrt_d._sum, b._glrt_d._sum, rtol=RTOL)
    np.testing.assert_allclose(a._glrt_i._buf, b._glrt_i._buf, rtol=RTOL)
    for ra, rb in ((a._holds.inputs, b._holds.inputs), (a._holds.mpd, b._holds.mpd)):
        if ra is None or rb is None:
            assert ra is rb is None
            continue
        np.testing.assert_array_equal(ra.raw, rb.raw)
        np.testing.assert_array_equal(ra.means, rb.means)
        np.testing.assert_array_equal(ra.raw_sum, rb.raw_sum)
        np.testing.assert_array_equal(ra.reference, rb.reference)
    pa, pb = a._settle_state.mean, b._settle_state.mean
    assert (pa is None) == (pb is None)
    if pa is not None:
        np.testing.assert_allclose(pa, pb, rtol=RTOL, atol=1e-12)
    np.testing.assert_array_equal(a._ref_state.offset_d, b._ref_state.offset_d)


def test_detector_run_equals_update_on_simulated_bag(model, bag, streamed):
    """The pack-off is raised and cleared, the pump step, choke move and pump stop hold."""
    _, est, base = bag
    outs, ref = streamed
    det = Detector(model, DetectorConfig(), base)
    run = det.run(est)
    _same_run(run, outs)
    kinds = [e.event for e in run.events]
    assert 'raised' in kinds and 'cleared' in kinds
    assert run.holding.any() and (run.level == 'error').any() and (run.level == 'warn').any()
    _same_state(det, ref)


# Slow. Fast lane: test_detector_chunks_equal_one_pass (run() = update() and the same state
# on this NaN series, less the non-finite θ̂ added here) and, for a NaN θ̂ in a valid estimate,
#   test_core_detector.py::test_bad_estimates_never_raise
@pytest.mark.slow
def test_detector_run_equals_update_with_nans(model, bag, nan_est):
    """Invalid and non-finite estimates repeat the last verdict in run() as in update()."""
    _, _, base = bag
    est = nan_est
    v = est.values.copy()
    v[2900:2910, 2] = np.nan                   # a non-finite θ̂_a in a valid estimate
    v[4000, 7] = np.inf
    from packoff_monitor.core.observer import EstimateSeries
    est = EstimateSeries(est.t_s, v, est.labels, est.valid)
    ref = Detector(model, DetectorConfig(), base)
    outs = _stream_detector(ref, est)
    det = Detector(model, DetectorConfig(), base)
    _same_run(det.run(est), outs)
    _same_state(det, ref)


def _published(outs, every):
    """Return the streamed outputs a node publishes: on every change and every ``every``."""
    keep, last = [], None
    for k, o in enumerate(outs):
        key = (o.level, o.incident, o.segment)
        if key != last or k % every == 0:
            keep.append(o)
        last = key
    return keep


@pytest.mark.parametrize('nans', [False, True])
def test_detector_run_keeps_the_outputs_a_node_publishes(model, bag, nans, request):
    """run(heartbeat_samples=10).outputs are update()'s outputs at the publishing instants.

    The review writes packoff/alarm and packoff/location from these objects, so
    its messages are the nodes' (message text, segment depths, sensors out...).
    """
    _, est, base = bag
    if nans:
        est = request.getfixturevalue('nan_est')
    outs, _ = request.getfixturevalue('streamed_nans' if nans else 'streamed')
    run = Detector(model, DetectorConfig(), base).run(est, heartbeat_samples=10)
    want = _published(outs, 10)
    assert len(run.outputs) == len(want)
    assert {o.level for o in want} == {'ok', 'warn', 'error'}
    for a, b in zip(run.outputs, want):
        for name in ('t_s', 'level', 'incident', 'segment', 'segment_top_m',
                     'segment_bottom_m', 'onset_s', 'event', 'message', 'learning',
                     'holding', 'h_d', 'h_i', 'sensors_out'):
            assert getattr(a, name) == getattr(b, name), (name, a.t_s)
        assert a.g_d == pytest.approx(b.g_d, rel=RTOL)
        assert (a.magnitude_pa is None) == (b.magnitude_pa is None)


@pytest.mark.parametrize('cuts', [(1, 2, 2700, 2701, 3000, 4321),
                                  (2550, 2650, 2800, 3300, 7700, 7800, 8500)])
def test_detector_chunks_equal_one_pass(model, bag, nan_est, streamed_nans, cuts):
    """Chunked run() (cut inside runs, alarms and holds) equals one pass; update() continues."""
    _, _, base = bag
    est = nan_est
    one = Detector(model, DetectorConfig(), base)
    full = one.run(est)
    det = Detector(model, DetectorConfig(), base)
    edges = [0, *cuts, len(est) - 50]
    parts = [det.run(est.between(a, b)) for a, b in zip(edges[:-1], edges[1:])]
    tail = est.between(len(est) - 50, len(est))
    outs = _stream_detector(det, tail)
    ref_outs, ref = streamed_nans
    assert list(np.concatenate([p.level for p in parts])) == list(full.level[:-50])
    _close(np.concatenate([p.g_d for p in parts]), full.g_d[:-50])
    _close(np.concatenate([p.magnitude_pa for p in parts]), full.magnitude_pa[:-50])
    assert sum(len(p.events) for p in parts) + sum(o.event is not None for o in outs) == len(
        full.events)
    _same_run(full, ref_outs)
    assert [o.level for o in outs] == list(full.level[-50:])
    _same_state(det, ref)


def _same_output(a, b):
    """Assert two DetectorOutputs alike (floats to RTOL)."""
    for name in ('t_s', 'level', 'incident', 'segment', 'segment_top_m', 'segment_bottom_m',
                 'onset_s', 'event', 'message', 'learning', 'holding', 'sensors_out'):
        assert getattr(a, name) == getattr(b, name), (name, a.t_s)
    assert a.g_d == pytest.approx(b.g_d, rel=RTOL) and a.g_i == pytest.approx(b.g_i, rel=RTOL)
    assert (a.magnitude_pa is None) == (b.magnitude_pa is None)


def test_blocks_after_updates_keep_every_change(model, bag, nan_est, streamed_nans):
    """run() blocks between update() calls: heartbeats at each block's ends, every change.

    What the detector node's blocks rest on (DetectorSession.on_estimates): after
    update() calls, and from a block that starts with bad estimates, run(heartbeat_samples
    = m - 1)'s outputs are update()'s at the block's first and last estimate and at each
    change of (level, incident, segment) from the estimate before.
    """
    _, _, base = bag
    est = nan_est
    ref, _ = streamed_nans
    rng = np.random.default_rng(7)
    det = Detector(model, DetectorConfig(), base)
    a, n = 0, len(est)
    while a < n:
        for k in range(a, min(n, a + int(rng.integers(0, 3)))):
            _same_output(det.update(est.estimate(k)), ref[k])
            a = k + 1
        z = min(n, a + int(rng.integers(1, 40)))
        if z <= a:
            break
        run = det.run(est.between(a, z), heartbeat_samples=max(z - a - 1, 1))
        key = [(o.level, o.incident, o.segment) for o in ref]
        want = [k for k in range(a, z) if k in (a, z - 1) or key[k] != key[k - 1]]
        assert [o.t_s for o in run.outputs] == [ref[k].t_s for k in want]
        for o, k in zip(run.outputs, want):
            _same_output(o, ref[k])
        a = z


@pytest.mark.slow   # fast lane: the default tuning's run() = update() tests above and below
@pytest.mark.parametrize('config', [
    DetectorConfig(detect_on_location=False),
    DetectorConfig(flow_correction=False, confirm_samples=30, clear_samples=100),
    DetectorConfig(rereference='none'),
    DetectorConfig(covariance='window'),
])
def test_detector_run_equals_update_other_tunings(model, bag, config):
    """Other tunings (re-referencing after a change included) agree too."""
    _, est, _ = bag
    base = learn_baseline(est, 70.0, 250.0, config)
    ref = Detector(model, config, base)
    outs = _stream_detector(ref, est)
    det = Detector(model, config, base)
    _same_run(det.run(est), outs)
    _same_state(det, ref)


# Slow. Fast lane: test_detector_run_learning_and_without_baseline (run() = update() while
# learning) and, for the baseline in use detecting while a new one is learned and voided,
#   test_core_session.py::test_learning_on_request_goes_on_detecting_and_an_alarm_voids_it
@pytest.mark.slow
def test_learning_with_a_baseline_goes_on_detecting(model, bag, streamed):
    """While a new baseline is learned the one in use detects; an alarm voids the new one."""
    _, est, base = bag
    plain, _ = streamed
    raised = [o.t_s for o in plain if o.event == 'raised']
    assert raised
    a, b = Detector(model, DetectorConfig(), base), Detector(model, DetectorConfig(), base)
    a.start_learning(float(est.t_s[0]))
    b.start_learning(float(est.t_s[0]))
    outs = _stream_detector(b, est)
    _same_run(a.run(est), outs)
    assert [o.level for o in outs] == [o.level for o in plain]
    assert [o.event for o in outs] == [o.event for o in plain]
    assert all(o.learning for o in outs) and not any(o.learning for o in plain)
    for det in (a, b):
        with pytest.raises(DataError, match=f'active at t = {raised[0]:.1f} s'):
            det.stop_learning()
        assert det.baseline is base and not det.learning


def test_an_alarm_active_when_learning_starts_voids_the_new_baseline(model, bag, streamed):
    """Learning begun during an alarm that clears before its end is refused too."""
    _, est, base = bag
    plain, _ = streamed
    t_raised = next(o.t_s for o in plain if o.event == 'raised')
    t_cleared = next(o.t_s for o in plain if o.event == 'cleared')
    k = int(np.searchsorted(est.t_s, 0.5 * (t_raised + t_cleared)))
    t_start = float(est.t_s[k])
    det = Detector(model, DetectorConfig(), base)
    det.run(est.between(0, k))
    det.start_learning(t_start)
    rest = det.run(est.between(k, len(est)))
    assert [e.event for e in rest.events] == ['cleared']
    with pytest.raises(DataError, match=f'active at t = {t_start:.1f} s'):
        det.stop_learning()
    assert det.baseline is base


def test_detector_run_learning_and_without_baseline(model, bag):
    """Without a baseline and while learning run() = update(); the same baseline is learned."""
    _, est, base = bag
    part = est.between(600, 2600)
    a, b = Detector(model), Detector(model)
    _same_run(a.run(part), _stream_detector(b, part))
    a.start_learning(60.0)
    b.start_learning(60.0)
    _same_run(a.run(part), _stream_detector(b, part))
    ba, bb = a.stop_learning(), b.stop_learning()
    np.testing.assert_array_equal(ba.mu0_d, bb.mu0_d)
    assert ba.h_d == bb.h_d
    rest = est.between(2600, 5000)
    _same_run(a.run(rest), _stream_detector(b, rest))
    _same_state(a, b)
