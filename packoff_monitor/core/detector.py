"""Detection, isolation, localization, confirmation and magnitude of incidents.

Consumes observer estimates (:class:`packoff_monitor.core.observer.Estimate`)
one at a time and emits one :class:`DetectorOutput` per sample. See
docs/method.md for the derivation and the tuning.
"""

from dataclasses import asdict, dataclass, field, replace
import json
import math
from pathlib import Path

import numpy as np
from packoff_monitor.core.glrt import (chi2_threshold, direction_scores,
                                       direction_scores_many, fit_weibull, g_many, glrt_batch,
                                       MovingGlrt)
from packoff_monitor.core.hydraulics import HydraulicsModel
from packoff_monitor.core.observer import Estimate, estimate_labels, EstimateSeries
from packoff_monitor.errors import DataError
from packoff_monitor.text import incident_message
from packoff_monitor.well import load_yaml
import yaml

#: Incidents the type test (eq. 11) chooses among, in the column order of Υ_D.
INCIDENTS = ('lost_circulation', 'drillstring_washout', 'gas_influx', 'bit_nozzle_plugging',
             'pack_off')

#: Samples per internal chunk of :meth:`Detector.run` (bounds its memory).
_CHUNK = 1 << 15

#: Rows of Υ_D: the components of Θ_D (eq. 10).
THETA_D_LABELS = ('theta_d', 'theta_b', 'theta_a', 'delta_q_m3_s')

#: Change directions of Θ_D = [θ̂_d, θ̂_b, θ̂_a, Δq̂ / q_nom] per incident (columns of
#: Υ_D, eq. 9), in relative units: θ [-], flow difference as a fraction of the
#: nominal flow. See :class:`DetectorConfig` for where each column comes from.
#:
#: Paper Table 1 / eq. (9) gives sign patterns; these are what each incident
#: does to the estimates on the simulated vertical paper well (docs/method.md,
#: "Isolation directions"), scaled so the defining component is ±1 (±2 for θ_b
#: of a washout, whose bit flow drop ε gives Δθ_b ≈ -2ε):
#:
#: * lost circulation: Δq̂ = -ε (defining); the annulus above the loss zone
#:   carries less flow, θ̂_a ≈ -ε (secondary, depends on the loss depth);
#: * washout: θ̂_b ≈ -2ε (defining, the leak short-circuits the bit), θ̂_d and
#:   θ̂_a drop over the parts below the leak (secondary), Δq̂ = 0;
#: * gas influx: Δq̂ > 0 (defining); θ̂_a *drops* - the gas lightens the
#:   annulus and the hydrostatic correction of y_a assumes liquid, which
#:   outweighs the friction of the faster flow (the paper's Table 1 has +);
#: * bit nozzle plugging: θ̂_b up only; pack-off: θ̂_a up only, Δq̂ = 0.
DEFAULT_DIRECTIONS = {
    'lost_circulation': (0.0, 0.0, -0.45, -1.0),
    'drillstring_washout': (-0.8, -2.0, -0.5, 0.0),
    'gas_influx': (0.0, 0.0, -0.45, 1.0),
    'bit_nozzle_plugging': (0.0, 1.0, 0.0, 0.0),
    'pack_off': (0.0, 0.0, 1.0, 0.0),
}


@dataclass(frozen=True)
class DetectorConfig:
    """Tuning of the detector.

    Attributes
    ----------
    window_samples : int
        M, the GLRT moving window (eq. 7-8), samples.
    p_fa : float
        P_FA of the thresholds (eq. 14) [-].
    confirm_samples : int
        Consecutive samples of g above h before an alarm is raised.
    clear_samples : int
        Samples of g below ``clear_fraction`` h before an alarm is cleared;
        samples between that level and h pause the count, a sample above h
        restarts it. At 600 (60 s at 10 Hz) a raise/clear/raise within 60 s
        is one alarm by construction.
    clear_fraction : float
        Hysteresis: the clearing level as a fraction of h [-].
    sample_rate_hz : float
        Rate of the estimates, Hz.
    nominal_flow_m3_s : float
        Scale of Δq̂ in the directions of Υ_D, m³/s.
    detect_on_location : bool
        Also raise on g_I > h_I (pack-offs in the upper segments show more
        clearly in Θ_I than in θ̂_a).
    change_lookback_s : float
        Inputs are compared with their value this long ago, s.
    flow_change_m3_s : float
        A known operational change: the 1 s mean pump flow moved by more
        than this within ``change_lookback_s``, m³/s (5 L/min; the 1 s mean
        of q_p has ~0.3 L/min of noise at 0.1 %).
    choke_change_pct : float
        ... or the choke opening moved by more than this, %.
    settle_s : float
        Confirmation stays held this long after the inputs stop changing, s.
    flow_correction : bool
        Move μ0 of the friction parameters with the pump flow by the
        calibration's predicted drift (:meth:`HydraulicsModel.expected_theta`).
    rereference_after_change : bool
        At the end of a hold, re-reference μ0 (not S, not h) so that the
        deviation from μ0 is what it was before the change.
    significance_sigma : float
        A component of the mean shift counts as changed when it exceeds this
        many fault-free standard deviations (plausibility of an incident).
    magnitude_time_constant_s : float
        Low-pass of F̂_po (eq. 15), s.
    covariance : str
        S of eq. (7): ``'sample'`` (the paper: covariance of the estimates)
        or ``'window'`` (M × covariance of the M-sample moving means, i.e.
        the long-run covariance of the autocorrelated estimates).
    directions : dict of str to tuple of 4 float
        Columns of Υ_D per incident (see :data:`DEFAULT_DIRECTIONS`).
    """

    window_samples: int = 100
    p_fa: float = 1.0e-6
    confirm_samples: int = 100
    clear_samples: int = 600
    clear_fraction: float = 0.8
    sample_rate_hz: float = 10.0
    nominal_flow_m3_s: float = 1.0e-3 * 1000.0 / 60.0
    detect_on_location: bool = True
    change_lookback_s: float = 10.0
    flow_change_m3_s: float = 1.0e-3 * 5.0 / 60.0
    choke_change_pct: float = 2.0
    settle_s: float = 90.0
    flow_correction: bool = True
    rereference_after_change: bool = False
    significance_sigma: float = 3.0
    magnitude_time_constant_s: float = 10.0
    covariance: str = 'sample'
    directions: dict = field(default_factory=lambda: dict(DEFAULT_DIRECTIONS))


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
        Weibull thresholds, eq. (14) [-].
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
        window_sd_i}}`` of the merged segments (:func:`group_matrices`).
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
            if name.startswith(('window_sd', 'degraded')) and raw.get(name) is None:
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
                elif name.startswith('weibull'):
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
    except (TypeError, ValueError, KeyError, AttributeError):
        raise DataError(f"{path}: key 'degraded_i' has a bad value") from None
    return out


def _inv_cov(s) -> np.ndarray:
    """S⁻¹ computed on the correlation matrix (the components' units differ)."""
    s = np.atleast_2d(np.asarray(s, dtype=float))
    sd = np.sqrt(np.maximum(np.diag(s), 1e-300))
    corr = s / np.outer(sd, sd)
    corr = corr + 1e-9 * np.eye(len(sd))
    return np.linalg.inv(corr) / np.outer(sd, sd)


def _label_index(n_annulus: int):
    labels = estimate_labels(n_annulus)
    idx_d = np.array([labels.index(x) for x in THETA_D_LABELS])
    idx_i = np.array([labels.index(f'theta_a{i + 1}') for i in range(n_annulus)])
    return labels, idx_d, idx_i, labels.index('q_p_m3_s'), labels.index('u_c_pct')


