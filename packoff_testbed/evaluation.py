"""Evaluation suite: simulated scenarios, detection metrics and baseline detectors.

ROS-free (numpy, and the simulator and core of this package). Used by
``bench/evaluate.py`` (the full suite and its report, docs/evaluation.md) and
by ``test/test_evaluation.py`` (the ``quick`` subset).

The suite answers three questions about the diagnosis of the well:

* how early: confirmation delay from the start of each simulated incident;
* how often wrong: confirmed false alarms per 24 h on fault-free drilling
  with pump rate steps, choke moves and connections (pump stops and starts),
  and alarm counts against ISA-18.2 targets;
* compared with what: on the same data, a fixed standpipe pressure band as
  rigs use it, a two-sided CUSUM on θ̂_a, and the GLRT with χ² thresholds
  instead of the product's (g's law under H0, docs/method.md §3).

Both baselines are tuned on the nominal data to the GLRT's false-alarm rate
there (the smallest band / CUSUM threshold that gives no more confirmed
alarms than the GLRT on the same runs). That tuning uses the test data
itself, so it flatters the baselines.
"""

from dataclasses import dataclass, field, replace
import math
import time

import numpy as np
from packoff_monitor.core import holds
from packoff_monitor.core.baseline import learn_baseline
from packoff_monitor.core.detector import Detector, DetectorConfig
from packoff_monitor.core.hydraulics import fit_calibration, HydraulicsModel
from packoff_monitor.core.observer import AdaptiveObserver, EstimateSeries, ObserverConfig
from packoff_monitor.core.pipeline import screen_and_estimate
from packoff_monitor.core.synthetic import example_calibration, synthetic_series
from packoff_monitor.rig import RigSeries
from packoff_monitor.text import m3_s
from packoff_monitor.well import Well, well_from_dict
from packoff_testbed.sim_cache import simulate_cached

#: Methods compared, in table order.
METHODS = ('glrt', 'glrt_chi2', 'pump_pressure_band', 'cusum_theta_a')

#: How the report names the methods.
METHOD_NAMES = {
    'glrt': "GLRT, thresholds from g's law (the product)",
    'glrt_chi2': 'GLRT, χ² thresholds',
    'pump_pressure_band': 'fixed pump-pressure band',
    'cusum_theta_a': 'CUSUM on θ̂_a',
}

#: Methods that isolate (report an incident type and a segment).
ISOLATING = ('glrt', 'glrt_chi2')

#: Fault-free interval for the baseline of every run, s (SPEC default, paper 5-40 min).
BASELINE_S = (300.0, 2400.0)

#: Monitoring (every method) starts when the baseline has been learned, s.
MONITOR_FROM_S = BASELINE_S[1]

#: First incident of an incident run, s.
FIRST_INCIDENT_S = 2700.0

#: An alarm raised up to this long after an incident ends still counts for it, s.
DETECT_GRACE_S = 60.0

#: Nominal drilling flow, L/min, and choke opening, %.
NOMINAL_FLOW_L_MIN = 1000.0
NOMINAL_CHOKE_PCT = 50.0

#: Pack-off sizes, Pa (0.5 to 5 bar).
PACKOFF_DROPS_PA = (0.5e5, 1.0e5, 2.0e5, 5.0e5)

#: Incident timing per onset kind: ramp, hold, release and slot length, s.
TIMING = {
    'abrupt': {'ramp_s': 10.0, 'hold_s': 180.0, 'release_s': 30.0, 'slot_s': 420.0},
    'incipient': {'ramp_s': 300.0, 'hold_s': 120.0, 'release_s': 60.0, 'slot_s': 720.0},
}

#: The other four incidents at two magnitudes each: (type, depth_m or None = h_TVD,
#: magnitude key, values).
OTHER_INCIDENTS = (
    ('lost_circulation', None, 'loss_flow_l_min', (20.0, 50.0)),
    ('drillstring_washout', 0.6, 'leak_flow_l_min', (30.0, 100.0)),
    ('bit_nozzle_plugging', None, 'plugged_area_fraction', (0.05, 0.2)),
)

#: Gas influx magnitudes, kg/s; a gas run ends with the influx (bottoms-up
#: takes about an hour, the well is not fault-free again within a slot).
GAS_INFLUX_KG_S = (0.01, 0.03)
GAS_TAIL_S = 1200.0

#: The baselines hold, besides the detector's known-change rule, while the pump
#: runs below this (friction not observable; connections), L/min.
LOW_FLOW_L_MIN = 100.0

#: Confirmation / clearing of the baselines at 1 Hz: as the detector's
#: 100 / 600 samples at 10 Hz, and its clearing hysteresis.
CONFIRM_S = 10
CLEAR_S = 60
CLEAR_FRACTION = 0.8

#: The tuned baseline thresholds stay above this quantile of their fault-free
#: statistic (see :func:`tune_threshold`).
TUNE_FLOOR_QUANTILE = 0.999

#: Slack of the CUSUM, in standard deviations of the baseline's 1 s means.
CUSUM_SLACK_SIGMA = 0.5

#: ISA-18.2: at most one alarm per 10 min per operator; a raise within this
#: long after the previous clear is chattering.
ISA_WINDOW_S = 600.0
CHATTER_S = 60.0


# ----------------------------------------------------------------------------- scenarios
@dataclass(frozen=True)
class RunSpec:
    """One simulated run of the suite.

    Attributes
    ----------
    name : str
        Unique, e.g. ``paper-well/packoff/abrupt/n0.001``.
    well_key : str
        Key of the well in the suite's wells.
    kind : str
        ``incident`` or ``nominal``.
    noise : float
        Relative noise std [-].
    onset : str
        ``abrupt``, ``incipient``, ``mixed`` or ``-`` (nominal).
    raw : dict
        The scenario mapping (``docs/simulator.md``), without the well.
    """

    name: str
    well_key: str
    kind: str
    noise: float
    onset: str
    raw: dict


def _base_raw(duration_s, noise, seed, pump, choke=NOMINAL_CHOKE_PCT, incidents=()):
    return {'duration_s': float(duration_s), 'sample_rate_hz': 10.0, 'seed': int(seed),
            'noise': {'relative_std': float(noise), 'reference_s': list(BASELINE_S)},
            'pump_flow_l_min': pump, 'backpressure_pump_flow_l_min': 0.0,
            'choke': {'opening_pct': choke}, 'incidents': list(incidents)}


