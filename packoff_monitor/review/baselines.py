"""Where a review's baseline comes from, and the check before it is used.

* ``--baseline START_S:END_S`` (default 300:2400): learned from that interval
  of the bag, after :func:`~packoff_monitor.core.baseline_check.check_baseline`:
  an interval that holds a change fails the bag (``--baseline-check refuse``,
  the default) or is used with the warning (``warn``); a short one is warned of.
* ``--baseline auto``: the longest quiet stretch of the bag that passes the
  check (:func:`~packoff_monitor.core.baseline_check.quiet_stretches`).
* ``--baseline-file FILE``: the detector node's persisted baseline
  (``baseline_file``; :meth:`~packoff_monitor.core.baseline.Baseline.load`).
* ``--baseline-bag BAG``: learned once from a fault-free bag of the same well
  (its interval: ``--baseline``, default ``auto``) and used for every bag.
"""

from dataclasses import dataclass

import numpy as np
from packoff_monitor.errors import PackoffError


def parse_interval(text: str) -> tuple:
    """Parse ``START_S:END_S`` into floats; raise PackoffError naming the option."""
    import math

    start, sep, end = text.partition(':')
    try:
        a, b = float(start), float(end)
    except ValueError:
        a = b = math.nan
    if not sep or not (math.isfinite(a) and math.isfinite(b)) or not 0 <= a < b:
        raise PackoffError(f'--baseline {text!r}: expected START_S:END_S with '
                           '0 <= START_S < END_S, or auto')
    return a, b


@dataclass(frozen=True)
class BaselineChoice:
    """The baseline a bag is reviewed with, and what the check said of it."""

    baseline: object
    source: str            # 'interval', 'auto', 'file', 'bag'
    in_bag: bool           # start_s / end_s are times of this bag (the report shades them)
    level: str             # the check's verdict: 'ok' or 'warn'
    warnings: tuple
    origin: str | None = None    # the file or bag it came from

    @property
    def source_text(self) -> str | None:
        """Say where a baseline not learned from this bag came from (None when it was)."""
        if self.in_bag:
            return None
        b = self.baseline
        return (f'from {self.source} {self.origin} ({b.start_s:g}-{b.end_s:g} s of it, '
                f'{b.n_samples} samples)')

    def record(self) -> dict:
        """Return the baseline as the summary and the events file give it."""
        b = self.baseline
        return {'source': self.source, 'from': self.origin,
                'start_s': round(float(b.start_s), 3), 'end_s': round(float(b.end_s), 3),
                'in_bag': self.in_bag, 'check': self.level, 'warnings': list(self.warnings),
                'h_d': float(b.h_d), 'h_i': float(b.h_i), 'n_samples': int(b.n_samples)}


def _learn(estimates, start_s, end_s, model, config, bag, check: str, label: str) -> tuple:
    """Check then learn one interval; return (Baseline, verdict)."""
    from packoff_monitor.core.baseline import learn_baseline
    from packoff_monitor.core.baseline_check import check_baseline

    verdict = check_baseline(estimates, start_s, end_s, config)
    if not verdict.usable and check == 'refuse':
        raise PackoffError(f'{bag}: {verdict.reason} ({label}; --baseline-check warn uses '
                           'it anyway)')
    return learn_baseline(estimates, start_s, end_s, config, model=model), verdict


def learn_from(estimates, spec: str, model, config, bag, check: str = 'refuse') -> tuple:
    """Learn a baseline from ``estimates`` of ``bag`` by ``spec`` (an interval or ``auto``).

    Returns
    -------
    (Baseline, verdict, source)
        ``source`` is ``'interval'`` or ``'auto'``.

    Raises
    ------
    PackoffError
        One line naming the bag: the interval is not in the bag, holds a
        change (``check == 'refuse'``), or no quiet stretch passes the check.
    """
    from packoff_monitor.core.baseline_check import check_baseline, MIN_S, quiet_stretches

    t_end = float(estimates.t_s[-1]) if len(estimates.t_s) else 0.0
    if spec == 'auto':
        tried = []
        for a, b in quiet_stretches(estimates):
            verdict = check_baseline(estimates, a, b, config)
            if verdict.usable:
                baseline, verdict = _learn(estimates, a, b, model, config, bag, 'warn', '')
                return baseline, verdict, 'auto'
            tried.append(f'{a:.0f}-{b:.0f} s')
        raise PackoffError(
            f'{bag}: --baseline auto: no quiet stretch of at least {MIN_S / 60:g} min that '
            'passes the '
            f'check ({"tried " + ", ".join(tried[:3]) if tried else "none found"}); use '
            '--baseline-file (the baseline of the rig detector) or --baseline-bag (a '
            'fault-free bag of the well)')
    start_s, end_s = parse_interval(spec)
    if t_end < end_s:
        raise PackoffError(f'{bag}: bag lasts {t_end:.0f} s, shorter than the baseline '
                           f'interval {start_s:.0f}:{end_s:.0f} s (--baseline; or --baseline '
                           'auto, --baseline-file, --baseline-bag)')
    baseline, verdict = _learn(estimates, start_s, end_s, model, config, bag, check,
                               f'--baseline {spec}')
    return baseline, verdict, 'interval'


def check_compatible(baseline, n_annulus: int, config, origin: str) -> None:
    """Refuse a baseline of another well layout or detector window (one line)."""
    if len(np.atleast_1d(baseline.mu0_i)) != n_annulus:
        raise PackoffError(f'{origin}: baseline of {len(np.atleast_1d(baseline.mu0_i))} '
                           f'annulus segments, the well file has {n_annulus}')
    if int(baseline.window_samples) != int(config.window_samples):
        raise PackoffError(f'{origin}: baseline learned with M = {baseline.window_samples} '
                           f'samples, the review runs M = {config.window_samples}')


def choose_baseline(estimates, series, model, config, opts, bag) -> BaselineChoice:
    """Return the baseline bag ``bag`` is reviewed with (see the module docstring)."""
    if opts.given_baseline is not None:
        b = opts.given_baseline
        kind, _, origin = (opts.baseline_from or 'file:').partition(':')
        check_compatible(b, model.n_annulus, config, origin)
        warnings = list(opts.baseline_warnings)
        q = np.asarray(series.column('pump_flow_m3_s'), dtype=float)
        q = float(np.nanmedian(q)) if np.isfinite(q).any() else float('nan')
        ref = float(b.flow_ref_m3_s)
        if np.isfinite(q) and abs(q - ref) > 0.2 * max(abs(ref), 1e-9):
            warnings.append(f'{bag}: the baseline from {origin} was learned at '
                            f'{ref * 6e4:.0f} L/min, this bag runs at {q * 6e4:.0f} L/min '
                            '(median): its statistics may not fit')
        return BaselineChoice(b, kind, False, 'warn' if warnings else 'ok', tuple(warnings),
                              origin)
    baseline, verdict, source = learn_from(estimates, opts.baseline, model, config, bag,
                                           opts.baseline_check)
    warnings = tuple(f'{bag}: {w}' for w in verdict.warnings)
    if source == 'auto':
        warnings = (f'{bag}: --baseline auto: learned over {baseline.start_s:.0f}-'
                    f'{baseline.end_s:.0f} s, the longest quiet stretch',) + warnings
    return BaselineChoice(baseline, source, True, verdict.level, warnings)
