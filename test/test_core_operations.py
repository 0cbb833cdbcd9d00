"""Operations the calibration did not foresee: its spread, the re-reference, the flow range."""

from dataclasses import replace

import numpy as np
from packoff_monitor.core.baseline import learn_baseline
from packoff_monitor.core.detector import Detector, DetectorConfig
from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
from packoff_monitor.core.observer import Estimate, estimate_labels, EstimateSeries
from packoff_monitor.core.synthetic import (example_calibration, paper_well,
                                            power_law_calibration)
from packoff_monitor.rig import RigSeries
import pytest

L_MIN = 1.0e-3 / 60.0
LEVELS = np.array([600.0, 800.0, 1000.0, 1200.0, 1400.0]) * L_MIN
#: θ_a the calibration expects at each level: a bend at 1200 L/min (laminar to turbulent).
THETA_A = np.array([1.0, 1.0, 1.0, 1.06, 1.06])


@pytest.fixture(scope='module')
def model():
    """Return the paper well with a sweep whose θ_a bends between two levels."""
    well = paper_well()
    cal = example_calibration(well)
    f = HydraulicsModel(well, cal).friction_pa
    resid = {t: [0.0] * len(LEVELS) for t in cal.k1_pa}
    resid['a'] = [float((th - 1.0) * f(q)[2]) for q, th in zip(LEVELS, THETA_A)]
    return HydraulicsModel(well, replace(cal, flow_levels_m3_s=tuple(LEVELS),
                                         residual_pa=resid))


def test_the_spread_is_the_leave_one_out_error_and_grows_beyond_the_sweep(model):
    a = model.terms.index('a')
    spread = np.array([model.calibration_spread(q)[a] for q in LEVELS])
    # Interpolating 1000 from 800 and 1200 misses by 0.03; 1200 from 1000 and 1400 by 0.03;
    # the end levels from the next one with the least-squares slope of the next three
    # (800-1200: 1.0, 1.0, 1.06, slope 0.06/400 L/min): 600 from 800 (0.97) by 0.03, 1400
    # from 1200 (1.09) by 0.03.
    np.testing.assert_allclose(spread, [0.03, 0.0, 0.03, 0.03, 0.03], atol=1e-9)
    assert model.calibration_spread(1100 * L_MIN)[a] == pytest.approx(0.03)
    # Beyond the sweep θ continues from the end level along the end levels' slope
    # (1000-1400: 1.0, 1.06, 1.06, slope 0.06/400 L/min, 1.075 at 1500), where holding the
    # end level's residual in Pa would have let it drift back towards 1; below, 600-1000
    # are flat. It is continuous at the end levels.
    assert model.expected_theta(1500 * L_MIN)[a] == pytest.approx(1.075)
    assert model.expected_theta(500 * L_MIN)[a] == pytest.approx(1.0)
    for q in LEVELS[[0, -1]]:
        np.testing.assert_allclose(model.expected_theta(q * (1 + 1e-9)),
                                   model.expected_theta(q * (1 - 1e-9)), atol=1e-8)
        assert model.expected_delta_q(q * (1 + 1e-9)) == pytest.approx(
            model.expected_delta_q(q * (1 - 1e-9)), abs=1e-12)
    assert model.calibration_spread(1500 * L_MIN)[a] == pytest.approx(0.03 * 1.5)
    assert not model.outside_flow_range(LEVELS).any()
    assert model.outside_flow_range([500 * L_MIN, 1500 * L_MIN]).all()


def _estimates(model, q_l_min, theta_a, seed=3):
    """IID estimates (σ_θ = 0.01) at a flow and a θ_a level per sample."""
    labels = estimate_labels(model.n_annulus)
    n = len(q_l_min)
    rng = np.random.default_rng(seed)
    col = labels.index
    v = np.zeros((n, len(labels)))
    n_t = len(model.terms)
    v[:, :n_t] = 1.0 + 0.01 * rng.standard_normal((n, n_t))
    v[:, col('theta_a')] += theta_a - 1.0
    v[:, col('delta_q_m3_s')] = 1e-5 * rng.standard_normal(n)
    v[:, col('q_p_m3_s')] = q_l_min * L_MIN
    v[:, col('u_c_pct')] = 50.0
    v[:, col('mpd_setpoint_pa')] = np.nan     # no MPD set point
    return EstimateSeries(np.arange(n) * 0.1, v, labels)


