"""GLRT (eq. 7-8), thresholds (eq. 14) and the direction tests (eq. 11)."""

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
from packoff_monitor.core.baseline import learn_baseline
from packoff_monitor.core.detector_config import DetectorConfig
from packoff_monitor.core.glrt import (chi2_threshold, direction_scores, fit_weibull,
                                       glrt_batch, MovingGlrt, NullLaw, WeibullFit)
from packoff_monitor.core.observer import estimate_labels, EstimateSeries
import pytest
from scipy import signal, stats

SEED = 20150601


def _random_cov(rng, r):
    a = rng.standard_normal((r, r))
    return a @ a.T + r * np.eye(r)


def test_g_equals_closed_form_of_eq7():
    """Eq. (7) summed literally equals (M/2) dᵀ S⁻¹ d and both implementations."""
    rng = np.random.default_rng(SEED)
    r, m, n = 4, 100, 600
    s = _random_cov(rng, r)
    s_inv = np.linalg.inv(s)
    mu0 = rng.standard_normal(r)
    x = rng.multivariate_normal(mu0 + 0.1, s, size=n)
    g_batch = glrt_batch(x, mu0, s_inv, m)
    glrt = MovingGlrt(s_inv, m, mu0)
    g_stream = []
    for k in range(n):
        glrt.push(x[k])
        g_stream.append(glrt.g(mu0))
    g_stream = np.array(g_stream)
    for k in (m - 1, 250, n - 1):
        win = x[k - m + 1:k + 1]
        mu1 = win.mean(axis=0)
        eq7 = sum((mu1 - mu0) @ s_inv @ (xi - 0.5 * (mu1 + mu0)) for xi in win)
        assert g_batch[k] == pytest.approx(eq7, rel=1e-9)
    assert np.all(g_batch[:m - 1] == 0.0)
    np.testing.assert_allclose(g_stream, g_batch, rtol=1e-9, atol=1e-9)


def test_stream_stays_exact_over_a_long_run():
    """Running sums re-summed every window: no drift after 3·10⁴ samples."""
    rng = np.random.default_rng(SEED + 1)
    n, m = 30_000, 100
    x = 1e3 + rng.standard_normal((n, 2))
    s_inv = np.eye(2)
    mu0 = np.full(2, 1e3)
    glrt = MovingGlrt(s_inv, m, mu0)
    for k in range(n):
        glrt.push(x[k])
    assert glrt.g(mu0) == pytest.approx(glrt_batch(x[-m:], mu0, s_inv, m)[-1], rel=1e-9)


def test_false_alarm_rate_matches_chi2_on_iid_data():
    """Under H0 with IID Gaussian data, 2g ~ χ²_r exactly (known μ0, S).

    Non-overlapping windows are independent, so the count of g > chi2.isf(p, r)/2
    over W windows is Binomial(W, p): W = 20000, p = 0.01 gives 200 ± 14.
    """
    rng = np.random.default_rng(SEED + 2)
    r, m, w = 4, 100, 20_000
    s = _random_cov(rng, r)
    x = rng.multivariate_normal(np.zeros(r), s, size=m * w)
    g = glrt_batch(x, np.zeros(r), np.linalg.inv(s), m)[m - 1::m]
    assert len(g) == w
    p = 0.01
    count = int(np.sum(g > chi2_threshold(p, r)))
    assert abs(count - p * w) < 4 * np.sqrt(w * p * (1 - p))
    assert stats.kstest(2 * g, stats.chi2(r).cdf).pvalue > 1e-3


def test_chi2_threshold_is_half_the_papers_table2_value():
    """Paper Table 2: χ²_4 at P_FA = 1e-6 is 33.4; g = χ²/2, so 16.7."""
    assert chi2_threshold(1e-6, 4) == pytest.approx(33.4 / 2, abs=0.05)


def test_weibull_fit_recovers_known_parameters():
    """weibull_min(c=1.4, scale=150) sample of 20000: MLE within 3 %."""
    rng = np.random.default_rng(SEED + 3)
    g = stats.weibull_min.rvs(1.4, scale=150.0, size=20_000, random_state=rng)
    fit = fit_weibull(g)
    assert fit.shape == pytest.approx(1.4, rel=0.03)
    assert fit.scale == pytest.approx(150.0, rel=0.03)


def test_weibull_threshold_is_eq14():
    """Threshold h = β(-ln P_FA)^(1/α) is the (1 - P_FA) quantile of weibull_min."""
    w = WeibullFit(shape=1.3, scale=140.0)
    assert w.threshold(1e-6) == pytest.approx(
        stats.weibull_min.isf(1e-6, 1.3, scale=140.0), rel=1e-12)


def test_direction_scores_pick_the_shifted_direction():
    """A noisy shift along column i of a direction matrix scores highest for i."""
    rng = np.random.default_rng(SEED + 4)
    dirs = np.array([[0, 0, 1, 0], [1, 0, 0, 1], [-1, 1, 0, 0], [0, -1, 1, 1.0]])
    s = np.diag([1.0, 4.0, 0.25, 1.0])
    s_inv = np.linalg.inv(s)
    for i in range(dirs.shape[1]):
        for _ in range(20):
            delta = 5.0 * dirs[:, i] + rng.multivariate_normal(np.zeros(4), s) * 0.3
            assert int(np.argmax(direction_scores(delta, dirs, s_inv))) == i


@settings(derandomize=True, max_examples=30, deadline=None)
@given(cuts=st.lists(st.integers(min_value=1, max_value=399), max_size=6),
       window=st.integers(min_value=1, max_value=120))
