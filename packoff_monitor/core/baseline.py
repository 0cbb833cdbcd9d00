"""The fault-free baseline: μ0, S and the Weibull thresholds, learned, saved and loaded.

:func:`learn_baseline` learns a :class:`Baseline` from an interval of
estimates (the review's ``--baseline`` and the nodes' learning both call
:func:`baseline_from_values`); :meth:`Baseline.save` / :meth:`Baseline.load`
persist it; :attr:`Baseline.degraded_i` holds the Θ_I statistics with annulus
sensors out of use (:mod:`packoff_monitor.core.segments`).
"""

from dataclasses import asdict, dataclass
from itertools import combinations
import json
from pathlib import Path

import numpy as np
from packoff_monitor.core.detector_config import DetectorConfig, EstimateColumns
from packoff_monitor.core.glrt import (chi2_threshold, fit_weibull, glrt_batch, NullLaw,
                                       WeibullFit)
from packoff_monitor.core.observer import EstimateSeries
from packoff_monitor.core.segments import group_matrices, inv_cov, segment_weights
from packoff_monitor.errors import DataError
from packoff_monitor.well import load_yaml
import yaml


@dataclass(frozen=True)
class Baseline:
    """Fault-free statistics: μ0, S and thresholds for Θ_D and Θ_I.

    Attributes
    ----------
    mu0_d : ndarray, shape (4,)
        Mean of Θ_D = [θ̂_d, θ̂_b, θ̂_a, Δq̂ (m³/s)].
    s_d : ndarray, shape (4, 4)
        Covariance of Θ_D.
    mu0_i : ndarray, shape (N_a,)
        Mean of Θ_I = [θ̂_a1..θ̂_aN] [-].
    s_i : ndarray, shape (N_a, N_a)
        Covariance of Θ_I.
    weibull_d, weibull_i : tuple of float
        (α_0 shape, β_0 scale) of g under H0.
    h_d, h_i : float
        Thresholds [-]: with ``threshold: null_law`` (the default) the
        P_FA quantile of g's law under H0 (:class:`NullLaw`); with
        ``weibull`` (the paper) eq. (14)'s, at least the χ² ones.
    chi2_d, chi2_i : float
        ``chi2.isf(p_fa, r) / 2``, the IID threshold for comparison [-].
    p_fa : float
        P_FA used [-].
    window_samples : int
        M used.
    start_s, end_s : float
        The learned interval, s.
    flow_ref_m3_s : float
        Mean pump flow over the interval, m³/s.
    n_samples : int
        Number of valid estimates used.
    window_sd_d, window_sd_i : ndarray or None
        Fault-free standard deviation of the M-sample moving mean of each
        component (the noise of μ̂_1), for the plausibility test.
    degraded_i : dict or None
        Θ_I statistics with annulus sensors out of use, learned on the same
        interval: ``{sensors_out mask: {mu0_i, s_i, weibull_i, h_i,
        window_sd_i, null_i}}`` of the merged segments (:func:`group_matrices`).
    null_d, null_i : tuple of float or None
        The weights λ_k of g's law under H0 (:class:`NullLaw`); None in a
        baseline file written before them.
    choke_pressure_ref_pa : float or None
        Mean choke pressure p̂_c over the interval, Pa: the back-pressure μ0
        holds at (:class:`packoff_monitor.core.reference.Settling`); None in
        a baseline file written before it.
    """

    mu0_d: np.ndarray
    s_d: np.ndarray
    mu0_i: np.ndarray
    s_i: np.ndarray
    weibull_d: tuple
    weibull_i: tuple
    h_d: float
    h_i: float
    chi2_d: float
    chi2_i: float
    p_fa: float
    window_samples: int
    start_s: float
    end_s: float
    flow_ref_m3_s: float
    n_samples: int
    window_sd_d: np.ndarray = None
    window_sd_i: np.ndarray = None
    degraded_i: dict = None
    null_d: tuple = None
    null_i: tuple = None
    choke_pressure_ref_pa: float = None

    def weibull_thresholds(self) -> tuple:
        """Return (h_D, h_I) by the paper's rule (``threshold: weibull``), for comparison."""
        return (_weibull_h(WeibullFit(*self.weibull_d), self.p_fa, self.chi2_d),
                _weibull_h(WeibullFit(*self.weibull_i), self.p_fa, self.chi2_i))

    def to_dict(self) -> dict:
        """Plain-type mapping."""
        d = asdict(self)
        if self.degraded_i is not None:
            d['degraded_i'] = {str(int(k)): v for k, v in self.degraded_i.items()}
        for k, v in d.items():
            if isinstance(v, np.ndarray):
                d[k] = v.tolist()
            elif isinstance(v, tuple):
                d[k] = [float(x) for x in v]
            elif isinstance(v, (np.floating, np.integer)):
                d[k] = v.item()
        return d

    def save(self, path) -> None:
        """Write as JSON (``.json``) or YAML (anything else)."""
        p = Path(path)
        d = self.to_dict()
        text = json.dumps(d, indent=1) if p.suffix == '.json' else yaml.safe_dump(d)
        p.write_text(text, encoding='utf-8')

    @classmethod
    def load(cls, path) -> 'Baseline':
        """Read a baseline written by :meth:`save`.

        Raises
        ------
        DataError
            One line naming the file and the key.
        """
        p = Path(path)
        raw = load_yaml(p, DataError)
        if not isinstance(raw, dict):
            raise DataError(f'{p}: a baseline file must be a mapping')
        kw = {}
        for name in cls.__dataclass_fields__:
            if (name.startswith(('window_sd', 'degraded', 'null', 'choke_pressure'))
                    and raw.get(name) is None):
                continue
            if name == 'degraded_i':
                kw[name] = _load_degraded(raw[name], p)
                continue
            if name not in raw:
                raise DataError(f'{p}: missing key {name!r}')
            v = raw[name]
            try:
                if name.startswith(('mu0', 's_', 'window_sd')):
                    v = np.asarray(v, dtype=float)
                elif name.startswith(('weibull', 'null')):
                    v = tuple(float(x) for x in v)
                elif name in ('window_samples', 'n_samples'):
                    v = int(v)
                else:
                    v = float(v)
            except (TypeError, ValueError):
                raise DataError(f'{p}: key {name!r} has a bad value') from None
            kw[name] = v
        return cls(**kw)