def _run(model, shift, rereference):
    """Baseline at 1000 L/min; a step to 1100 L/min at 600 s; θ_a moves by ``shift`` with it."""
    t = np.arange(0.0, 1500.0, 0.1)
    q = np.where(t >= 600.0, 1100.0, 1000.0)
    expected = np.interp(q * L_MIN, LEVELS, THETA_A)
    est = _estimates(model, q, expected + np.where(t >= 600.0, shift, 0.0))
    cfg = DetectorConfig(rereference=rereference)
    base = learn_baseline(est, 0.0, 500.0, cfg)
    return Detector(model, cfg, base).run(est)


def test_a_level_the_calibration_could_not_predict_is_absorbed(model):
    # θ_a at 1100 L/min 0.025 (25 σ of a window mean) off the sweep's interpolation:
    # within the bound, 2 x 0.03 (the spread) x 100/200 (half a level spacing away).
    run = _run(model, 0.025, 'calibrated')
    assert not [e for e in run.events if e.event == 'raised']
    assert not run.holding[-1] and run.g_d[-1] < run.h_d
    # The paper's fixed μ0 raises it (as an annulus change) once the hold ends.
    fixed = _run(model, 0.025, 'none')
    assert [e.incident for e in fixed.events if e.event == 'raised']


def test_a_change_beyond_the_spread_is_raised(model):
    run = _run(model, 0.12, 'calibrated')
    raised = [e for e in run.events if e.event == 'raised']
    assert raised and raised[0].incident == 'pack_off'
    assert 690.0 < raised[0].t_s < 1000.0


@pytest.fixture(scope='module')
def laminar():
    """Return the paper well with a 600-1400 L/min sweep whose annulus friction goes as q^0.8."""
    well = paper_well()
    cal = example_calibration(well)
    exps = {t: (1.8 if t == 'd' else 2.0 if t == 'b' else 0.8) for t in cal.k1_pa}
    return HydraulicsModel(well, power_law_calibration(cal, LEVELS, exps))


def test_beyond_the_sweep_the_bound_covers_any_steeper_friction_law(laminar):
    """Beyond the sweep θ may stand above the continued law, by a regime's change at most."""
    from packoff_monitor.core.hydraulics import TRANSITION_ELASTICITY, TURBULENT_ELASTICITY
    model = laminar
    assert not model.regime_bound(1000 * L_MIN).any()
    assert not model.regime_bound(1400 * L_MIN).any()
    e = model._elasticity_levels[-1]
    a, b = model.terms.index('a'), model.terms.index('b')
    assert e[a] == pytest.approx(0.8, abs=0.02) and e[b] >= TURBULENT_ELASTICITY
    r = 1500.0 / 1400.0
    np.testing.assert_allclose(model.regime_bound(1500 * L_MIN),
                               np.where(e < TURBULENT_ELASTICITY,
                                        r ** (TRANSITION_ELASTICITY - e) - 1.0, 0.0))
    assert model.regime_bound(1700 * L_MIN)[a] > model.regime_bound(1500 * L_MIN)[a] > 0.0
    assert model.regime_bound(1500 * L_MIN)[b] == 0.0          # the nozzles: no regime ahead
    e0 = model._elasticity_levels[0]
    np.testing.assert_allclose(model.regime_bound(500 * L_MIN), (600.0 / 500.0) ** e0 - 1.0)


def _beyond(model, shift, regime_bound=True):
    """Baseline at 1000 L/min; a step to 1650 L/min, beyond the sweep, at 600 s."""
    t = np.arange(0.0, 1500.0, 0.1)
    q = np.where(t >= 600.0, 1650.0, 1000.0)
    expected = np.array([model.expected_theta(x * L_MIN)[2] for x in q])
    est = _estimates(model, q, expected + np.where(t >= 600.0, shift, 0.0))
    cfg = DetectorConfig(regime_bound=regime_bound)
    base = learn_baseline(est, 0.0, 500.0, cfg)
    run = Detector(model, cfg, base).run(est)
    return [e for e in run.events if e.event == 'raised'], run


def test_a_regime_beyond_the_sweep_is_absorbed_and_a_larger_change_raised(laminar):
    # θ_a 0.25 above the continued law at 1650 L/min (the annulus turned turbulent beyond
    # a laminar sweep): within the regime bound (0.44 there), beyond 2 x the spread (0.19).
    a = laminar.terms.index('a')
    assert 0.4 < laminar.regime_bound(1650 * L_MIN)[a] < 0.45
    assert 2.0 * laminar.calibration_spread(1650 * L_MIN)[a] < 0.2
    raised, run = _beyond(laminar, 0.25)
    assert not raised and not (run.level != 'ok').any()
    assert [e.incident for e in _beyond(laminar, 0.25, regime_bound=False)[0]] == ['pack_off']
    assert [e.incident for e in _beyond(laminar, 0.6)[0]] == ['pack_off']
    # A friction can only grow faster beyond the sweep: a drop of as much is not absorbed
    # (θ_a down alone fits no incident: a warning, then an operating-point bias).
    _, run = _beyond(laminar, -0.25)
    assert (run.level[run.t_s > 600.0] == 'warn').any()


