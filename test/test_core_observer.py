"""Adaptive observer (eq. 3-4) on data generated from its own model."""

import numpy as np
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.observer import (AdaptiveObserver, estimate_labels, first_order,
                                           ObserverConfig)
from packoff_monitor.core.synthetic import (example_calibration, paper_well,
                                            synthetic_series)
from packoff_monitor.rig import RigSample, RigSeries
import pytest

SEED = 7
L_MIN = 1.0e-3 / 60.0


@pytest.fixture(scope='module')
def model():
    """Return the paper's well with the example calibration."""
    well = paper_well()
    return HydraulicsModel(well, example_calibration(well))


def test_labels_fixed_order():
    """The order others code against."""
    assert estimate_labels(2) == ('theta_d', 'theta_b', 'theta_a', 'theta_a1', 'theta_a2',
                                  'delta_q_m3_s', 'p_p_hat_pa', 'p_c_hat_pa', 'q_b_hat_m3_s',
                                  'q_p_m3_s', 'u_c_pct', 'q_bpp_m3_s', 'mpd_setpoint_pa',
                                  'sensors_out')


def test_converges_to_true_theta(model):
    """θ̂ → θ on eq. (1e-1h) data with 0.1 % noise.

    τ = 20 s: after 10 τ the start error is e⁻¹⁰. The mean over the last 200 s
    has std ≈ σ_θ/√(200/2τ); σ_θ ≤ 0.05 for the noisiest term (a1), so the
    tolerance 0.02 is > 4 std.
    """
    theta = np.array([1.1, 0.9, 0.0, 1.3, 1.0, 1.2, 1.1])
    f = model.friction_pa(950 * L_MIN)
    theta[2] = theta[3:] @ f[3:] / f[2]          # θ_a f_a = Σ θ_ai f_ai
    t = np.arange(0.0, 600.0, 0.1)
    s = synthetic_series(model, t, 950 * L_MIN, theta, seed=SEED, delta_q_m3_s=2e-4)
    est = AdaptiveObserver(model).run(s)
    tail = est.values[t > 400]
    np.testing.assert_allclose(tail[:, :7].mean(axis=0), theta, atol=0.02)
    assert tail[:, 7].mean() == pytest.approx(2e-4, abs=2e-5)
    assert np.all(est.valid[t > 60.0]) and not np.any(est.valid[t < 59.0])


def test_tracks_theta_with_time_constant(model):
    """A step of θ_b is followed with the configured time constant (63 % after τ).

    The synthetic pressures step without the volume a real drillstring would
    need to compress, so the local flows (``local_flow``) would read a storage
    transient that is not there: the law is tested at q_b := q_p.
    """
    t = np.arange(0.0, 200.0, 0.1)
    theta = np.ones((len(t), 7))
    theta[t >= 50.0, 1] = 1.2
    s = synthetic_series(model, t, 1000 * L_MIN, theta, noise_rel=0.0)
    obs = AdaptiveObserver(model, ObserverConfig(theta_time_constant_s=20.0,   # τ = 20 s
                                                 max_time_constant_s=0.0,     # unbounded
                                                 local_flow=False))
    est = obs.run(s)
    k = np.searchsorted(t, 70.0)
    assert est.values[k, 1] == pytest.approx(1.0 + 0.2 * (1 - np.exp(-1)), abs=0.005)


@pytest.mark.parametrize('bound_s', [18.0, 0.0])
def test_at_a_low_flow_the_law_is_never_slower_than_its_bound(model, bound_s):
    """At 400 L/min the gain of τ = 5 s at 1000 L/min alone gives a time constant of minutes."""
    t = np.arange(0.0, 300.0, 0.1)
    theta = np.ones((len(t), 7))
    theta[t >= 100.0, 1] = 1.2
    s = synthetic_series(model, t, 400 * L_MIN, theta, noise_rel=0.0)
    est = AdaptiveObserver(model, ObserverConfig(max_time_constant_s=bound_s,
                                                 local_flow=False)).run(s)
    k = np.searchsorted(t, 118.0)
    if bound_s > 0:       # 18 s after the step: 1 - 1/e of it
        assert est.values[k, 1] == pytest.approx(1.0 + 0.2 * (1 - np.exp(-1)), abs=0.005)
    else:
        f = model.friction_pa(400 * L_MIN)[1] / model.friction_pa(1000 * L_MIN)[1]
        assert 5.0 / f ** 2 > 40.0
        assert est.values[k, 1] < 1.0 + 0.2 * (1 - np.exp(-18.0 / 40.0))


