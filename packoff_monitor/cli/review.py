"""``review``: offline post-incident review of one or more bags.

::

    python -m packoff_monitor review BAG... --well WELL.yaml --calibration CAL.yaml
           [--baseline START_S:END_S] --out DIR

Runs the same pipeline as the ``observer`` and ``detector`` nodes, without
DDS, on samples formed from each bag's log times by zero-order hold, and
writes for each bag ``DIR/<bag name>/``: ``events.jsonl``, ``report.png`` and
``diagnosis.mcap`` (docs/interface.md). Ends with a summary table.
"""

import argparse
from dataclasses import dataclass
import json
import math
from pathlib import Path
import shutil
import sys
import time

import numpy as np
from packoff_monitor.alarm import event_record, HARDWARE_ID, incident_status, location_status
from packoff_monitor.cli.common import (add_remap_argument, fail, invocation, parse_remaps,
                                        Progress)
from packoff_monitor.errors import PackoffError
from packoff_monitor.text import bar
from packoff_monitor.validate import check_against_well, screen_series


def parse_interval(text: str) -> tuple:
    """Parse ``START_S:END_S`` into floats; raise PackoffError naming the option."""
    start, sep, end = text.partition(':')
    try:
        a, b = float(start), float(end)
    except ValueError:
        a = b = math.nan
    if not sep or not (math.isfinite(a) and math.isfinite(b)) or not 0 <= a < b:
        raise PackoffError(f'--baseline {text!r}: expected START_S:END_S with '
                           '0 <= START_S < END_S')
    return a, b


def build_parser() -> argparse.ArgumentParser:
    """Return the command-line parser."""
    p = argparse.ArgumentParser(
        prog=invocation('review'),
        description='Post-incident review of rig bags: events, report figure, diagnosis bag.')
    p.add_argument('bags', nargs='+', metavar='BAG', help='rosbag2 bag directories')
    p.add_argument('--well', required=True, help='the well file (YAML, docs/interface.md)')
    p.add_argument('--calibration', required=True, help='calibration file from calibrate')
    p.add_argument('--baseline', default='300:2400', metavar='START_S:END_S',
                   help='fault-free interval to learn mu0, S and thresholds from, s since '
                        "the bag's first message (default 300:2400)")
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--sample-rate', type=float, default=10.0, metavar='HZ',
                   help='sampling rate of the pipeline, Hz (default 10)')
    p.add_argument('--no-plot', action='store_true', help='skip report.png')
    p.add_argument('--no-bag', action='store_true', help='skip diagnosis.mcap')
    p.add_argument('--quiet', action='store_true', help='no progress bars')
    add_remap_argument(p)
    return p


@dataclass(frozen=True)
class BagSummary:
    """One row of the summary table."""

    bag: str
    duration_s: float
    samples: int
    events: list
    seconds: float
    damage: str | None
    peaks: list = ()   # per raised event: largest magnitude while active, Pa, or None
    sensor_notes: list = ()   # one line per input that was screened out (spikes, frozen, out)


def alarm_messages(run) -> tuple:
    """``packoff/alarm`` and ``packoff/location`` statuses, as the detector node publishes them.

    ``run`` is a :class:`~packoff_monitor.core.outputs.DetectorRun` made with
    ``heartbeat_samples``: its ``outputs`` are the very outputs the node
    publishes (on every change and once a second), built by the same code, so
    the statuses carry the node's message text, segment depths and sensors out.
    """
    alarms, locations = [], []
    last, start = ('', None), float(run.t_s[0]) if len(run.t_s) else None
    for o in run.outputs:
        if o.event is not None:
            last = (o.event, o.t_s)
        alarms.append((o.t_s, incident_status(o, last_event=last, start_time_s=start)))
        locations.append((o.t_s, location_status(o)))
    return alarms, locations