def _incident(kind, start_s, onset, depth_m, key, value, name):
    tm = TIMING[onset]
    return {'type': kind, 'name': name, 'start_s': float(start_s), 'ramp_s': tm['ramp_s'],
            'hold_s': tm['hold_s'], 'release_s': tm['release_s'], 'depth_m': float(depth_m),
            key: float(value)}


def calibration_raw(seed: int = 20150102) -> dict:
    """Return the fault-free flow sweep of a well.

    Pump flow 300 -> 1100 L/min in 100 L/min steps (300 s each, 10 s ramps),
    then choke 40, 60, 50 % at 1000 L/min; noise 0.001. The bundled
    bags/calibration_sweep holds each level 120 s, which is enough on the
    paper's well; the 3400 m, 1400 kg/m³ well settles more slowly, and its
    120 s levels left θ̂_b 0.25 % off at 900 L/min: 18 false alarms in 4 h.
    """
    level_s = 300.0
    steps = [[level_s * i, 300.0 + 100.0 * i] for i in range(9)] + [[9 * level_s, 1000.0]]
    t_c = 9 * level_s + 120.0
    raw = _base_raw(t_c + 360.0, 0.001, seed, {'steps': steps, 'ramp_s': 10.0},
                    choke={'steps': [[0, 50], [t_c, 40], [t_c + 120, 60], [t_c + 240, 50]],
                           'ramp_s': 5.0})
    raw['noise'] = {'relative_std': 0.001}
    return raw


def packoff_run(well: Well, well_key: str, noise: float, onset: str, drops_pa, seed: int,
                segments=None) -> RunSpec:
    """Return a run with pack-offs of each size in each segment, one after another.

    Parameters
    ----------
    well : Well
        The well.
    well_key : str
        Its key in the suite's wells.
    noise : float
        Relative noise std [-].
    onset : str
        ``abrupt`` or ``incipient`` (see :data:`TIMING`), or ``mixed``
        (alternating, abrupt first).
    drops_pa : sequence of float
        Pack-off pressure drops at the nominal flow, Pa.
    seed : int
        Seed of the measurement noise.
    segments : sequence of int, optional
        1-based segments (default all); each pack-off sits at the middle of
        its segment.
    """
    segs = well.segments if segments is None else [well.segments[i - 1] for i in segments]
    incidents, t = [], FIRST_INCIDENT_S
    k = 0
    for drop in drops_pa:
        for seg in segs:
            kind = onset if onset != 'mixed' else ('abrupt', 'incipient')[k % 2]
            depth = 0.5 * (seg.top_m + seg.bottom_m)
            incidents.append(_incident('pack_off', t, kind, depth, 'pressure_drop_pa', drop,
                                       f'pack_off_{k + 1}_s{seg.index}_{kind}'))
            t += TIMING[kind]['slot_s']
            k += 1
    raw = _base_raw(t, noise, seed, NOMINAL_FLOW_L_MIN, incidents=incidents)
    return RunSpec(f'{well_key}/pack-off/{onset}/n{noise:g}', well_key, 'incident', noise,
                   onset, raw)


def other_run(well: Well, well_key: str, noise: float, onset: str, seed: int,
              gas_kg_s: float, magnitudes=(0, 1)) -> RunSpec:
    """Return a run with lost circulation, washout and bit plugging, then a gas influx.

    ``magnitudes`` picks which of the two sizes in :data:`OTHER_INCIDENTS`
    are used; the gas influx (``gas_kg_s``) comes last.
    """
    incidents, t, k = [], FIRST_INCIDENT_S, 0
    for j in magnitudes:
        for kind, depth, key, values in OTHER_INCIDENTS:
            od = onset if onset != 'mixed' else ('abrupt', 'incipient')[k % 2]
            if depth is None:
                d = well.vertical_depth_m
            else:
                d = depth * well.vertical_depth_m
            incidents.append(_incident(kind, t, od, d, key, values[j], f'{kind}_{k + 1}'))
            t += TIMING[od]['slot_s']
            k += 1
    od = onset if onset != 'mixed' else 'abrupt'
    inc = _incident('gas_influx', t, od, well.vertical_depth_m, 'influx_kg_s', gas_kg_s,
                    f'gas_influx_{k + 1}')
    inc['hold_s'] = GAS_TAIL_S - inc['ramp_s'] - inc['release_s']
    incidents.append(inc)
    t += GAS_TAIL_S + 300.0
    raw = _base_raw(t, noise, seed, NOMINAL_FLOW_L_MIN, incidents=incidents)
    return RunSpec(f'{well_key}/other/{onset}/n{noise:g}', well_key, 'incident', noise,
                   onset, raw)


def nominal_run(well_key: str, hours: float, noise: float, seed: int, *,
                connection_every_s=(1800.0, 3600.0), quiet_s: float = 2700.0) -> RunSpec:
    """Return fault-free drilling: connections, pump rate steps and choke moves.

    After ``quiet_s`` of steady drilling (the baseline interval), a
    connection every 30-60 min (seeded): the pump ramps down to 0 over 60 s,
    stays off 3-5 min and ramps back up over 60 s, to a rate that is either
    the previous one or a step of ±100 L/min (900-1100 L/min). Between
    connections the choke moves by ±5 % (45-55 %) about once an hour, and
    the pump rate steps once in a while.
    """
    rng = np.random.default_rng(seed)
    dur = hours * 3600.0
    q, u = NOMINAL_FLOW_L_MIN, NOMINAL_CHOKE_PCT
    pump = [[0.0, q]]
    choke = [[0.0, u]]
    t = quiet_s + rng.uniform(0.0, 300.0)
    while t < dur - 900.0:
        # connection
        off_s = rng.uniform(180.0, 300.0)
        pump += [[t, q], [t + 60.0, 0.0], [t + 60.0 + off_s, 0.0]]
        q = float(np.clip(q + rng.choice([-100.0, 0.0, 0.0, 100.0]), 900.0, 1100.0))
        t_up = t + 120.0 + off_s
        pump.append([t_up, q])
        gap = rng.uniform(*connection_every_s)
        # a choke move and maybe a rate step between connections
        t_mid = t_up + rng.uniform(0.3, 0.7) * gap
        if rng.uniform() < 0.6 and t_mid < dur - 600.0:
            u_new = float(np.clip(u + rng.choice([-5.0, 5.0]), 45.0, 55.0))
            choke += [[t_mid, u], [t_mid + 10.0, u_new]]
            u = u_new
        t_step = t_up + rng.uniform(0.2, 0.8) * gap
        if rng.uniform() < 0.4 and abs(t_step - t_mid) > 300.0 and t_step < dur - 600.0:
            q_new = float(np.clip(q + rng.choice([-100.0, 100.0]), 900.0, 1100.0))
            pump += [[t_step, q], [t_step + 30.0, q_new]]
            q = q_new
        t = t_up + gap
    pump.sort(key=lambda p: p[0])
    choke.sort(key=lambda p: p[0])
    raw = _base_raw(dur, noise, seed, pump, choke=choke)
    return RunSpec(f'{well_key}/nominal/{hours:g}h/n{noise:g}/s{seed}', well_key, 'nominal',
                   noise, '-', raw)