def group_matrices(n_annulus: int, sensors_out: int, weights):
    """Matrices of Θ_I with annulus sensors out of use (:func:`screen.merged_groups`).

    Returns
    -------
    w : ndarray, shape (r, N_a)
        Θ_I,r = w Θ_I: one row per group, the ``weights``-weighted mean of
        its segments' θ̂ (what the observer's merged θ̂ tracks).
    a : ndarray, shape (N_a, r)
        Θ_I = a Θ_I,r: the merged θ̂ repeated for every segment of its group
        (what the observer publishes).
    """
    from packoff_monitor.core.screen import merged_groups

    groups = merged_groups(n_annulus, sensors_out)
    w = np.zeros((len(groups), n_annulus))
    a = np.zeros((n_annulus, len(groups)))
    weights = np.asarray(weights, dtype=float)
    for r, g in enumerate(groups):
        idx = np.array(g) - 1
        w[r, idx] = weights[idx] / weights[idx].sum()
        a[idx, r] = 1.0
    return w, a


#: Largest number of annulus sensors out of use for which a baseline keeps learned
#: statistics of Θ_I (more: derived, with a χ²-scaled threshold).
DEGRADED_MAX_OUT = 2


def _degraded_variants(xi, m, config, weights) -> dict:
    """Θ_I statistics learned for every set of up to DEGRADED_MAX_OUT sensors out."""
    from itertools import combinations

    n_a = xi.shape[1]
    out = {}
    for k in range(1, min(DEGRADED_MAX_OUT, n_a - 1) + 1):
        for sensors in combinations(range(2, n_a + 1), k):
            mask = sum(1 << (s - 1) for s in sensors)
            w, _ = group_matrices(n_a, mask, weights)
            xr = xi @ w.T
            mu = xr.mean(axis=0)
            s = np.atleast_2d(np.cov(xr, rowvar=False))
            if config.covariance == 'window':
                s = m * _window_cov(xr, m)
            g = glrt_batch(xr, mu, _inv_cov(s), m)[m - 1:]
            fit = fit_weibull(g)
            out[mask] = {'mu0_i': mu.tolist(), 's_i': s.tolist(),
                         'weibull_i': [float(fit.shape), float(fit.scale)],
                         'h_i': float(fit.threshold(config.p_fa)),
                         'window_sd_i': _window_sd(xr, m).tolist()}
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
    comparison.
    """
    labels, idx_d, idx_i, idx_q, _ = _label_index(len(estimates.labels) - 10)
    if tuple(estimates.labels) != labels:
        raise DataError('estimates do not carry the observer labels')
    t = np.asarray(estimates.t_s)
    sel = (t >= start_s) & (t <= end_s) & np.asarray(estimates.valid, dtype=bool)
    sel &= np.all(np.isfinite(estimates.values), axis=1)
    sel &= estimates.values[:, -1] == 0
    vals = estimates.values[sel]
    m = config.window_samples
    if len(vals) < 5 * m:
        raise DataError(f'baseline interval {start_s:g}-{end_s:g} s holds {len(vals)} valid '
                        f'samples, needs at least {5 * m}')
    return _baseline_from_values(vals, idx_d, idx_i, idx_q, config,
                                 float(t[sel][0]), float(t[sel][-1]),
                                 None if model is None else segment_weights(model, config))


def segment_weights(model, config) -> np.ndarray:
    """Friction of each annulus segment at the nominal flow, Pa (weights of merged θ̂)."""
    return np.asarray(model.friction_pa(config.nominal_flow_m3_s), dtype=float)[3:]


def _baseline_from_values(vals, idx_d, idx_i, idx_q, config, start_s, end_s,
                          weights=None) -> Baseline:
    m = config.window_samples
    xd, xi = vals[:, idx_d], vals[:, idx_i]
    mu_d, mu_i = xd.mean(axis=0), xi.mean(axis=0)
    s_d, s_i = np.cov(xd, rowvar=False), np.atleast_2d(np.cov(xi, rowvar=False))
    w_sd_d, w_sd_i = _window_sd(xd, m), _window_sd(xi, m)
    if config.covariance == 'window':
        s_d = m * _window_cov(xd, m)
        s_i = m * _window_cov(xi, m)
    g_d = glrt_batch(xd, mu_d, _inv_cov(s_d), m)[m - 1:]
    g_i = glrt_batch(xi, mu_i, _inv_cov(s_i), m)[m - 1:]
    w_d, w_i = fit_weibull(g_d), fit_weibull(g_i)
    return Baseline(mu0_d=mu_d, s_d=s_d, mu0_i=mu_i, s_i=s_i,
                    weibull_d=(w_d.shape, w_d.scale), weibull_i=(w_i.shape, w_i.scale),
                    h_d=w_d.threshold(config.p_fa), h_i=w_i.threshold(config.p_fa),
                    chi2_d=chi2_threshold(config.p_fa, xd.shape[1]),
                    chi2_i=chi2_threshold(config.p_fa, xi.shape[1]), p_fa=config.p_fa,
                    window_samples=m, start_s=start_s, end_s=end_s,
                    flow_ref_m3_s=float(vals[:, idx_q].mean()), n_samples=len(vals),
                    window_sd_d=w_sd_d, window_sd_i=w_sd_i,
                    degraded_i=(None if weights is None or xi.shape[1] < 2
                                else _degraded_variants(xi, m, config, weights)))


def _window_cov(x, m) -> np.ndarray:
    """Return the covariance of the M-sample moving means of ``x`` (shape (n, r))."""
    c = np.cumsum(np.vstack([np.zeros((1, x.shape[1])), x - x.mean(axis=0)]), axis=0)
    means = (c[m:] - c[:-m]) / m
    return np.atleast_2d(np.cov(means, rowvar=False))


def _window_sd(x, m) -> np.ndarray:
    """Return the standard deviation of the M-sample moving means, shape (r,)."""
    return np.sqrt(np.diag(_window_cov(x, m)))


@dataclass(frozen=True)
class DetectorOutput:
    """The detector's verdict at one sample.

    Attributes
    ----------
    t_s : float
        s.
    level : str
        ``'ok'``, ``'warn'`` (change detected, not confirmed) or ``'error'`` (confirmed).
    incident : str
        One of ``'none'`` and :data:`INCIDENTS`.
    segment : int or None
        1-based annulus segment of a pack-off.
    segment_top_m, segment_bottom_m : float or None
        Depths of the segment's upper and lower sensor, m.
    magnitude_pa : float or None
        F̂_po of eq. (15), low-pass filtered, Pa (pack-off only).
    g_d, h_d : float
        g of Θ_D and its threshold [-].
    g_i, h_i : float
        g of Θ_I and its threshold [-].
    onset_s : float or None
        First sample of the run above threshold behind the current state, s.
    event : str or None
        ``'raised'`` or ``'cleared'`` on the sample where that happens.
    message : str
        One line for the driller (:func:`packoff_monitor.text.incident_message`).
    learning : bool
        True while a baseline is being learned.
    holding : bool
        True while confirmation is held after a known operational change.
    sensors_out : int
        Annulus sensors out of use (bit i - 1 for sensor i): their segments
        are monitored merged, ``segment`` is the deepest of the merged ones.
    """

    t_s: float
    level: str
    incident: str
    segment: object
    segment_top_m: object
    segment_bottom_m: object
    magnitude_pa: object
    g_d: float
    h_d: float
    g_i: float
    h_i: float
    onset_s: object
    event: object
    message: str
    learning: bool
    holding: bool = False
    sensors_out: int = 0


@dataclass(frozen=True)
class DetectorRun:
    """Detector outputs of a whole series, as arrays.

    Attributes
    ----------
    t_s, g_d, g_i : ndarray, shape (n,)
        Time (s) and decision functions [-].
    h_d, h_i : float
        Thresholds [-] (NaN without a baseline).
    level, incident : ndarray of str, shape (n,)
    segment : ndarray of int, shape (n,)
        1-based segment, 0 where none.
    magnitude_pa : ndarray, shape (n,)
        F̂_po, NaN where not reported, Pa.
    holding : ndarray of bool, shape (n,)
    events : list of DetectorOutput
        The outputs whose ``event`` is not None, in time order.
    """

    t_s: np.ndarray
    g_d: np.ndarray
    g_i: np.ndarray
    h_d: float
    h_i: float
    level: np.ndarray
    incident: np.ndarray
    segment: np.ndarray
    magnitude_pa: np.ndarray
    holding: np.ndarray
    events: list


class Detector:
    """GLRT detection with isolation, localization, confirmation and magnitude.

    Parameters
    ----------
    model : HydraulicsModel
        For segment depths, f_a (eq. 15) and the flow dependence of θ.
    config : DetectorConfig
        Tuning.
    baseline : Baseline or None
        Without one, the detector reports ``ok`` / ``none`` until
        :meth:`start_learning` / :meth:`stop_learning` provide one.

    Notes
    -----
    *Detection (eq. 7-8).* g_D on Θ_D = [θ̂_d, θ̂_b, θ̂_a, Δq̂] and g_I on
    Θ_I = [θ̂_a1..θ̂_aN], each a moving window of M samples kept as a running
    sum (O(1) per sample, :class:`MovingGlrt`), against the Weibull
    thresholds of the baseline (eq. 14). A sample is *above* when
    g_D > h_D (or g_I > h_I with ``detect_on_location``).

    *Confirmation and clearing.* ``confirm_samples`` consecutive samples
    above raise the alarm (the paper's 100 samples = 10 s);
    ``clear_samples`` samples with both g below ``clear_fraction`` h
    clear it (hysteresis; samples between that level and h pause the count,
    samples above h restart it).

    *Isolation (eq. 9, 11).* While above, the shift μ̂_1 - μ0 of Θ_D
    (Δq̂ scaled by q_nom) is compared with the columns of Υ_D by the
    whitened test of :func:`direction_scores`, among the incidents that are
    *plausible*: every component the direction relies on (|Υ| ≥ half its
    largest entry) must have moved in that direction by more than
    ``significance_sigma`` fault-free standard deviations, and no component
    with a non-zero entry may have moved significantly against it (a
    pack-off's rising θ̂_a rules out lost circulation and gas influx, whatever
    a pressure transient does to Δq̂). The incident reported at confirmation
    is the majority of the *plausible* isolations over the run above
    threshold (samples where no incident is plausible yet - the change is
    still small - do not vote; if none voted, the best score of the current
    sample is taken). While the alarm is active and the run continues, the
    type is revised to the run's majority once that has more than
    2 × ``confirm_samples`` votes, and a pack-off's segment to the majority
    segment; the ``raised`` event keeps the type at confirmation.
    *Localization (eq. 12-13)* does the same on Θ_I with Υ_I = I; the
    segment is the majority over the run's pack-off samples.

    *Magnitude (eq. 15).* F̂_po = (θ̂_a - μ_a,0) f_a(q_p), low-pass filtered
    with ``magnitude_time_constant_s``. The paper writes q̂_b²; f_a(q) is the
    friction of eq. (2) that θ_a scales, so it is used (they differ by k_a1).

    *Known operational changes.* θ̂ moves with the flow even without an
    incident: eq. (2) is only a fit of a Reynolds-dependent friction, and
    the q_b = q_p assumption and the observer lag make every pump or choke
    move a transient. When the 1 s mean of q_p or u_c moves by more than
    ``flow_change_m3_s`` / ``choke_change_pct`` within ``change_lookback_s``,
    confirmation is held (no new alarm; an active one stays) until
    ``settle_s`` after the inputs stop moving. μ0 of the friction
    parameters follows the calibrated flow dependence (``flow_correction``).
    At the end of the hold, with ``rereference_after_change``, μ0 (never S or
    h) is re-referenced so that the deviation from μ0 equals the deviation
    just before the change: sensitivity is kept, and an incident developing
    before the change stays visible. An incident that starts during the
    hold is seen from the end of the hold on as long as it keeps developing;
    one that steps in entirely inside the hold is absorbed by the
    re-reference (documented limitation).
    """

    def __init__(self, model: HydraulicsModel, config: DetectorConfig = DetectorConfig(),
                 baseline: Baseline = None):
        self.model = model
        self.config = config
        (self._labels, self._idx_d, self._idx_i, self._idx_q,
         self._idx_u) = _label_index(model.n_annulus)
        self._idx_m = len(self._labels) - 1
        self._weights = segment_weights(model, config)
        self._dt = 1.0 / config.sample_rate_hz
        self._scale_d = np.array([1.0, 1.0, 1.0, 1.0 / config.nominal_flow_m3_s])
        cols = [config.directions[name] for name in INCIDENTS]
        self._dirs_d = np.array(cols, dtype=float).T            # (4, 5), scaled units
        major = np.abs(self._dirs_d) >= 0.5 * np.max(np.abs(self._dirs_d), axis=0)
        self._major = major
        self._segments = model.well.segments
        k = max(1, int(round(1.0 / self._dt)))
        self._k_mean = k
        self._lookback = max(1, int(round(config.change_lookback_s / self._dt)))
        self._a_mag = 1.0 - math.exp(-self._dt / config.magnitude_time_constant_s)
        self._a_q = 1.0 - math.exp(-1.0 / config.window_samples)
        self._last_plausible = False
        self._k1_a = float(model.k1_pa[2])
        self._k2_a = float(model.k2_pa_s2_m6[2])
        self._learning = None
        self.baseline = None
        self.set_baseline(baseline)

    # ----------------------------------------------------------------- baseline
    def set_baseline(self, baseline) -> None:
        """Use ``baseline`` (or None) from now on; resets the detection state."""
        self.baseline = baseline
        self._reset_state()

    def _reset_state(self):
        b = self.baseline
        n_a = self.model.n_annulus
        self._raw_ring = [(0.0, 0.0)] * self._k_mean      # last second of (q_p, u_c)
        self._raw_sum = [0.0, 0.0]
        self._raw_i = 0
        self._raw_n = 0
        self._mean_ring = [None] * self._lookback       # 1 s means, change_lookback_s back
        self._mean_i = 0
        self._corr = None
        self._corr_q = math.nan
        self._hold_until = -math.inf
        self._holding = False
        self._pre_dev = None
        self._dev_ring = None
        self._run = 0
        self._onset = None
        self._counts = {}
        self._seg_counts = {}
        self._active = None
        self._quiet = 0
        self._mag = 0.0
        self._q_level = math.nan
        self._last = None
        self._offset_d = np.zeros(4)
        self._offset_i = np.zeros(n_a)
        self._sensors_out = 0
        self._restore = None
        self._proj = None
        self._i_hold_until = -math.inf
        self._groups = [[i + 1] for i in range(n_a)]
        self._seg_map = np.arange(n_a + 1)    # segment -> the deepest of its merged group
        if b is None:
            return
        self._h_i = float(b.h_i)
        self._s_inv_d = _inv_cov(b.s_d)
        self._s_inv_i = _inv_cov(b.s_i)
        m = b.window_samples
        self._sd_d = (np.asarray(b.window_sd_d) if b.window_sd_d is not None
                      else np.sqrt(np.diag(b.s_d) / m))
        self._sd_i = (np.asarray(b.window_sd_i) if b.window_sd_i is not None
                      else np.sqrt(np.diag(b.s_i) / m))
        sc = self._scale_d
        self._s_inv_d_scaled = _inv_cov(b.s_d * np.outer(sc, sc))
        self._glrt_d = MovingGlrt(self._s_inv_d, b.window_samples, b.mu0_d)
        self._glrt_i = MovingGlrt(self._s_inv_i, b.window_samples, b.mu0_i)
        self._theta_ref = self.model.expected_theta(b.flow_ref_m3_s)
        self._dev_ring = np.zeros((self._lookback, 4 + n_a))
        self._dev_n = 0
        self._dev_i = 0

    def _apply_sensors_out(self, sensors_out: int, t_s: float) -> None:
        """Monitor with the annulus sensors in ``sensors_out`` out of use, from ``t_s`` on.

        The observer then publishes one merged θ̂ for the segments each such
        sensor bounded, repeated for each of them (Θ_I = a Θ_I,r,
        :func:`group_matrices`). g_I is computed on Θ_I,r: with the
        pseudo-inverse S⁺ = a⁺ᵀ S_r⁻¹ a⁺ the N_a-vector test equals the
        r-vector one, so the rest of the detector is unchanged; μ0 is
        projected (a w μ0), S_r and h_I are the baseline's for this set of
        sensors (:attr:`Baseline.degraded_i`), or, for a baseline without
        them, w S wᵀ and h_I scaled by the χ² thresholds of the two
        dimensions (approximate). The location window restarts, and g_I
        neither raises nor holds an alarm for ``settle_s`` (the θ̂ of a
        segment back in use re-converge). The location of an active
        pack-off moves to its group. Sensor 1 does not merge (the observer's
        estimates are invalid while it is out).
        """
        sensors_out = int(sensors_out)
        if sensors_out == self._sensors_out:
            return
        self._sensors_out = sensors_out
        b = self.baseline
        n_a = self.model.n_annulus
        from packoff_monitor.core.screen import merged_groups
        merge = sensors_out & ~1
        self._groups = merged_groups(n_a, merge)
        self._seg_map = np.arange(n_a + 1)
        for g in self._groups:
            self._seg_map[g] = g[0]
        if b is None:
            return
        if merge == 0:
            self._proj = None
            s_inv = _inv_cov(b.s_i)
            self._h_i = float(b.h_i)
        else:
            w, a = group_matrices(n_a, merge, self._weights)
            var = (b.degraded_i or {}).get(merge)
            if var is not None:
                s_r = np.asarray(var['s_i'], dtype=float)
                self._h_i = float(var['h_i'])
            else:
                s_r = w @ np.asarray(b.s_i) @ w.T
                self._h_i = float(b.h_i * chi2_threshold(b.p_fa, len(w))
                                  / chi2_threshold(b.p_fa, n_a))
            a_pinv = np.linalg.pinv(a)
            s_inv = a_pinv.T @ _inv_cov(s_r) @ a_pinv
            self._proj = a @ w
        self._s_inv_i = s_inv
        ref = b.mu0_i if self._proj is None else self._proj @ b.mu0_i
        self._glrt_i = MovingGlrt(s_inv, b.window_samples, ref)
        self._i_hold_until = float(t_s) + self.config.settle_s
        if self._active is not None and self._active['segment'] is not None:
            self._active['segment'] = self._group_of(self._active['segment'])[0]
        self._seg_counts = {}

    def _project(self, mu_i) -> np.ndarray:
        """μ of Θ_I as the observer publishes it with sensors out of use (a w μ)."""
        return mu_i if self._proj is None else self._proj @ mu_i

    def _group_of(self, segment: int) -> list:
        """Return the merged segments ``segment`` belongs to (itself when none is merged)."""
        for g in self._groups:
            if segment in g:
                return g
        return [segment]

    def restore(self, incident: str, segment=None, onset_s=None) -> None:
        """Resume an alarm that was active when a previous detector process stopped.

        The restarted detector has no GLRT window yet. Until its window is
        full it reports ``warn`` for the restored incident; on the first
        sample with a full window outside a hold it re-raises the alarm at
        once if g is above h (no further confirmation: the alarm was
        confirmed before the restart, so it is back within
        ``window_samples`` = the confirmation time), or clears it if g is
        below. Either way a ``raised`` or ``cleared`` event is emitted, so
        the durable log stays consistent.
        """
        if incident not in INCIDENTS:
            raise ValueError(f'cannot restore unknown incident {incident!r}')
        self._restore = {'incident': incident,
                         'segment': None if incident != 'pack_off' else segment,
                         'onset': onset_s}

    @property
    def restoring(self) -> bool:
        """Tell whether a restored alarm waits for the first full window."""
        return self._restore is not None

    def start_learning(self, t_s: float) -> None:
        """Start collecting fault-free estimates from ``t_s`` on (the learn_baseline service).

        With a baseline in use, detection goes on with it while the new one
        is learned (so that a long learning interval leaves the well
        watched); an alarm active at any time meanwhile (raised before or
        while learning) voids the new baseline (:meth:`stop_learning`).
        Without one, the detector reports ``ok`` / ``none`` with
        ``learning`` set.
        """
        self._learning = {'start_s': float(t_s), 'rows': [],
                          'alarm_s': float(t_s) if self._active is not None else None}

    @property
    def learning(self) -> bool:
        """Tell whether learning runs (from start_learning to stop_learning)."""
        return self._learning is not None

    def stop_learning(self) -> Baseline:
        """Stop collecting, learn the baseline (as :func:`learn_baseline`) and use it.

        Raises
        ------
        DataError
            If too few valid samples were collected, or an alarm was active
            while learning; learning then stops and the previous baseline
            stays.
        """
        if self._learning is None:
            raise DataError('stop_learning called without start_learning')
        rows = [r for r in self._learning['rows'] if r[1][-1] == 0]
        alarm_s = self._learning['alarm_s']
        self._learning = None
        if alarm_s is not None:
            raise DataError(f'baseline not fault-free: an alarm was active at t = {alarm_s:.1f} s '
                            'while learning; the baseline in use stays')
        m = self.config.window_samples
        if len(rows) < 5 * m:
            raise DataError(f'baseline learning collected {len(rows)} valid samples, needs '
                            f'at least {5 * m}')
        t = np.array([r[0] for r in rows])
        vals = np.array([r[1] for r in rows])
        base = _baseline_from_values(vals, self._idx_d, self._idx_i, self._idx_q,
                                     self.config, float(t[0]), float(t[-1]),
                                     self._weights)
        self.set_baseline(base)
        return base

    # ----------------------------------------------------------------- helpers
    def _out(self, t_s, level='ok', incident='none', segment=None, magnitude=None,
             g_d=0.0, g_i=0.0, onset=None, event=None, learning=None, holding=False):
        b = self.baseline
        if learning is None:
            learning = self._learning is not None
        top = bottom = last = None
        if segment is not None:
            top, bottom, last = self._span(segment)
        msg = incident_message(incident, confirmed=(level == 'error'), segment=segment,
                               top_m=top, bottom_m=bottom, magnitude_pa=magnitude,
                               last_segment=last)
        return DetectorOutput(
            t_s=float(t_s), level=level, incident=incident, segment=segment,
            segment_top_m=top, segment_bottom_m=bottom,
            magnitude_pa=None if magnitude is None else float(magnitude),
            g_d=float(g_d), h_d=float(b.h_d) if b else math.nan, g_i=float(g_i),
            h_i=self._h_i if b else math.nan, onset_s=onset, event=event, message=msg,
            learning=learning, holding=holding, sensors_out=self._sensors_out)

    def _span(self, segment: int) -> tuple:
        """(top, bottom, last segment) of ``segment``'s group of merged segments."""
        g = self._group_of(segment)
        return (self._segments[g[-1] - 1].top_m, self._segments[g[0] - 1].bottom_m,
                g[-1] if len(g) > 1 else None)

    def _cleared_message(self, act) -> str:
        seg = act['segment']
        top = bottom = last = None
        if seg is not None:
            top, bottom, last = self._span(seg)
        return 'Cleared: ' + incident_message(act['incident'], confirmed=True, segment=seg,
                                              top_m=top, bottom_m=bottom, last_segment=last)

    def _input_change(self, q_p, u_c):
        """(|Δq̄|, |Δū|) of the 1 s means over ``change_lookback_s``; O(1)."""
        old = self._raw_ring[self._raw_i]
        self._raw_ring[self._raw_i] = (q_p, u_c)
        self._raw_i = (self._raw_i + 1) % self._k_mean
        if self._raw_n >= self._k_mean:
            self._raw_sum[0] += q_p - old[0]
            self._raw_sum[1] += u_c - old[1]
        else:
            self._raw_sum[0] += q_p
            self._raw_sum[1] += u_c
            self._raw_n += 1
        now = (self._raw_sum[0] / self._raw_n, self._raw_sum[1] / self._raw_n)
        then = self._mean_ring[self._mean_i]
        self._mean_ring[self._mean_i] = now
        self._mean_i = (self._mean_i + 1) % self._lookback
        if then is None:
            return 0.0, 0.0
        return abs(now[0] - then[0]), abs(now[1] - then[1])

    def isolate(self, delta_d) -> str:
        """Incident type of a Θ_D shift (eq. 9, 11, whitened; plausibility rule).

        Parameters
        ----------
        delta_d : ndarray, shape (4,)
            μ̂_1 - μ0 of Θ_D in its own units (Δq̂ in m³/s).
        """
        z = delta_d / self._sd_d
        scores = direction_scores(delta_d * self._scale_d, self._dirs_d,
                                  self._s_inv_d_scaled)
        sig = self.config.significance_sigma
        signs = np.sign(self._dirs_d)
        moved = z[:, None] * signs
        plausible = (np.all(~self._major | (moved > sig), axis=0)
                     & np.all((signs == 0) | (moved > -sig), axis=0))
        self._last_plausible = bool(np.any(plausible))
        cand = np.where(plausible, scores, -np.inf) if self._last_plausible else scores
        return INCIDENTS[int(np.argmax(cand))]

    def localize(self, delta_i) -> int:
        """1-based segment of a Θ_I shift (eq. 11-13, Υ_I = I, whitened)."""
        eye = np.eye(len(delta_i))
        return int(self._seg_map[int(np.argmax(direction_scores(delta_i, eye,
                                                                self._s_inv_i))) + 1])

    # ----------------------------------------------------------------- update
    def update(self, estimate: Estimate) -> DetectorOutput:
        """Process one estimate.

        Parameters
        ----------
        estimate : Estimate
            Observer output, values in :func:`estimate_labels` order.

        Returns
        -------
        DetectorOutput
            Never raises on bad data: an invalid or non-finite estimate
            repeats the previous verdict without advancing the state.
        """
        t = float(estimate.t_s)
        v = np.asarray(estimate.values, dtype=float)
        ok = (estimate.valid and v.shape == (len(self._labels),)
              and bool(np.all(np.isfinite(v[:self._idx_q + 1]))))
        if not ok:
            if self._last is not None:
                return self._out(t, self._last.level, self._last.incident,
                                 self._last.segment, self._last.magnitude_pa,
                                 self._last.g_d, self._last.g_i, self._last.onset_s,
                                 None, self.learning, self._last.holding)
            return self._out(t, learning=self.learning)
        if self._learning is not None:
            self._learning['rows'].append((t, v.copy()))
        if self.baseline is None:
            return self._out(t)
        if v[self._idx_m] != self._sensors_out:
            self._apply_sensors_out(int(v[self._idx_m]), t)
        out = self._step(t, v)
        self._last = out
        if out.event == 'raised':
            self._note_learning_alarm(t)
        return out

    def _note_learning_alarm(self, t_s: float) -> None:
        """Remember the first alarm active while learning (it voids the new baseline)."""
        if self._learning is not None and self._learning['alarm_s'] is None:
            self._learning['alarm_s'] = float(t_s)

    def _step(self, t, v) -> DetectorOutput:
        cfg = self.config
        b = self.baseline
        x_d, x_i = v[self._idx_d], v[self._idx_i]
        q_p = v[self._idx_q]
        u_c = v[self._idx_u] if math.isfinite(v[self._idx_u]) else 0.0
        # Known operational changes.
        dq, du = self._input_change(q_p, u_c)
        changing = dq > cfg.flow_change_m3_s or du > cfg.choke_change_pct
        if changing:
            if not self._holding and self._dev_n >= self._lookback:
                self._pre_dev = self._dev_ring[self._dev_i].copy()    # oldest
            self._hold_until = t + cfg.settle_s
            self._run = 0               # a run that began with the move does not count
        holding = t < self._hold_until
        if not math.isfinite(self._q_level):
            self._q_level = q_p
        self._q_level += self._a_q * (q_p - self._q_level)
        # μ0 with the calibrated flow dependence.
        mu_d = b.mu0_d + self._offset_d
        mu_i = self._project(b.mu0_i + self._offset_i)
        if cfg.flow_correction:
            if not abs(self._q_level - self._corr_q) < 1.0e-3 * cfg.nominal_flow_m3_s:
                corr = self.model.expected_theta(self._q_level) - self._theta_ref
                self._corr = (np.concatenate([corr[:3], [0.0]]), corr[3:])
                self._corr_q = self._q_level
            mu_d = mu_d + self._corr[0]
            mu_i = mu_i + self._project(self._corr[1])
        self._glrt_d.push(x_d)
        self._glrt_i.push(x_i)
        if self._holding and not holding:
            self._run = 0
            self._counts, self._seg_counts = {}, {}
            if cfg.rereference_after_change and self._glrt_d.full:
                pre = self._pre_dev if self._pre_dev is not None else np.zeros(4 + len(x_i))
                dev_d = self._glrt_d.mean() - mu_d
                dev_i = self._glrt_i.mean() - mu_i
                self._offset_d += dev_d - pre[:4]
                self._offset_i += dev_i - pre[4:]
                mu_d = mu_d + dev_d - pre[:4]
                mu_i = mu_i + dev_i - pre[4:]
            self._pre_dev = None
        self._holding = holding
        g_d, g_i = self._glrt_d.g(mu_d), self._glrt_i.g(mu_i)
        delta_d = self._glrt_d.mean() - mu_d
        delta_i = self._glrt_i.mean() - mu_i
        if self._glrt_d.full:
            self._dev_ring[self._dev_i] = np.concatenate([delta_d, delta_i])
            self._dev_i = (self._dev_i + 1) % self._lookback
            self._dev_n += 1
        # Magnitude (eq. 15).
        f_a = self._k2_a * q_p * q_p + self._k1_a
        self._mag += self._a_mag * ((x_d[2] - mu_d[2]) * f_a - self._mag)
        use_i = cfg.detect_on_location and t >= self._i_hold_until
        above = g_d > b.h_d or (use_i and g_i > self._h_i)
        low = g_d < cfg.clear_fraction * b.h_d and (
            not use_i or g_i < cfg.clear_fraction * self._h_i)
        if self._restore is not None and self._active is None:
            res = self._restore
            if not self._glrt_d.full or holding:
                return self._out(t, 'warn', res['incident'], res['segment'],
                                 self._mag if res['incident'] == 'pack_off' else None,
                                 g_d, g_i, res['onset'], holding=holding)
            self._restore = None
            if above:
                self._active = dict(res)
                self._quiet = 0
                self._run = cfg.confirm_samples
                mag = self._mag if res['incident'] == 'pack_off' else None
                return self._out(t, 'error', res['incident'], res['segment'], mag, g_d, g_i,
                                 res['onset'], 'raised', holding=holding)
            out = self._out(t, 'ok', res['incident'], res['segment'], None, g_d, g_i,
                            res['onset'], 'cleared', holding=holding)
            return replace(out, message=self._cleared_message(res))
        event = None
        incident, segment = 'none', None
        if above and not holding:
            if self._run == 0:
                self._onset = t
                self._counts, self._seg_counts = {}, {}
            self._run += 1
            incident = self.isolate(delta_d)
            if self._last_plausible:
                self._counts[incident] = self._counts.get(incident, 0) + 1
            if incident == 'pack_off':
                segment = self.localize(delta_i)
                if self._last_plausible:
                    self._seg_counts[segment] = self._seg_counts.get(segment, 0) + 1
        elif not above:
            self._run = 0
        if self._active is None:
            if self._run >= cfg.confirm_samples:
                inc = max(self._counts, key=self._counts.get) if self._counts else incident
                seg = (max(self._seg_counts, key=self._seg_counts.get)
                       if inc == 'pack_off' and self._seg_counts else segment)
                if inc != 'pack_off':
                    seg = None
                self._active = {'incident': inc, 'segment': seg, 'onset': self._onset}
                self._quiet = 0
                event = 'raised'
        else:
            if above and not holding and self._counts:
                # Revise the type (and segment) while active: the majority of the
                # plausible isolations of this run.
                act = self._active
                inc = max(self._counts, key=self._counts.get)
                if inc != act['incident'] and self._counts[inc] > 2 * cfg.confirm_samples:
                    act['incident'] = inc
                    act['segment'] = None
                if act['incident'] == 'pack_off' and self._seg_counts:
                    act['segment'] = max(self._seg_counts, key=self._seg_counts.get)
            if low:
                self._quiet += 1
            elif above:
                self._quiet = 0
            if self._quiet >= cfg.clear_samples:
                act = self._active
                self._active = None
                self._run = 0
                out = self._out(t, 'ok', act['incident'], act['segment'],
                                self._mag if act['incident'] == 'pack_off' else None,
                                g_d, g_i, act['onset'], 'cleared', holding=holding)
                return replace(out, message=self._cleared_message(act))
        if self._active is not None:
            act = self._active
            mag = self._mag if act['incident'] == 'pack_off' else None
            return self._out(t, 'error', act['incident'], act['segment'], mag, g_d, g_i,
                             act['onset'], event, holding=holding)
        if self._run > 0:
            mag = self._mag if incident == 'pack_off' else None
            return self._out(t, 'warn', incident, segment, mag, g_d, g_i, self._onset,
                             holding=holding)
        return self._out(t, g_d=g_d, g_i=g_i, holding=holding)

    def run(self, estimates: EstimateSeries) -> DetectorRun:
        """Process a whole series (the batch twin of :meth:`update`; continues the state).

        The per-sample inputs of the state machine (input changes and holds,
        the flow-corrected μ0, g, the shifts, the isolation of every sample
        above threshold, the magnitude) are computed for all samples at once;
        the state machine then steps only through the stretches where
        something can happen (a sample above h outside a hold, a run, an
        active alarm) and skips the quiet ones. The result equals a loop of
        :meth:`update`, and the detector is left in the same state.

        Parameters
        ----------
        estimates : EstimateSeries
            Observer outputs, shape (n, n_labels).

        Returns
        -------
        DetectorRun
        """
        n = len(estimates)
        t = np.asarray(estimates.t_s, dtype=float)
        vals = np.asarray(estimates.values, dtype=float)
        valid = np.asarray(estimates.valid, dtype=bool)
        b = self.baseline
        if (vals.ndim != 2 or vals.shape != (n, len(self._labels)) or valid.shape != (n,)
                or self.config.rereference_after_change or self._restore is not None):
            return self._run_loop(estimates)
        with np.errstate(invalid='ignore'):
            ok = valid & np.all(np.isfinite(vals[:, :self._idx_q + 1]), axis=1)
        kidx = np.flatnonzero(ok)
        # Per good sample: level, incident, segment, magnitude, g_d, g_i, holding.
        nk = len(kidx)
        lev = np.full(nk + 1, 'ok', dtype=object)
        inc = np.full(nk + 1, 'none', dtype=object)
        seg = np.zeros(nk + 1, dtype=int)
        mag = np.full(nk + 1, np.nan)
        gd = np.zeros(nk + 1)
        gi = np.zeros(nk + 1)
        hold = np.zeros(nk + 1, dtype=bool)
        events = []
        last = self._last
        if last is not None:         # row 0: what a bad sample repeats before any good one
            lev[0], inc[0], seg[0] = last.level, last.incident, last.segment or 0
            if last.magnitude_pa is not None:
                mag[0] = last.magnitude_pa
            gd[0], gi[0], hold[0] = last.g_d, last.g_i, last.holding
        if self._learning is not None:
            self._learning['rows'].extend(zip(t[kidx].tolist(), vals[kidx]))
        if b is None:
            pos = np.where(ok, 1, 0)         # good samples: ok / none; bad ones repeat _last
        else:
            # In chunks (bounded memory, one pass), cut where the sensors in use change.
            masks = vals[kidx, self._idx_m]
            cuts = set(range(0, nk, _CHUNK)) | set((np.flatnonzero(np.diff(masks)) + 1).tolist())
            cuts = sorted(cuts) + [nk]
            for a, z in zip(cuts[:-1], cuts[1:]):
                c = kidx[a:z]
                e = a + len(c) + 1
                if masks[a] != self._sensors_out:
                    self._apply_sensors_out(int(masks[a]), t[c[0]])
                self._run_batch(t[c], vals[c], (lev[a:e], inc[a:e], seg[a:e], mag[a:e],
                                                gd[a:e], gi[a:e], hold[a:e]), events)
            pos = np.cumsum(ok)
            for ev in events:
                if ev.event == 'raised':
                    self._note_learning_alarm(ev.t_s)
                    break
        return DetectorRun(t.copy(), gd[pos], gi[pos], b.h_d if b else math.nan,
                           b.h_i if b else math.nan, lev[pos].astype(str),
                           inc[pos].astype(str), seg[pos], mag[pos], hold[pos], events)

    def _run_loop(self, estimates: EstimateSeries) -> DetectorRun:
        """Run the reference, :meth:`update` per sample."""
        n = len(estimates)
        g_d, g_i = np.zeros(n), np.zeros(n)
        level = np.empty(n, dtype=object)
        incident = np.empty(n, dtype=object)
        segment = np.zeros(n, dtype=int)
        mag = np.full(n, np.nan)
        holding = np.zeros(n, dtype=bool)
        events = []
        vals = estimates.values
        valid = estimates.valid
        for k in range(n):
            o = self.update(Estimate(float(estimates.t_s[k]), vals[k], bool(valid[k])))
            g_d[k], g_i[k] = o.g_d, o.g_i
            level[k], incident[k] = o.level, o.incident
            segment[k] = o.segment or 0
            if o.magnitude_pa is not None:
                mag[k] = o.magnitude_pa
            holding[k] = o.holding
            if o.event is not None:
                events.append(o)
        b = self.baseline
        return DetectorRun(np.asarray(estimates.t_s, dtype=float).copy(), g_d, g_i,
                           b.h_d if b else math.nan, b.h_i if b else math.nan,
                           level.astype(str), incident.astype(str), segment, mag, holding,
                           events)

    def _changes(self, q_p, u_c):
        """|Δq̄|, |Δū| of :meth:`_input_change` for many samples; advances its rings."""
        n = len(q_p)
        k = self._k_mean
        lb = self._lookback
        ring = self._raw_ring[self._raw_i:] + self._raw_ring[:self._raw_i]
        old_q = np.concatenate([[r[0] for r in ring], q_p[:max(0, n - k)]])[:n]
        old_u = np.concatenate([[r[1] for r in ring], u_c[:max(0, n - k)]])[:n]
        filled = self._raw_n + np.arange(n) >= k
        inc_q = np.where(filled, q_p - old_q, q_p)
        inc_u = np.where(filled, u_c - old_u, u_c)
        s_q = np.cumsum(np.concatenate([[self._raw_sum[0]], inc_q]))[1:]
        s_u = np.cumsum(np.concatenate([[self._raw_sum[1]], inc_u]))[1:]
        cnt = np.minimum(self._raw_n + np.arange(1, n + 1), k)
        now_q, now_u = s_q / cnt, s_u / cnt
        mring = self._mean_ring[self._mean_i:] + self._mean_ring[:self._mean_i]
        has = np.concatenate([[m is not None for m in mring], np.ones(n, dtype=bool)])[:n]
        then_q = np.concatenate([[m[0] if m is not None else 0.0 for m in mring],
                                 now_q[:max(0, n - lb)]])[:n]
        then_u = np.concatenate([[m[1] if m is not None else 0.0 for m in mring],
                                 now_u[:max(0, n - lb)]])[:n]
        dq = np.where(has, np.abs(now_q - then_q), 0.0)
        du = np.where(has, np.abs(now_u - then_u), 0.0)
        # Leave the rings as n calls would.
        rr = list(self._raw_ring)
        for j in range(max(0, n - k), n):
            rr[(self._raw_i + j) % k] = (float(q_p[j]), float(u_c[j]))
        self._raw_ring = rr
        self._raw_i = (self._raw_i + n) % k
        self._raw_sum = [float(s_q[-1]), float(s_u[-1])]
        self._raw_n = int(cnt[-1])
        mr = list(self._mean_ring)
        for j in range(max(0, n - lb), n):
            mr[(self._mean_i + j) % lb] = (float(now_q[j]), float(now_u[j]))
        self._mean_ring = mr
        self._mean_i = (self._mean_i + n) % lb
        return dq, du

    def _flow_mu(self, q_p):
        """μ0 per sample (flow-corrected) and the q_p level; advances their state."""
        cfg = self.config
        b = self.baseline
        ql = self._q_level
        if not math.isfinite(ql):
            ql = float(q_p[0])
        a_q = self._a_q
        levels = [ql := ql + a_q * (q - ql) for q in q_p.tolist()]
        self._q_level = ql
        base_d = b.mu0_d + self._offset_d
        base_i = b.mu0_i + self._offset_i
        base_i = self._project(base_i)
        if not cfg.flow_correction:
            return base_d, base_i
        thr = 1.0e-3 * cfg.nominal_flow_m3_s
        cq = self._corr_q
        which = np.empty(len(levels), dtype=np.intp)
        table = [self._corr]
        cur = 0
        for j, lv in enumerate(levels):
            if not abs(lv - cq) < thr:
                corr = self.model.expected_theta(lv) - self._theta_ref
                table.append((np.concatenate([corr[:3], [0.0]]), corr[3:]))
                cq = lv
                cur = len(table) - 1
            which[j] = cur
        self._corr = table[-1] if len(table) > 1 else self._corr
        self._corr_q = cq
        if len(table) == 1:
            return base_d + self._corr[0], base_i + self._project(self._corr[1])
        if table[0] is None:
            table[0] = (np.zeros(4), np.zeros(len(base_i)))      # never indexed
        mu_d = base_d + np.array([c[0] for c in table])[which]
        mu_i = base_i + np.array([self._project(c[1]) for c in table])[which]
        return mu_d, mu_i

    def _run_batch(self, t, v, outs, events) -> None:
        """Advance over good samples (times ``t``, rows ``v``); fill ``outs`` rows 1..n."""
        cfg = self.config
        b = self.baseline
        lev, inc, seg, mag_out, gd_out, gi_out, hold_out = outs
        n = len(t)
        x_d, x_i = v[:, self._idx_d], v[:, self._idx_i]
        q_p = v[:, self._idx_q]
        u_c = v[:, self._idx_u]
        u_c = np.where(np.isfinite(u_c), u_c, 0.0)
        # Known operational changes and holds.
        dq, du = self._changes(q_p, u_c)
        changing = (dq > cfg.flow_change_m3_s) | (du > cfg.choke_change_pct)
        last_change = np.maximum.accumulate(np.where(changing, np.arange(n), -1))
        hold_until = np.where(last_change >= 0, t[np.maximum(last_change, 0)] + cfg.settle_s,
                              self._hold_until)
        holding = t < hold_until
        prev_holding = np.concatenate([[self._holding], holding[:-1]])
        hold_end = prev_holding & ~holding
        # μ0 with the calibrated flow dependence; the moving windows.
        mu_d, mu_i = self._flow_mu(q_p)
        gl_d, gl_i = self._glrt_d, self._glrt_i
        sums_d, counts = gl_d.push_many(x_d)
        sums_i, counts_i = gl_i.push_many(x_i)     # restarted when the sensors in use change
        full = counts >= gl_d.window
        m = gl_d.window
        g_d = np.where(full, g_many(sums_d, m, gl_d.ref, mu_d, gl_d.s_inv), 0.0)
        g_i = np.where(counts_i >= m, g_many(sums_i, m, gl_i.ref, mu_i, gl_i.s_inv), 0.0)
        delta_d = sums_d / counts[:, None] + gl_d.ref - mu_d
        delta_i = sums_i / counts_i[:, None] + gl_i.ref - mu_i
        self._advance_dev_ring(full, delta_d, delta_i, changing, prev_holding, hold_end)
        # Magnitude (eq. 15).
        if np.ndim(mu_d) == 1:
            mu_a = np.full(n, mu_d[2])
        else:
            mu_a = mu_d[:, 2]
        f_a = self._k2_a * q_p * q_p + self._k1_a
        u_mag = (x_d[:, 2] - mu_a) * f_a
        mg = self._mag
        a_mag = self._a_mag
        mags = np.array([mg := mg + a_mag * (u - mg) for u in u_mag.tolist()])
        self._mag = mg
        # Thresholds.
        above = g_d > b.h_d
        low = g_d < cfg.clear_fraction * b.h_d
        if cfg.detect_on_location:
            use_i = t >= self._i_hold_until
            above |= use_i & (g_i > self._h_i)
            low &= ~use_i | (g_i < cfg.clear_fraction * self._h_i)
        cand = np.flatnonzero(above & ~holding)
        # Isolation and localization of every sample above threshold outside a hold.
        iso = np.zeros(n, dtype=np.intp)
        plaus = np.zeros(n, dtype=bool)
        loc = np.zeros(n, dtype=np.intp)
        if len(cand):
            iso[cand], plaus[cand] = self._isolate_many(delta_d[cand])
            eye = np.eye(delta_i.shape[1])
            loc[cand] = self._seg_map[np.argmax(
                direction_scores_many(delta_i[cand], eye, self._s_inv_i), axis=1) + 1]
        gd_out[1:] = g_d
        gi_out[1:] = g_i
        hold_out[1:] = holding
        self._hold_until = float(hold_until[-1])
        self._holding = bool(holding[-1])
        # The state machine, stepped only where something can happen.
        run, onset = self._run, self._onset
        counts_, seg_counts = self._counts, self._seg_counts
        active, quiet = self._active, self._quiet
        confirm, clear = cfg.confirm_samples, cfg.clear_samples
        last_onset = None
        last_event = None
        last_step = -1
        j = 0
        cand_l = cand.tolist()
        ci = 0
        t_l = t.tolist()
        while j < n:
            if active is None and run == 0:
                while ci < len(cand_l) and cand_l[ci] < j:
                    ci += 1
                if ci == len(cand_l):
                    break
                j = cand_l[ci]
            tj = t_l[j]
            last_step = j
            hj = bool(holding[j])
            aj = bool(above[j])
            if changing[j]:
                run = 0
            if hold_end[j]:
                run = 0
                counts_, seg_counts = {}, {}
            event = None
            incident, segment = 'none', None
            if aj and not hj:
                if run == 0:
                    onset = tj
                    counts_, seg_counts = {}, {}
                run += 1
                incident = INCIDENTS[iso[j]]
                pl = bool(plaus[j])
                self._last_plausible = pl
                if pl:
                    counts_[incident] = counts_.get(incident, 0) + 1
                if incident == 'pack_off':
                    segment = int(loc[j])
                    if pl:
                        seg_counts[segment] = seg_counts.get(segment, 0) + 1
            elif not aj:
                run = 0
            r = j + 1                       # row in outs
            if active is None:
                if run >= confirm:
                    ic = max(counts_, key=counts_.get) if counts_ else incident
                    sg = (max(seg_counts, key=seg_counts.get)
                          if ic == 'pack_off' and seg_counts else segment)
                    if ic != 'pack_off':
                        sg = None
                    active = {'incident': ic, 'segment': sg, 'onset': onset}
                    quiet = 0
                    event = 'raised'
            else:
                if aj and not hj and counts_:
                    ic = max(counts_, key=counts_.get)
                    if ic != active['incident'] and counts_[ic] > 2 * confirm:
                        active['incident'] = ic
                        active['segment'] = None
                    if active['incident'] == 'pack_off' and seg_counts:
                        active['segment'] = max(seg_counts, key=seg_counts.get)
                if low[j]:
                    quiet += 1
                elif aj:
                    quiet = 0
                if quiet >= clear:
                    act = active
                    active = None
                    run = 0
                    mg_j = float(mags[j]) if act['incident'] == 'pack_off' else None
                    out = self._out(tj, 'ok', act['incident'], act['segment'], mg_j,
                                    g_d[j], g_i[j], act['onset'], 'cleared', holding=hj)
                    sg = act['segment']
                    out = replace(out, message=self._cleared_message(act))
                    events.append(out)
                    inc[r], seg[r] = act['incident'], sg or 0
                    if mg_j is not None:
                        mag_out[r] = mg_j
                    last_onset, last_event = act['onset'], out
                    j += 1
                    continue
            if active is not None:
                ic, sg = active['incident'], active['segment']
                lev[r], inc[r], seg[r] = 'error', ic, sg or 0
                if ic == 'pack_off':
                    mag_out[r] = mags[j]
                last_onset = active['onset']
                last_event = None
                if event is not None:
                    out = self._out(tj, 'error', ic, sg, mags[j] if ic == 'pack_off' else None,
                                    g_d[j], g_i[j], active['onset'], event, holding=hj)
                    events.append(out)
                    last_event = out
            elif run > 0:
                lev[r], inc[r], seg[r] = 'warn', incident, segment or 0
                if incident == 'pack_off':
                    mag_out[r] = mags[j]
                last_onset, last_event = onset, None
            else:
                last_onset, last_event = None, None
            j += 1
        self._run, self._onset = run, onset
        self._counts, self._seg_counts = counts_, seg_counts
        self._active, self._quiet = active, quiet
        # The last verdict, for bad samples that follow.
        if last_step == n - 1 and last_event is not None:
            self._last = last_event
        else:
            r = n
            mg_last = None if np.isnan(mag_out[r]) else float(mag_out[r])
            self._last = self._out(t[-1], str(lev[r]), str(inc[r]), int(seg[r]) or None,
                                   mg_last, g_d[-1], g_i[-1],
                                   last_onset if last_step == n - 1 else None,
                                   holding=bool(holding[-1]))

    def _isolate_many(self, delta_d):
        """:meth:`isolate` for many shifts (n, 4): incident index and plausibility."""
        z = delta_d / self._sd_d
        scores = direction_scores_many(delta_d * self._scale_d, self._dirs_d,
                                       self._s_inv_d_scaled)
        sig = self.config.significance_sigma
        signs = np.sign(self._dirs_d)
        moved = z[:, :, None] * signs[None, :, :]
        plausible = (np.all(~self._major[None] | (moved > sig), axis=1)
                     & np.all((signs == 0)[None] | (moved > -sig), axis=1))
        anyp = np.any(plausible, axis=1)
        cand = np.where(anyp[:, None], np.where(plausible, scores, -np.inf), scores)
        return np.argmax(cand, axis=1), anyp

    def _advance_dev_ring(self, full, delta_d, delta_i, changing, prev_holding, hold_end):
        """Leave the ring of recent shifts and the pre-change shift as the loop would."""
        lb = self._lookback
        fidx = np.flatnonzero(full)
        n0 = self._dev_n
        kept = min(n0, lb)
        chrono = np.vstack([self._dev_ring[self._dev_i:], self._dev_ring[:self._dev_i]])[
            lb - kept:] if kept else np.zeros((0, self._dev_ring.shape[1]))
        new = np.hstack([delta_d[fidx], delta_i[fidx]])
        devs = np.vstack([chrono, new])
        # Pre-change shift: captured on a change outside a hold, dropped at a hold end.
        cap = np.flatnonzero(changing & ~prev_holding).tolist()
        ends = np.flatnonzero(hold_end).tolist()
        for c, is_end in sorted([(c, False) for c in cap] + [(e, True) for e in ends]):
            if is_end:
                self._pre_dev = None
                continue
            dev_n = n0 + int(np.count_nonzero(full[:c]))
            if dev_n >= lb:
                self._pre_dev = devs[dev_n - lb - (n0 - kept)].copy()
        written = len(fidx)
        for w in range(max(0, written - lb), written):
            self._dev_ring[(self._dev_i + w) % lb] = new[w]
        self._dev_i = (self._dev_i + written) % lb
        self._dev_n = n0 + written
