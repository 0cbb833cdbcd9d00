"""Is an interval fit to be the fault-free baseline? The check before a baseline is used.

ROS-free (numpy, and the core's own GLRT). :func:`check_baseline` judges an
interval of observer estimates; :func:`quiet_stretches` finds the candidates
for ``review --baseline auto``. The rig's ``packoff/learn_baseline`` and its
learning on start can call :func:`check_baseline` on the estimates they kept.

The test (why it is this one)
-----------------------------
A baseline is μ0, S and the thresholds h of the detector's own GLRT learned
from an interval (:func:`~packoff_monitor.core.baseline.baseline_from_values`);
it is wrong when the interval holds a change, because μ0 and S then describe
two states at once: an incident *in* the baseline is learned as normal (a
pack-off's raised θ̂_a,i becomes μ0) and the detector later misreads both the
incident's release and the next one (issue 13: a washout and a nozzle
plugging reported instead of pack-offs). So the check asks the detector
itself: **learned on either half of the interval, would it confirm an alarm
on the other half?** The halves are learned and tested with the detector's
statistic (eq. 7-8), its thresholds (measured below with eq. 14's Weibull
ones; the default null-law thresholds are higher) and its confirmation
rule (``confirm_samples`` in a row), so that the check refuses the
intervals the detector would be misled by: a change within the interval (an
incident, or an operating step the estimates follow) makes one half's μ0
wrong for the other; a quiet interval gives halves that agree, since both
are drawn from the one fault-free distribution. The level asked for is
g ≥ :data:`CHANGE_FACTOR` × h held for ``confirm_samples``, not g ≥ h: the
threshold fitted on one short half is itself uncertain. Measured on the
simulated paper well (calibration from bags/calibration_sweep): over 12
fault-free intervals of 7-9 min, the level g held for 10 s on the other
half reached at most 1.23 h; intervals over a pack-off's onset or release
reached 40-8000 h (120 h for 300-700 s of test_review_baseline.py's bag, 690 h
for 3000-4500 s and 7800 h for 2000-2800 s of bags/paper_packoff). A change that
lasts the whole interval (a bag that starts inside a pack-off) leaves the
halves in agreement; that case is caught by the calibration: fault-free
estimates of a calibrated well have θ̂ ≈ 1, and an interval whose mean θ̂
lies :data:`THETA_TOLERANCE` away from 1 is warned of (a calibration that
does not fit, or an incident throughout).

A disagreement between halves whose pump flow differs by more than
:data:`FLOW_CHANGE` is warned of, not refused: the step is then an operating
step the reviewer can see (a flow sweep, a pump rate change), and the
statistics mix two operating points; at a steady flow it is an incident.

Length: shorter than ``min_s`` is refused (:data:`MIN_S`: 3 min, 18 GLRT
windows of 10 s: too few independent windows for the window means' covariance);
shorter than ``short_s`` is warned of (:data:`SHORT_S`: 35 min, the paper's
5-40 min; bench/bench_baseline.py: with 35 min the Weibull h_I has g_I above
it on 1e-3 of later fault-free samples against the 1e-6 asked for, the default
null law's none in 47 h).
"""

from dataclasses import dataclass

import numpy as np
from packoff_monitor.core.baseline import baseline_from_values
from packoff_monitor.core.detector_config import DetectorConfig, EstimateColumns
from packoff_monitor.core.glrt import glrt_batch
from packoff_monitor.core.segments import inv_cov

#: Shortest baseline accepted, s.
MIN_S = 180.0
#: Shorter baselines are used with a warning, s.
SHORT_S = 2100.0
#: Largest relative difference of the mean pump flow between the halves [-].
FLOW_CHANGE = 0.10
#: g held for the confirmation time at this many h on the other half is a change [-].
CHANGE_FACTOR = 2.0
#: Largest distance of a mean θ̂ from 1 (a calibrated, fault-free well) [-].
THETA_TOLERANCE = 0.25


