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
    'mpd_setpoint_pa': (0.0, 3.0e8),             # a surface or a bottom-hole pressure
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


def _before_start(series, key: str, starts_s) -> np.ndarray:
    """Mark the samples of channel ``key`` before its first message (all, when absent)."""
    t = np.asarray(series.t_s)
    if starts_s is None or key not in starts_s:
        return np.zeros(len(t), dtype=bool)
    first = starts_s[key]
    if first is None or first != first:      # absent: NaN
        return np.ones(len(t), dtype=bool)
    return t < first - 1e-9


def check_series(series, starts_s=None) -> list:
    """Report every channel of a :class:`~packoff_monitor.rig.RigSeries` with bad samples.

    Parameters
    ----------
    series : RigSeries
        The sampled channels.
    starts_s : mapping or None
        Channel key -> time of its first message, s (NaN or None: the bag
        lacks the topic). The samples before it are missing, not implausible:
        a topic that starts late, or a channel the rig does not have, is not
        a sensor fault.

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
        if ch.key == 'mpd_setpoint_pa':
            bad &= ~np.isnan(col)     # NaN: no set point (not in automatic control)
        early = _before_start(series, ch.key, starts_s)
        bad &= ~early
        n_bad = int(bad.sum())
        if n_bad:
            k = int(np.flatnonzero(bad)[0])
            reason = check_value(ch.key, float(col[k]))
            out.append(ChannelReport(topic='/' + ch.topic, n_bad=n_bad,
                                     n_total=int((~early).sum()),
                                     example=f'{reason} at {series.t_s[k]:.1f} s'))
    return out


def screen_series(series, source: str, *, max_bad_fraction: float = 0.5, warn=None,
                  starts_s=None):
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
    starts_s : mapping or None
        See :func:`check_series`: samples before a channel's first message
        are not counted (nor its share of implausible samples).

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

    reports = check_series(series, starts_s)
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


# ------------------------------------------------------------------ the well file against the data

#: Largest shortfall of the measured head below the static head the well file implies [-].
#: While a liquid-filled well circulates or stands, the annulus pressure at a sensor exceeds
#: the choke pressure by at least the static head of the column above it: friction only adds.
#: What can make the measured head smaller: the mud is hotter, hence lighter, downhole
#: (water is 4 % lighter at 100 °C than at 20 °C, the column average about half of that),
#: the file's density is a surface measurement (±1 %), and gas in the annulus during an
#: influx (an incident, a minority of a bag's samples; the median below ignores it). 10 %
#: covers all of these; depths in feet (a head 3.28 times the real one) are far outside.
HEAD_SHORTFALL = 0.10
#: Largest excess of the measured head over the static one, as an equivalent density,
#: kg/m³. Annular friction raises the bottom-hole pressure by the ECD margin, in practice
#: 0.02-0.2 SG (20-200 kg/m³); much more would fracture the open hole, which the mud
#: programme keeps the ECD below, and a pack-off adds tens of bar for minutes at most.
#: 0.5 SG is beyond any real friction margin; a file of a shallower well, or depths that
#: are too small by a unit factor, give more.
ECD_MARGIN_KG_M3 = 500.0
#: Pressure slack of the comparison, Pa: the accuracy of two pressure transmitters
#: (0.05 % of a 1000 bar span each), so that a shallow sensor is not judged on noise.
HEAD_SLACK_PA = 1.0e5
#: Flow out through the choke above which the well counts as circulating, m³/s (50 L/min).
CIRCULATING_M3_S = 50.0 / 60000.0
_FT_M = 0.3048


def _topic(key: str, n_annulus: int) -> str:
    return '/' + next(c.topic for c in channels(n_annulus) if c.key == key)


def check_choke_opening(series, source: str) -> None:
    """Refuse a choke opening recorded as a fraction (0-1) where % (0-100) is expected.

    While the well circulates (more than :data:`CIRCULATING_M3_S` leaves through the
    choke: the choke flow meter, or pump plus back-pressure pump flow without one) the
    choke is open by more than 1 %: an MPD choke passing the rig's flow at under 1 % would
    hold hundreds of bar. A series whose every such value lies within 0-1 is a fraction.

    Raises
    ------
    DataError
        One line naming the bag and the topic ``/rig/choke_opening``.
    """
    from packoff_monitor.errors import DataError

    u = np.asarray(series.column('choke_opening_pct'), dtype=float)
    q_c = np.asarray(series.column('choke_flow_m3_s'), dtype=float)
    q_in = (np.nan_to_num(series.column('pump_flow_m3_s'))
            + np.nan_to_num(series.column('backpressure_pump_flow_m3_s')))
    q_out = np.where(np.isfinite(q_c), q_c, q_in)
    with np.errstate(invalid='ignore'):
        sel = np.isfinite(u) & (q_out > CIRCULATING_M3_S)
    if sel.sum() < 10:
        return
    top = float(np.max(u[sel]))
    if top <= 1.0:
        raise DataError(f'{source}: topic {_topic("choke_opening_pct", series.n_annulus)}: '
                        f'every value while the well circulates lies within 0-1 (largest '
                        f'{top:.3g}) where a percentage 0-100 is expected: the choke opening '
                        'sent as a fraction (0.5 for 50 %)? fix the driver or its scaling')


def check_hydrostatic_head(series, well, source: str):
    """Compare the head the well file implies with the pressures the bag measures.

    At the deepest annulus sensor with usable data, the median of p_a,i - p_c must lie
    between (1 - :data:`HEAD_SHORTFALL`) ρ g h_i and (ρ + :data:`ECD_MARGIN_KG_M3`) g h_i
    (± :data:`HEAD_SLACK_PA`), with ρ the well file's density compressed to the column's
    mean pressure. A well file in feet, of another well, or with the wrong density fails.

    Returns
    -------
    tuple or None
        (sensor index, measured head Pa, static head Pa), or None when no annulus
        sensor has enough data (half the samples) to judge.

    Raises
    ------
    DataError
        One line naming the bag, the well file, its keys and the topics compared.
    """
    from packoff_monitor.core.hydraulics import ATMOSPHERIC_PA
    from packoff_monitor.errors import DataError
    from packoff_monitor.well import GRAVITY_M_S2

    p_c = np.asarray(series.column('choke_pressure_pa'), dtype=float)
    n = len(p_c)
    for i, h in enumerate(well.annulus_sensor_depths_m):
        p_a = np.asarray(series.column(f'annulus_pressure_{i + 1}_pa'), dtype=float)
        ok = np.isfinite(p_a) & np.isfinite(p_c)
        if ok.sum() >= max(10, n // 2):
            break
    else:
        return None
    measured = float(np.median(p_a[ok] - p_c[ok]))
    p_mean = float(np.median(p_a[ok] + p_c[ok])) / 2.0
    rho = well.density_kg_m3 * (1.0 + (p_mean - ATMOSPHERIC_PA) / well.bulk_modulus_pa)
    static = rho * GRAVITY_M_S2 * h
    low = (1.0 - HEAD_SHORTFALL) * static - HEAD_SLACK_PA
    high = static + ECD_MARGIN_KG_M3 * GRAVITY_M_S2 * h + HEAD_SLACK_PA
    if low <= measured <= high:
        return i + 1, measured, static
    implied_m = measured / (rho * GRAVITY_M_S2)
    if abs(h * _FT_M - implied_m) <= 0.15 * implied_m:
        why = f'depths in feet ({h:.0f} ft = {h * _FT_M:.0f} m)?'
    elif measured < low:
        why = 'depths too large, density too high, or the well file of another well?'
    else:
        why = 'depths too small, density too low, or the well file of another well?'
    pa_topic = _topic(f'annulus_pressure_{i + 1}_pa', series.n_annulus)
    raise DataError(
        f'{source}: does not fit the well file {well.source}: {pa_topic} - '
        f'{_topic("choke_pressure_pa", series.n_annulus)} is {measured / 1e5:.1f} bar '
        f'(median), but annulus_sensor_depths_m[{i}] = {h:g} m of fluid.density_kg_m3 = '
        f'{well.density_kg_m3:g} weighs {static / 1e5:.1f} bar (allowed '
        f'{low / 1e5:.1f}-{high / 1e5:.1f} bar with friction); the pressures imply '
        f'{implied_m:.0f} m of this fluid: {why}')


def check_against_well(series, well, source: str) -> None:
    """Check a sampled series against the well file: choke opening's unit, hydrostatic head.

    Called by ``calibrate`` and ``review`` on the screened series, before any fit or
    diagnosis, so that a well file in the wrong units or of another well, or a choke
    opening sent as a fraction, is one line and exit 1 instead of a wrong answer.

    Raises
    ------
    DataError
        One line naming the bag, and the topic or well-file key.
    """
    check_choke_opening(series, source)
    check_hydrostatic_head(series, well, source)