def _load_degraded(raw, path) -> dict:
    """Read ``degraded_i`` of a baseline file (keys: sensors_out masks)."""
    if not isinstance(raw, dict):
        raise DataError(f"{path}: key 'degraded_i' must be a mapping")
    out = {}
    try:
        for k, v in raw.items():
            out[int(k)] = {'mu0_i': [float(x) for x in v['mu0_i']],
                           's_i': [[float(x) for x in row] for row in v['s_i']],
                           'weibull_i': [float(x) for x in v['weibull_i']],
                           'h_i': float(v['h_i']),
                           'window_sd_i': [float(x) for x in v['window_sd_i']]}
            if v.get('null_i') is not None:
                out[int(k)]['null_i'] = [float(x) for x in v['null_i']]
    except (TypeError, ValueError, KeyError, AttributeError):
        raise DataError(f"{path}: key 'degraded_i' has a bad value") from None
    return out


#: Largest number of annulus sensors out of use for which a baseline keeps learned
#: statistics of Θ_I (more: derived, with a χ²-scaled threshold).
DEGRADED_MAX_OUT = 2


def _degraded_variants(xi, m, config, weights) -> dict:
    """Θ_I statistics learned for every set of up to DEGRADED_MAX_OUT sensors out."""
    n_a = xi.shape[1]
    out = {}
    for k in range(1, min(DEGRADED_MAX_OUT, n_a - 1) + 1):
        for sensors in combinations(range(2, n_a + 1), k):
            mask = sum(1 << (s - 1) for s in sensors)
            w, _ = group_matrices(n_a, mask, weights)
            xr = xi @ w.T
            mu = xr.mean(axis=0)
            s, fit, law, h, sd = _statistics(xr, mu, m, config)
            out[mask] = {'mu0_i': mu.tolist(), 's_i': s.tolist(),
                         'weibull_i': [float(fit.shape), float(fit.scale)],
                         'h_i': h, 'window_sd_i': sd.tolist(),
                         'null_i': list(law.weights)}
    return out


def learn_baseline(estimates: EstimateSeries, start_s: float, end_s: float,
                   config: DetectorConfig = DetectorConfig(), model=None) -> Baseline:
    """Learn μ0, S and the Weibull thresholds from a fault-free interval.

    Parameters
    ----------
    estimates : EstimateSeries
        Observer output; only valid samples with ``start_s <= t_s <= end_s`` are used.
    start_s, end_s : float
        The fault-free interval, s.
    config : DetectorConfig
        ``window_samples`` and ``p_fa``.
    model : HydraulicsModel or None
        With it, the Θ_I statistics for annulus sensors out of use are
        learned too (:attr:`Baseline.degraded_i`; merged segments weighted by
        their friction at the nominal flow). Samples with a sensor out of
        use are never learned from.

    Returns
    -------
    Baseline

    Raises
    ------
    DataError
        If the interval holds too few valid samples (fewer than 5 windows).

    Notes
    -----
    μ0 and S are the sample mean and covariance of Θ_D and Θ_I over the
    interval. g (eq. 7-8) is then computed over the same interval with these
    μ0, S and a Weibull distribution with location 0 is fitted to it (the
    paper's Sec. 5.1); h = β_0 (-ln P_FA)^(1/α_0) (eq. 14). Because the
    estimates are filtered (not IID), g is far from χ²_r/2 under H0 and the
    Weibull thresholds are the ones used; the χ² values are kept for
    comparison. h is never below the χ² value (departure): a Weibull fit
    whose tail falls faster than the χ² law's (h_D = 12 against 16.7 on a
    3000 L/min water well of the random suite) promises a P_FA that IID
    noise alone would not keep.
    """
    try:
        cols = EstimateColumns.from_labels(estimates.labels)
    except ValueError as exc:
        raise DataError(str(exc)) from None
    t = np.asarray(estimates.t_s)
    sel = (t >= start_s) & (t <= end_s) & np.asarray(estimates.valid, dtype=bool)
    sel &= cols.finite_rows(estimates.values)
    sel &= estimates.values[:, cols.sensors_out] == 0
    vals = estimates.values[sel]
    m = config.window_samples
    if len(vals) < 5 * m:
        raise DataError(f'baseline interval {start_s:g}-{end_s:g} s holds {len(vals)} valid '
                        f'samples, needs at least {5 * m}')
    return baseline_from_values(vals, cols, config, float(t[sel][0]), float(t[sel][-1]),
                                None if model is None else segment_weights(model, config))


