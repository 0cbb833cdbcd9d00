"""Plausibility of rig measurements: what counts as a value a sensor cannot have.

ROS-free; used by the offline tools on whole series and available to the
nodes for single values. The limits are physical bounds for drilling, not
alarm limits: a value outside them is a sensor or unit fault (e.g. bar sent
where Pa is expected), never a well incident.
"""

from dataclasses import dataclass

import numpy as np
from packoff_monitor.rig import channels

#: (lowest, highest) plausible value per channel key, SI units.
LIMITS = {
    'pump_pressure_pa': (0.5e5, 1.5e8),          # 0.5 bar .. 1500 bar, absolute
    'choke_pressure_pa': (0.5e5, 1.5e8),
    'drillstring_pressure_pa': (0.5e5, 3.0e8),
    'pump_flow_m3_s': (-1.0e-3, 0.2),            # .. 12 000 L/min
    'backpressure_pump_flow_m3_s': (-1.0e-3, 0.2),
    'choke_flow_m3_s': (-1.0e-2, 0.3),
    'choke_opening_pct': (-0.5, 100.5),
}
_ANNULUS_LIMITS = (0.5e5, 3.0e8)


def limits(key: str) -> tuple:
    """Return the plausible (low, high) of channel ``key``, SI units."""
    if key.startswith('annulus_pressure_'):
        return _ANNULUS_LIMITS
    return LIMITS[key]


def check_value(key: str, value: float) -> str | None:
    """Return why ``value`` is implausible for channel ``key``, or None if it is fine."""
    if value != value:  # NaN
        return 'NaN'
    if value in (float('inf'), float('-inf')):
        return 'infinite'
    low, high = limits(key)
    if value < low:
        return f'{value:.6g} below {low:.3g}'
    if value > high:
        return f'{value:.6g} above {high:.3g}'
    return None


@dataclass(frozen=True)
class ChannelReport:
    """Implausible samples of one channel of a series."""

    topic: str
    n_bad: int
    n_total: int
    example: str   # the first reason met

    @property
    def fraction(self) -> float:
        """Return the share of implausible samples [-]."""
        return self.n_bad / max(self.n_total, 1)


def check_series(series) -> list:
    """Report every channel of a :class:`~packoff_monitor.rig.RigSeries` with bad samples.

    Returns
    -------
    list of ChannelReport
        One per channel that has NaN, infinite or out-of-range samples,
        in channel order.
    """
    out = []
    for j, ch in enumerate(channels(series.n_annulus)):
        col = series.matrix[:, j]
        low, high = limits(ch.key)
        with np.errstate(invalid='ignore'):
            bad = ~np.isfinite(col) | (col < low) | (col > high)
        n_bad = int(bad.sum())
        if n_bad:
            k = int(np.flatnonzero(bad)[0])
            reason = check_value(ch.key, float(col[k]))
            out.append(ChannelReport(topic='/' + ch.topic, n_bad=n_bad, n_total=len(col),
                                     example=f'{reason} at {series.t_s[k]:.1f} s'))
    return out


def screen_series(series, source: str, *, max_bad_fraction: float = 0.5, warn=None):
    """Mask implausible samples as NaN; refuse a series whose channel is mostly implausible.

    Parameters
    ----------
    series : RigSeries
        As read from a bag.
    source : str
        The bag, for messages.
    max_bad_fraction : float
        A channel with a larger share of implausible samples is an error [-].
    warn : callable or None
        Called with one line per channel that has some implausible samples.

    Returns
    -------
    RigSeries
        A copy with implausible samples set to NaN (the observer holds its
        adaptation over them), or ``series`` itself when all are plausible.

    Raises
    ------
    DataError
        One line naming the bag and topic.
    """
    from packoff_monitor.errors import DataError
    from packoff_monitor.rig import RigSeries

    reports = check_series(series)
    if not reports:
        return series
    for r in reports:
        if r.fraction > max_bad_fraction:
            raise DataError(f'{source}: topic {r.topic}: {100 * r.fraction:.0f} % of samples '
                            f'implausible (first: {r.example}); check the sensor and its unit')
        if warn is not None:
            warn(f'{source}: topic {r.topic}: {r.n_bad} implausible sample(s) held out '
                 f'(first: {r.example})')
    matrix = series.matrix.copy()
    for j, ch in enumerate(channels(series.n_annulus)):
        low, high = limits(ch.key)
        with np.errstate(invalid='ignore'):
            bad = ~np.isfinite(matrix[:, j]) | (matrix[:, j] < low) | (matrix[:, j] > high)
        matrix[bad, j] = np.nan
    return RigSeries(series.t_s, matrix, series.start_ns)