def health_messages(diag, series, sample_rate_hz: float, well) -> list:
    """``/diagnostics`` once a second: the statuses the observer and detector nodes publish.

    The same builders (:mod:`packoff_monitor.health`) and names as the nodes'.
    What a bag cannot tell is filled from the samples: ``messages`` counts the
    samples that held a value, ``age_s`` is 0 for a present value; the held,
    late and lost counters of a live sampler are 0 offline.
    """
    from packoff_monitor.core.screen import merged_groups, OK, REASONS, sensors_text
    from packoff_monitor.health import (baseline_status, DETECTOR_BASELINE_STATUS,
                                        DETECTOR_ESTIMATES_STATUS, DETECTOR_SENSORS_STATUS,
                                        estimates_status, input_status, input_status_name,
                                        InputHealth, OBSERVER_STATUS, observer_status,
                                        ObserverHealth, sensors_status)
    from packoff_monitor.rig import channels

    est = diag.estimates
    per_s = max(1, int(round(sample_rate_hz)))
    base = diag.baseline
    n = len(est.t_s)
    chans = channels(series.n_annulus)
    m = np.asarray(series.matrix, dtype=float)
    present = np.cumsum(np.isfinite(m), axis=0)
    valid = np.asarray(est.valid, dtype=bool)
    n_valid = np.cumsum(valid)
    masks = est.column('sensors_out').astype(int)
    reasons = diag.reasons
    counted = {r: (np.cumsum(reasons == code, axis=0) if reasons is not None else None)
               for code, r in enumerate(REASONS) if code != OK}
    n_fixed = len(chans) - series.n_annulus
    out = []
    for k in range(0, n, per_s):
        t = float(est.t_s[k])
        prev = k - per_s
        mask = int(masks[k])
        statuses = []
        for j, ch in enumerate(chans):
            tot = {r: int(c[k, j]) for r, c in counted.items() if c is not None}
            win = {r: tot[r] - (int(counted[r][prev, j]) if prev >= 0 else 0) for r in tot}
            i = j - n_fixed
            statuses.append(input_status(input_status_name(ch.topic), HARDWARE_ID, InputHealth(
                topic='/' + ch.topic, messages=int(present[k, j]),
                bad_values=0, last_value=float(m[k, j]),
                age_s=0.0 if present[k, j] else None,
                masked=tot, window=win,
                reason=(REASONS[reasons[k, j]] if reasons is not None
                        and reasons[k, j] != OK else 'ok'),
                out_of_use=i >= 0 and bool(mask >> i & 1),
                out_what=('diagnosis suspended' if i == 0 else
                          f'annulus segments {i} and {i + 1} monitored as one'),
                counters=(('held_samples', 0), ('late_messages', 0), ('lost_messages', 0),
                          ('duplicate_stamps', 0), ('out_of_order_stamps', 0)))))
        merged = [g for g in merged_groups(series.n_annulus, mask) if len(g) > 1]
        statuses.append(observer_status(OBSERVER_STATUS, HARDWARE_ID, ObserverHealth(
            samples=k + 1, valid_samples=int(n_valid[k]), sample_rate_hz=float(per_s),
            valid_now=bool(valid[k]), sensors_out_text=sensors_text(mask),
            sensor_1_out=bool(mask & 1), merged_text=', '.join(f'{g[0]}-{g[-1]}'
                                                               for g in merged),
            values=(('samples', k + 1), ('valid_samples', int(n_valid[k])),
                    ('sample_rate_hz', float(per_s)), ('time_mode', 'bag'),
                    ('start_time_s', 0.0), ('annulus_sensors_out', sensors_text(mask)),
                    ('held_samples', 0), ('late_messages', 0), ('lost_messages', 0),
                    ('last_sensor_event', '')))))
        if t < base.end_s:
            level, text = 'warn', (f'learning the baseline {base.start_s:g}-{base.end_s:g} s '
                                   '(review: applied to the whole bag)')
        else:
            level, text = 'ok', (f'baseline {base.start_s:g}-{base.end_s:g} s, '
                                 f'h_D={base.h_d:.1f}, h_I={base.h_i:.1f}')
        statuses.append(baseline_status(DETECTOR_BASELINE_STATUS, HARDWARE_ID, level, text,
                                        base, t < base.end_s))
        statuses.append(estimates_status(
            DETECTOR_ESTIMATES_STATUS, HARDWARE_ID, 'ok', 'receiving estimates',
            rate_hz=float(per_s), expected_rate_hz=float(sample_rate_hz), age_s=0.0,
            estimates=k + 1, invalid=k + 1 - int(n_valid[k]), time_s=t))
        statuses.append(sensors_status(DETECTOR_SENSORS_STATUS, HARDWARE_ID, well, mask))
        out.append((t, statuses))
    return out


def events_jsonl(events) -> list:
    """Build the ``events.jsonl`` records: a cleared event names the incident it clears."""
    records, active = [], None
    for e in events:
        rec = event_record(e)
        if rec['event'] == 'raised':
            active = rec
        elif active is not None:
            for key in ('incident', 'segment', 'segment_top_m', 'segment_bottom_m',
                        'onset_s'):
                if rec[key] is None or (key == 'incident' and rec[key] == 'none'):
                    rec[key] = active[key]
            active = None
        records.append(rec)
    return records


def _truth(bag):
    """Return the simulator's ground truth for ``bag``, or None when it has none."""
    try:
        from packoff_monitor.sim import load_truth
    except ImportError:
        return None
    try:
        return load_truth(bag)
    except (OSError, ValueError, KeyError, PackoffError):
        return None