def build_suite(wells: dict, *, quick: bool = False) -> list:
    """Return the :class:`RunSpec` list of the suite.

    Parameters
    ----------
    wells : dict of str to Well
        ``paper`` (required) and, for the full suite, ``deep6`` and
        ``shallow3`` (other wells).
    quick : bool
        Full suite (False): on the paper well, pack-offs of 0.5, 1, 2 and 5
        bar in each segment, abrupt and incipient at noise 0.001 and
        alternating at 0.002; the other four incidents at two sizes each
        likewise; 8 h of nominal drilling per noise level. On each other well
        (noise 0.001): pack-offs of 1 and 3 bar in each segment (alternating
        onset), the other four incidents once, 4 h nominal.
        The smallest subset (True): on the paper well, an abrupt 2 bar pack-off in
        segment 2, an incipient 1 bar one in segment 3 and an abrupt lost
        circulation of 50 L/min, noise 0.001; and 2 h of nominal drilling
        with a connection and a choke move.
    """
    paper = wells['paper']
    if quick:
        s2, s3 = paper.segments[1], paper.segments[2]
        inc = [_incident('pack_off', FIRST_INCIDENT_S, 'abrupt', 0.5 * (s2.top_m + s2.bottom_m),
                         'pressure_drop_pa', 2.0e5, 'pack_off_2bar_abrupt'),
               _incident('pack_off', FIRST_INCIDENT_S + 420.0, 'incipient',
                         0.5 * (s3.top_m + s3.bottom_m), 'pressure_drop_pa', 1.0e5,
                         'pack_off_1bar_incipient'),
               _incident('lost_circulation', FIRST_INCIDENT_S + 1140.0, 'abrupt',
                         paper.vertical_depth_m, 'loss_flow_l_min', 50.0,
                         'lost_circulation_50_abrupt')]
        raw = _base_raw(FIRST_INCIDENT_S + 1560.0, 0.001, 501, NOMINAL_FLOW_L_MIN,
                        incidents=inc)
        return [RunSpec('paper/quick/mixed/n0.001', 'paper', 'incident', 0.001, 'mixed', raw),
                nominal_run('paper', 2.0, 0.001, 502, connection_every_s=(1500.0, 1800.0))]
    runs = []
    seed = 1000
    plan = ((0.001, ('abrupt', 'incipient')), (0.002, ('mixed',)))
    for noise, onsets in plan:
        for onset in onsets:
            seed += 1
            runs.append(packoff_run(paper, 'paper', noise, onset, PACKOFF_DROPS_PA, seed))
        for onset in onsets:
            seed += 1
            gas = GAS_INFLUX_KG_S[0] if onset == 'abrupt' else GAS_INFLUX_KG_S[1]
            runs.append(other_run(paper, 'paper', noise, onset, seed, gas))
        seed += 1
        runs.append(nominal_run('paper', 8.0, noise, seed))
    for key in ('deep6', 'shallow3'):
        if key not in wells:
            continue
        w = wells[key]
        seed += 1
        runs.append(packoff_run(w, key, 0.001, 'mixed', (1.0e5, 3.0e5), seed))
        seed += 1
        runs.append(other_run(w, key, 0.001, 'abrupt', seed, GAS_INFLUX_KG_S[1],
                              magnitudes=(1,)))
        seed += 1
        runs.append(nominal_run(key, 4.0, 0.001, seed))
    return runs


def calibrate_well(well: Well) -> HydraulicsModel:
    """Simulate the fault-free flow sweep on ``well`` and fit its calibration (eq. 2)."""
    result = simulate_cached(calibration_raw(), f'{well.name} sweep', well)
    return HydraulicsModel(well, fit_calibration(result.series, well))


# ----------------------------------------------------------------------------- alarms
@dataclass(frozen=True)
class Alarm:
    """One confirmed alarm of a method.

    Attributes
    ----------
    raised_s : float
        Confirmation time, s.
    onset_s : float
        First sample of the run above threshold that led to it, s.
    cleared_s : float
        Clearing time, s (inf if still active at the end).
    incident : str
        Isolated type, or ``alarm`` for a method that does not isolate.
    segment : int or None
        Located segment (pack-off) or None.
    """

    raised_s: float
    onset_s: float
    cleared_s: float
    incident: str = 'alarm'
    segment: object = None


def alarms_from_events(events) -> list:
    """Pair the detector's ``raised`` / ``cleared`` events into :class:`Alarm` records.

    A ``raised`` while an alarm stands (a further incident detected on top of
    it) is an alarm of its own; one ``cleared`` ends every alarm standing.
    ``reclassified`` events do not change the record (the call at the raise
    is scored).
    """
    out, standing = [], []
    for e in events:
        if e.event == 'raised':
            standing.append(e)
        elif e.event == 'cleared' and standing:
            out.extend(Alarm(a.t_s, a.onset_s, e.t_s, a.incident, a.segment)
                       for a in standing)
            standing = []
    out.extend(Alarm(a.t_s, a.onset_s, math.inf, a.incident, a.segment) for a in standing)
    return sorted(out, key=lambda a: a.raised_s)


