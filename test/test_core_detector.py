"""Detector: baseline, confirmation, isolation, localization, magnitude, operational changes.

Data come from the core's own model (:mod:`packoff_monitor.core.synthetic`),
0.1 % noise as in the paper's Sec. 4; incidents are written as changes of θ
and Δq, so every expected number follows from the injected change.
"""

import dataclasses
import math

import numpy as np
from packoff_monitor.core.baseline import Baseline, learn_baseline
from packoff_monitor.core.detector import Detector
from packoff_monitor.core.detector_config import DEFAULT_DIRECTIONS, DetectorConfig, INCIDENTS
from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
from packoff_monitor.core.observer import (AdaptiveObserver, Estimate, estimate_labels,
                                           EstimateSeries, ObserverConfig)
from packoff_monitor.core.pipeline import diagnose
from packoff_monitor.core.synthetic import (example_calibration, paper_well,
                                            synthetic_series)
from packoff_monitor.errors import DataError
import pytest
from scipy.signal import lfilter
import yaml

SEED = 1234
L_MIN = 1.0e-3 / 60.0
Q0 = 1000 * L_MIN
DT = 0.1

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


def _packoff_theta(model, t, segment, start_s, peak_pa, q=Q0, rise_s=60.0, hold_s=120.0):
    """θ of a pack-off in ``segment`` ramping to ``peak_pa`` extra friction and back."""
    th = np.ones((len(t), len(model.terms)))
    env = np.clip((t - start_s) / rise_s, 0, 1) * np.clip(
        (start_s + 2 * rise_s + hold_s - t) / rise_s, 0, 1)
    f = model.friction_pa(q)
    th[:, 2 + segment] += peak_pa * env / f[2 + segment]
    th[:, 2] += peak_pa * env / f[2]
    return th, env


@pytest.fixture(scope='module')
def quiet(model):
    """1200 s fault-free at 1000 L/min: estimates and baseline (100-900 s)."""
    t = np.arange(0.0, 1200.0, DT)
    s = synthetic_series(model, t, Q0, np.ones(7), seed=SEED)
    est = AdaptiveObserver(model, SYNTHETIC).run(s)
    return est, learn_baseline(est, 100.0, 900.0)


def test_baseline_thresholds(quiet):
    """Filtered estimates are not IID: the Weibull h lies far above χ²_r/2."""
    _, b = quiet
    assert b.chi2_d == pytest.approx(16.688, abs=1e-3)    # chi2.isf(1e-6, 4) / 2
    assert b.h_d > 2 * b.chi2_d and b.h_i > 2 * b.chi2_i
    assert b.mu0_d.shape == (4,) and b.s_i.shape == (4, 4)
    np.testing.assert_allclose(b.mu0_d[:3], 1.0, atol=0.01)


def test_no_alarm_without_incident(model, quiet):
    """Fault-free data raise nothing (also outside the learned interval)."""
    est, b = quiet
    run = Detector(model, DetectorConfig(), b).run(est)
    assert run.events == []
    assert set(run.level) == {'ok'} or np.mean(run.level != 'ok') < 0.01


@pytest.mark.parametrize('segment', [1, 2, 3, 4])
def test_packoff_detected_localised_and_sized(model, quiet, segment):
    """A +1 bar pack-off ramping in over 60 s: raised within 60 s, right segment, size ±15 %.

    It is raised during the ramp: the raised message says it is still growing,
    and a ``peak`` event once the growth stops gives the size.
    """
    _, b = quiet
    t = np.arange(0.0, 1330.0, DT)
    th, env = _packoff_theta(model, t, segment, 1000.0, 1.0e5, hold_s=60.0)
    s = synthetic_series(model, t, Q0, th, seed=SEED + segment)
    run = Detector(model, DetectorConfig(), b).run(AdaptiveObserver(model, SYNTHETIC).run(s))
    raised = [e for e in run.events if e.event == 'raised']
    assert len(raised) == 1
    e = raised[0]
    assert e.incident == 'pack_off' and e.segment == segment
    assert 1000.0 < e.t_s < 1060.0
    k = np.searchsorted(t, 1000.0 + 60.0 + 60.0)           # end of the plateau
    assert run.magnitude_pa[k] == pytest.approx(1.0e5, rel=0.15)
    assert [ev.event for ev in run.events] == ['raised', 'peak', 'cleared']
    assert e.message.endswith('; still growing') and e.magnitude_pa < 0.8e5
    peak = run.events[1]
    assert peak.magnitude_pa == pytest.approx(1.0e5, rel=0.15)
    assert peak.segment == segment and peak.onset_s == e.onset_s
    assert peak.message.endswith('no longer growing')


def test_a_second_packoff_while_an_alarm_stands_is_raised(model, quiet):
    """+3 bar in segment 1 from 650 s stands; +3 bar in segment 3 from 1000 s: raised too.

    The core-model twin of test_core_bags.py::test_an_incident_while_an_alarm_stands_is_raised:
    raised within 75 s of its onset, in its own segment, and nothing else raised or cleared
    (each pack-off reports its peak once its growth stops).
    """
    _, b = quiet
    t = np.arange(0.0, 1200.0, DT)
    first, _ = _packoff_theta(model, t, 1, 650.0, 3.0e5, hold_s=3600.0)
    second, _ = _packoff_theta(model, t, 3, 1000.0, 3.0e5, hold_s=3600.0)
    s = synthetic_series(model, t, Q0, first + second - 1.0, seed=SEED + 41)
    run = Detector(model, DetectorConfig(), b).run(AdaptiveObserver(model, SYNTHETIC).run(s))
    assert [(e.event, e.incident, e.segment) for e in run.events] == [
        ('raised', 'pack_off', 1), ('peak', 'pack_off', 1), ('raised', 'pack_off', 3),
        ('peak', 'pack_off', 3)]
    assert 1000.0 < run.events[2].t_s < 1075.0


