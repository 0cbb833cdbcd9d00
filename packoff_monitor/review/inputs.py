"""The inputs summary of a bag: per topic, what the bag held and what the screen kept out."""

import numpy as np

#: A topic whose first message comes this long after the bag's first is reported, s.
LATE_S = 1.0


def late_starts(stats, bag) -> list:
    """One line per topic that starts late: its samples before are missing, not implausible."""
    lines = []
    for c in stats:
        if not c.absent and c.first_s > LATE_S:
            lines.append(f'{bag}: topic {c.topic} starts at {c.first_s:.1f} s (the bag at '
                         '0 s): no value before, those samples are held out as missing')
    return lines


def channel_rows(stats, reasons, t_s) -> list:
    """Per channel: topic, type, messages, first/last, rate, gaps, samples the screen held out.

    Parameters
    ----------
    stats : sequence of ChannelStats
        :attr:`packoff_monitor.bag.series.BagSeries.channels`.
    reasons : ndarray of int8, shape (n, 8 + N_a) or None
        The screen's reasons (:data:`packoff_monitor.core.screen.REASONS`).
    t_s : ndarray, shape (n,)
        Sample times, s.
    """
    from packoff_monitor.core.screen import REASONS

    def num(x, nd=3):
        return None if x is None or not np.isfinite(x) else round(float(x), nd)

    rows = []
    for j, c in enumerate(stats):
        screened = {}
        if reasons is not None:
            counts = np.bincount(reasons[:, j].astype(np.int64), minlength=len(REASONS))
            screened = {name: int(counts[k]) for k, name in enumerate(REASONS) if k}
        rows.append({'channel': c.key, 'topic': c.topic, 'type': c.msgtype,
                     'absent': c.absent, 'messages': c.messages, 'first_s': num(c.first_s),
                     'last_s': num(c.last_s), 'rate_hz': num(c.rate_hz),
                     'gaps': c.gaps, 'longest_gap_s': num(c.longest_gap_s),
                     'samples': int(len(t_s)), 'screened_samples': screened})
    return rows