def alarms_from_statistic(t_s, stat, threshold, holding, *, confirm_n=CONFIRM_S,
                          clear_n=CLEAR_S, clear_fraction=CLEAR_FRACTION) -> list:
    """Confirm and clear alarms on a scalar statistic, as the detector does.

    Parameters
    ----------
    t_s, stat : ndarray, shape (n,)
        Sample times, s, and the statistic (same unit as ``threshold``).
    threshold : float
        Alarm when ``stat > threshold`` for ``confirm_n`` consecutive samples
        outside a hold.
    holding : ndarray of bool, shape (n,)
        Known operational change (or no valid data): no new alarm; the run
        above threshold restarts when the hold ends.
    confirm_n, clear_n : int
        Samples to confirm / to clear.
    clear_fraction : float
        Clearing level as a fraction of ``threshold`` [-].

    Returns
    -------
    list of Alarm
    """
    above = np.asarray(stat) > threshold
    low = np.asarray(stat) < clear_fraction * threshold
    hold = np.asarray(holding, dtype=bool)
    # fast path: no sample above outside holds
    if not np.any(above & ~hold):
        return []
    out = []
    run = quiet = 0
    onset = raised = first = None
    active = False
    was_hold = False
    for k in range(len(above)):
        h = hold[k]
        if was_hold and not h:
            run = 0
        was_hold = h
        if above[k] and not h:
            if run == 0:
                onset = t_s[k]
            run += 1
        elif not above[k]:
            run = 0
        if not active:
            if run >= confirm_n:
                active, raised, quiet, first = True, t_s[k], 0, onset
        else:
            if low[k]:
                quiet += 1
            elif above[k]:
                quiet = 0
            if quiet >= clear_n:
                out.append(Alarm(float(raised), float(first), float(t_s[k])))
                active, run = False, 0
    if active:
        out.append(Alarm(float(raised), float(first), math.inf))
    return out


def tune_threshold(signals, max_alarms: int, *, alarm_fn=alarms_from_statistic,
                   stat_fn=None, floor_quantile: float = TUNE_FLOOR_QUANTILE) -> float:
    """Return the smallest threshold giving at most ``max_alarms`` alarms over ``signals``.

    Parameters
    ----------
    signals : list of (t_s, signal, holding)
        The nominal runs' 1 Hz signals.
    max_alarms : int
        Confirmed alarms allowed over all of them (the GLRT's count).
    alarm_fn : callable
        (t_s, signal, threshold, holding) -> list of Alarm.
    stat_fn : callable or None
        (t_s, signal, holding) -> the statistic compared with the threshold
        (default: the signal itself).
    floor_quantile : float
        The threshold stays at or above this quantile of the statistic over
        the unheld samples: a band inside the noise is never crossed for
        10 s on a short nominal record, but once raised it cannot clear (the
        noise keeps it above 80 % of the band), so such a band is not one a
        rig could run.

    Notes
    -----
    Bisection on a log scale between the floor and the largest value of the
    statistic; the count is monotone in the threshold up to clearing
    effects, which the bisection tolerates.
    """
    stat_fn = stat_fn or (lambda t, x, h: x)
    stats = [(np.asarray(stat_fn(t, x, h), dtype=float), np.asarray(h, dtype=bool))
             for t, x, h in signals]
    vals = np.concatenate([s[~h] for s, h in stats]) if stats else np.zeros(0)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    if len(vals) == 0:
        return 1.0
    floor = float(np.quantile(vals, floor_quantile))

    def count(thr):
        return sum(len(alarm_fn(t, x, thr, h)) for t, x, h in signals)

    top = float(vals.max()) * 1.0001
    lo = max(floor, 1e-12)
    if count(lo) <= max_alarms:
        return lo
    for _ in range(40):
        mid = math.sqrt(lo * top)
        if count(mid) <= max_alarms:
            top = mid
        else:
            lo = mid
        if top / lo < 1.0 + 1e-3:
            break
    return top


# ----------------------------------------------------------------------------- baselines
def _one_hz(t_s, x, valid=None):
    """Return (t, mean) per whole second; NaN where no valid sample."""
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(x, dtype=float)
    ok = np.isfinite(x) if valid is None else (np.asarray(valid, bool) & np.isfinite(x))
    sec = np.floor(t + 1e-9).astype(np.int64)
    n = int(sec[-1]) + 1
    s = np.bincount(sec[ok], weights=x[ok], minlength=n)
    c = np.bincount(sec[ok], minlength=n)
    with np.errstate(invalid='ignore', divide='ignore'):
        m = s / c
    m[c == 0] = np.nan
    return np.arange(n, dtype=float) + 1.0, m


def known_change_hold(t_1hz_s, q_1hz_m3_s, u_1hz_pct,
                      config: DetectorConfig = DetectorConfig()) -> np.ndarray:
    """Return the hold mask of the detector's known-change rule on 1 s means.

    The detector's rule itself (:func:`packoff_monitor.core.holds.known_change_hold`,
    its thresholds and settling time) applied to the 1 s means, i.e. at 1 Hz;
    also held while the pump runs below ``LOW_FLOW_L_MIN``.
    """
    q = np.nan_to_num(np.asarray(q_1hz_m3_s, dtype=float))
    hold = holds.known_change_hold(t_1hz_s, q, u_1hz_pct, replace(config, sample_rate_hz=1.0))
    return hold | (q < m3_s(LOW_FLOW_L_MIN))


def pump_pressure_deviation(t_1hz, p_1hz, hold, baseline_s=BASELINE_S) -> np.ndarray:
    """Return |p_p - reference| at 1 Hz for the fixed pump-pressure band, Pa.

    The reference is the mean pump pressure over the baseline interval and
    is re-referenced, as a driller does, to the mean of the last 10 s when a
    hold for a known change (pump rate, choke, connection) ends. Held
    samples get 0.
    """
    p = np.asarray(p_1hz, dtype=float)
    sel = (t_1hz >= baseline_s[0]) & (t_1hz <= baseline_s[1]) & np.isfinite(p)
    ref = float(np.mean(p[sel]))
    dev = np.zeros(len(p))
    was = False
    for k in range(len(p)):
        if hold[k]:
            was = True
            continue
        if was:
            w = p[max(0, k - 9):k + 1]
            w = w[np.isfinite(w)]
            if len(w):
                ref = float(w.mean())
            was = False
        dev[k] = abs(p[k] - ref) if math.isfinite(p[k]) else 0.0
    return dev