def review_bag(bag, well, model, args, out_root) -> BagSummary:
    """Review one bag; write its outputs; return its summary row."""
    from packoff_monitor.bag.series import read_rig_series
    from packoff_monitor.core.detector import DetectorConfig
    from packoff_monitor.core.observer import ObserverConfig
    from packoff_monitor.core.pipeline import diagnose

    t0 = time.monotonic()
    bag = Path(bag)
    name = bag.name.rstrip('/') or bag.resolve().name
    read = read_rig_series(bag, well.n_annulus, sample_rate_hz=args.sample_rate,
                           remap=parse_remaps(args.remap), stop_on_damage=True,
                           progress=Progress(f'{name}: reading', enabled=not args.quiet))
    series = screen_series(read.series, str(bag),
                           warn=lambda line: print(f'review: warning: {line}', file=sys.stderr))
    if read.damage:
        print(f'{name}: warning: {read.damage}; reviewing the '
              f'{series.t_s[-1]:.0f} s before it', file=sys.stderr)
    check_against_well(series, well, str(bag))
    start_s, end_s = parse_interval(args.baseline)
    if series.t_s[-1] < end_s:
        raise PackoffError(f'{bag}: bag lasts {series.t_s[-1]:.0f} s, shorter than the '
                           f'baseline interval {start_s:.0f}:{end_s:.0f} s (--baseline)')
    diag = diagnose(series, model, ObserverConfig(sample_rate_hz=args.sample_rate),
                    DetectorConfig(sample_rate_hz=args.sample_rate),
                    baseline_interval_s=(start_s, end_s),
                    heartbeat_samples=max(1, int(round(args.sample_rate))))
    notes = sensor_notes(diag, series, bag)
    for line in notes:
        print(f'review: warning: {line}', file=sys.stderr)
    out = Path(out_root) / name
    out.mkdir(parents=True, exist_ok=True)
    records = events_jsonl(diag.events)
    with open(out / 'events.jsonl', 'w', encoding='utf-8') as fh:
        for rec in records:
            fh.write(json.dumps(rec) + '\n')
    truth = _truth(bag)
    if not args.no_plot:
        write_report(out / 'report.png', name, well, series, diag, truth)
    if not args.no_bag:
        write_bag(out / 'diagnosis.mcap', series, diag, well, args.sample_rate)
    return BagSummary(bag=name, duration_s=float(series.t_s[-1]), samples=len(series),
                      events=records, seconds=time.monotonic() - t0, damage=read.damage,
                      peaks=peak_magnitudes(records, diag.run), sensor_notes=notes)


def sensor_notes(diag, series, bag) -> list:
    """One line per screening finding: spikes and frozen values per topic, sensors out.

    Implausible values are reported before, by the bag check (``screen_series``).
    """
    from packoff_monitor.core.screen import FROZEN, SPIKE
    from packoff_monitor.rig import channels

    lines = []
    if diag.reasons is not None:
        for j, ch in enumerate(channels(series.n_annulus)):
            col = diag.reasons[:, j]
            for code, what in ((SPIKE, 'spike(s)'), (FROZEN, 'frozen sample(s)')):
                idx = np.flatnonzero(col == code)
                if len(idx):
                    lines.append(f'{bag}: topic /{ch.topic}: {len(idx)} {what} held out '
                                 f'(first at {series.t_s[idx[0]]:.1f} s)')
    for ev in diag.sensor_events:
        if ev.kind in ('out', 'in'):
            lines.append(f'{bag}: at {ev.t_s:.1f} s: {ev.text.replace(ev.topic, "/" + ev.topic)}')
    return lines


def write_bag(path, series, diag, well, sample_rate_hz) -> None:
    """Write ``diagnosis.mcap``: the output topics of the nodes, from the batch run."""
    from packoff_monitor.bag.write import write_diagnosis_bag

    path = Path(path)
    if path.exists():
        shutil.rmtree(path)
    run = diag.run
    alarms, locations = alarm_messages(run)
    mag = np.asarray(run.magnitude_pa, dtype=float)
    has = np.isfinite(mag)
    write_diagnosis_bag(
        path, start_ns=series.start_ns, t_s=diag.estimates.t_s, labels=diag.estimates.labels,
        values=diag.estimates.values, magnitude=(run.t_s[has], mag[has]), alarms=alarms,
        locations=locations, diagnostics=health_messages(diag, series, sample_rate_hz, well))


