"""The review figure (``report.png``): what a reviewer looks at first.

One tall figure, time in minutes on a shared axis, top to bottom: the
answer first, a timeline of the confirmed alarms (incident, segment and its
depths, peak magnitude, UTC clock time) with the review's warnings; the
friction pressure drops as deviations from what the calibrated model
expects at the measured flow (so that a 2 bar pack-off stands out in its
segment); then the method's internals: measured and estimated pressures;
flows; the isolation estimates Θ_D; the localisation estimates Θ_I; g of
the detection test against its threshold h and the χ² value; g of the
location test likewise; the isolated incident and segment over time; the
pack-off magnitude against the simulator's truth when the bag has it. True
incidents (from the simulator's sidecar) are shaded grey in every panel,
the baseline interval green; confirmed alarms are marked red.

Field units (bar, L/min) are used for the axes only.
"""

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from packoff_monitor.text import bar, l_min

INCIDENT_ORDER = ('none', 'lost_circulation', 'drillstring_washout', 'gas_influx',
                  'bit_nozzle_plugging', 'pack_off')
#: Time buckets a trace is reduced to: more than the figure's pixel columns (13 in at 90 dpi).
_BUCKETS = 2000


@dataclass(frozen=True)
class TruthSpan:
    """A true incident interval, from the simulator's ground truth."""

    incident: str
    start_s: float
    end_s: float
    segment: int | None = None


@dataclass(frozen=True)
class ReportData:
    """Everything the figure shows; arrays of shape (n,) on the sample grid unless noted.

    Attributes
    ----------
    title : str
    t_s : ndarray
        Sample times, s.
    pressures_pa : dict of str to ndarray
        Measured pressures by display name, Pa.
    pump_pressure_hat_pa : ndarray
        Observer's p̂_p, Pa.
    flows_m3_s : dict of str to ndarray
        Measured flows by display name, m³/s.
    theta : dict of str to ndarray
        θ̂_d, θ̂_b, θ̂_a [-].
    delta_q_m3_s : ndarray
        Δq̂, m³/s.
    theta_segments : ndarray, shape (n, N_a)
        θ̂_a,1..N_a [-].
    g_d, g_i : ndarray
        Detection and location test statistics [-].
    h_d, h_i : (float, float)
        (h in use, χ² value) thresholds of each test [-].
    incident : sequence of str
        Isolated incident per sample (``'none'`` when no change).
    segment : ndarray of float
        Located segment per sample, NaN when none.
    level : ndarray of int
        0 ok, 1 warn, 2 error per sample.
    magnitude_pa : ndarray
        F̂_po, Pa (NaN when not estimated).
    truth : sequence of TruthSpan
    truth_magnitude : (ndarray, ndarray) or None
        Times (s) and noise-free pack-off pressure drop (Pa).
    alarms : sequence of AlarmSpan
        Confirmed alarms for the timeline.
    deviations_pa : dict of str to ndarray, or None
        Friction pressure drop per term minus the model's expectation, Pa.
    baseline_span_s : (float, float) or None
        The baseline interval of this bag, s (shaded); None when the
        baseline came from elsewhere.
    notes : sequence of str
        Warnings of the review, one line each (shown under the timeline).
    """

    title: str
    t_s: np.ndarray
    pressures_pa: dict
    pump_pressure_hat_pa: np.ndarray
    flows_m3_s: dict
    theta: dict
    delta_q_m3_s: np.ndarray
    theta_segments: np.ndarray
    g_d: np.ndarray
    g_i: np.ndarray
    h_d: tuple
    h_i: tuple
    incident: Sequence
    segment: np.ndarray
    level: np.ndarray
    magnitude_pa: np.ndarray
    truth: Sequence = ()
    truth_magnitude: tuple | None = None
    alarms: Sequence = ()
    deviations_pa: dict | None = None
    baseline_span_s: tuple | None = None
    notes: Sequence = ()