def cusum_z(t_1hz, x_1hz, ref_1hz, baseline_s=BASELINE_S) -> np.ndarray:
    """Return z = (x - ref - μ0) / σ, μ0 and σ of ``x - ref`` over the baseline interval."""
    x = np.asarray(x_1hz, dtype=float) - np.asarray(ref_1hz, dtype=float)
    sel = (t_1hz >= baseline_s[0]) & (t_1hz <= baseline_s[1]) & np.isfinite(x)
    mu, sd = float(np.mean(x[sel])), float(np.std(x[sel]))
    return (x - mu) / (sd if sd > 0 else 1.0)


def cusum_alarms(t_s, z, threshold, holding, *, slack_sigma=CUSUM_SLACK_SIGMA,
                 confirm_n=CONFIRM_S, clear_n=CLEAR_S, clear_fraction=CLEAR_FRACTION,
                 statistic=False):
    """Run a two-sided CUSUM on ``z`` and confirm / clear alarms on max(S+, S-).

    S+ = max(0, S+ + z - k), S- = max(0, S- - z - k), k = ``slack_sigma``;
    both are reset to 0 while held, and each time they cross the threshold
    while an alarm is raised or active (signal and restart): the alarm stays
    active while the change goes on, since the sums build up past the
    threshold again, and clears once they stay below ``clear_fraction`` of
    it for ``clear_n`` samples.

    Returns
    -------
    list of Alarm, or with ``statistic`` the max(S+, S-) series without resets
    at alarms (for the tuning floor).
    """
    zz = np.asarray(z, dtype=float)
    hold = np.asarray(holding, dtype=bool) | ~np.isfinite(zz)
    out, stat = [], np.zeros(len(zz))
    sp = sm = 0.0
    k = slack_sigma
    run = quiet = 0
    onset = raised = first = None
    active = was_hold = False
    for i in range(len(zz)):
        h = hold[i]
        if h:
            sp = sm = 0.0
        else:
            sp = max(0.0, sp + zz[i] - k)
            sm = max(0.0, sm - zz[i] - k)
        g = max(sp, sm)
        stat[i] = g
        if statistic:
            continue
        if was_hold and not h:
            run = 0
        was_hold = h
        above = g > threshold
        if above and not h:
            if run == 0:
                onset = t_s[i]
            run += 1
        elif not above:
            run = 0
        if not active:
            if run >= confirm_n:
                active, raised, quiet, first = True, t_s[i], 0, onset
                sp = sm = 0.0
        else:
            if g < clear_fraction * threshold:
                quiet += 1
            elif above:
                quiet = 0
                sp = sm = 0.0
            if quiet >= clear_n:
                out.append(Alarm(float(raised), float(first), float(t_s[i])))
                active, run = False, 0
    if statistic:
        return stat
    if active:
        out.append(Alarm(float(raised), float(first), math.inf))
    return out


def _band_alarms(t_s, stat, threshold, holding):
    return alarms_from_statistic(t_s, stat, threshold, holding)


def _cusum_floor_stat(t_s, z, holding):
    return cusum_alarms(t_s, z, math.inf, holding, statistic=True)


#: Per baseline: alarm function (t, signal, threshold, holding) -> alarms, and the
#: statistic whose fault-free quantile floors the tuned threshold.
BASELINE_ALARMS = {
    'pump_pressure_band': (_band_alarms, lambda t, x, h: x),
    'cusum_theta_a': (cusum_alarms, _cusum_floor_stat),
}


# ----------------------------------------------------------------------------- one run
@dataclass
class RunResult:
    """Everything the metrics need from one run.

    Attributes
    ----------
    spec : RunSpec
    duration_s : float
    truth : Truth
    alarms : dict of str to list of Alarm
        Per method (the tuned baselines are filled in by :func:`evaluate_suite`).
    signals : dict of str to (t_s, signal, holding)
        1 Hz signals of the baselines, before tuning: |p_p - reference| (Pa)
        and the standardised θ̂_a (z, for the CUSUM).
    magnitude_at_peak : list of (name, truth_pa, estimate_pa, reported_pa)
        Pack-offs: F̂_po of the GLRT at the noise-free peak, and the last one
        its events reported for the incident (:func:`reported_magnitude`).
    timing_s : dict of str to float
        CPU time of simulation and diagnosis, s, and the number of samples.
    """

    spec: RunSpec
    duration_s: float
    truth: object
    alarms: dict
    signals: dict
    magnitude_at_peak: list = field(default_factory=list)
    timing_s: dict = field(default_factory=dict)


def evaluate_run(spec: RunSpec, well: Well, model: HydraulicsModel,
                 observer_config: ObserverConfig = ObserverConfig(),
                 detector_config: DetectorConfig = DetectorConfig(),
                 setpoint: bool = True) -> RunResult:
    """Simulate one run and apply the GLRT, the χ² GLRT and the baselines' statistics.

    ``setpoint`` False: the product is not given the MPD controller's set point
    (a rig whose MPD system does not publish it).
    """
    t0 = time.process_time()
    sim = simulate_cached(spec.raw, spec.name, well)
    t1 = time.process_time()
    given = sim.series
    if not setpoint:
        given = RigSeries(given.t_s, given.matrix.copy(), given.start_ns)
        given.column('mpd_setpoint_pa')[:] = np.nan
    # The product's path (review and the nodes): screened inputs, then the observer.
    est, _, _ = screen_and_estimate(given, model, observer_config)
    b = learn_baseline(est, BASELINE_S[0], BASELINE_S[1], detector_config, model=model)
    k0 = int(np.searchsorted(est.t_s, MONITOR_FROM_S))
    watched = EstimateSeries(est.t_s[k0:], est.values[k0:], est.labels, est.valid[k0:])
    run = Detector(model, detector_config, b).run(watched)
    t2 = time.process_time()
    chi = Detector(model, detector_config,
                   replace(b, h_d=b.chi2_d, h_i=b.chi2_i)).run(watched)
    t3 = time.process_time()
    alarms = {'glrt': alarms_from_events(run.events), 'glrt_chi2': alarms_from_events(chi.events)}
    series = sim.series
    t_s = series.t_s
    t1hz, q1 = _one_hz(t_s, series.column('pump_flow_m3_s'))
    _, u1 = _one_hz(t_s, series.column('choke_opening_pct'))
    _, p1 = _one_hz(t_s, series.column('pump_pressure_pa'))
    hold = known_change_hold(t1hz, q1, u1, detector_config) | (t1hz < MONITOR_FROM_S)
    dev = pump_pressure_deviation(t1hz, p1, hold)
    _, th_a = _one_hz(est.t_s, est.column('theta_a'), est.valid)
    _, q_est = _one_hz(est.t_s, est.column('q_p_m3_s'), est.valid)
    ref = np.array([model.expected_theta(q)[2] if np.isfinite(q) else np.nan
                    for q in np.round(np.nan_to_num(q_est), 6)])
    ref[~np.isfinite(q_est)] = np.nan
    hold_c = hold | ~np.isfinite(th_a)
    cus = cusum_z(t1hz, th_a, ref)
    signals = {'pump_pressure_band': (t1hz, dev, hold),
               'cusum_theta_a': (t1hz, cus, hold_c)}
    mags = []
    truth = sim.truth
    for inc in truth.incidents:
        if inc.type != 'pack_off':
            continue
        sel = (truth.t_s >= inc.start_s) & (truth.t_s < inc.end_s)
        k = np.flatnonzero(sel)[np.argmax(truth.packoff_pressure_drop_pa[sel])]
        j = min(int(np.searchsorted(run.t_s, truth.t_s[k])), len(run.t_s) - 1)
        mags.append((inc.name, float(truth.packoff_pressure_drop_pa[k]),
                     float(run.magnitude_pa[j]), reported_magnitude(run.events, inc)))
    return RunResult(spec=spec, duration_s=float(t_s[-1] - t_s[0]), truth=truth,
                     alarms=alarms, signals=signals, magnitude_at_peak=mags,
                     timing_s={'simulate': t1 - t0, 'diagnose': t2 - t1, 'chi2': t3 - t2,
                               'samples': float(len(series))})