def test_a_rate_dependent_flow_difference_is_calibrated():
    """A choke flow meter that reads more the faster the mud runs: in the sweep, then in μ0."""
    from packoff_monitor.bag.series import read_rig_series
    from packoff_monitor.well import load_well
    from pathlib import Path
    bags = Path(__file__).resolve().parents[1] / 'bags'
    well = load_well(bags / 'paper_well.yaml')
    sweep = read_rig_series(bags / 'calibration_sweep', well.n_annulus)
    m = np.array(sweep.matrix, dtype=float)
    cols = [c.key for c in __import__('packoff_monitor.rig', fromlist=['channels']).channels(
        well.n_annulus)]
    q_p, q_c = cols.index('pump_flow_m3_s'), cols.index('choke_flow_m3_s')
    # +0.8 % of the flow per 1000 L/min: +8 L/min at 1000, +12.5 at 1250 L/min.
    bias = 0.008 * m[:, q_p] ** 2 / (1000 * L_MIN)
    m[:, q_c] += bias
    cal = fit_calibration(RigSeries(sweep.t_s, m, sweep.start_ns), well)
    levels = np.asarray(cal.flow_levels_m3_s)
    expect = 0.008 * levels ** 2 / (1000 * L_MIN)
    np.testing.assert_allclose(cal.flow_difference_m3_s, expect, atol=0.6 * L_MIN)
    model = HydraulicsModel(well, cal)
    q = 0.5 * (levels[2] + levels[3])
    assert model.expected_delta_q(q) == pytest.approx(0.008 * q ** 2 / (1000 * L_MIN),
                                                      abs=0.6 * L_MIN)
    again = HydraulicsModel(well, type(cal).from_dict(cal.to_dict()))
    assert again.expected_delta_q(q) == pytest.approx(model.expected_delta_q(q))


# Slow (the drawn well's sweep is simulated); fast-lane cover: the observer's streaming =
# batch tests run the local flows (test_core_batch), and the paper bag's results with them
# (test_core_bags).
@pytest.mark.slow
def test_local_flows_keep_a_choke_move_out_of_the_friction_estimates():
    """A 10 % choke move on a drawn well that settles slowly: θ̂ stays nearer its level.

    Development well r1201 of the random suite (3659 m, Herschel-Bulkley mud,
    1860 L/min, casing compliance): after the choke closes the well takes
    minutes to pressurise, and read at q_p the friction estimates swing. The
    series is noise-free, so that what is measured is the transient alone:
    from 20 s to 150 s after the move the local flows at least halve the mean
    deviation of θ̂_d, θ̂_b and θ̂_a from their level before it, and their 5 s
    low-pass (the default) takes at least 20 % more off θ̂_d's and 40 % more off
    θ̂_b's and θ̂_a's than the 10 s one it replaced (docs/method.md §2). About 30 s:
    the well's sweep is simulated.
    """
    from packoff_monitor import sim
    from packoff_monitor.core.observer import AdaptiveObserver, ObserverConfig
    from packoff_testbed.random_suite import _rng, calibrate, draw_well, max_cell_m
    rw = draw_well(_rng(1201, 0), 'r1201', 1201)
    model = calibrate(rw)
    raw = {'duration_s': 600.0, 'sample_rate_hz': 10.0, 'seed': 3,
           'noise': {'relative_std': 0.0}, 'numerics': {'max_cell_m': max_cell_m(rw)},
           'pump_flow_l_min': rw.nominal_flow_l_min, 'backpressure_pump_flow_l_min': 0.0,
           'choke': {'opening_pct': {'steps': [[0, 50], [300, 40]], 'ramp_s': 4.0}}}
    series = sim.simulate(sim.scenario_from_dict(raw, source='choke move',
                                                 well=rw.well)).series
    dev = {}
    for key, config in (('paper', ObserverConfig(local_flow=False)),
                        ('local', ObserverConfig()),
                        ('local 10 s', ObserverConfig(local_flow_time_constant_s=10.0))):
        est = AdaptiveObserver(model, config).run(series)
        theta, t = est.values[:, :3], est.t_s
        before = theta[(t > 200.0) & (t < 295.0)].mean(axis=0)
        dev[key] = np.abs(theta[(t > 320.0) & (t < 450.0)] - before).mean(axis=0)
    assert ObserverConfig().local_flow_time_constant_s == 5.0
    assert np.all(dev['local'] < 0.5 * dev['paper']), dev
    assert np.all(dev['local'] < np.array([0.8, 0.6, 0.6]) * dev['local 10 s']), dev


