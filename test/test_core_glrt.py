"""GLRT (eq. 7-8), thresholds (eq. 14) and the direction tests (eq. 11)."""

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
from packoff_monitor.core.glrt import (chi2_threshold, direction_scores, fit_weibull,
                                       glrt_batch, MovingGlrt, WeibullFit)
import pytest
from scipy import stats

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