def reported_magnitude(events, inc) -> float:
    """Return the pack-off magnitude the operator was last told of for ``inc``, Pa.

    The magnitude of the last ``raised``, ``reclassified`` or ``peak`` event of
    a pack-off between the incident's start and :data:`DETECT_GRACE_S` after
    its end (NaN when there is none): the raised one, or the peak reported
    once a growth stopped.
    """
    told = [e for e in events if e.event in ('raised', 'reclassified', 'peak')
            and e.incident == 'pack_off' and e.magnitude_pa is not None
            and inc.start_s <= e.t_s <= inc.end_s + DETECT_GRACE_S]
    return float(told[-1].magnitude_pa) if told else math.nan


# ----------------------------------------------------------------------------- metrics
@dataclass(frozen=True)
class IncidentOutcome:
    """Outcome of one method on one incident.

    Attributes
    ----------
    run, name, incident, well_key, onset : str
    noise : float
    segment : int or None
        True segment (pack-offs).
    size : float
        Pack-off drop, Pa, or the scenario magnitude in its unit.
    method : str
    detected : bool
    delay_s : float
        Confirmation time minus incident start, s (NaN if missed).
    isolated : object
        True / False, or None for a method that does not isolate or a miss.
    segment_ok : object
        True / False for a detected pack-off by an isolating method, else None.
    magnitude_rel_err : float
        (F̂_po - truth) / truth at the peak (GLRT, pack-offs), else NaN.
    magnitude_reported_rel_err : float
        (reported - truth) / truth, reported the last magnitude the events
        gave for the incident (:func:`reported_magnitude`) and truth the peak
        drop (GLRT, pack-offs), else NaN.
    build_up_s : float
        The incident's ramp, s.
    reported : str
        Isolated type and segment of the alarm (``pack_off/2``), ``-`` if none.
    masked : bool
        An earlier alarm of the method was still active at the incident's
        start (a new one cannot be raised while it stands).
    n_alarms : int
        Alarms the method raised for this incident (more than one: the
        alarm cleared and was raised again while the incident lasted).
    """

    run: str
    name: str
    incident: str
    well_key: str
    onset: str
    noise: float
    segment: object
    size: float
    method: str
    detected: bool
    delay_s: float
    isolated: object
    segment_ok: object
    magnitude_rel_err: float
    reported: str = '-'
    magnitude_reported_rel_err: float = math.nan
    build_up_s: float = math.nan
    masked: bool = False
    n_alarms: int = 0


def incident_outcomes(result: RunResult) -> list:
    """Return one :class:`IncidentOutcome` per incident and method of a run."""
    out = []
    spec = result.spec
    mags = {name: (tr, est, told) for name, tr, est, told in result.magnitude_at_peak}
    # Each incident's build-up, s, as the scenario gives it: its onset kind too.
    ramps = {raw['name']: float(raw['ramp_s']) for raw in spec.raw.get('incidents', [])
             if 'name' in raw}
    for inc in result.truth.incidents:
        ramp = ramps.get(inc.name)
        onset = spec.onset if ramp is None else ('abrupt' if ramp <= 60.0 else 'incipient')
        size = (inc.peak_pressure_drop_pa if inc.type == 'pack_off'
                else float(next(iter(inc.parameters.values()))))
        for method in METHODS:
            hits = [a for a in result.alarms.get(method, [])
                    if inc.start_s <= a.raised_s <= inc.end_s + DETECT_GRACE_S]
            det = bool(hits)
            a = hits[0] if det else None
            iso = seg_ok = None
            if det and method in ISOLATING:
                iso = a.incident == inc.type
                if inc.type == 'pack_off':
                    seg_ok = a.segment == inc.segment
            masked = any(b.raised_s < inc.start_s < b.cleared_s
                         for b in result.alarms.get(method, []))
            rep = '-'
            if det and method in ISOLATING:
                rep = a.incident + (f'/{a.segment}' if a.segment else '')
            elif det:
                rep = 'alarm'
            err = told = math.nan
            if method == 'glrt' and inc.name in mags:
                tr, est, rep_pa = mags[inc.name]
                if tr > 0 and math.isfinite(est):
                    err = (est - tr) / tr
                if tr > 0 and math.isfinite(rep_pa):
                    told = (rep_pa - tr) / tr
            out.append(IncidentOutcome(
                run=spec.name, name=inc.name, incident=inc.type, well_key=spec.well_key,
                onset=onset, noise=spec.noise,
                segment=inc.segment, size=float(size), method=method, detected=det,
                delay_s=(a.raised_s - inc.start_s) if det else math.nan, isolated=iso,
                segment_ok=seg_ok, magnitude_rel_err=err, reported=rep, masked=masked,
                n_alarms=len(hits), magnitude_reported_rel_err=told,
                build_up_s=math.nan if ramp is None else ramp))
    return out