@dataclass(frozen=True)
class BaselineVerdict:
    """The check's result.

    Attributes
    ----------
    level : str
        ``'ok'``, ``'warn'`` (use it, and say why) or ``'refuse'``.
    reason : str
        One line for a person (``'ok'`` when nothing was found).
    warnings : tuple of str
        Every finding, one line each (the reason is the worst of them).
    start_s, end_s : float
        The interval judged, s.
    held_over_h : float
        The highest level, in units of h, that g of one half's statistics
        held on the other for ``confirm_samples`` [-].
    """

    level: str
    reason: str
    warnings: tuple = ()
    start_s: float = float('nan')
    end_s: float = float('nan')
    held_over_h: float = 0.0

    @property
    def usable(self) -> bool:
        """Tell whether the interval may be used (``ok`` or ``warn``)."""
        return self.level != 'refuse'


def _selection(estimates, start_s, end_s, cols) -> np.ndarray:
    """Rows learn_baseline learns from: valid, finite, all sensors in use, in the interval."""
    t = np.asarray(estimates.t_s)
    sel = (t >= start_s) & (t <= end_s) & np.asarray(estimates.valid, dtype=bool)
    sel &= cols.finite_rows(estimates.values)
    sel &= estimates.values[:, cols.sensors_out] == 0
    return sel


def _held(ratio, n: int) -> float:
    """Return the highest level ``ratio`` stays at or above for ``n`` samples in a row."""
    if len(ratio) < n:
        return 0.0
    return float(np.lib.stride_tricks.sliding_window_view(ratio, n).min(axis=1).max())


def _cross_run(train, test, cols, config) -> tuple:
    """Level (× h) g of ``train``'s statistics holds on ``test`` for confirm_samples; test."""
    b = baseline_from_values(train, cols, config, 0.0, 1.0)
    m = config.window_samples
    worst = (0.0, 'Θ_D')
    for name, idx, mu, s, h in (('Θ_D', cols.theta_d, b.mu0_d, b.s_d, b.h_d),
                                ('Θ_I', cols.theta_i, b.mu0_i, b.s_i, b.h_i)):
        g = glrt_batch(test[:, idx], mu, inv_cov(s), m)[m - 1:]
        level = _held(np.nan_to_num(g / h), max(1, config.confirm_samples))
        if level > worst[0]:
            worst = (level, name)
    return worst


def check_baseline(estimates, start_s: float, end_s: float,
                   config: DetectorConfig = DetectorConfig(), *, min_s: float = MIN_S,
                   short_s: float = SHORT_S) -> BaselineVerdict:
    """Judge the interval ``start_s``-``end_s`` of ``estimates`` as a baseline.

    Parameters
    ----------
    estimates : EstimateSeries
        Observer output (:class:`~packoff_monitor.core.observer.EstimateSeries`).
    start_s, end_s : float
        The interval, s (the same time base as ``estimates.t_s``).
    config : DetectorConfig
        M, P_FA and ``confirm_samples`` of the detector that will use it.
    min_s, short_s : float
        Refuse below ``min_s``, warn below ``short_s`` of valid samples, s.

    Returns
    -------
    BaselineVerdict
        See the module docstring for the test.
    """
    cols = EstimateColumns.from_labels(estimates.labels)
    sel = _selection(estimates, start_s, end_s, cols)
    t = np.asarray(estimates.t_s)[sel]
    vals = estimates.values[sel]
    dt = float(np.median(np.diff(estimates.t_s))) if len(estimates.t_s) > 1 else 0.1
    span = len(vals) * dt
    where = f'baseline {start_s:g}-{end_s:g} s'
    m = config.window_samples
    if span < min_s or len(vals) < 10 * m:
        why = (f'{where} holds {span / 60:.1f} min of valid estimates, shorter than the '
               f'{min_s / 60:g} min a baseline needs')
        return BaselineVerdict('refuse', why, (why,), start_s=start_s, end_s=end_s)
    found = []   # (level, line)
    half = len(vals) // 2
    a, b = vals[:half], vals[half:]
    held, test = max(_cross_run(a, b, cols, config), _cross_run(b, a, cols, config))
    mid = float(t[half])
    q_a, q_b = float(np.mean(a[:, cols.q_p])), float(np.mean(b[:, cols.q_p]))
    flow_step = abs(q_a - q_b) > FLOW_CHANGE * max(abs(q_a), abs(q_b), 1e-9)
    if held >= CHANGE_FACTOR:
        found.append(('warn' if flow_step else 'refuse',
                      f'{where} holds a change: learned on one half (split at {mid:.0f} s), '
                      f'g({test}) stays at {held:.3g} h or more for '
                      f'{config.confirm_samples * dt:.0f} s on the other, where the detector '
                      'would confirm an alarm ('
                      + ('with the pump flow step' if flow_step else
                         'an incident at a steady flow; pick a quiet interval, or '
                         '--baseline auto') + ')'))
    if flow_step:
        found.append(('warn', f'{where}: the pump flow changes from {q_a * 6e4:.0f} to '
                      f'{q_b * 6e4:.0f} L/min between its halves: the statistics mix two '
                      'operating points'))
    theta = np.mean(vals[:, np.concatenate([cols.theta_d[:3], cols.theta_i])], axis=0)
    far = np.flatnonzero(np.abs(theta - 1.0) > THETA_TOLERANCE)
    if len(far):
        names = [estimates.labels[c] for c in
                 np.concatenate([cols.theta_d[:3], cols.theta_i])[far]]
        found.append(('warn', f'{where}: mean {", ".join(names)} = '
                      f'{", ".join(f"{theta[k]:.2f}" for k in far)}, far from the 1 of a '
                      'calibrated fault-free well (an incident throughout the interval, '
                      'or a calibration made for other conditions)'))
    if span < short_s:
        found.append(('warn', f'{where} holds {span / 60:.1f} min of valid estimates, '
                      f'shorter than {short_s / 60:g} min: thresholds fitted on few '
                      'windows, expect more false alarms'))
    order = {'refuse': 0, 'warn': 1}
    found.sort(key=lambda f: order[f[0]])
    level = found[0][0] if found else 'ok'
    return BaselineVerdict(level, found[0][1] if found else 'ok',
                           tuple(line for _, line in found), start_s=float(t[0]),
                           end_s=float(t[-1]), held_over_h=held)