@dataclass(frozen=True)
class AlarmSpan:
    """A confirmed alarm on the timeline: raised at ``start_s``, cleared at ``end_s``."""

    incident: str
    start_s: float
    end_s: float
    label: str
    cleared: bool = True


_INCIDENT_COLOURS = {'pack_off': 'C3', 'lost_circulation': 'C0', 'drillstring_washout': 'C1',
                     'gas_influx': 'C4', 'bit_nozzle_plugging': 'C5'}


def _timeline(ax, data, t_end_min) -> None:
    """Draw the alarms as bars, one row each, labelled; the review's warnings below."""
    n = max(1, len(data.alarms))
    for k, a in enumerate(data.alarms):
        y = n - k
        colour = _INCIDENT_COLOURS.get(a.incident, 'C7')
        ax.barh(y, (a.end_s - a.start_s) / 60.0, left=a.start_s / 60.0, height=0.6,
                color=colour, alpha=0.8 if a.cleared else 0.45)
        right = a.start_s / 60.0 > 0.55 * t_end_min
        ax.text(a.end_s / 60.0 if right else a.start_s / 60.0, y + 0.38,
                a.label + ('' if a.cleared else ' (not cleared)'), fontsize=8, va='bottom',
                color='k', ha='right' if right else 'left')
    if not data.alarms:
        ax.text(0.5, 0.5, 'no confirmed alarm', transform=ax.transAxes, ha='center',
                va='center', fontsize=10)
    ax.set_ylim(0.2, n + 1.1)
    ax.set_yticks([])
    ax.set_title('Alarms: incident, segment (depths), peak magnitude, raised at (UTC)',
                 fontsize=9, loc='left')
    for k, line in enumerate(list(data.notes)[:4]):
        ax.text(0.005, 0.02 + 0.1 * k, ('warning: ' + line)[:170], transform=ax.transAxes,
                fontsize=7, color='C1', va='bottom')


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over ``n`` samples (NaN where the window holds a NaN)."""
    if len(x) < n:
        return x
    c = np.concatenate([[0.0], np.cumsum(x)])
    out = np.full(len(x), np.nan)
    out[n // 2:len(x) - n // 2] = (c[n:] - c[:-n]) / n
    return out


def _envelope(t, y, buckets: int = _BUCKETS) -> tuple:
    """Reduce a trace to the lowest and the highest sample of each of ``buckets`` time buckets.

    A bucket is narrower than a pixel column, so the line drawn through
    these samples (in time order, at their own times) covers the same pixels
    as through all of them: a 24 h, 10 Hz trace (864 000 samples) becomes
    4000 points, a spike of one sample stays (which a stride would drop),
    and a bucket without a finite value leaves the same gap.

    Returns
    -------
    t, y : ndarray
        The kept samples' times and values (the trace itself when short).
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n <= 2 * buckets:
        return t, y
    width = -(-n // buckets)
    rows = -(-n // width)
    pad = np.full(rows * width, np.nan)
    pad[:n] = y
    grid = pad.reshape(rows, width)
    gap = np.isnan(grid)
    first = np.arange(rows) * width
    lo = first + np.argmin(np.where(gap, np.inf, grid), axis=1)
    hi = first + np.argmax(np.where(gap, -np.inf, grid), axis=1)
    keep = np.minimum(np.column_stack([np.minimum(lo, hi), np.maximum(lo, hi)]).ravel(), n - 1)
    return t[keep], y[keep]


def _changes(t, y) -> tuple:
    """Reduce a step trace (``where='post'``) to the samples where it changes, and the last.

    Drawn as steps, these give the very same line as all the samples.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y)
    if len(y) < 3:
        return t, y
    keep = np.flatnonzero(np.concatenate([[True], y[1:] != y[:-1]]))
    keep = np.union1d(keep, [len(y) - 1])
    return t[keep], y[keep]


def _spans(mask: np.ndarray, t: np.ndarray):
    """Yield (start, end) times of the runs where ``mask`` is True."""
    if len(mask) == 0:
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    for a, b in zip(edges[::2], edges[1::2]):
        yield t[a], t[min(b, len(t) - 1)]


def plot_report(path, data: ReportData) -> None:
    """Draw the review figure and save it as PNG at ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib.layout_engine import TightLayoutEngine
    import matplotlib.pyplot as plt

    t_min = np.asarray(data.t_s) / 60.0

    def trace(y):
        """Return ``y`` against time in minutes, reduced to its envelope (:func:`_envelope`)."""
        return _envelope(t_min, y)
    fig, axes = plt.subplots(10, 1, figsize=(13, 27), sharex=True,
                             gridspec_kw={'height_ratios': [1.0, 1.2, 1.3, 1, 1.1, 1.1, 1.1,
                                                            1.1, 0.8, 1]})
    (ax_al, ax_dev, ax_p, ax_q, ax_td, ax_ti, ax_gd, ax_gi, ax_iso, ax_mag) = axes
    _timeline(ax_al, data, t_min[-1] if len(t_min) else 0.0)
    for name, dev in (data.deviations_pa or {}).items():
        ax_dev.plot(*trace(bar(_moving_mean(np.asarray(dev, dtype=float), 51))), lw=0.8,
                    label=name)
    ax_dev.axhline(0.0, color='k', lw=0.6)
    ax_dev.set_ylabel('deviation [bar]')
    if data.deviations_pa:
        ax_dev.legend(fontsize=7, ncol=4, loc='upper left')
    ax_dev.set_title('Friction pressure drops minus what the calibrated model expects at the '
                     'measured flow (5 s mean)', fontsize=9, loc='left')

    for name, p in data.pressures_pa.items():
        ax_p.plot(*trace(bar(np.asarray(p))), lw=0.7, label=name)
    ax_p.plot(*trace(bar(np.asarray(data.pump_pressure_hat_pa))), 'k--', lw=0.8,
              label='p̂_p (observer)')
    ax_p.set_ylabel('pressure [bar]')
    ax_p.legend(fontsize=7, ncol=4, loc='upper left')
    ax_p.set_title('Measured and estimated pressures', fontsize=9, loc='left')

    for name, q in data.flows_m3_s.items():
        ax_q.plot(*trace(l_min(np.asarray(q))), lw=0.7, label=name)
    ax_q.set_ylabel('flow [L/min]')
    ax_q.legend(fontsize=7, ncol=4, loc='upper left')
    ax_q.set_title('Flows', fontsize=9, loc='left')

    for name, th in data.theta.items():
        ax_td.plot(*trace(th), lw=0.8, label=name)
    ax_td.set_ylabel('θ̂ [-]')
    ax_dq = ax_td.twinx()
    ax_dq.plot(*trace(l_min(np.asarray(data.delta_q_m3_s))), color='C4', lw=0.4, alpha=0.35,
               label='Δq̂')
    ax_td.set_zorder(ax_dq.get_zorder() + 1)
    ax_td.patch.set_visible(False)
    ax_dq.set_ylabel('Δq̂ [L/min]', color='C4')
    lines = ax_td.get_legend_handles_labels()
    lines2 = ax_dq.get_legend_handles_labels()
    ax_td.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=7, ncol=4,
                 loc='upper left')
    ax_td.set_title('Θ_D: estimates used for incident isolation', fontsize=9, loc='left')

    seg = np.asarray(data.theta_segments)
    for i in range(seg.shape[1]):
        ax_ti.plot(*trace(seg[:, i]), lw=0.8, label=f'θ̂_a,{i + 1}')
    ax_ti.set_ylabel('θ̂_a,i [-]')
    ax_ti.legend(fontsize=7, ncol=6, loc='upper left')
    ax_ti.set_title('Θ_I: annulus segment estimates used for localisation', fontsize=9,
                    loc='left')

    for ax, g, h, name in ((ax_gd, data.g_d, data.h_d, 'detection g(k; Θ_D)'),
                           (ax_gi, data.g_i, data.h_i, 'location g(k; Θ_I)')):
        ax.semilogy(*trace(np.clip(np.asarray(g, dtype=float), 1e-2, None)), lw=0.7,
                    color='C0', label='g')
        ax.axhline(h[0], color='C3', lw=1.0, label=f'h = {h[0]:.1f}')
        ax.axhline(h[1], color='C2', lw=1.0, ls='--', label=f'h χ² = {h[1]:.1f}')
        ax.set_ylabel('g [-]')
        ax.legend(fontsize=7, loc='upper left')
        ax.set_title(name, fontsize=9, loc='left')

    # The few distinct incident names are looked up once each, not once per sample.
    names, inv = np.unique(np.asarray(data.incident, dtype=str), return_inverse=True)
    codes = np.array([INCIDENT_ORDER.index(i) if i in INCIDENT_ORDER else 0
                      for i in names.tolist()], dtype=np.int64)[inv.reshape(-1)]
    level = np.asarray(data.level)
    shown = np.where(level > 0, codes, 0)
    ax_iso.step(*_changes(t_min, shown), where='post', color='C0', lw=1.0,
                label='isolated (warn/error)')
    confirmed = level >= 2
    ax_iso.fill_between(*_changes(t_min, np.where(confirmed, shown, 0)), 0, step='post',
                        color='C3', alpha=0.35, label='confirmed alarm')
    segs = np.asarray(data.segment, dtype=float)
    has = np.isfinite(segs) & confirmed
    for a, b in _spans(has, t_min):
        k = np.searchsorted(t_min, a)
        ax_iso.text(a, len(INCIDENT_ORDER) - 0.6, f'seg {int(segs[k])}', fontsize=7,
                    color='C3')
    ax_iso.set_yticks(range(len(INCIDENT_ORDER)))
    ax_iso.set_yticklabels(INCIDENT_ORDER, fontsize=7)
    ax_iso.set_ylim(-0.5, len(INCIDENT_ORDER) - 0.2)
    ax_iso.legend(fontsize=7, loc='center left')
    ax_iso.set_title('Isolated incident and located segment', fontsize=9, loc='left')

    ax_mag.plot(*trace(bar(np.asarray(data.magnitude_pa, dtype=float))), color='C0', lw=0.9,
                label='F̂_po estimate (eq. 15)')
    if data.truth_magnitude is not None:
        tm, vm = data.truth_magnitude
        ax_mag.plot(*_envelope(np.asarray(tm) / 60.0, bar(np.asarray(vm))), color='C3', lw=0.9,
                    label='true pack-off pressure drop')
    ax_mag.set_ylabel('magnitude [bar]')
    ax_mag.legend(fontsize=7, loc='upper left')
    ax_mag.set_title('Pack-off magnitude', fontsize=9, loc='left')
    ax_mag.set_xlabel('time [min]')

    for ax in axes:
        ax.grid(alpha=0.3)
        for span in data.truth:
            ax.axvspan(span.start_s / 60.0, span.end_s / 60.0, color='0.6', alpha=0.25, lw=0)
        if data.baseline_span_s is not None:
            a, b = data.baseline_span_s
            ax.axvspan(a / 60.0, b / 60.0, color='C2', alpha=0.08, lw=0)
    if data.baseline_span_s is not None:
        a, b = data.baseline_span_s
        ax_al.text((a + b) / 120.0, 0.97, 'baseline', ha='center', va='top', fontsize=7,
                   color='C2', transform=ax_al.get_xaxis_transform())
    for span in data.truth:
        label = span.incident + (f' (seg {span.segment})' if span.segment else '')
        ax_p.text(span.start_s / 60.0, ax_p.get_ylim()[0], label, fontsize=7, va='bottom',
                  rotation=90, color='0.3')
    fig.suptitle(data.title, fontsize=11)
    # The tight layout's subplot parameters, set once: fig.tight_layout() would leave a
    # layout engine on the figure, for which savefig draws the whole figure once more.
    TightLayoutEngine(rect=(0, 0, 1, 0.985)).execute(fig)
    fig.savefig(path, dpi=90)
    plt.close(fig)