def false_alarms_in_incident_run(result: RunResult, method: str) -> int:
    """Return the alarms of a method not matched to any incident of the run."""
    n = 0
    for a in result.alarms.get(method, []):
        if not any(i.start_s <= a.raised_s <= i.end_s + DETECT_GRACE_S
                   for i in result.truth.incidents):
            n += 1
    return n


def isa_counts(alarms) -> dict:
    """Return ISA-18.2 figures of an alarm list of one run.

    ``max_per_10min``: most alarms raised in any 10 min window;
    ``windows_over``: raises that make a 10 min window hold more than one;
    ``chattering``: raises within 60 s after the previous clear (a raise on
    top of a standing alarm is not one: it counts as a further alarm of its
    incident, :attr:`IncidentOutcome.n_alarms`).
    """
    raised = sorted(a.raised_s for a in alarms)
    best = over = 0
    for i, t in enumerate(raised):
        n = sum(1 for u in raised[:i + 1] if t - u < ISA_WINDOW_S)
        best = max(best, n)
        over += n > 1
    chatter = 0
    srt = sorted(alarms, key=lambda a: a.raised_s)
    for prev, nxt in zip(srt, srt[1:]):
        if 0.0 <= nxt.raised_s - prev.cleared_s < CHATTER_S:
            chatter += 1
    return {'max_per_10min': best, 'windows_over': over, 'chattering': chatter}


# ----------------------------------------------------------------------------- the suite
@dataclass
class SuiteResult:
    """The evaluated suite.

    Attributes
    ----------
    runs : list of RunResult
    outcomes : list of IncidentOutcome
    thresholds : dict of (str, float) to dict of str to float
        Tuned baseline thresholds per (well key, noise) group: Pa for the
        pump-pressure band, baseline σ for the CUSUM.
    calibration_s : float
        Wall time of the calibrations, s.
    """

    runs: list
    outcomes: list
    thresholds: dict
    calibration_s: float = 0.0


def _evaluate_job(args):
    spec, well, model = args
    return evaluate_run(spec, well, model)


def evaluate_suite(wells: dict, *, quick: bool = False, progress=None,
                   jobs: int = 1) -> SuiteResult:
    """Run the suite: calibrate each well, simulate and diagnose each run, tune, score.

    Parameters
    ----------
    wells : dict of str to Well
        See :func:`build_suite`.
    quick : bool
        The smallest subset.
    progress : callable or None
        Called with one line of text per step.
    jobs : int
        Worker processes for the runs (1: in this process).
    """
    say = progress or (lambda s: None)
    specs = build_suite(wells, quick=quick)
    models = {}
    tc = time.perf_counter()
    for key in sorted({s.well_key for s in specs}):
        models[key] = calibrate_well(wells[key])
        say(f'calibrated {key}')
    cal_s = time.perf_counter() - tc
    results = []
    work = [(spec, wells[spec.well_key], models[spec.well_key]) for spec in specs]
    if jobs > 1:
        work.sort(key=lambda w: -w[0].raw['duration_s'])
    order = {spec.name: i for i, spec in enumerate(specs)}

    def done(r):
        results.append(r)
        say(f'{r.spec.name}: {r.duration_s / 3600.0:.2f} h, glrt alarms '
            f'{len(r.alarms["glrt"])}, CPU sim {r.timing_s["simulate"]:.0f} s, '
            f'core {r.timing_s["diagnose"]:.0f} s')

    run_jobs(_evaluate_job, work, jobs, done)
    results.sort(key=lambda r: order[r.spec.name])
    return score_suite(results, cal_s)


def run_jobs(fn, work, jobs: int, done) -> None:
    """Call ``done(fn(w))`` for each item of ``work``: in ``jobs`` processes when jobs > 1.

    With processes, ``done`` sees the results in the order they finish.
    """
    if jobs > 1:
        from concurrent.futures import as_completed, ProcessPoolExecutor
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for f in as_completed([pool.submit(fn, w) for w in work]):
                done(f.result())
    else:
        for w in work:
            done(fn(w))


def score_suite(results, calibration_s: float = 0.0) -> SuiteResult:
    """Tune the baselines on the nominal runs, apply them, and score every incident.

    Per (well, noise) group, each baseline's threshold is
    :func:`tune_threshold` on the group's nominal runs (the well's, if the
    group has none) with the GLRT's alarm count there as the target.
    """
    thresholds = {}
    groups = sorted({(r.spec.well_key, r.spec.noise) for r in results})
    for g in groups:
        nominal = [r for r in results if (r.spec.well_key, r.spec.noise) == g
                   and r.spec.kind == 'nominal']
        if not nominal:
            nominal = [r for r in results if r.spec.well_key == g[0]
                       and r.spec.kind == 'nominal']
        n_glrt = sum(len(r.alarms['glrt']) for r in nominal)
        thresholds[g] = {m: tune_threshold([r.signals[m] for r in nominal], n_glrt,
                                           alarm_fn=BASELINE_ALARMS[m][0],
                                           stat_fn=BASELINE_ALARMS[m][1])
                         for m in BASELINE_ALARMS}
        thresholds[g]['glrt_alarms'] = n_glrt
    for r in results:
        thr = thresholds[(r.spec.well_key, r.spec.noise)]
        for m, (fn, _) in BASELINE_ALARMS.items():
            t, x, h = r.signals[m]
            r.alarms[m] = fn(t, x, thr[m], h)
    outcomes = [o for r in results for o in incident_outcomes(r)]
    return SuiteResult(results, outcomes, thresholds, calibration_s)