def write_report(path, name, well, series, diag, truth) -> None:
    """Draw ``report.png`` for one bag."""
    from packoff_monitor.report import plot_report, ReportData, TruthSpan

    est = diag.estimates
    col = est.column
    n = well.n_annulus
    pressures = {'p_p (pump)': series.column('pump_pressure_pa'),
                 'p_d (bit, string side)': series.column('drillstring_pressure_pa')}
    for i in range(n):
        pressures[f'p_a,{i + 1} ({well.annulus_sensor_depths_m[i]:.0f} m)'] = \
            series.annulus_pressure_pa[:, i]
    pressures['p_c (choke)'] = series.column('choke_pressure_pa')
    flows = {'q_p (pump)': series.column('pump_flow_m3_s'),
             'q_c (choke)': series.column('choke_flow_m3_s'),
             'q_bpp (back-pressure pump)': series.column('backpressure_pump_flow_m3_s')}
    spans, truth_mag = [], None
    if truth is not None:
        spans = [TruthSpan(incident=inc.type, start_s=inc.start_s, end_s=inc.end_s,
                           segment=inc.segment if inc.type == 'pack_off' else None)
                 for inc in truth.incidents]
        if any(inc.type == 'pack_off' for inc in truth.incidents):
            truth_mag = (np.asarray(truth.t_s), np.asarray(truth.packoff_pressure_drop_pa))
    run = diag.run
    seg = np.where(run.segment > 0, run.segment, np.nan).astype(float)
    base = diag.baseline
    data = ReportData(
        title=(f'{name}: {well.name}, baseline {base.start_s:.0f}-{base.end_s:.0f} s, '
               f'M = {base.window_samples}, P_FA = {base.p_fa:g}'),
        t_s=est.t_s, pressures_pa=pressures, pump_pressure_hat_pa=col('p_p_hat_pa'),
        flows_m3_s=flows,
        theta={'θ̂_d': col('theta_d'), 'θ̂_b': col('theta_b'), 'θ̂_a': col('theta_a')},
        delta_q_m3_s=col('delta_q_m3_s'),
        theta_segments=np.column_stack([col(f'theta_a{i + 1}') for i in range(n)]),
        g_d=run.g_d, g_i=run.g_i, h_d=(base.h_d, base.chi2_d), h_i=(base.h_i, base.chi2_i),
        incident=run.incident, segment=seg,
        level=np.array([{'ok': 0, 'warn': 1, 'error': 2}[str(v)] for v in run.level]),
        magnitude_pa=run.magnitude_pa, truth=spans, truth_magnitude=truth_mag)
    plot_report(path, data)


def peak_magnitudes(records, run) -> list:
    """Return the largest pack-off magnitude while each raised alarm was active (Pa or None)."""
    out = []
    t = np.asarray(run.t_s)
    mag = np.asarray(run.magnitude_pa, dtype=float)
    raised = [r for r in records if r['event'] == 'raised']
    for r in raised:
        later = [c['t_s'] for c in records if c['event'] == 'cleared' and c['t_s'] > r['t_s']]
        end = later[0] if later else t[-1]
        sel = (t >= r['onset_s']) & (t <= end) & np.isfinite(mag)
        out.append(float(mag[sel].max()) if r['incident'] == 'pack_off' and sel.any()
                   else None)
    return out


def print_summary(rows, stream=None) -> None:
    """Print the summary table of a review."""
    stream = stream or sys.stdout
    print('', file=stream)
    print(f'{"bag":<24}{"duration":>10}{"alarms":>8}  events', file=stream)
    for r in rows:
        raised = [e for e in r.events if e['event'] == 'raised']
        parts = []
        for k, e in enumerate(raised):
            text = f'{e["incident"]} @ {e["t_s"]:.0f} s'
            if e['segment'] is not None:
                text += f' seg {e["segment"]}'
            peak = r.peaks[k] if k < len(r.peaks) else None
            if peak is not None:
                text += f' peak {bar(peak):+.1f} bar'
            parts.append(text)
        dur = f'{r.duration_s / 60:.1f} min'
        print(f'{r.bag:<24}{dur:>10}{len(raised):>8}  {"; ".join(parts) or "-"}', file=stream)
        if r.damage:
            print(f'{"":<24}  damaged bag: {r.damage}', file=stream)
        outs = [n for n in r.sensor_notes if 'out of use' in n or 'back in use' in n]
        for n in outs:
            print(f'{"":<24}  sensor: {n.split(": ", 1)[1]}', file=stream)


def main(argv=None) -> int:
    """Run ``review``; return the exit code."""
    args = build_parser().parse_args(argv)
    try:
        from packoff_monitor.core.hydraulics import Calibration, HydraulicsModel
        from packoff_monitor.well import load_well

        parse_interval(args.baseline)
        parse_remaps(args.remap)
        well = load_well(args.well)
        model = HydraulicsModel(well, Calibration.load(
            args.calibration, well=well,
            warn=lambda line: print(f'review: warning: {line}', file=sys.stderr)))
        rows = []
        for bag in args.bags:
            rows.append(review_bag(bag, well, model, args, args.out))
            print(f'{rows[-1].bag}: {len(rows[-1].events)} event(s), '
                  f'{rows[-1].seconds:.1f} s -> {Path(args.out) / rows[-1].bag}')
    except PackoffError as exc:
        return fail(exc, 'review')
    print_summary(rows)
    return 0


if __name__ == '__main__':
    sys.exit(main())
