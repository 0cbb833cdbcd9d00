"""Property-based tests of the core (Hypothesis, derandomised so CI is repeatable)."""

from hypothesis import given, settings, strategies as st
import hypothesis.extra.numpy as hnp
import numpy as np
from packoff_monitor.core.glrt import direction_scores, glrt_batch, MovingGlrt
import pytest

settings.register_profile('ci', derandomize=True, max_examples=60, deadline=None)
settings.load_profile('ci')

finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)


def _spd(r, seed):
    """Return a well-conditioned symmetric positive definite matrix, shape (r, r)."""
    a = np.random.default_rng(seed).normal(size=(r, r))
    return a @ a.T + r * np.eye(r)


@given(x=hnp.arrays(np.float64, st.tuples(st.integers(5, 60), st.integers(1, 5)),
                    elements=finite),
       window=st.integers(1, 20), seed=st.integers(0, 1000))
def test_glrt_is_non_negative_and_streaming_agrees(x, window, seed):
    r = x.shape[1]
    s_inv = np.linalg.inv(_spd(r, seed))
    mu0 = x.mean(axis=0) * 0.5
    g = glrt_batch(x, mu0, s_inv, window)
    assert np.all(g >= -1e-9 * (1 + np.abs(g).max()))
    stream = MovingGlrt(s_inv, window, mu0)
    for k, row in enumerate(x):
        stream.push(row)
        if stream.full:
            assert stream.g(mu0) == pytest.approx(g[k], rel=1e-7, abs=1e-6)


@given(x=hnp.arrays(np.float64, st.tuples(st.integers(10, 40), st.integers(1, 4)),
                    elements=finite),
       scale=hnp.arrays(np.float64, st.integers(1, 4),
                        elements=st.floats(1e-4, 1e4)),
       window=st.integers(2, 10))
def test_glrt_invariant_to_signal_scaling_after_normalisation(x, scale, window):
    """Rescaling each signal (a change of units) and its S together leaves g unchanged."""
    r = x.shape[1]
    scale = np.resize(scale, r)
    cov = np.cov(x.T).reshape(r, r) + np.eye(r)
    mu0 = np.zeros(r)
    g = glrt_batch(x, mu0, np.linalg.inv(cov), window)
    d = np.diag(scale)
    g_scaled = glrt_batch(x * scale, mu0, np.linalg.inv(d @ cov @ d), window)
    np.testing.assert_allclose(g_scaled, g, rtol=1e-6, atol=1e-8 * (1 + np.abs(g).max()))


@given(size=st.floats(0.5, 50.0), column=st.integers(0, 4),
       units=hnp.arrays(np.float64, 4, elements=st.floats(1e-3, 1e3)), seed=st.integers(0, 99))
def test_isolation_invariant_to_input_units(size, column, units, seed):
    """The isolated direction does not depend on the units Θ_D's components came in."""
    directions = np.array([[0, -1, 0, 0, 0],
                           [0, -1, 0, 1, 0],
                           [-1, -1, -1, 0, 1],
                           [-1, 0, 1, 0, 0]], dtype=float)
    cov = _spd(4, seed)
    s_inv = np.linalg.inv(cov)
    chol = np.linalg.cholesky(cov)
    rng = np.random.default_rng(seed)
    delta = size * directions[:, column] / np.sqrt(
        directions[:, column] @ s_inv @ directions[:, column]) * 10.0
    delta = delta + chol @ rng.normal(size=4) * 0.05
    best = int(np.argmax(direction_scores(delta, directions, s_inv)))
    d = np.diag(units)
    best_units = int(np.argmax(direction_scores(d @ delta, d @ directions,
                                                np.linalg.inv(d @ cov @ d))))
    assert best_units == best


@settings(max_examples=25)
@given(seed=st.integers(0, 10_000), spread=st.floats(0.0, 0.3))
def test_observer_bounded_for_bounded_inputs(seed, spread):
    """Bounded measurements keep every estimate finite and θ̂ within its regressors' range."""
    from packoff_monitor.core.hydraulics import HydraulicsModel
    from packoff_monitor.core.observer import AdaptiveObserver
    from packoff_monitor.core.synthetic import example_calibration, paper_well
    from packoff_monitor.rig import RigSeries

    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    rng = np.random.default_rng(seed)
    n = 600
    base = np.array([50e5, 12e5, 290e5, 0.0167, 0.0, 0.0167, 50.0, 20e5,
                     270e5, 213e5, 137e5, 45e5])
    m = base * (1.0 + spread * rng.uniform(-1.0, 1.0, size=(n, len(base))))
    m[:, 4] = 0.0
    series = RigSeries(np.arange(n) * 0.1, m)
    est = AdaptiveObserver(model).run(series)
    assert np.all(np.isfinite(est.values))
    f = model.k2_pa_s2_m6 * (m[:, 3:4] ** 2) + model.k1_pa
    ratio = model.measured_friction_pa(m) / f
    n_theta = len(model.terms)
    bound = np.maximum(1.0, np.abs(ratio).max(axis=0)) * (1 + 1e-9)
    assert np.all(np.abs(est.values[:, :n_theta]) <= bound)


def test_missing_choke_flow_does_not_poison_the_estimates():
    """A NaN choke flow (a dead flow meter) holds out only that channel: θ̂ stays finite."""
    from packoff_monitor.core.hydraulics import HydraulicsModel
    from packoff_monitor.core.observer import AdaptiveObserver
    from packoff_monitor.core.synthetic import example_calibration, paper_well
    from packoff_monitor.rig import RigSample, RigSeries

    well = paper_well()
    model = HydraulicsModel(well, example_calibration(well))
    n = 400
    base = np.array([50e5, 12e5, 290e5, 0.0167, 0.0, 0.0167, 50.0, 20e5,
                     270e5, 213e5, 137e5, 45e5])
    m = np.tile(base, (n, 1))
    m[100:200, 5] = np.nan     # choke flow meter dead
    m[150:160, 4] = np.nan     # back-pressure pump flow too
    series = RigSeries(np.arange(n) * 0.1, m)
    batch = AdaptiveObserver(model).run(series)
    assert np.all(np.isfinite(batch.values))
    stream = AdaptiveObserver(model)
    rows = [stream.update(RigSample.from_vector(t, r)).values for t, r in zip(series.t_s, m)]
    np.testing.assert_array_equal(np.array(rows), batch.values)
