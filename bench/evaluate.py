"""Evaluation suite: how early, how often wrong, and compared with what.

Run: ``python bench/evaluate.py [--quick] [--out docs/] [--jobs N]``.

``--suite random --seeds dev|test`` runs the random suite of
:mod:`packoff_testbed.random_suite` instead (drawn wells, operations with
MPD choke control, incidents; ``--wells``, ``--nominal-hours``,
``--incident-runs`` and ``--incidents-per-run`` make it smaller) through the
same runner and scoring, prints the headline per method and writes
``OUT/evaluation_random_<seeds>.md``. The test seeds are for reporting only.

Simulates the suite of :mod:`packoff_monitor.evaluation` in memory (no bags),
diagnoses every run with the product (observer + GLRT, thresholds from g's law)
and with three baselines on the same data, and writes ``OUT/evaluation.md``
(headline figures, tables, core cost) and ``OUT/evaluation_delay.png``
(detection delay against pack-off size per method). ``--quick`` runs the
smallest subset (what ``test/test_evaluation.py`` runs).
"""

import argparse
import datetime
import math
import os
from pathlib import Path
import pickle
import subprocess
import time


import numpy as np
from packoff_monitor.well import load_well
from packoff_testbed import evaluation as ev

REPO = Path(__file__).resolve().parents[1]

WELL_FILES = {
    'paper': REPO / 'bags' / 'paper_well.yaml',
    'deep6': REPO / 'bench' / 'wells' / 'deep_heavy_6.yaml',
    'shallow3': REPO / 'bench' / 'wells' / 'shallow_heavy_3.yaml',
}

SCALE_CASES = [(4, 10.0), (8, 10.0), (16, 10.0), (4, 100.0), (8, 100.0), (16, 100.0)]


def load_wells(quick: bool) -> dict:
    """Load the paper well and, for the full suite, the other wells."""
    keys = ('paper',) if quick else tuple(WELL_FILES)
    return {k: load_well(WELL_FILES[k]) for k in keys}