def test_the_on_top_test_of_a_block_is_that_of_each_sample(model, quiet):
    """The on-top test done for a block of samples at once equals it done one at a time.

    ``Detector._on_top`` tests the next samples of a chunk together against the anchor
    of the moment (the review's path); a streamed sample is a block of one. On the two
    pack-offs above, from the second's onset: the same five fields for each sample, and
    the second pack-off is among them, on top, in its own segment.
    """
    from packoff_monitor.core.detector_config import INCIDENTS
    from packoff_monitor.core.observer import EstimateSeries
    _, b = quiet
    t = np.arange(0.0, 1200.0, DT)
    first, _ = _packoff_theta(model, t, 1, 650.0, 3.0e5, hold_s=3600.0)
    second, _ = _packoff_theta(model, t, 3, 1000.0, 3.0e5, hold_s=3600.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(
        synthetic_series(model, t, Q0, first + second - 1.0, seed=SEED + 41))
    k = int(np.searchsorted(est.t_s, 1000.0))
    det = Detector(model, DetectorConfig(), b)
    det.run(EstimateSeries(est.t_s[:k], est.values[:k], est.labels, est.valid[:k]))
    assert det._anchor is not None                     # the first pack-off stands, anchored
    f = det.features(est.t_s[k:k + 900], est.values[k:k + 900])
    js = np.arange(900)
    block = det._on_top_many(f, js)
    singles = [det._on_top_many(f, np.array([j])) for j in js]
    for field, got in enumerate(block):
        np.testing.assert_array_equal(got, np.concatenate([x[field] for x in singles]))
    top, incident, _, segment, _, _ = block
    assert np.any(top & (incident == INCIDENTS.index('pack_off')) & (segment == 3))


def test_a_standing_alarm_says_it_is_steady(model, quiet):
    """A +2 bar pack-off that stays: after steady_after_s without change the message says so.

    The core-model twin of test_core_bags.py::test_a_standing_alarm_says_when_it_is_steady.
    The estimates creep by a few per cent for minutes after the ramp (taken
    as growth, which restarts the count: here up to about 1100 s), so the
    message is looked for 10 min after that.
    """
    _, b = quiet
    t = np.arange(0.0, 1800.0, DT)
    th, _ = _packoff_theta(model, t, 1, 650.0, 2.0e5, hold_s=3600.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(
        synthetic_series(model, t, Q0, th, seed=SEED + 40))
    run = Detector(model, DetectorConfig(steady_after_s=300.0), b).run(est, heartbeat_samples=10)
    assert [(e.event, e.incident, e.segment) for e in run.events] == [
        ('raised', 'pack_off', 1), ('peak', 'pack_off', 1)]
    msgs = {round(o.t_s): o.message for o in run.outputs if o.level == 'error'}
    # The friction stops growing at 710 s.
    early = [m for t, m in msgs.items() if t < 710.0 + 300.0 - 30.0]
    late = [m for t, m in msgs.items() if t > 1700.0]
    assert early and not any('steady for' in m for m in early)
    assert late and all('steady for' in m and 're-learn the baseline' in m for m in late)


def _events_streamed_around(det, est, spans):
    """Events of ``det`` over ``est``: update() per sample in ``spans``, run() between them.

    ``spans`` are (start, stop) sample indices, in order; the state carries
    over between the two paths, so the events equal one run()'s (and one
    loop of update()'s) wherever the paths agree sample for sample.
    """
    out, k = [], 0
    for a, z in list(spans) + [(len(est), len(est))]:
        if a > k:
            out += [(e.event, round(e.t_s, 1), e.message)
                    for e in det.run(est.between(k, a)).events]
        for j in range(a, z):
            o = det.update(Estimate(float(est.t_s[j]), est.values[j], bool(est.valid[j])))
            if o.event:
                out.append((o.event, round(o.t_s, 1), o.message))
        k = max(k, z)
    return out


def _baseline_for_isolation(sd):
    """Return a baseline with diagonal S = diag(sd²) for Θ_D and Θ_I."""
    s = np.diag(np.asarray(sd, dtype=float) ** 2)
    return Baseline(mu0_d=np.array([1.0, 1.0, 1.0, 0.0]), s_d=s, mu0_i=np.ones(4),
                    s_i=np.eye(4) * 1e-4, weibull_d=(1.0, 1.0), weibull_i=(1.0, 1.0),
                    h_d=10.0, h_i=10.0, chi2_d=16.7, chi2_i=16.7, p_fa=1e-6,
                    window_samples=100, start_s=0.0, end_s=1.0, flow_ref_m3_s=Q0,
                    n_samples=1000)


def test_isolation_picks_each_column(model):
    """A noisy shift along each column of Υ_D is isolated as that incident.

    Shift: 0.1 × column (Δq̂ column in units of q_nom), noise 0.3 σ with σ from
    the quiet fixture's order of magnitude (θ: 0.003-0.01, Δq̂: 3e-6 m³/s).
    """
    rng = np.random.default_rng(SEED)
    sd = np.array([0.003, 0.001, 0.008, 3e-6])
    det = Detector(model, DetectorConfig(), _baseline_for_isolation(sd))
    scale = np.array([1.0, 1.0, 1.0, Q0])
    for name in INCIDENTS:
        col = np.array(DEFAULT_DIRECTIONS[name]) * scale
        for _ in range(20):
            delta = 0.1 * col + 0.3 * sd * rng.standard_normal(4)
            assert det.isolate(delta) == name


def test_gas_whose_annulus_pressure_rises_first_is_a_gas_influx(model):
    """A flow gain with θ̂_a *up* is a gas influx, and still a pack-off without Δq̂.

    On shallow wells the gas's added friction raises θ̂_a for its first tens of
    seconds, before the lighter column lowers it (DEFAULT_SIGN_FREE). Shift in
    window-mean σ: Δq̂ +40, θ̂_a +5 (the traced onset); with Δq̂ at 0 the same
    θ̂_a rise is a pack-off. Testing θ̂_a's sign for gas makes the first a pack-off.
    """
    sd = np.array([0.003, 0.001, 0.008, 3e-6])
    baseline = dataclasses.replace(_baseline_for_isolation(sd), window_sd_d=sd)
    gas = np.array([0.0, 0.0, 5.0, 40.0]) * sd
    packoff = np.array([0.0, 0.0, 5.0, 0.0]) * sd
    assert Detector(model, DetectorConfig(), baseline).isolate(gas) == 'gas_influx'
    assert Detector(model, DetectorConfig(), baseline).isolate(packoff) == 'pack_off'
    signed = DetectorConfig(sign_free={})
    assert Detector(model, signed, baseline).isolate(gas) == 'pack_off'


@pytest.mark.parametrize('sign_free, words', [
    ({'gas_influx': ('theta_x',)}, "sign_free['gas_influx']: 'theta_x' is not one of"),
    ({'gas_influx': ('delta_q_m3_s',)}, "'delta_q_m3_s' defines gas_influx"),
])
def test_a_wrong_sign_free_entry_is_refused(model, sign_free, words):
    """A sign-free entry that names no component, or a defining one, is a one-line error."""
    with pytest.raises(ValueError, match=words.replace('[', r'\[').replace(']', r'\]')):
        Detector(model, DetectorConfig(sign_free=sign_free), _baseline_for_isolation([0.01] * 4))


def test_localization_picks_each_segment(model):
    """A noisy rise of θ̂_ai is localised to segment i (Υ_I = I, eq. 12)."""
    rng = np.random.default_rng(SEED + 1)
    det = Detector(model, DetectorConfig(), _baseline_for_isolation([0.01] * 4))
    for i in range(4):
        for _ in range(20):
            delta = 0.01 * rng.standard_normal(4)
            delta[i] += 0.1
            assert det.localize(delta) == i + 1


def test_stream_batch_and_chunks_agree(model, quiet):
    """run() in one pass, run() on chunks and update() per sample give the same outputs.

    400 s with the quiet baseline: a pack-off from 250 s, raised; one cut in the quiet
    stretch, one in the pack-off's onset.
    """
    _, b = quiet
    t = np.arange(0.0, 400.0, DT)
    th, _ = _packoff_theta(model, t, 2, 250.0, 1.0e5, hold_s=10.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(synthetic_series(model, t, Q0, th, seed=SEED))
    one = Detector(model, DetectorConfig(), b).run(est)
    assert 'raised' in [e.event for e in one.events]
    det = Detector(model, DetectorConfig(), b)
    parts = [det.run(est.between(a, c)) for a, c in ((0, 1500), (1500, 2633), (2633, len(t)))]
    np.testing.assert_array_equal(np.concatenate([p.g_d for p in parts]), one.g_d)
    np.testing.assert_array_equal(np.concatenate([p.level for p in parts]), one.level)
    assert [e.t_s for p in parts for e in p.events] == [e.t_s for e in one.events]
    det = Detector(model, DetectorConfig(), b)
    g = np.array([det.update(e).g_d for e in est])
    np.testing.assert_array_equal(g, one.g_d)


@pytest.mark.parametrize('in_use', [False, True], ids=['no baseline', 'baseline in use'])
def test_online_learning_equals_offline(model, quiet, in_use):
    """start_learning / stop_learning learns what learn_baseline learns, with or without one.

    One estimate at a time (update()) around the start (100 s) and the stop (900 s) of
    learning, run() between them and to a minute after: the two paths carry one state.
    """
    est, b = quiet
    det = Detector(model, DetectorConfig(), b if in_use else None)
    k_start, k_stop, k_end = (int(np.searchsorted(est.t_s, x)) for x in (100.0, 900.0, 960.0))
    out = None
    levels, g_learning = [], []
    base = None
    for a, z, stream in ((0, k_start - 50, False), (k_start - 50, k_start + 50, True),
                         (k_start + 50, k_stop - 50, False), (k_stop - 50, k_stop + 50, True),
                         (k_stop + 50, k_end, False)):
        if not stream:
            part = det.run(est.between(a, z))
            levels += list(part.level) + list(part.incident)
            if det.learning:
                g_learning += list(part.g_d)
            continue
        for e in est.between(a, z):
            if e.t_s == pytest.approx(100.0):
                det.start_learning(e.t_s)
            out = det.update(e)
            levels += [out.level, out.incident]
            if out.learning:
                g_learning.append(out.g_d)
            if e.t_s == pytest.approx(900.0):
                assert out.learning
                base = det.stop_learning()
    # To a minute after learning ends: the new baseline in use, nothing raised.
    assert set(levels) == {'ok', 'none'}
    # With a baseline in use, detection went on while learning (g_D evaluated).
    assert (max(g_learning) > 0.0) == in_use
    np.testing.assert_allclose(base.mu0_d, b.mu0_d, rtol=1e-12)
    assert base.h_d == pytest.approx(b.h_d, rel=1e-9)
    assert not det.learning and det.baseline is base
    with pytest.raises(DataError):
        det.stop_learning()


def test_baseline_roundtrip(tmp_path, quiet):
    """save() / load() as YAML and JSON."""
    _, b = quiet
    for name in ('b.yaml', 'b.json'):
        b.save(tmp_path / name)
        back = Baseline.load(tmp_path / name)
        np.testing.assert_allclose(back.s_d, b.s_d)
        assert back.h_i == b.h_i and back.weibull_d == b.weibull_d
        assert back.null_d == b.null_d and back.null_i == b.null_i and len(b.null_d) == 4
    # A file written before the null law's weights: loaded, its thresholds kept as learned.
    old = {k: v for k, v in yaml.safe_load((tmp_path / 'b.yaml').read_text()).items()
           if not k.startswith('null')}
    (tmp_path / 'old.yaml').write_text(yaml.safe_dump(old))
    back = Baseline.load(tmp_path / 'old.yaml')
    assert back.null_d is None and back.h_d == b.h_d
    (tmp_path / 'bad.yaml').write_text('mu0_d: [1, 2]\n')
    with pytest.raises(DataError, match="bad.yaml: missing key 's_d'"):
        Baseline.load(tmp_path / 'bad.yaml')


def test_bad_estimates_never_raise(model, quiet):
    """NaN, wrong shape and invalid estimates repeat the last verdict."""
    est, b = quiet
    det = Detector(model, DetectorConfig(), b)
    det.run(est.between(0, 2000))
    v = est.values[2000].copy()
    v[0] = np.nan
    for e in (Estimate(200.0, v, True), Estimate(200.0, v[:3], True),
              Estimate(200.0, est.values[2000], False)):
        assert det.update(e).level == 'ok'


def _reynolds_model(well):
    """Friction ∝ q^1.8 (smooth-pipe turbulence), calibrated with eq. (2) on a sweep."""
    base = HydraulicsModel(well, example_calibration(well))

    def theta_true(q):
        # true friction / eq.-(2) friction of the example calibration
        f2 = base.friction_pa(q)
        f_true = base.friction_pa(Q0) * (np.asarray(q)[..., None] / Q0) ** 1.8
        return f_true / f2

    levels = np.repeat(np.arange(300, 1101, 100) * L_MIN, 1500)     # as bags/calibration_sweep
    t = np.arange(len(levels)) * DT
    sweep = synthetic_series(base, t, levels, theta_true(levels), seed=SEED)
    fitted = HydraulicsModel(well, fit_calibration(sweep, well, compressible=False))
    return base, fitted, theta_true


def test_flow_step_is_not_an_alarm_and_incident_after_it_is(model):
    """Pump 1000 → 1100 L/min at 900 s (ramp 20 s) with q^1.8 friction.

    Without an incident nothing is raised. A +1 bar pack-off in segment 2 starting
    150 s after the ramp ends is raised and isolated; one starting at the ramp is
    raised too (it keeps developing after the hold).
    """
    well = paper_well()
    base, fitted, theta_true = _reynolds_model(well)
    t = np.arange(0.0, 1500.0, DT)
    q = Q0 + 100 * L_MIN * np.clip((t - 900.0) / 20.0, 0, 1)
    th = theta_true(q)
    for start, expect in ((None, 0), (1070.0, 1), (900.0, 1)):
        th_run = th.copy()
        if start is not None:
            extra, _ = _packoff_theta(base, t, 2, start, 1.0e5, q=1100 * L_MIN, hold_s=150.0)
            th_run = th_run + (extra - 1.0)
        s = synthetic_series(base, t, q, th_run, seed=SEED + 7)
        d = diagnose(s, fitted, SYNTHETIC, baseline_interval_s=(100.0, 850.0))
        raised = [e for e in d.events if e.event == 'raised']
        assert len(raised) == expect, [(e.t_s, e.incident) for e in raised]
        if expect:
            assert raised[0].incident == 'pack_off' and raised[0].segment == 2
            assert raised[0].t_s < start + 200.0


def _iid_estimates(n, seed, q_m3_s=Q0, u_pct=50.0):
    """IID Gaussian estimates around θ = 1, Δq̂ = 0 (σ_θ = 0.01, σ_Δq = 1e-5 m³/s)."""
    rng = np.random.default_rng(seed)
    labels = estimate_labels(4)
    col = labels.index
    v = np.zeros((n, len(labels)))
    v[:, :7] = 1.0 + 0.01 * rng.standard_normal((n, 7))
    v[:, col('delta_q_m3_s')] = 1e-5 * rng.standard_normal(n)
    v[:, col('q_p_m3_s')] = q_m3_s
    v[:, col('u_c_pct')] = u_pct
    v[:, col('mpd_setpoint_pa')] = np.nan     # no MPD set point
    return EstimateSeries(np.arange(n) * DT, v, labels)


def test_no_chattering_one_alarm_for_an_interrupted_packoff(model):
    """On 40 s, off 20 s, on 40 s: one raised (in the first burst), one cleared ≥ 60 s later."""
    est = _iid_estimates(6000, SEED + 20)
    b = learn_baseline(est, 0.0, 200.0)
    on = ((est.t_s >= 300) & (est.t_s < 340)) | ((est.t_s >= 360) & (est.t_s < 400))
    est.values[on, 2] += 0.05      # θ̂_a, 5 σ
    est.values[on, 4] += 0.05      # θ̂_a2
    run = Detector(model, DetectorConfig(), b).run(est)
    alarm = [e for e in run.events if e.event != 'peak']
    assert [(e.event, e.incident, e.segment) for e in alarm] == [
        ('raised', 'pack_off', 2), ('cleared', 'pack_off', 2)]
    assert 300 < alarm[0].t_s < 320
    assert alarm[1].t_s >= 400 + 60
    assert alarm[1].message.startswith('Cleared: PACK-OFF')


def test_hold_keeps_an_active_alarm_and_blocks_a_new_one(model):
    """A pump step holds confirmation (level ok, holding) but an active alarm stays ERROR."""
    est = _iid_estimates(8000, SEED + 21)
    b = learn_baseline(est, 0.0, 200.0)
    t = est.t_s
    q = est.column('q_p_m3_s')
    q[t >= 500] = 1100 * L_MIN                     # known step at 500 s
    shift = (t >= 300) & (t < 560)                 # incident active across the step
    est.values[shift, 1] += 0.05                   # θ̂_b: bit nozzle plugging
    run = Detector(model, DetectorConfig(), b).run(est)
    k = np.searchsorted(t, [400.0, 520.0, 650.0])
    assert run.level[k[0]] == 'error' and run.incident[k[0]] == 'bit_nozzle_plugging'
    assert run.holding[k[1]] and run.level[k[1]] == 'error'
    assert [e.event for e in run.events] == ['raised', 'cleared']
    # the same step without an incident: holding, nothing raised
    est2 = _iid_estimates(8000, SEED + 22)
    est2.column('q_p_m3_s')[t >= 500] = 1100 * L_MIN
    est2.values[(t >= 500) & (t < 520), 0] += 0.2  # transient of θ̂_d during the step
    run2 = Detector(model, DetectorConfig(), b).run(est2)
    assert run2.events == [] and run2.holding[k[1]] and not run2.holding[k[2]]


def test_without_baseline_ok_and_learning_flag(model):
    """No baseline: ok/none; learning: ok/none with learning = True."""
    est = _iid_estimates(700, SEED + 23)
    det = Detector(model)
    out = det.update(est.estimate(0))
    expected = ('ok', 'none', False, 'No incident')
    assert (out.level, out.incident, out.learning, out.message) == expected
    det.start_learning(0.1)
    outs = [det.update(e) for e in est]
    assert all(o.learning and o.level == 'ok' for o in outs)
    b = det.stop_learning()
    assert b.n_samples == 700 and det.update(est.estimate(5)).learning is False


def test_window_covariance_equals_sample_covariance_on_iid_data():
    """For IID estimates M·cov(window means) = S (the paper's) up to sampling error.

    20000 samples give ~200 independent windows: relative error of a variance
    ≈ √(2/200) = 10 %; tolerance 30 %. The window-mean σ is σ/√M.
    """
    est = _iid_estimates(20000, SEED + 30)
    sample = learn_baseline(est, 0.0, 2000.0)
    window = learn_baseline(est, 0.0, 2000.0, DetectorConfig(covariance='window'))
    np.testing.assert_allclose(np.diag(window.s_d), np.diag(sample.s_d), rtol=0.3)
    np.testing.assert_allclose(sample.window_sd_d, np.sqrt(np.diag(sample.s_d) / 100), rtol=0.3)
    assert window.h_d < 3 * window.chi2_d        # close to χ²/2 on IID data


def test_noise_scaled_with_the_friction_at_a_lower_flow(model):
    """At a lower pump rate θ̂'s noise grows as the friction drops; S follows it.

    IID estimates at 1000 L/min for the baseline, then the pump slowed to
    700 L/min (held 90 s) with each θ's noise grown by its friction ratio
    f_j(1000) / f_j(700) and Δq̂'s by the annulus one: the baseline's S
    raises that as a change, the flow-scaled S raises nothing. Above the
    baseline's flow the scale stays 1.
    """
    from packoff_monitor.core.reference import FlowNoise
    q1 = 700 * L_MIN
    est = _iid_estimates(36000, SEED + 40)
    # Estimates are autocorrelated (a 5 s low-pass here), so that an excursion of g
    # lasts as long as the confirmation needs.
    a = 1.0 - math.exp(-DT / 5.0)
    v = est.values
    v[:, :8] = lfilter([a], [1.0, a - 1.0], v[:, :8] - v[:, :8].mean(axis=0), axis=0) \
        / math.sqrt(a / (2.0 - a)) + np.r_[np.ones(7), 0.0]
    col = est.labels.index
    low = est.t_s >= 300.0
    est.values[low, col('q_p_m3_s')] = q1
    ratio = model.friction_pa(Q0) / model.friction_pa(q1)
    assert (ratio > 1.5).all()
    for j, name in enumerate(est.labels[:7]):
        est.values[low, j] = 1.0 + (est.values[low, j] - 1.0) * ratio[j]
    est.values[low, col('delta_q_m3_s')] *= ratio[2]
    fixed = {'flow_correction': False, 'rereference': 'none'}
    b = learn_baseline(est, 0.0, 250.0)
    noise = FlowNoise(model, DetectorConfig(), b)
    sc_d, sc_i = noise.scales([q1, Q0, 1300 * L_MIN])
    np.testing.assert_allclose(sc_d[0], ratio[[0, 1, 2, 2]])
    np.testing.assert_allclose(sc_i[0], ratio[3:].max())
    assert (sc_d[1:] == 1.0).all() and (sc_i[1:] == 1.0).all()
    runs = {mode: Detector(model, DetectorConfig(noise_scaling=mode, **fixed), b).run(est)
            for mode in ('none', 'friction')}
    assert [e.event for e in runs['none'].events].count('raised') >= 1
    assert [e.event for e in runs['friction'].events] == []
    with pytest.raises(ValueError, match='noise_scaling'):
        Detector(model, DetectorConfig(noise_scaling='rms'), b)


def test_a_change_no_incident_explains_is_a_warning_not_an_alarm(model):
    """θ̂_d alone moving (no incident moves only it) warns; with the old rule it was raised.

    From a quiet state the alarm needs half a confirmation of plausibly
    isolated samples (``raise_explained``); a pack-off's θ̂_a rise meanwhile
    is raised within the confirmation.
    """
    est = _iid_estimates(6000, SEED + 50)
    b = learn_baseline(est, 0.0, 200.0)
    on = (est.t_s >= 300) & (est.t_s < 400)
    est.values[on, 0] += 0.05      # θ̂_d, 5 σ
    runs = {x: Detector(model, DetectorConfig(raise_explained=x), b).run(est)
            for x in (True, False)}
    assert [e.event for e in runs[False].events][:1] == ['raised']
    assert [e.event for e in runs[True].events] == []
    during = (est.t_s >= 320) & (est.t_s < 400)
    assert (runs[True].level[during] == 'warn').all()
    assert set(runs[True].incident[during]) == {'none'}
    est.values[on, 2] += 0.05      # ... and θ̂_a, θ̂_a2 with it: a pack-off in segment 2
    est.values[on, 4] += 0.05
    run = Detector(model, DetectorConfig(), b).run(est)
    raised = [e for e in run.events if e.event == 'raised']
    assert [(e.incident, e.segment) for e in raised] == [('pack_off', 2)]
    assert raised[0].t_s < 300 + 2 * DetectorConfig().confirm_samples * DT


def test_a_swing_that_decays_after_a_large_shift_ends_is_no_new_alarm(model):
    """A washout of ~160 σ ends over 30 s; θ̂_a and θ̂_a2 then swing up 30 σ.

    At the end of the development wells' large incidents the observer's other
    estimates swing by up to tens of per cent of the shift that ended and decay
    over a minute or two; read against the anchor, such a swing was raised as a
    further incident (a pack-off at the end of a plugged nozzle or a washout).
    Decaying (time constant 25 s) it is not raised; the same swing standing
    (200 s) is a further change, raised as a pack-off in segment 2. Without the
    rule (``settle_s`` 0) the decaying swing is raised too.
    """
    est = _iid_estimates(9000, SEED + 61)
    b = learn_baseline(est, 0.0, 200.0)
    t = est.t_s
    env = np.clip((530.0 - t) / 30.0, 0.0, 1.0) * (t >= 300.0)
    after = np.clip(t - 530.0, 0.0, None)
    washout = np.array(DEFAULT_DIRECTIONS['drillstring_washout'][:3])
    swings = {'decaying': 0.03 * np.exp(-after / 25.0) * (t >= 530.0),
              'standing': 0.03 * ((t >= 530.0) & (t < 730.0))}

    def events(swing, config):
        v = est.values.copy()
        v[:, :3] += 0.08 * env[:, None] * washout
        v[:, 2] += swing
        v[:, 4] += swing
        run = Detector(model, config, b).run(EstimateSeries(est.t_s, v, est.labels))
        return [(e.event, e.incident, e.segment) for e in run.events if e.event != 'peak']

    assert events(swings['decaying'], DetectorConfig()) == [
        ('raised', 'drillstring_washout', None), ('cleared', 'drillstring_washout', None)]
    assert events(swings['standing'], DetectorConfig()) == [
        ('raised', 'drillstring_washout', None), ('raised', 'pack_off', 2),
        ('cleared', 'pack_off', 2)]
    assert ('raised', 'pack_off', 2) in events(swings['decaying'], DetectorConfig(settle_s=0.0))


def test_the_swing_past_mu0_when_a_large_shift_ends_is_no_new_alarm(model):
    """A washout of ~180 σ ends over 30 s; θ̂_b then stands 7 σ past μ0 for 30 s.

    The swing is the observer settling (seen at the end of the hand-made
    suite's abrupt washouts and plugged nozzles, 4.4 σ after 118 σ). Read
    against the anchor that had followed the easing down, it fitted a plugged
    nozzle and was raised on top (it was, before the allowance); it is within
    ``on_top_fraction`` of the largest shift the alarm stood at, so one alarm
    is raised and cleared. The same swing after a washout of ~20 σ is a
    change of its own.
    """
    est = _iid_estimates(8000, SEED + 60)
    b = learn_baseline(est, 0.0, 200.0)
    t = est.t_s
    env = np.clip((530.0 - t) / 30.0, 0.0, 1.0) * (t >= 300.0)
    swing = (t >= 530.0) & (t < 560.0)
    washout = np.array(DEFAULT_DIRECTIONS['drillstring_washout'][:3])
    runs = []
    for size in (0.08, 0.01):                         # θ̂_b shift 0.16, 0.02 (σ of a mean 0.001)
        v = est.values.copy()
        v[:, :3] += size * env[:, None] * washout
        v[swing, 1] += 0.007
        x = EstimateSeries(est.t_s, v, est.labels)
        runs.append(Detector(model, DetectorConfig(), b).run(x))
    large, small = ([(e.event, e.incident) for e in r.events] for r in runs)
    assert large == [('raised', 'drillstring_washout'), ('cleared', 'drillstring_washout')]
    assert runs[0].events[1].t_s > 560.0
    assert small == [('raised', 'drillstring_washout'), ('raised', 'bit_nozzle_plugging'),
                     ('cleared', 'bit_nozzle_plugging')]


def test_a_warning_that_fits_no_incident_becomes_the_reference(model, quiet):
    """θ_d up by 1 % and staying (no incident moves θ_d up): an operating-point bias.

    The warning stands for ``bias_after_s``, then a ``rereferenced`` event takes its
    shift as μ0's offset and the level goes back to ok; a pack-off minutes later is
    raised against the new reference. Without the rule the warning stands to the end
    and the pack-off is raised as nothing else than that warning's call. The batch
    run and a loop of update() give the same events.
    """
    _, b = quiet
    t = np.arange(0.0, 1000.0, DT)
    th, _ = _packoff_theta(model, t, 2, 800.0, 2.0e5, hold_s=600.0)
    th[:, 0] += np.where(t >= 100.0, 0.01, 0.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(
        synthetic_series(model, t, Q0, th, seed=SEED + 41))
    cfg = DetectorConfig(bias_after_s=300.0)
    run = Detector(model, cfg, b).run(est, heartbeat_samples=10)
    kinds = [(e.event, e.incident, e.segment) for e in run.events]
    assert kinds[:2] == [('rereferenced', 'none', None), ('raised', 'pack_off', 2)], kinds
    bias = run.events[0]
    # 300 s after the run above threshold began (its onset: the first of an unbroken run).
    assert bias.t_s - bias.onset_s == pytest.approx(300.0, abs=0.15)
    assert 100.0 + 300.0 <= bias.t_s < 800.0 - 120.0
    assert bias.level == 'ok' and 'Operating-point bias' in bias.message
    assert 'calibrated' not in bias.message             # the flow is inside the sweep
    between = (t > bias.t_s + 20.0) & (t < 800.0)
    assert set(run.level[between]) == {'ok'}
    assert 800.0 < run.events[1].t_s < 800.0 + 60.0
    # Streaming = batch: one estimate at a time around the bias and the pack-off's raise.
    k_bias, k_raise = (int(np.searchsorted(est.t_s, e.t_s)) for e in run.events[:2])
    spans = [(k_bias - 200, k_bias + 200), (k_raise - 200, k_raise + 200)]
    assert _events_streamed_around(Detector(model, cfg, b), est, spans) == [
        (e.event, round(e.t_s, 1), e.message) for e in run.events]
    # Without the rule the warning stands (with short breaks) until the pack-off.
    old = Detector(model, dataclasses.replace(cfg, bias_after_s=0.0), b).run(est)
    assert 'rereferenced' not in [e.event for e in old.events]
    assert np.mean(old.level[(t > bias.t_s) & (t < 800.0)] == 'warn') > 0.8


def test_a_change_far_above_threshold_is_confirmed_sooner(model, quiet):
    """An abrupt 10 bar pack-off: its run confirms after 50-99 samples, not 100.

    Each sample beyond 4 h counts 1 + ln(g / 4 h): the raise comes at least
    half a confirmation after the run began and before a whole one; by count
    alone (``strong_factor`` 0) it comes a whole one after. A 1.2 bar pack-off
    that builds over a minute sits near h when its run begins and gains
    little. Streaming = batch.
    """
    _, b = quiet
    t = np.arange(0.0, 500.0, DT)
    th, _ = _packoff_theta(model, t, 2, 200.0, 10.0e5, rise_s=0.1, hold_s=200.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(
        synthetic_series(model, t, Q0, th, seed=SEED + 43))
    cfg = DetectorConfig()
    assert cfg.strong_factor == 4.0
    run = Detector(model, cfg, b).run(est)
    raised = [e for e in run.events if e.event == 'raised']
    assert [(e.incident, e.segment) for e in raised] == [('pack_off', 2)]
    run_s = raised[0].t_s - raised[0].onset_s
    assert 4.85 <= run_s < 9.0, run_s          # 50 samples at the least
    count = Detector(model, dataclasses.replace(cfg, strong_factor=0.0), b).run(est)
    first = [e for e in count.events if e.event == 'raised'][0]
    assert first.onset_s == pytest.approx(raised[0].onset_s)
    assert first.t_s - first.onset_s == pytest.approx(9.9, abs=0.05)
    # Streaming = batch, one estimate at a time from before the run began to after the raise.
    k0, k1 = (int(np.searchsorted(est.t_s, x)) for x in (raised[0].onset_s, raised[0].t_s))
    assert _events_streamed_around(Detector(model, cfg, b), est, [(k0 - 100, k1 + 100)]) == [
        (e.event, round(e.t_s, 1), e.message) for e in run.events]
    # A small build-up: raised no sooner than by count, within a few samples.
    th, _ = _packoff_theta(model, t, 2, 200.0, 1.2e5, rise_s=60.0, hold_s=200.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(
        synthetic_series(model, t, Q0, th, seed=SEED + 44))
    slow = [e for e in Detector(model, cfg, b).run(est).events if e.event == 'raised']
    slow0 = [e for e in Detector(model, dataclasses.replace(cfg, strong_factor=0.0), b)
             .run(est).events if e.event == 'raised']
    assert len(slow) == len(slow0) == 1
    assert 0.0 <= slow0[0].t_s - slow[0].t_s < 3.0


def test_a_small_flow_loss_the_glrt_underweighs_is_raised_by_the_flow_balance(model, quiet):
    """A loss of 30 window-mean σ of Δq̂ alone: g_D stays under h_D, the flow balance raises.

    S, the sample covariance, weighs Δq̂ far below its window-mean variance
    (Detector._flow_balance); the flow-balance test reads Δq̂'s shift in its
    own σ and raises it as lost circulation at k = ``flow_balance_sigma``.
    """
    _, b = quiet
    sd_q = b.window_sd_d[3]
    t = np.arange(0.0, 1500.0, DT)
    loss = np.where(t >= 1100.0, -30.0 * sd_q, 0.0)
    s = synthetic_series(model, t, Q0, np.ones(7), delta_q_m3_s=loss, seed=SEED)
    est = AdaptiveObserver(model, SYNTHETIC).run(s)
    off = Detector(model, DetectorConfig(flow_balance_sigma=0.0), b).run(est)
    assert [e for e in off.events if e.t_s > 1000.0] == []
    run = Detector(model, DetectorConfig(), b).run(est)
    raised = [e for e in run.events if e.event == 'raised']
    assert [e.incident for e in raised] == ['lost_circulation']
    assert 1100.0 < raised[0].t_s < 1160.0
    # Without the loss, the test raises nothing on the same noise.
    assert Detector(model, DetectorConfig(), b).run(quiet[0]).events == []


def test_the_flow_balance_reads_a_shift_from_the_nearer_reference(model, quiet):
    """μ0's kept offset or the calibration's μ0: a return towards the latter is no gain."""
    _, b = quiet
    det = Detector(model, DetectorConfig(), b)
    k, sd = DetectorConfig().flow_balance_sigma, b.window_sd_d[3]

    def share(shift):
        return det._flow_balance(det._nearer_q(np.asarray(shift)), None)
    assert share([k * sd, -k * sd]) == pytest.approx([b.h_d] * 2)
    det._ref_state.offset_d[3] = -10.0 * sd      # a settling kept part of a loss
    # Back to the calibration's μ0: +10 σ from μ0 in use, 0 from the nearer reference.
    assert share([10.0 * sd])[0] == 0.0
    assert share([(10.0 + k) * sd])[0] == pytest.approx(b.h_d)
    assert share([-k * sd])[0] == pytest.approx(b.h_d)
    assert Detector(model, DetectorConfig(flow_balance_sigma=0.0), b)._balance_k == 0.0


def test_a_packoff_after_a_kept_flow_offset_is_still_a_packoff(model, quiet):
    """μ0 kept part of a loss as its Δq̂ offset; the loss is over: a pack-off is a pack-off.

    Read against μ0 in use, Δq̂ stands +40 window-mean σ, which alone raises a
    gas influx (and a gain with θ̂_a rising fits one); from the nearer
    reference, the calibration's μ0, it has not moved: only the pack-off is
    raised, in its segment.
    """
    _, b = quiet
    t = np.arange(0.0, 1330.0, DT)
    th, _ = _packoff_theta(model, t, 2, 1000.0, 1.0e5, hold_s=60.0)
    est = AdaptiveObserver(model, SYNTHETIC).run(synthetic_series(model, t, Q0, th, seed=SEED))
    det = Detector(model, DetectorConfig(), b)
    det._ref_state.offset_d[3] = -40.0 * b.window_sd_d[3]   # as a settling would keep it
    raised = [e for e in det.run(est).events if e.event == 'raised']
    assert [(e.incident, e.segment) for e in raised] == [('pack_off', 2)]
    assert 1000.0 < raised[0].t_s < 1060.0
