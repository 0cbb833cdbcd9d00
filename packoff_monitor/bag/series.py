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
from packoff_monitor.rig import channels, RigSeries


@dataclass(frozen=True)
class BagSeries:
    """A bag's rig channels sampled on the pipeline's grid."""

    series: RigSeries
    damage: str | None   # None, or where a damaged bag stopped


def read_rig_series(path, n_annulus: int, *, sample_rate_hz: float = 10.0,
                    remap: Mapping[str, str] | None = None,
                    stop_on_damage: bool = False, progress=None) -> RigSeries | BagSeries:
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

    Returns
    -------
    RigSeries
        (or :class:`BagSeries` when ``stop_on_damage``). ``t_s`` counts from
        the bag's first message; the grid ends at the last log time of the
        rig channels.
    """
    period = period_ns(sample_rate_hz)
    remap = {absolute(k): absolute(v) for k, v in (remap or {}).items()}
    chans = channels(n_annulus)
    topics = [remap.get(absolute(c.topic), absolute(c.topic)) for c in chans]
    data, start_ns, damage = read_channels(
        path, {t: c.msgtype for t, c in zip(topics, chans)}, stop_on_damage=stop_on_damage,
        progress=progress)
    for t in topics:
        if len(data[t].log_time_ns) == 0:
            raise BagError(f'{path}: topic {t} has no messages')
    last = [int(data[t].log_time_ns[-1]) for t in topics]
    # A damaged bag ends where its first channel ends: no channel is held past the damage.
    end_ns = min(last) if damage else max(last)
    grid = grid_ns(start_ns, period_ns=period, end_ns=end_ns)
    matrix = np.column_stack([zero_order_hold(data[t].log_time_ns, data[t].values, grid)
                              for t in topics])
    series = RigSeries(t_s=(grid - start_ns) * 1e-9, matrix=matrix, start_ns=start_ns)
    if stop_on_damage:
        return BagSeries(series, damage)
    return series