def _choke_step(model, shift, baseline_pressure=True):
    """Baseline at 50 bar; the choke closes at 600 s and p̂_c rises to 150 bar.

    θ̂_d and θ̂_b move by ``shift`` with the pressure (the mud's density), the flow stays.
    """
    t = np.arange(0.0, 1500.0, 0.1)
    after = t >= 600.0
    est = _estimates(model, np.full(len(t), 1000.0), 1.0)
    col = est.labels.index
    est.values[:, col('u_c_pct')] = np.where(after, 40.0, 50.0)
    est.values[:, col('p_c_hat_pa')] = np.where(after, 150.0e5, 50.0e5)
    est.values[:, col('theta_d')] += np.where(after, shift, 0.0)
    est.values[:, col('theta_b')] += np.where(after, shift, 0.0)
    cfg = DetectorConfig()
    base = learn_baseline(est, 0.0, 500.0, cfg)
    assert base.choke_pressure_ref_pa == pytest.approx(50.0e5)
    if not baseline_pressure:
        base = replace(base, choke_pressure_ref_pa=None)
    return Detector(model, cfg, base).run(est)


def test_a_back_pressure_step_may_move_the_friction_by_the_density_change(model):
    # 100 bar at β = 2.2 GPa: the mud 0.45 % denser; θ_d and θ_b move by 0.4 %, 4 σ of a
    # window mean, within the bound (0.45 %), and the re-reference keeps it.
    assert model.well.bulk_modulus_pa == pytest.approx(2.2e9)
    run = _choke_step(model, 0.004)
    assert not [e for e in run.events if e.event == 'raised']
    assert run.g_d[-1] < run.h_d
    # A baseline file written before the choke pressure was kept knows no allowance.
    old = _choke_step(model, 0.004, baseline_pressure=False)
    assert [e for e in old.events if e.event == 'raised']
    # A drill-string change of 3 % is far beyond what the density explains.
    big = _choke_step(model, -0.03)
    assert [e.incident for e in big.events if e.event == 'raised'][0] == 'drillstring_washout'


def test_the_density_allowance_leaves_the_flow_difference_alone(model):
    from packoff_monitor.core.reference import Settling
    est = _estimates(model, np.full(6000, 1000.0), 1.0)
    est.values[:, est.labels.index('p_c_hat_pa')] = 50.0e5
    cfg = DetectorConfig()
    base = learn_baseline(est, 0.0, 500.0, cfg)
    settle = Settling(model, cfg, base)
    r = 4 + model.n_annulus
    lo, at_ref = settle.bounds(1000.0 * L_MIN, r, 50.0e5)
    np.testing.assert_array_equal(lo, -at_ref)         # symmetric inside the sweep
    np.testing.assert_allclose(at_ref, 0.0, atol=1e-12)
    b = settle.bounds(1000.0 * L_MIN, r, 150.0e5)[1]
    want = 100.0e5 / 2.2e9
    np.testing.assert_allclose(b[[0, 1, 2]], want, rtol=1e-9)
    np.testing.assert_allclose(b[4:], want, rtol=1e-9)
    assert b[3] == 0.0
    # Lower pressure counts as much as higher.
    np.testing.assert_allclose(settle.bounds(1000.0 * L_MIN, r, 0.0)[1], b * 0.5, rtol=1e-9)