def quiet_stretches(estimates, *, block_s: float = 30.0, k_sigma: float = 6.0,
                    settle_s: float = 60.0, min_s: float = MIN_S) -> list:
    """Candidate baselines: the longest stretches over which the estimates stay level.

    The estimates (valid, all sensors in use) are cut into blocks of
    ``block_s``; a stretch is a run of consecutive blocks each of whose mean
    Θ_D and Θ_I lies within ``k_sigma`` robust block-to-block deviations
    (1.4826 MAD of consecutive block means / √2, per component) of the mean
    of the blocks before it in the stretch. The first ``settle_s`` after the
    first valid estimate (the observer converging) are left out.

    Returns
    -------
    list of (start_s, end_s)
        Longest first; each at least ``min_s`` long, its last block left
        out (the change that ends it may begin inside that block).
    """
    cols = EstimateColumns.from_labels(estimates.labels)
    t = np.asarray(estimates.t_s)
    ok = _selection(estimates, -np.inf, np.inf, cols)
    if not ok.any():
        return []
    t0 = float(t[ok][0]) + settle_s
    comp = np.concatenate([cols.theta_d, cols.theta_i])
    n_blocks = int((t[-1] - t0) // block_s)
    if n_blocks < 1:
        return []
    idx = np.floor((t - t0) / block_s).astype(int)
    use = ok & (t >= t0) & (idx < n_blocks)
    counts = np.bincount(idx[use], minlength=n_blocks)
    sums = np.zeros((n_blocks, len(comp)))
    np.add.at(sums, idx[use], estimates.values[use][:, comp])
    per_block = block_s / max(float(np.median(np.diff(t))), 1e-9)
    full = counts >= 0.8 * per_block
    means = sums / np.maximum(counts, 1)[:, None]
    good = np.flatnonzero(full)
    if len(good) < 2:
        return []
    d = np.abs(np.diff(means[good], axis=0))
    scale = np.maximum(1.4826 * np.median(d, axis=0) / np.sqrt(2.0), 1e-12)
    runs = []
    i = 0
    while i < n_blocks:
        if not full[i]:
            i += 1
            continue
        total, n, j = means[i].copy(), 1, i + 1
        while j < n_blocks and full[j] and np.all(np.abs(means[j] - total / n)
                                                  <= k_sigma * scale):
            total += means[j]
            n += 1
            j += 1
        # The change that ends a stretch may begin inside its last block: drop that one.
        runs.append((t0 + i * block_s, t0 + (j - 1) * block_s))
        i = j
    runs = [r for r in runs if r[1] - r[0] >= min_s]
    runs.sort(key=lambda r: r[0] - r[1])
    return runs