def baseline_from_values(vals, cols: EstimateColumns, config: DetectorConfig, start_s: float,
                         end_s: float, weights=None) -> Baseline:
    """Learn a baseline from the estimate rows ``vals`` (valid, all sensors in use).

    The one computation behind :func:`learn_baseline` and the online
    learning of :class:`packoff_monitor.core.session.DetectorSession`.
    """
    m = config.window_samples
    xd, xi = vals[:, cols.theta_d], vals[:, cols.theta_i]
    mu_d, mu_i = xd.mean(axis=0), xi.mean(axis=0)
    s_d, w_d, law_d, h_d, w_sd_d = _statistics(xd, mu_d, m, config)
    s_i, w_i, law_i, h_i, w_sd_i = _statistics(xi, mu_i, m, config)
    return Baseline(mu0_d=mu_d, s_d=s_d, mu0_i=mu_i, s_i=s_i,
                    weibull_d=(w_d.shape, w_d.scale), weibull_i=(w_i.shape, w_i.scale),
                    h_d=h_d, h_i=h_i, null_d=law_d.weights, null_i=law_i.weights,
                    chi2_d=chi2_threshold(config.p_fa, xd.shape[1]),
                    chi2_i=chi2_threshold(config.p_fa, xi.shape[1]), p_fa=config.p_fa,
                    window_samples=m, start_s=start_s, end_s=end_s,
                    flow_ref_m3_s=float(vals[:, cols.q_p].mean()), n_samples=len(vals),
                    choke_pressure_ref_pa=float(vals[:, cols.p_c].mean()),
                    window_sd_d=w_sd_d, window_sd_i=w_sd_i,
                    degraded_i=(None if weights is None or xi.shape[1] < 2
                                else _degraded_variants(xi, m, config, weights)))


def _statistics(x, mu, m, config: DetectorConfig) -> tuple:
    """S, the Weibull fit of g, g's law under H0, h and the window means' sd of rows ``x``.

    The one rule for Θ_D, Θ_I and each merged Θ_I of sensors out of use.
    ``threshold: null_law`` (departure from eq. 14): h is the P_FA quantile
    of g's law given the covariance of the fault-free window means
    (:class:`NullLaw`). The Weibull fit of g over the baseline extrapolates
    a few hundred independent windows to 10⁻⁶, and its tail (shape 1.3-1.5)
    falls faster than the law's (½ Σ λ_k χ²_1): on 48 h of the paper well's
    steady drilling, g_I was above the Weibull h_I (P_FA 10⁻⁶) on 9.6·10⁻⁴ of
    the samples after a 35 min baseline, above the law's on none
    (bench/bench_baseline.py; docs/method.md §3).
    """
    s = np.atleast_2d(np.cov(x, rowvar=False))
    c_w = window_cov(x, m)
    if config.covariance == 'window':
        s = m * c_w
    g = glrt_batch(x, mu, inv_cov(s), m)[m - 1:]
    fit = fit_weibull(g)
    law = NullLaw.of(s, c_w, m)
    if config.threshold == 'null_law':
        h = law.threshold(config.p_fa)
    elif config.threshold != 'weibull':
        raise ValueError(f"threshold must be 'null_law' or 'weibull', got {config.threshold!r}")
    else:
        h = _weibull_h(fit, config.p_fa, chi2_threshold(config.p_fa, x.shape[1]))
    return s, fit, law, float(h), window_sd_of(c_w)


def _weibull_h(fit: WeibullFit, p_fa: float, chi2: float) -> float:
    """Eq. (14)'s threshold, never below the χ² value (the paper's rule, with that floor)."""
    return max(fit.threshold(p_fa), chi2)


def window_cov(x, m) -> np.ndarray:
    """Return the covariance of the M-sample moving means of ``x`` (shape (n, r))."""
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x - x.mean(axis=0)]), axis=0)
    means = (c[m:] - c[:-m]) / m
    return np.atleast_2d(np.cov(means, rowvar=False))


def window_sd(x, m) -> np.ndarray:
    """Return the standard deviation of the M-sample moving means, shape (r,)."""
    return window_sd_of(window_cov(x, m))


def window_sd_of(c_window) -> np.ndarray:
    """Return the standard deviations of a window-mean covariance (:func:`window_cov`)."""
    return np.sqrt(np.diag(c_window))