def test_settling_lasts_five_time_constants_of_the_well_pressure(model):
    """Behind a stiff choke the well fills for minutes: μ0 follows until it has settled."""
    from packoff_monitor.core.holds import HoldRule
    from packoff_monitor.core.reference import Settling
    est = _estimates(model, np.full(6000, 1000.0), 1.0)
    cfg = DetectorConfig()
    base = learn_baseline(est, 0.0, 500.0, cfg)
    settle = Settling(model, cfg, base)
    c = model.drillstring_compliance_m3_pa + model.annulus_compliance_m3_pa
    q = 1000.0 * L_MIN
    p0 = model.well.choke_downstream_pressure_pa
    low, high = p0 + 10.0e5, p0 + 250.0e5
    tau = 2.0 * c * 250.0e5 / q
    assert 5.0 * tau > cfg.rereference_settle_s        # this well's V/β at 250 bar
    np.testing.assert_allclose(settle.duration_s([low, high, high], [q, q, 0.0]),
                               [cfg.rereference_settle_s, 5.0 * tau, cfg.rereference_settle_s])
    off = Settling(model, DetectorConfig(rereference_time_constants=0.0), base)
    assert off.duration_s(high, q) == cfg.rereference_settle_s
    # A hold ending at 0 s; samples 1 s after the plain settling would have ended.
    t = np.array([0.0, cfg.rereference_settle_s + 1.0])
    rule = HoldRule(cfg)
    holds = rule.apply(t, np.full(2, q), np.full(2, 50.0), rule.new_state())
    holds.hold_end[:] = [True, False]
    holds.holding[:] = False
    for p_c, want in ((low, False), (high, True)):
        st = settle.new_state()
        got = settle.settling(t, holds, st, np.full(2, p_c), np.full(2, q))
        assert got.tolist() == [True, want]
    # Split or not, the same samples settle (the duration is each sample's own).
    st = settle.new_state()
    parts = [settle.settling(t[k:k + 1], _take(holds, k), st, [high], [q]) for k in range(2)]
    assert np.concatenate(parts).tolist() == [True, True]


def _take(holds, k):
    """Sample ``k`` of a hold record."""
    from dataclasses import fields, replace
    return replace(holds, **{f.name: getattr(holds, f.name)[k:k + 1] for f in fields(holds)
                             if isinstance(getattr(holds, f.name), np.ndarray)})


def _incident_during_a_change(model):
    """Return estimates and a baseline: a step to 1100 L/min at 600 s, θ_a 0.02 off the sweep.

    A further +0.10 on θ_a (an incident) from 650 to 1100 s: it begins while μ0 settles.
    """
    t = np.arange(0.0, 1550.0, 0.1)
    q = np.where(t >= 600.0, 1100.0, 1000.0)
    expected = np.interp(q * L_MIN, LEVELS, THETA_A)
    extra = np.where(t >= 600.0, 0.02, 0.0) + np.where((t >= 650.0) & (t < 1100.0), 0.10, 0.0)
    est = _estimates(model, q, expected + extra)
    base = learn_baseline(est, 0.0, 500.0, DetectorConfig())
    return est, base


def test_an_alarm_raised_while_settling_clears_when_its_incident_ends(model, monkeypatch):
    est, base = _incident_during_a_change(model)
    run = Detector(model, DetectorConfig(), base).run(est)
    kinds = [(e.event, e.incident) for e in run.events if e.event in ('raised', 'cleared')]
    assert kinds == [('raised', 'pack_off'), ('cleared', 'pack_off')], kinds
    cleared = [e.t_s for e in run.events if e.event == 'cleared'][0]
    assert 1100.0 < cleared < 1250.0
    assert run.level[-1] == 'ok'
    # The same, one estimate at a time around the raise (710 s) and the clear (1168 s), the
    # rest in batch, and in chunks that cut where the settling changes.
    det = Detector(model, DetectorConfig(), base)
    levels, g_d = [], []
    for a, z, stream in ((0, 7000, False), (7000, 7300, True), (7300, 11500, False),
                         (11500, 11800, True), (11800, len(est), False)):
        if stream:
            outs = [det.update(Estimate(float(est.t_s[k]), est.values[k], True))
                    for k in range(a, z)]
            levels += [o.level for o in outs]
            g_d += [o.g_d for o in outs]
        else:
            part = det.run(est.between(a, z))
            levels += list(part.level)
            g_d += list(part.g_d)
    assert levels == list(run.level)
    np.testing.assert_array_equal(g_d, run.g_d)
    parts = Detector(model, DetectorConfig(), base)
    cuts = [0, 7000, 7001, 11000, len(est)]
    levels = np.concatenate([parts.run(est.between(a, b)).level
                             for a, b in zip(cuts[:-1], cuts[1:])])
    assert list(levels) == list(run.level)
    # What remains when the incident has gone (about the sweep's own error) is the offset,
    # not the bound (0.03) that the incident had filled.
    assert 0.01 < det._ref_state.offset_d[2] < 0.025
    after = est.t_s > 1300.0
    assert set(run.level[after]) == {'ok'} and np.median(run.g_d[after]) < 0.2 * run.h_d
    # Had the settling ended on time, the incident's part in the offset (the bound, 0.03)
    # would stand against the estimates once it is over, and the alarm would not clear.
    monkeypatch.setattr(Detector, '_follow_alarm', lambda self, verdict, f, j, t_s: None)
    stuck = Detector(model, DetectorConfig(), base).run(est)
    assert [e.event for e in stuck.events if e.event in ('raised', 'cleared')] == ['raised']
    assert stuck.level[-1] == 'error'