def summarize(suite: SuiteResult) -> dict:
    """Return the headline figures per method.

    Keys per method: ``n_incidents``, ``detected``, ``detection_rate``,
    ``packoffs``, ``packoffs_detected``, ``median_delay_s`` (detected
    pack-offs), ``median_delay_all_s``, ``isolation_accuracy`` (detected
    incidents isolated as their type; None for non-isolating methods),
    ``segment_accuracy``, ``nominal_h``, ``nominal_alarms``, ``fa_per_24h``,
    ``incident_run_false_alarms``, ``max_per_10min`` and ``chattering`` (nominal
    runs), ``chattering_all`` (every run), ``max_alarms_per_incident``,
    ``incidents_multi_alarm``, ``nominal_alarm_fraction`` (of the monitored
    nominal time spent in alarm),
    ``magnitude_median_abs_rel_err``, and ``magnitude_reported_within_25``
    and ``magnitude_reported_within_25_slow`` (build-ups of 2 min or more):
    (within, of) detected pack-offs whose reported magnitude is within 25 %
    of the peak drop (GLRT only).
    """
    out = {}
    nominal = [r for r in suite.runs if r.spec.kind == 'nominal']
    nom_h = sum(r.duration_s for r in nominal) / 3600.0
    for m in METHODS:
        oc = [o for o in suite.outcomes if o.method == m]
        po = [o for o in oc if o.incident == 'pack_off']
        det = [o for o in oc if o.detected]
        po_det = [o for o in po if o.detected]
        iso = [o.isolated for o in det if o.isolated is not None]
        seg = [o.segment_ok for o in po_det if o.segment_ok is not None]
        n_nom = sum(len(r.alarms[m]) for r in nominal)
        watched = sum(r.duration_s - MONITOR_FROM_S for r in nominal)
        in_alarm = sum(min(a.cleared_s, r.duration_s) - a.raised_s
                       for r in nominal for a in r.alarms[m])
        isa = [isa_counts(r.alarms[m]) for r in nominal]
        isa_all = [isa_counts(r.alarms[m]) for r in suite.runs]
        errs = [abs(o.magnitude_rel_err) for o in po if math.isfinite(o.magnitude_rel_err)
                and o.detected]
        told = [o for o in po_det if math.isfinite(o.magnitude_reported_rel_err)]
        slow = [o for o in told if o.build_up_s >= 120.0]
        out[m] = {
            'n_incidents': len(oc), 'detected': len(det),
            'detection_rate': len(det) / len(oc) if oc else math.nan,
            'packoffs': len(po), 'packoffs_detected': len(po_det),
            'packoff_detection_rate': len(po_det) / len(po) if po else math.nan,
            'median_delay_s': float(np.median([o.delay_s for o in po_det])) if po_det
            else math.nan,
            'median_delay_all_s': float(np.median([o.delay_s for o in det])) if det
            else math.nan,
            'isolation_accuracy': (sum(iso) / len(iso) if iso else math.nan)
            if m in ISOLATING else None,
            'segment_accuracy': (sum(seg) / len(seg) if seg else math.nan)
            if m in ISOLATING else None,
            'nominal_h': nom_h, 'nominal_alarms': n_nom,
            'fa_per_24h': n_nom / nom_h * 24.0 if nom_h > 0 else math.nan,
            'nominal_alarm_fraction': in_alarm / watched if watched > 0 else math.nan,
            'incident_run_false_alarms': sum(false_alarms_in_incident_run(r, m)
                                             for r in suite.runs if r.spec.kind == 'incident'),
            'max_per_10min': max([c['max_per_10min'] for c in isa] or [0]),
            'chattering': sum(c['chattering'] for c in isa),
            'chattering_all': sum(c['chattering'] for c in isa_all),
            'max_alarms_per_incident': max([o.n_alarms for o in oc] or [0]),
            'incidents_multi_alarm': sum(1 for o in oc if o.n_alarms > 1),
            'magnitude_median_abs_rel_err': float(np.median(errs)) if errs else math.nan,
            'magnitude_reported_within_25': (
                sum(abs(o.magnitude_reported_rel_err) <= 0.25 for o in told), len(told)),
            'magnitude_reported_within_25_slow': (
                sum(abs(o.magnitude_reported_rel_err) <= 0.25 for o in slow), len(slow)),
        }
    return out


# ----------------------------------------------------------------------------- scale
def _well_with_sensors(n_annulus: int) -> Well:
    depth = 2530.0
    depths = [depth * (1.0 - i / n_annulus) for i in range(n_annulus)]
    return well_from_dict({
        'name': f'scale-{n_annulus}', 'vertical_depth_m': depth,
        'drillstring': {'inner_diameter_m': 0.1086, 'outer_diameter_m': 0.127},
        'hole_diameter_m': 0.2159, 'annulus_sensor_depths_m': depths,
        'fluid': {'density_kg_m3': 1000.0, 'bulk_modulus_pa': 2.2e9},
        'choke_downstream_pressure_pa': 1.0e5}, source='<scale>')


def core_cost(n_annulus: int, rate_hz: float, *, duration_s: float = 300.0) -> dict:
    """Return the per-sample CPU time of the observer and the detector, µs.

    Synthetic fault-free data of the core's own model (constant 1000 L/min,
    noise 0.001) on a 2530 m well with ``n_annulus`` evenly spaced sensors,
    ``duration_s`` long; the GLRT window, confirmation and clearing are the
    default 10 s, 10 s and 60 s in samples at ``rate_hz``. The baseline is
    learned on the 70 s after the observer's warm-up (not timed).
    """
    well = _well_with_sensors(n_annulus)
    model = HydraulicsModel(well, example_calibration(well))
    n_samples = int(round(duration_s * rate_hz))
    t = np.arange(n_samples) / rate_hz
    theta = np.ones(len(model.terms))
    series = synthetic_series(model, t, m3_s(1000.0), theta, seed=7)
    f = rate_hz / 10.0
    ocfg = ObserverConfig(sample_rate_hz=rate_hz)
    dcfg = DetectorConfig(sample_rate_hz=rate_hz, window_samples=int(100 * f),
                          confirm_samples=int(100 * f), clear_samples=int(600 * f))
    t0 = time.process_time()
    est = AdaptiveObserver(model, ocfg).run(series)
    t1 = time.process_time()
    w0 = ocfg.warmup_s + 1.0
    base = learn_baseline(est, w0, w0 + 70.0, dcfg)
    t2 = time.process_time()
    Detector(model, dcfg, base).run(est)
    t3 = time.process_time()
    obs = (t1 - t0) / n_samples
    det = (t3 - t2) / n_samples
    return {'n_annulus': n_annulus, 'rate_hz': rate_hz, 'n_samples': n_samples,
            'observer_us': 1e6 * obs, 'detector_us': 1e6 * det, 'baseline_s': t2 - t1,
            'realtime_factor': (1.0 / rate_hz) / (obs + det)}