def test_streaming_in_any_chunks_equals_batch(cuts, window):
    """Pushing samples in any chunking gives the batch g to 1e-9 (O(1) running sums)."""
    rng = np.random.default_rng(SEED + 5)
    x = 5.0 + rng.standard_normal((400, 3))
    s_inv = np.linalg.inv(_random_cov(rng, 3))
    mu0 = np.full(3, 5.0)
    ref = glrt_batch(x, mu0, s_inv, window)
    glrt = MovingGlrt(s_inv, window, mu0)
    bounds = [0] + sorted(set(cuts)) + [400]
    got = []
    for a, b in zip(bounds, bounds[1:]):
        for k in range(a, b):
            glrt.push(x[k])
            got.append(glrt.g(mu0))
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)


def test_null_law_with_unit_weights_is_the_chi2_law():
    """½ Σ χ²_1 over r unit weights is χ²_r / 2: the saddlepoint quantile within 1 %."""
    for r in (1, 2, 4, 8):
        for p in (1e-3, 1e-6):
            law = NullLaw((1.0,) * r)
            assert law.threshold(p) == pytest.approx(chi2_threshold(p, r), rel=0.01)
            assert law.sf(chi2_threshold(p, r)) == pytest.approx(p, rel=0.1)


@pytest.mark.parametrize('weights', [(56.0, 56.0, 56.0, 1.0), (5.0, 1.0, 0.01), (100.0, 1e-4)])
def test_null_law_quantile_matches_monte_carlo(weights):
    """Unequal weights: the 10⁻³ and 10⁻⁴ quantiles within 2 % of 10⁶ draws."""
    rng = np.random.default_rng(SEED)
    lam = np.array(weights)
    g = 0.5 * (rng.standard_normal((1_000_000, len(lam))) ** 2 @ lam)
    law = NullLaw(weights)
    for p in (1e-3, 1e-4):
        assert law.threshold(p) == pytest.approx(np.quantile(g, 1.0 - p), rel=0.02)
    # Between the largest weight alone (χ²_1) and all at the largest (χ²_r).
    h = law.threshold(1e-6)
    assert lam.max() * chi2_threshold(1e-6, 1) < h < lam.max() * chi2_threshold(1e-6, len(lam))


def test_null_law_weights_are_the_eigenvalues_of_m_s_inv_c():
    """λ = eig(M S⁻¹ C), also for a singular C; IID data (C = S / M) give unit weights."""
    rng = np.random.default_rng(SEED)
    s = _random_cov(rng, 3)
    c = _random_cov(rng, 3) / 50.0
    lam = NullLaw.of(s, c, 100).weights
    expect = np.sort(np.linalg.eigvals(100 * np.linalg.solve(s, c)).real)[::-1]
    np.testing.assert_allclose(lam, expect, rtol=1e-9)
    np.testing.assert_allclose(NullLaw.of(s, s / 100.0, 100).weights, 1.0, rtol=1e-9)
    v = np.array([[1.0], [2.0], [0.5]])
    singular = NullLaw.of(s, v @ v.T, 100).weights
    assert singular[1] == pytest.approx(0.0, abs=1e-9) and singular[0] > 0
    assert NullLaw(singular).threshold(1e-6) > 0
    with pytest.raises(ValueError, match='no positive weight'):
        NullLaw((0.0, 0.0)).threshold(1e-6)


def _ar1_estimates(rng, n, rho, n_a=2):
    """Estimates whose θ̂ are AR(1) with coefficient ``rho`` (the observer's filtering)."""
    labels = estimate_labels(n_a)
    values = np.zeros((n, len(labels)))
    k = 4 + n_a
    e = rng.standard_normal((n, k)) * np.sqrt(1 - rho ** 2)
    x = signal.lfilter([1.0], [1.0, -rho], e, axis=0)
    cols = [labels.index(c) for c in ('theta_d', 'theta_b', 'theta_a', 'delta_q_m3_s')]
    cols += [labels.index(f'theta_a{j}') for j in range(1, n_a + 1)]
    values[:, cols] = x * 0.01
    values[:, labels.index('q_p_m3_s')] = 0.0167
    values[:, labels.index('mpd_setpoint_pa')] = np.nan     # no MPD set point
    return EstimateSeries(np.arange(n) / 10.0, values, labels, np.ones(n, dtype=bool))


def test_null_law_thresholds_hold_their_p_fa_on_autocorrelated_estimates():
    """The null law's h holds its P_FA on AR(1) estimates.

    ρ = 0.98 is the paper well's lag-1 correlation. After a 35 min baseline, the share
    of 100 h of later samples above h is within 4 × the P_FA asked (clumps of about 30
    samples make it noisy: 0.6-1.5 × over three seeds).
    """
    rng = np.random.default_rng(SEED)
    est = _ar1_estimates(rng, 3_600_000 + 21_000, 0.98)
    p_fa = 1e-4
    b = learn_baseline(est, 0.0, 2100.0, DetectorConfig(p_fa=p_fa, threshold='null_law'))
    later = est.values[21_000:]
    d_cols = [est.labels.index(c) for c in ('theta_d', 'theta_b', 'theta_a', 'delta_q_m3_s')]
    g = glrt_batch(later[:, d_cols], b.mu0_d, np.linalg.inv(b.s_d), 100)[99:]
    assert p_fa / 4 < np.mean(g > b.h_d) < 4 * p_fa
    # Far above the χ² value: the window mean of AR(1) data averages few samples.
    assert b.h_d > 20 * b.chi2_d
    assert b.h_d == pytest.approx(NullLaw(b.null_d).threshold(p_fa))


def test_threshold_rule_is_checked():
    """An unknown threshold rule is refused, naming the key."""
    est = _ar1_estimates(np.random.default_rng(SEED), 5000, 0.5)
    with pytest.raises(ValueError, match='threshold'):
        learn_baseline(est, 0.0, 500.0, DetectorConfig(threshold='gumbel'))