def _git(*args) -> str:
    try:
        return subprocess.run(['git', *args], cwd=REPO, capture_output=True, text=True,
                              check=False, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


def _pct(x) -> str:
    if x is None:
        return 'n/a'
    if isinstance(x, float) and math.isnan(x):
        return '–'
    return f'{100.0 * x:.0f} %'


def _frac(x) -> str:
    if isinstance(x, float) and math.isnan(x):
        return '–'
    return f'{100.0 * x:.1f} %'


def _sec(x) -> str:
    return '–' if x is None or (isinstance(x, float) and math.isnan(x)) else f'{x:.0f} s'


def _size(o) -> str:
    if o.incident == 'pack_off':
        return f'{o.size / 1e5:.1f} bar'
    unit = {'lost_circulation': 'L/min', 'drillstring_washout': 'L/min',
            'gas_influx': 'kg/s', 'bit_nozzle_plugging': 'of area'}[o.incident]
    if o.incident in ('lost_circulation', 'drillstring_washout'):
        return f'{o.size / (1e-3 / 60.0):.0f} {unit}'
    if o.incident == 'bit_nozzle_plugging':
        return f'{100 * o.size:.0f} % {unit}'
    return f'{o.size:g} {unit}'


def _cell(o) -> str:
    if o.detected:
        return f'{o.delay_s:.0f} s'
    return 'masked' if o.masked else 'miss'


def plot_delay(suite, path: Path) -> None:
    """Write detection delay against pack-off size per method (misses at the top)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    from matplotlib.ticker import NullFormatter, ScalarFormatter
    colors = dict(zip(ev.METHODS, ('C0', 'C1', 'C3', 'C4')))
    marks = {'glrt': 'o', 'glrt_chi2': 's', 'pump_pressure_band': '^', 'cusum_theta_a': 'v'}
    po = [o for o in suite.outcomes if o.incident == 'pack_off']
    finite = [o.delay_s for o in po if o.detected]
    top = max(finite + [60.0]) * 1.6
    offsets = dict(zip(ev.METHODS, (0.94, 0.98, 1.02, 1.06)))
    for ax, onset in zip(axes, ('abrupt', 'incipient')):
        for m in ev.METHODS:
            sel = [o for o in po if o.method == m and o.onset == onset]
            x = np.array([o.size / 1e5 * offsets[m] for o in sel])
            y = np.array([o.delay_s if o.detected else top for o in sel])
            det = np.array([o.detected for o in sel], dtype=bool)
            if len(sel) == 0:
                continue
            color = colors[m]
            ax.scatter(x[det], y[det], marker=marks[m], s=22, alpha=0.75, color=color,
                       label=f'{ev.METHOD_NAMES[m]} ({det.sum()}/{len(sel)})')
            ax.scatter(x[~det], y[~det], marker='x', s=22, alpha=0.75, color=color)
        ax.axhline(top, color='0.6', lw=0.6, ls=':')
        ax.text(0.42, top * 1.05, 'missed or masked (x)', fontsize=7, color='0.4')
        ax.set_xscale('log')
        ax.set_yscale('log')
        ax.set_xticks([0.5, 1, 2, 3, 5])
        ax.set_xticklabels(['0.5', '1', '2', '3', '5'])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_major_formatter(ScalarFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlim(0.4, 6.5)
        ax.set_ylim(top=top * 1.3)
        yt = [v for v in (5, 10, 20, 30, 60, 100, 200, 300, 600, 1000, 2000) if v < top]
        ax.set_yticks(yt)
        ax.set_yticklabels([str(v) for v in yt])
        ramp = ev.TIMING[onset]['ramp_s']
        ax.set_title(f'{onset} pack-offs (build-up {ramp:.0f} s), all wells and noise')
        ax.set_xlabel('pack-off pressure drop at the nominal flow, bar')
        ax.grid(True, which='both', alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc='lower left')
    axes[0].set_ylabel('confirmation delay from the start of the pack-off, s')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_scale() -> list:
    """Return the per-sample cost of the core for each (N_a, rate) case."""
    return [ev.core_cost(n, r) for n, r in SCALE_CASES]


def run_meta() -> dict:
    """Return the date, commit and working-tree state of a run."""
    return {'date': datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC'),
            'commit': _git('rev-parse', '--short', 'HEAD'),
            'dirty': bool(_git('status', '--porcelain', '--', 'packoff_monitor'))}


def write_markdown(suite, summary, scale, path: Path, *, command: str, wall_s: float,
                   quick: bool, meta=None) -> None:
    """Write the evaluation report (``meta``: :func:`run_meta` of the run, if known)."""
    here = run_meta()
    m0 = meta or here
    now, commit, dirty = m0['date'], m0['commit'], m0['dirty']
    runs = suite.runs
    nom_h = sum(r.duration_s for r in runs if r.spec.kind == 'nominal') / 3600.0
    inc_h = sum(r.duration_s for r in runs if r.spec.kind == 'incident') / 3600.0
    n_inc = len({(o.run, o.name) for o in suite.outcomes})
    L = []
    L.append('# Evaluation: how early, how often wrong, compared with what')
    L.append('')
    L.append(f'Written by `{command}` on {now}, commit `{commit}`'
             + (' (package files modified in the working tree)' if dirty else '')
             + f'; {wall_s / 60.0:.1f} min wall.' + (' **Quick subset only.**' if quick else ''))
    if meta is None or meta != here:
        L.append(f'Page rendered again from the saved results on {here["date"]} at commit '
                 f'`{here["commit"]}`' + ('' if meta else ' (the run’s own commit was not '
                                          'recorded; the run was made shortly before, on '
                                          'the core of that time)') + '.')
    L.append('Rerun it to regenerate this page and `evaluation_delay.png`; everything is '
             'simulated in memory with fixed seeds.')
    L.append('')
    L.append(f'Data: {n_inc} simulated incidents in {inc_h:.1f} h of incident runs, and '
             f'{nom_h:.1f} h of fault-free drilling with connections, pump rate steps and '
             f'choke moves, on {len({r.spec.well_key for r in runs})} well(s).')
    L.append('')
    L.append('## Headline')
    L.append('')
    L.append('| method | incidents detected | pack-offs detected | median pack-off delay '
             '| isolation correct | segment correct | false alarms / 24 h (nominal) '
             '| time in alarm (nominal) | false alarms in incident runs |')
    L.append('|---|---|---|---|---|---|---|---|---|')
    for m in ev.METHODS:
        s = summary[m]
        L.append(f'| {ev.METHOD_NAMES[m]} | {s["detected"]}/{s["n_incidents"]} '
                 f'({_pct(s["detection_rate"])}) | {s["packoffs_detected"]}/{s["packoffs"]} '
                 f'({_pct(s["packoff_detection_rate"])}) | {_sec(s["median_delay_s"])} '
                 f'| {_pct(s["isolation_accuracy"])} | {_pct(s["segment_accuracy"])} '
                 f'| {s["fa_per_24h"]:.1f} ({s["nominal_alarms"]} in {s["nominal_h"]:.1f} h) '
                 f'| {_frac(s["nominal_alarm_fraction"])} | {s["incident_run_false_alarms"]} |')
    L.append('')
    g = summary['glrt']
    L.append(f'GLRT pack-off magnitude F̂_po at the peak: median |error| '
             f'{_pct(g["magnitude_median_abs_rel_err"])} of the simulator’s noise-free drop '
             '(detected pack-offs isolated as pack-offs).')
    L.append('')
    L.append('"Detected": an alarm confirmed between the incident’s start and 60 s after it '
             'ends; delay = confirmation time − incident start. "Isolation correct": the '
             'confirmed alarm names the simulated incident type, over detected incidents; '
             '"segment correct": over detected pack-offs. Baselines detect but do not '
             'isolate (n/a). "Masked": an earlier alarm of the method was still standing '
             'at the incident’s start, so no new alarm could be raised; it counts as '
             'not detected. "Time in alarm": share of the monitored fault-free time with an '
             'alarm standing. Monitoring starts at the end of the baseline interval '
             f'({ev.BASELINE_S[1]:.0f} s) for every method.')
    L.append('')
    L.append('## ISA-18.2 alarm targets')
    L.append('')
    L.append('Targets: at most 1 alarm per 10 min per operator; 0 chattering alarms (a raise '
             'within 60 s after the previous clear). The 10 min count is taken on the nominal '
             'runs (incidents in the incident runs follow one another closer than 10 min '
             'by construction); chattering on every run; and per incident, how many '
             'alarms it raised (one is the target; a raise on top of a standing alarm '
             'counts here, not as chattering).')
    L.append('')
    L.append('| method | most alarms in any 10 min (nominal) | chattering (nominal / all runs) '
             '| most alarms for one incident | incidents with > 1 alarm | meets targets |')
    L.append('|---|---|---|---|---|---|')
    for m in ev.METHODS:
        s = summary[m]
        ok = (s['max_per_10min'] <= 1 and s['chattering_all'] == 0
              and s['max_alarms_per_incident'] <= 1)
        L.append(f'| {ev.METHOD_NAMES[m]} | {s["max_per_10min"]} | {s["chattering"]} / '
                 f'{s["chattering_all"]} | {s["max_alarms_per_incident"]} '
                 f'| {s["incidents_multi_alarm"]} | {"yes" if ok else "no"} |')
    L.append('')
    L.append('## The methods and how the baselines were tuned')
    L.append('')
    L.append("- **GLRT, thresholds from g's law**: the product, as `review` runs it: "
             '`InputScreen` → `AdaptiveObserver` → `learn_baseline` on 300–2400 s → '
             '`Detector` (default `ScreenConfig`, `ObserverConfig`, `DetectorConfig`), '
             'isolation and location included.')
    L.append('- **GLRT, χ² thresholds**: the same observer, baseline and detector with '
             '`h_D`, `h_I` replaced by the asymptotic χ² values of the baseline '
             '(`dataclasses.replace(baseline, h_d=baseline.chi2_d, h_i=baseline.chi2_i)`).')
    L.append('- **Fixed pump-pressure band**: what rigs do. 1 s means of p_p; alarm when '
             '|p_p − reference| exceeds a fixed band for 10 s (clears after 60 s below 80 % '
             'of it). The reference is the mean over the baseline interval, re-referenced '
             'to the last 10 s mean whenever a hold for a known change ends. Holds use '
             'the detector’s known-change rule (pump flow moved > 10 L/min or choke '
             '> 2 % within 10 s, then 90 s to settle; pump below 100 L/min).')
    L.append(f'- **CUSUM on θ̂_a**: two-sided CUSUM of the 1 s means of θ̂_a, standardised '
             f'by the baseline interval’s mean and std, slack k = {ev.CUSUM_SLACK_SIGMA} σ, '
             'μ0 moved with the pump flow by the calibration’s predicted drift (as the '
             'GLRT’s flow correction), reset during holds and when an alarm is raised '
             '(signal and restart); same confirmation and clearing as the band.')
    L.append('')
    L.append('Tuning: per (well, noise level) group, the band (Pa) and the CUSUM threshold '
             '(σ) are the **smallest values that give no more confirmed alarms on that '
             'group’s nominal runs than the GLRT gives on the same runs** (log-scale '
             'bisection over the threshold, the full confirm/clear logic applied each '
             'time), but not below the 99.9 % quantile of the statistic on those runs’ '
             'unheld samples. Without that floor, when the GLRT count is 0 the tightest '
             'silent band lies inside the noise (on 2 h it was 0.012 bar for a 1 s-mean σ '
             'of 0.014 bar): it is never crossed for 10 s in a row, but once an incident '
             'raises it, it never clears, and masks every later incident. Tuning on the '
             'test data itself flatters the baselines.')
    L.append('')
    L.append('| well | noise | GLRT nominal alarms | band | CUSUM threshold |')
    L.append('|---|---|---|---|---|')
    for (wk, noise), th in sorted(suite.thresholds.items()):
        L.append(f'| {wk} | {noise:g} | {th["glrt_alarms"]} | '
                 f'{th["pump_pressure_band"] / 1e5:.3f} bar | {th["cusum_theta_a"]:.1f} σ |')
    L.append('')
    # by incident type
    L.append('## By incident type')
    L.append('')
    L.append('Detected / total and median delay per method; GLRT isolation over its '
             'detections.')
    L.append('')
    L.append('| incident | ' + ' | '.join(ev.METHOD_NAMES[m] for m in ev.METHODS)
             + ' | GLRT isolated as |')
    L.append('|---|' + '---|' * (len(ev.METHODS) + 1))
    kinds = ['pack_off', 'lost_circulation', 'drillstring_washout', 'gas_influx',
             'bit_nozzle_plugging']
    for k in kinds:
        row = [k]
        for m in ev.METHODS:
            oc = [o for o in suite.outcomes if o.method == m and o.incident == k]
            if not oc:
                row.append('–')
                continue
            det = [o.delay_s for o in oc if o.detected]
            med = f', {np.median(det):.0f} s' if det else ''
            row.append(f'{len(det)}/{len(oc)}{med}')
        gl = [o for o in suite.outcomes if o.method == 'glrt' and o.incident == k
              and o.detected]
        counts = {}
        for o in gl:
            key = o.reported.split('/')[0]
            counts[key] = counts.get(key, 0) + 1
        ranked = sorted(counts.items(), key=lambda x: -x[1])
        row.append(', '.join(f'{n} × {c}' for c, n in ranked) or '–')
        L.append('| ' + ' | '.join(row) + ' |')
    L.append('')
    L.append('GLRT confusion (detected incidents; rows: simulated, columns: reported):')
    L.append('')
    reported = ['pack_off', 'lost_circulation', 'drillstring_washout', 'gas_influx',
                'bit_nozzle_plugging']
    L.append('| simulated \\ reported | ' + ' | '.join(reported) + ' |')
    L.append('|---|' + '---|' * len(reported))
    for k in kinds:
        gl = [o for o in suite.outcomes if o.method == 'glrt' and o.incident == k
              and o.detected]
        if not gl:
            continue
        cells = [str(sum(1 for o in gl if o.reported.split('/')[0] == c)) for c in reported]
        L.append(f'| {k} | ' + ' | '.join(cells) + ' |')
    L.append('')
    # pack-offs by size and onset
    L.append('## Pack-offs by size and onset')
    L.append('')
    L.append('Detected / total and median delay, over all segments, wells and noise levels.')
    L.append('')
    L.append('| size | onset | ' + ' | '.join(ev.METHOD_NAMES[m] for m in ev.METHODS)
             + ' | GLRT segment correct |')
    L.append('|---|---|' + '---|' * (len(ev.METHODS) + 1))
    po = [o for o in suite.outcomes if o.incident == 'pack_off']
    sizes = sorted({round(o.size / 1e4) for o in po})
    for sz in sizes:
        for onset in ('abrupt', 'incipient'):
            row = [f'{sz / 10:.1f} bar', onset]
            any_ = False
            for m in ev.METHODS:
                oc = [o for o in po if o.method == m and o.onset == onset
                      and round(o.size / 1e4) == sz]
                if not oc:
                    row.append('–')
                    continue
                any_ = True
                det = [o.delay_s for o in oc if o.detected]
                med = f', {np.median(det):.0f} s' if det else ''
                row.append(f'{len(det)}/{len(oc)}{med}')
            gl = [o for o in po if o.method == 'glrt' and o.onset == onset
                  and round(o.size / 1e4) == sz and o.detected]
            row.append(f'{sum(bool(o.segment_ok) for o in gl)}/{len(gl)}' if gl else '–')
            if any_:
                L.append('| ' + ' | '.join(row) + ' |')
    L.append('')
    L.append('![Detection delay against pack-off size](evaluation_delay.png)')
    L.append('')
    # nominal runs
    L.append('## Fault-free drilling (false alarms)')
    L.append('')
    L.append('Each run: 45 min of steady drilling (the baseline is learned on 5–40 min), '
             'then a connection every 30–60 min (pump ramps to 0 in 60 s, off 3–5 min, '
             'back up in 60 s, to the same rate or ±100 L/min), choke moves of ±5 % '
             'and pump rate steps of ±100 L/min in between (900–1100 L/min, 45–55 %).')
    L.append('')
    names = ' | '.join(ev.METHOD_NAMES[m] for m in ev.METHODS)
    L.append('| run | hours | connections | ' + names + ' |')
    L.append('|---|---|---|' + '---|' * len(ev.METHODS))
    for r in runs:
        if r.spec.kind != 'nominal':
            continue
        pump = r.spec.raw['pump_flow_l_min']
        n_conn = sum(1 for p in pump if p[1] == 0.0) // 2
        cells = []
        for m in ev.METHODS:
            a = r.alarms[m]
            txt = str(len(a))
            if a and m in ev.ISOLATING:
                kinds_ = {}
                for x in a:
                    kinds_[x.incident] = kinds_.get(x.incident, 0) + 1
                txt += ' (' + ', '.join(f'{v} {k}' for k, v in kinds_.items()) + ')'
            cells.append(txt)
        L.append(f'| {r.spec.name} | {r.duration_s / 3600:.1f} | {n_conn} | '
                 + ' | '.join(cells) + ' |')
    L.append('')
    # per incident
    L.append('## Every incident')
    L.append('')
    L.append('Delay per method (miss / masked), what the GLRT reported (type/segment) and '
             'its magnitude error at the peak (pack-offs).')
    L.append('')
    L.append('| run | incident | size | true segment | onset | '
             + ' | '.join(ev.METHOD_NAMES[m] for m in ev.METHODS)
             + ' | GLRT reported | F̂_po error |')
    L.append('|---|---|---|---|---|' + '---|' * (len(ev.METHODS) + 2))
    by_key = {}
    for o in suite.outcomes:
        by_key.setdefault((o.run, o.name), {})[o.method] = o
    for (run, name), d in by_key.items():
        o = d['glrt']
        err = (f'{100 * o.magnitude_rel_err:+.0f} %'
               if math.isfinite(o.magnitude_rel_err) and o.detected else '–')
        seg = o.segment if o.incident == 'pack_off' else '–'
        L.append(f'| {run} | {o.incident} | {_size(o)} | {seg} | {o.onset} | '
                 + ' | '.join(_cell(d[m]) for m in ev.METHODS)
                 + f' | {o.reported} | {err} |')
    L.append('')
    # scale
    L.append('## Cost of the core per sample')
    L.append('')
    L.append('Observer (`AdaptiveObserver.run`) and detector (`Detector.run`), the batch '
             'twins of `update` that the offline review uses (the nodes run `update`, about '
             '100 µs per sample: `bench/bench_core.py --stream`), on synthetic fault-free '
             'data of the core’s own model, '
             '300 s per case, one process, CPU time (the machine is shared); GLRT '
             'window, confirmation and clearing kept at 10 s, 10 s and 60 s in samples. '
             'Real-time factor = sample period / cost per sample.')
    L.append('')
    L.append('| N_a | rate | observer | detector | total | real-time factor |')
    L.append('|---|---|---|---|---|---|')
    for c in scale:
        tot = c['observer_us'] + c['detector_us']
        L.append(f'| {c["n_annulus"]} | {c["rate_hz"]:g} Hz | {c["observer_us"]:.0f} µs '
                 f'| {c["detector_us"]:.0f} µs | {tot:.0f} µs | {c["realtime_factor"]:.0f}× |')
    L.append('')
    sim_s = sum(r.timing_s['simulate'] for r in runs)
    core_s = sum(r.timing_s['diagnose'] for r in runs)
    n = sum(r.timing_s['samples'] for r in runs)
    L.append(f'In the suite itself (CPU time): {n / 1e6:.2f} M samples, simulator '
             f'{sim_s / 60:.1f} min, '
             f'observer + detector {core_s / 60:.1f} min '
             f'({1e6 * core_s / n:.0f} µs per sample), calibrations '
             f'{suite.calibration_s:.0f} s.')
    L.append('')
    L.append('## Limits of this evaluation')
    L.append('')
    L.append('- The test bed is the project’s own distributed well simulator '
             '(docs/simulator.md), not field data or OLGA; Newtonian fluid, vertical wells, '
             'white Gaussian sensor noise.')
    L.append('- The baselines are tuned on the very nominal runs they are scored on, and '
             'their alarm logic runs on 1 s means (delays to the second); the GLRT runs at '
             '10 Hz with its own thresholds learned on 5–40 min of each run only.')
    L.append('- Incidents in one incident run follow one another; an alarm that does not '
             'clear in time masks the next incident (counted as not detected, marked '
             '"masked").')
    L.append('- Fault-free runs hold connections, rate steps and choke moves, but no '
             'drilling-ahead effects (cuttings load, temperature, changing depth).')
    L.append('')
    L.append('## The suite')
    L.append('')
    L.append('Every run is 10 Hz, pump 1000 L/min and choke fixed at 50 % unless stated '
             '(nominal runs), no back-pressure pump, noise σ = relative std × the '
             'channel’s fault-free mean over 300–2400 s. Incidents start at '
             f'{ev.FIRST_INCIDENT_S:.0f} s and follow one another: abrupt = '
             f'{ev.TIMING["abrupt"]["ramp_s"]:.0f} s build-up, '
             f'{ev.TIMING["abrupt"]["hold_s"]:.0f} s hold, '
             f'{ev.TIMING["abrupt"]["release_s"]:.0f} s release, '
             f'{ev.TIMING["abrupt"]["slot_s"]:.0f} s apart; incipient = '
             f'{ev.TIMING["incipient"]["ramp_s"]:.0f} s build-up, '
             f'{ev.TIMING["incipient"]["hold_s"]:.0f} s hold, '
             f'{ev.TIMING["incipient"]["release_s"]:.0f} s release, '
             f'{ev.TIMING["incipient"]["slot_s"]:.0f} s apart. Pack-offs sit in the middle '
             'of their segment. A gas influx ends its run (the gas needs about an hour to '
             'be circulated out). Each well is calibrated on its own simulated flow sweep '
             '(300–1100 L/min in 300 s levels, then choke 40/60/50 %) with '
             '`fit_calibration`. With the 120 s levels of the bundled paper-well sweep, '
             'the 3400 m heavy-mud well did not settle: θ̂_b stayed 0.25 % off at '
             '900 L/min and the product raised 18 false alarms in 4 h (the previous '
             'version of this page).')
    L.append('')
    L.append('| run | well | hours | incidents |')
    L.append('|---|---|---|---|')
    for r in runs:
        w = r.spec.well_key
        L.append(f'| {r.spec.name} | {w} | {r.duration_s / 3600:.2f} | '
                 f'{len(r.truth.incidents)} |')
    L.append('')
    L.append('Wells: `bags/paper_well.yaml` (2530 m, water, N_a = 4), '
             '`bench/wells/deep_heavy_6.yaml` (3400 m, 1400 kg/m³, N_a = 6), '
             '`bench/wells/shallow_heavy_3.yaml` (1800 m, 1400 kg/m³, 9⅝" hole, N_a = 3).')
    L.append('')
    L += _random_suite_section(path.parent)
    path.write_text('\n'.join(L) + '\n', encoding='utf-8')


#: The random suite's acceptance page (``--suite random --seeds test``, at the acceptance size).
RANDOM_TEST_PAGE = 'evaluation_random_test_acceptance.md'


def _random_suite_section(out_dir: Path) -> list:
    """Lines that carry the test seeds' headline into this page, from their own page.

    The random suite's test-seed run (wells no design choice was tuned on)
    writes its page beside this one; its command and commit line, its
    headline and its per-type table are repeated here, so that this page
    reports both suites. Nothing when that page is not in ``out_dir``.
    """
    page = out_dir / RANDOM_TEST_PAGE
    if not page.exists():
        return []
    lines = page.read_text(encoding='utf-8').splitlines()
    keep, on = [], False
    for line in lines:
        if line.startswith('## '):
            on = line in ('## Headline', '## By incident type (the product)')
            if on:
                line = '#' + line
        if on:
            keep.append(line)
    ran = next((x for x in lines if x.startswith('`python bench/evaluate.py')), '')
    return (['', '## Wells it was not tuned to: the random suite, test seeds', '',
             f'From [`{RANDOM_TEST_PAGE}`]({RANDOM_TEST_PAGE}): {ran} The development '
             'seeds, and what each design choice measured on them: '
             '[`evaluation_random.md`](evaluation_random.md).', ''] + keep)


def run_random(args) -> int:
    """Run the random suite (``--suite random``); print and write its headline."""
    from packoff_testbed import random_suite as rs
    t0 = time.perf_counter()

    def say(line):
        print(f'[{time.perf_counter() - t0:7.1f} s] {line}', flush=True)

    seeds = rs.SEED_SETS[args.seeds][:args.wells]
    kw = {}
    if args.nominal_hours is not None:
        kw['nominal_hours'] = args.nominal_hours
    if args.incident_runs is not None:
        kw['incident_runs'] = args.incident_runs
    if args.incidents_per_run is not None:
        kw['incidents_per_run'] = args.incidents_per_run
    drawn = rs.build_random_suite(seeds, **kw)
    for rw in drawn.wells.values():
        say(rs.describe_well(rw))
    suite = rs.evaluate_random_suite(drawn, jobs=args.jobs, progress=say,
                                     setpoint=not args.no_setpoint)
    wall_s = time.perf_counter() - t0
    if args.save:
        with open(args.save, 'wb') as f:
            pickle.dump((suite, drawn), f)
    summary = ev.summarize(suite)
    cmd = ' '.join(['python bench/evaluate.py --suite random', f'--seeds {args.seeds}'] + [
        f'--{k.replace("_", "-")} {v}' for k, v in (
            ('wells', args.wells), ('nominal_hours', args.nominal_hours),
            ('incident_runs', args.incident_runs),
            ('incidents_per_run', args.incidents_per_run), ('jobs', args.jobs))
        if v is not None and not (k == 'jobs' and v == 1)]
        + (['--no-setpoint'] if args.no_setpoint else []))
    lines = [f'# Random suite, {args.seeds} seeds {", ".join(map(str, seeds))}', '',
             f'`{cmd}`: {wall_s / 60.0:.1f} min wall, commit '
             f'`{_git("rev-parse", "--short", "HEAD")}`.',
             '', '## Wells', ''] + [f'- {rs.describe_well(rw)}' for rw in drawn.wells.values()]
    lines += ['', '## Headline', '', '| method | detected | pack-offs detected | isolation | '
              'segment | median pack-off delay | nominal h | false alarms (nominal) | '
              'false alarms in incident runs |', '|---|---|---|---|---|---|---|---|---|']
    for m in ev.METHODS:
        s = summary[m]
        lines.append(f'| {ev.METHOD_NAMES[m]} | {s["detected"]}/{s["n_incidents"]} | '
                     f'{s["packoffs_detected"]}/{s["packoffs"]} | {_pct(s["isolation_accuracy"])} '
                     f'| {_pct(s["segment_accuracy"])} | {_sec(s["median_delay_s"])} | '
                     f'{s["nominal_h"]:.1f} | {s["nominal_alarms"]} | '
                     f'{s["incident_run_false_alarms"]} |')
    lines += ['', '## By incident type (the product)', '', '| incident | detected | masked | '
              'isolated as its type | median delay |', '|---|---|---|---|---|']
    oc = [o for o in suite.outcomes if o.method == 'glrt']
    for kind in ('pack_off', 'lost_circulation', 'drillstring_washout', 'gas_influx',
                 'bit_nozzle_plugging'):
        k = [o for o in oc if o.incident == kind]
        d = [o for o in k if o.detected]
        iso = [o for o in d if o.isolated]
        med = float(np.median([o.delay_s for o in d])) if d else math.nan
        lines.append(f'| {kind} | {len(d)}/{len(k)} | {sum(o.masked for o in k)} | '
                     f'{len(iso)}/{len(d)} | {_sec(med)} |')
    g = summary['glrt']
    (w, n), (ws, ns) = g['magnitude_reported_within_25'], g['magnitude_reported_within_25_slow']
    lines += ['', f'Pack-off magnitude the events reported (the raised one, or the `peak` event '
              f'once the growth stopped): within 25 % of the true peak drop for {w} of {n} '
              f'detected pack-offs, {ws} of {ns} with build-ups of 2 min or more.']
    lines += ['', '## Runs (the product)', '', '| run | hours | incidents | detected | '
              'false alarms |', '|---|---|---|---|---|']
    for r in suite.runs:
        k = [o for o in oc if o.run == r.spec.name]
        fa = (len(r.alarms['glrt']) if r.spec.kind == 'nominal'
              else ev.false_alarms_in_incident_run(r, 'glrt'))
        lines.append(f'| {r.spec.name} | {r.duration_s / 3600.0:.2f} | {len(k)} | '
                     f'{sum(o.detected for o in k)} | {fa} |')
    out = args.out / f'evaluation_random_{args.seeds}.md'
    out.write_text('\n'.join(lines) + '\n')
    for m in ev.METHODS:
        s = summary[m]
        say(f'{m}: detected {s["detected"]}/{s["n_incidents"]}, isolation '
            f'{s["isolation_accuracy"]}, nominal alarms {s["nominal_alarms"]} in '
            f'{s["nominal_h"]:.1f} h, incident-run false alarms '
            f'{s["incident_run_false_alarms"]}')
    say(f'wrote {out}')
    return 0


def main(argv=None) -> int:
    """Run the suite and write the report and the figure."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--quick', action='store_true', help='the smallest subset')
    parser.add_argument('--out', type=Path, default=REPO / 'docs',
                        help='directory of evaluation.md and evaluation_delay.png')
    parser.add_argument('--jobs', type=int, default=1, help='worker processes (default 1)')
    parser.add_argument('--no-scale', action='store_true', help='skip the core cost table')
    parser.add_argument('--no-setpoint', action='store_true',
                        help='random suite: the MPD systems do not give their set point')
    parser.add_argument('--save', type=Path, help='also pickle the results here')
    parser.add_argument('--sim-cache', type=Path,
                        help='keep the simulated runs in this directory and take them from '
                             'there when the scenario, the well and the simulator are the '
                             'same (packoff_testbed/sim_cache.py)')
    parser.add_argument('--load', type=Path,
                        help='rewrite the report from results pickled by --save')
    parser.add_argument('--suite', choices=('hand', 'random'), default='hand',
                        help='hand-placed suite (default) or the random suite')
    parser.add_argument('--seeds', choices=('dev', 'test'), default='dev',
                        help='random suite: seed set (test: report only)')
    parser.add_argument('--wells', type=int, help='random suite: first N wells of the set')
    parser.add_argument('--nominal-hours', type=float, help='random suite: hours per well')
    parser.add_argument('--incident-runs', type=int, help='random suite: runs per well')
    parser.add_argument('--incidents-per-run', type=int, help='random suite: per run')
    args = parser.parse_args(argv)
    for d in (args.out, args.save.parent if args.save else None):
        if d is not None:
            try:                   # before the run, not after its minutes are spent
                d.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                parser.error(f'cannot create {d}: {exc.strerror}')
    if args.sim_cache is not None:
        from packoff_testbed.sim_cache import CACHE_ENV
        os.environ[CACHE_ENV] = str(args.sim_cache.resolve())   # seen by the workers too
    if args.suite == 'random':
        return run_random(args)
    t0 = time.perf_counter()

    def say(line):
        print(f'[{time.perf_counter() - t0:7.1f} s] {line}', flush=True)

    if args.load:
        with open(args.load, 'rb') as f:
            saved = pickle.load(f)
        suite, scale, wall_s = saved[:3]
        meta = saved[3] if len(saved) > 3 else None
        suite = ev.score_suite(suite.runs, suite.calibration_s)
    else:
        meta = run_meta()
        wells = load_wells(args.quick)
        suite = ev.evaluate_suite(wells, quick=args.quick, progress=say, jobs=args.jobs)
        scale = [] if args.no_scale else run_scale()
        wall_s = time.perf_counter() - t0
    if args.save:
        with open(args.save, 'wb') as f:
            pickle.dump((suite, scale, wall_s, meta), f)
    summary = ev.summarize(suite)
    plot_delay(suite, args.out / 'evaluation_delay.png')
    cmd = 'python bench/evaluate.py' + (' --quick' if args.quick else '')
    if args.jobs > 1:
        cmd += f' --jobs {args.jobs}'
    write_markdown(suite, summary, scale, args.out / 'evaluation.md', command=cmd,
                   wall_s=wall_s, quick=args.quick, meta=meta)
    for m in ev.METHODS:
        s = summary[m]
        say(f'{m}: detected {s["detected"]}/{s["n_incidents"]}, pack-offs '
            f'{s["packoffs_detected"]}/{s["packoffs"]}, median delay '
            f'{s["median_delay_s"]:.0f} s, isolation {s["isolation_accuracy"]}, '
            f'FA/24h {s["fa_per_24h"]:.1f}')
    say(f'wrote {args.out / "evaluation.md"}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