def test_stream_equals_batch_and_chunks(model):
    """update() per sample, run() on chunks and run() in one pass agree exactly."""
    t = np.arange(0.0, 60.0, 0.1)
    s = synthetic_series(model, t, 800 * L_MIN, np.ones(7), seed=SEED)
    one = AdaptiveObserver(model).run(s)
    obs = AdaptiveObserver(model)
    chunks = [obs.run(s.between(a, b)) for a, b in ((0, 100), (100, 333), (333, len(t)))]
    np.testing.assert_array_equal(np.vstack([c.values for c in chunks]), one.values)
    obs = AdaptiveObserver(model)
    stream = np.array([obs.update(x).values for x in s])
    np.testing.assert_array_equal(stream, one.values)


def test_first_order_loop_orders_agree():
    """Over samples (n ≤ k) and over columns (n > k): the same floats, any cut."""
    rng = np.random.default_rng(SEED)
    c, d, y0 = rng.uniform(0, 1, (50, 7)), rng.normal(0, 1e5, (50, 7)), rng.normal(0, 1, 7)
    one = first_order(c, d, y0)
    rows = [first_order(c[i:i + 1], d[i:i + 1], one[i - 1] if i else y0)[0]
            for i in range(50)]
    np.testing.assert_array_equal(np.array(rows), one)
    two = first_order(c[:20], d[:20], y0)
    np.testing.assert_array_equal(np.vstack([two, first_order(c[20:], d[20:], two[-1])]),
                                  one)


@pytest.mark.parametrize('config', [ObserverConfig(), ObserverConfig(momentum_gain_1_s=0.5),
                                    ObserverConfig(storage='choke')],
                         ids=['default', 'momentum', 'choke storage'])
def test_one_step_streaming_batch_and_merged_segments_bit_for_bit(model, config):
    """update() per sample = run() = run() in chunks, exactly, with sensors out and NaN."""
    t = np.arange(0.0, 120.0, 0.1)
    s = synthetic_series(model, t, 900 * L_MIN, np.ones(7), seed=SEED)
    m = s.matrix.copy()
    m[[30, 31, 500], 0] = np.nan                    # bad samples: held
    m[200:210, 3] = 0.0                             # pumps off
    m[300:320, 5] = np.nan                          # choke flow missing: g_c stands in
    s = RigSeries(t, m)
    mask = np.zeros(len(t), dtype=int)
    mask[400:700] = 0b100                           # sensor 3 out: segments 2-3 merged
    mask[700:800] = 0b110                           # sensors 2, 3 out: segments 1-3
    one = AdaptiveObserver(model, config).run(s, mask)
    obs = AdaptiveObserver(model, config)
    stream = np.array([obs.update(x, int(k)).values for x, k in zip(s, mask)])
    np.testing.assert_array_equal(stream, one.values)
    obs = AdaptiveObserver(model, config)
    parts = [obs.run(s.between(a, b), mask[a:b])
             for a, b in ((0, 1), (1, 450), (450, 451), (451, 750), (750, len(t)))]
    np.testing.assert_array_equal(np.vstack([p.values for p in parts]), one.values)
    np.testing.assert_array_equal(np.concatenate([p.valid for p in parts]), one.valid)
    assert one.column('theta_a2')[600] == one.column('theta_a3')[600]   # merged


def test_state_roundtrip(model):
    """from_state(state()) continues identically."""
    t = np.arange(0.0, 20.0, 0.1)
    s = synthetic_series(model, t, 800 * L_MIN, np.ones(7), seed=SEED)
    a = AdaptiveObserver(model)
    a.run(s.between(0, 100))
    b = AdaptiveObserver.from_state(model, a.config, a.state())
    np.testing.assert_array_equal(a.run(s.between(100, 200)).values,
                                  b.run(s.between(100, 200)).values)
    a.set_sensors_out(0b100)                        # the merged state carries over too
    b = AdaptiveObserver.from_state(model, a.config, a.state())
    assert b.sensors_out == 0b100
    np.testing.assert_array_equal(a.run(s.between(100, 200)).values,
                                  b.run(s.between(100, 200)).values)


def test_bad_samples_hold_and_never_raise(model):
    """NaN, inf, pumps off and a wrong shape: valid False, parameters held."""
    t = np.arange(0.0, 10.0, 0.1)
    s = synthetic_series(model, t, 800 * L_MIN, np.ones(7), seed=SEED)
    obs = AdaptiveObserver(model, ObserverConfig(warmup_s=0.0))
    obs.run(s.between(0, 50))
    before = obs.state().theta.copy()
    bad = s.matrix[50].copy()
    for col, value in ((0, np.nan), (8, np.inf), (3, 0.0)):
        row = bad.copy()
        row[col] = value
        e = obs.update(RigSample.from_vector(5.0, row))
        assert not e.valid
        np.testing.assert_array_equal(obs.state().theta, before)
    e = obs.update(RigSample.from_vector(5.0, bad[:-1]))
    assert not e.valid
    # A missing choke flow alone is tolerated (the choke characteristic or q_p stands in).
    row = bad.copy()
    row[5] = np.nan
    assert obs.update(RigSample.from_vector(5.1, row)).valid
