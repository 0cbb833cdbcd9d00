"""A bag's rig channels sampled on the pipeline's grid (docs/interface.md, "Sampling").

Sample ``k`` is at ``start_ns + k * period_ns`` where ``start_ns`` is the
log time of the bag's first message; each channel's value is the latest one
logged at or before that time (zero-order hold), NaN before its first
message: :func:`packoff_monitor.core.sampling.zero_order_hold` over the
whole bag, the rule the observer node's sampler applies as messages come.
"""

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from packoff_monitor.bag.errors import BagError
from packoff_monitor.bag.read import read_channels
from packoff_monitor.bag.topics import absolute
from packoff_monitor.core.sampling import grid_ns, period_ns, zero_order_hold
# OPTIONAL_KEYS: channels a rig may not have (the table is rig.py's): a bag without their
# topics is read with NaN columns, as the core treats them.
from packoff_monitor.rig import channels, OPTIONAL_KEYS, RigSeries  # noqa: F401, I101


@dataclass(frozen=True)
class ChannelStats:
    """What a bag holds of one channel, as logged (for the review's inputs summary).

    ``first_s`` and ``last_s`` count from the bag's first message; ``rate_hz``
    is 1 / the median interval between messages; a gap is an interval longer
    than :data:`GAP_PERIODS` median intervals and at least :data:`GAP_MIN_S`.
    An absent channel has ``messages == 0`` and NaN times.
    """

    key: str
    topic: str
    msgtype: str
    messages: int
    first_s: float
    last_s: float
    rate_hz: float
    gaps: int
    longest_gap_s: float

    @property
    def absent(self) -> bool:
        """Tell whether the bag lacks this channel's topic."""
        return self.messages == 0


#: A gap is an interval longer than this many median intervals ...
GAP_PERIODS = 5.0
#: ... and at least this long, s.
GAP_MIN_S = 1.0


def channel_stats(key, topic, msgtype, log_time_ns, start_ns) -> ChannelStats:
    """Summarise one channel's log times (ns); see :class:`ChannelStats`."""
    t = np.asarray(log_time_ns, dtype=np.int64)
    if len(t) == 0:
        return ChannelStats(key, topic, msgtype, 0, np.nan, np.nan, np.nan, 0, np.nan)
    d = np.diff(t) * 1e-9
    med = float(np.median(d)) if len(d) else np.nan
    rate = 1.0 / med if med > 0 else np.nan
    big = d > max(GAP_MIN_S, GAP_PERIODS * med) if len(d) and med > 0 else np.zeros(0, bool)
    return ChannelStats(key, topic, msgtype, len(t), (int(t[0]) - start_ns) * 1e-9,
                        (int(t[-1]) - start_ns) * 1e-9, rate, int(big.sum()),
                        float(d[big].max()) if big.any() else 0.0)


@dataclass(frozen=True)
class BagSeries:
    """A bag's rig channels sampled on the pipeline's grid, and what the bag held of each."""

    series: RigSeries
    damage: str | None   # None, or where a damaged bag stopped
    channels: tuple = ()   # ChannelStats, in channels() order
    note: str | None = None   # how the bag was opened, when not through metadata.yaml

    @property
    def absent(self) -> tuple:
        """Keys of the channels the bag lacks."""
        return tuple(c.key for c in self.channels if c.absent)


def read_rig_series(path, n_annulus: int, *, sample_rate_hz: float = 10.0,
                    remap: Mapping[str, str] | None = None,
                    stop_on_damage: bool = False, progress=None,
                    optional=()) -> RigSeries | BagSeries:
    """Sample a bag's rig channels by zero-order hold (docs/interface.md, "Sampling").

    Parameters
    ----------
    path : path-like
        The bag.
    n_annulus : int
        N_a, from the well file.
    sample_rate_hz : float
        The pipeline's rate.
    remap : mapping or None
        Default topic (relative or absolute) -> the bag's topic name.
    stop_on_damage : bool
        Return a :class:`BagSeries` that holds what was read up to the damage
        of a truncated bag, instead of raising :class:`BagError`.
    progress : callable or None
        See :func:`packoff_monitor.bag.read.read_channels`.
    optional : collection of str
        Channel keys (of :data:`OPTIONAL_KEYS`) whose topic the bag may lack:
        their column is NaN throughout. The MPD set point may always be lacking.

    Returns
    -------
    RigSeries
        (or :class:`BagSeries` when ``stop_on_damage``). ``t_s`` counts from
        the bag's first message; the grid ends at the last log time of the
        rig channels.
    """
    from packoff_monitor.bag.read import storage_path

    period = period_ns(sample_rate_hz)
    remap = {absolute(k): absolute(v) for k, v in (remap or {}).items()}
    chans = channels(n_annulus)
    topics = [remap.get(absolute(c.topic), absolute(c.topic)) for c in chans]
    # The MPD set point is optional for every reader: no other channel needs it.
    opt = {t for t, c in zip(topics, chans)
           if c.key in optional or c.key == 'mpd_setpoint_pa'}
    data, start_ns, damage = read_channels(
        path, {t: c.msgtype for t, c in zip(topics, chans)}, stop_on_damage=stop_on_damage,
        progress=progress, optional=opt)
    for t in topics:
        if t in data and len(data[t].log_time_ns) == 0:
            if t in opt:
                del data[t]
                continue
            raise BagError(f'{path}: topic {t} has no messages')
    present = [t for t in topics if t in data]
    last = [int(data[t].log_time_ns[-1]) for t in present]
    # A damaged bag ends where its first channel ends: no channel is held past the damage.
    end_ns = min(last) if damage else max(last)
    grid = grid_ns(start_ns, period_ns=period, end_ns=end_ns)
    matrix = np.column_stack([zero_order_hold(data[t].log_time_ns, data[t].values, grid)
                              if t in data else np.full(len(grid), np.nan) for t in topics])
    series = RigSeries(t_s=(grid - start_ns) * 1e-9, matrix=matrix, start_ns=start_ns)
    if stop_on_damage:
        stats = tuple(channel_stats(c.key, t, c.msgtype,
                                    data[t].log_time_ns if t in data else (), start_ns)
                      for t, c in zip(topics, chans))
        return BagSeries(series, damage, stats, storage_path(path)[1])
    return series
