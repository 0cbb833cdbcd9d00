"""What a reviewer keeps: ``events.jsonl`` records, ``summary.json``, ``summary.csv``, the table.

Times are seconds since the bag's first message (``t_s``) and, beside them,
UTC in ISO 8601 from the bag's own clock (the log time of its first message
plus ``t_s``): ``2026-03-01T04:12:07.300Z``.
"""

import csv
from datetime import datetime, timezone
import json
import math
from pathlib import Path
import sys

import numpy as np
from packoff_monitor.text import bar

#: Columns of ``summary.csv`` (docs/interface.md, "summary.csv").
CSV_COLUMNS = ('bag', 'output', 'status', 'alarm_id', 'incident', 'segment',
               'segment_bottom_m', 'segment_top_m', 'onset_s', 'raised_s', 'raised_utc',
               'cleared_s', 'cleared_utc', 'magnitude_pa', 'peak_magnitude_pa', 'peak_s',
               'peak_utc', 'baseline', 'channels_absent', 'note')


def utc(start_ns: int, t_s) -> str | None:
    """ISO 8601 UTC of ``t_s`` seconds after ``start_ns`` (ns since the epoch), ms."""
    if t_s is None or not math.isfinite(float(t_s)):
        return None
    ns = int(start_ns) + int(round(float(t_s) * 1e9))
    sec, rem = divmod(ns, 1_000_000_000)
    stamp = datetime.fromtimestamp(sec, tz=timezone.utc).replace(microsecond=rem // 1000)
    return stamp.isoformat(timespec='milliseconds').replace('+00:00', 'Z')


def _peak(run, onset_s: float, end_s: float) -> tuple:
    """Largest F̂_po between onset and end (Pa) and its time (s); (None, None) if none."""
    t = np.asarray(run.t_s)
    mag = np.asarray(run.magnitude_pa, dtype=float)
    sel = (t >= onset_s) & (t <= end_s) & np.isfinite(mag)
    if not sel.any():
        return None, None
    k = np.flatnonzero(sel)[int(np.argmax(mag[sel]))]
    return float(mag[k]), round(float(t[k]), 3)


def alarm_records(events, run, start_ns: int) -> list:
    """``events.jsonl`` records of the detector's events (docs/interface.md, "events.jsonl").

    The keys of the interface, a cleared event naming the incident it clears,
    plus ``utc`` / ``onset_utc``, ``alarm_id`` (1, 2, ... per raised alarm)
    and, on every event of an alarm, its ``peak_magnitude_pa`` (largest F̂_po
    from its onset until it cleared, or the bag ended; null for an incident
    other than a pack-off), ``peak_t_s`` and ``peak_utc``. An alarm raised on
    top of a standing one is cleared with it (one ``cleared`` ends both).
    """
    from packoff_monitor.alarm import event_record

    records, active = [], None
    standing = []            # alarms raised since the last clear (one raised on top of another)
    cleared_at = {}          # alarm_id -> t_s of the clear that ended it
    for e in events:
        rec = event_record(e)
        if rec['event'] == 'raised':
            active = rec
            rec['alarm_id'] = sum(1 for r in records if r['event'] == 'raised') + 1
            standing.append(rec['alarm_id'])
        elif active is not None:
            for key in ('incident', 'segment', 'segment_top_m', 'segment_bottom_m',
                        'onset_s'):
                if rec[key] is None or (key == 'incident' and rec[key] == 'none'):
                    rec[key] = active[key]
            rec['alarm_id'] = active['alarm_id']
            if rec['event'] == 'cleared':
                cleared_at.update((a, rec['t_s']) for a in standing)
                active, standing = None, []
        else:
            # Not an alarm's (a ``rereferenced`` operating-point bias: no alarm stands).
            rec.update(alarm_id=None, peak_magnitude_pa=None, peak_t_s=None, peak_utc=None,
                       cleared=None)
        records.append(rec)
    t_end = float(run.t_s[-1]) if len(run.t_s) else 0.0
    for rec in records:
        rec['utc'] = utc(start_ns, rec['t_s'])
        rec['onset_utc'] = utc(start_ns, rec['onset_s'])
    for rec in (r for r in records if r['event'] == 'raised'):
        own = [r for r in records if r.get('alarm_id') == rec['alarm_id']]
        cleared = [cleared_at[rec['alarm_id']]] if rec['alarm_id'] in cleared_at else []
        end = cleared[0] if cleared else t_end
        peak, peak_t = (_peak(run, rec['onset_s'], end)
                        if any(r['incident'] == 'pack_off' for r in own) else (None, None))
        for r in own:
            r['peak_magnitude_pa'] = peak
            r['peak_t_s'] = peak_t
            r['peak_utc'] = utc(start_ns, peak_t)
            r['cleared'] = bool(cleared)
    return records


def event_records(diag, start_ns: int, baseline: dict, absent, cannot_tell, warnings) -> list:
    """All of ``events.jsonl``: a ``review`` record at t = 0, then the alarms' events.

    The ``review`` record (a kind a reader of alarms ignores) says what the
    bag was reviewed with: ``baseline`` (its source, interval and the check's
    verdict), ``channels_absent`` and ``cannot_tell`` (what the review could
    not tell without them) and every ``warnings`` line.
    """
    head = {'event': 'review', 't_s': 0.0, 'utc': utc(start_ns, 0.0), 'baseline': baseline,
            'channels_absent': list(absent), 'cannot_tell': list(cannot_tell),
            'warnings': list(warnings)}
    return [head] + alarm_records(diag.events, diag.run, start_ns)


def raised(result) -> list:
    """Return the raised events of a :class:`~packoff_monitor.review.job.BagResult`."""
    return [e for e in result.events if e['event'] == 'raised']


def _bag_entry(r) -> dict:
    alarms = raised(r)
    return {'bag': r.bag, 'output': r.output, 'status': 'reviewed' if r.ok else 'failed',
            'error': r.error, 'duration_s': None if not r.ok else round(r.duration_s, 3),
            'start_utc': utc(r.start_ns, 0.0) if r.ok else None,
            'end_utc': utc(r.start_ns, r.duration_s) if r.ok else None,
            'samples': r.samples, 'seconds': round(r.seconds, 2),
            'alarms': [{k: e.get(k) for k in (
                'alarm_id', 'incident', 'segment', 'segment_bottom_m', 'segment_top_m',
                'onset_s', 't_s', 'utc', 'magnitude_pa', 'peak_magnitude_pa', 'peak_t_s',
                'peak_utc', 'cleared')} for e in alarms],
            'baseline': r.baseline, 'channels_absent': r.absent,
            'cannot_tell': r.cannot_tell, 'warnings': r.warnings, 'damage': r.damage,
            'inputs': r.inputs}


def write_summary(out_dir, results, *, well: str, calibration: str) -> tuple:
    """Write ``summary.json`` and ``summary.csv`` of a review into ``out_dir``; return both."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    failed = [r for r in results if not r.ok]
    doc = {'well': str(well), 'calibration': str(calibration), 'bags': len(results),
           'reviewed': len(results) - len(failed), 'failed': len(failed),
           'alarms': sum(len(raised(r)) for r in results),
           'results': [_bag_entry(r) for r in results]}
    js = out / 'summary.json'
    js.write_text(json.dumps(doc, indent=1) + '\n', encoding='utf-8')
    cs = out / 'summary.csv'
    with open(cs, 'w', newline='', encoding='utf-8') as fh:
        w = csv.DictWriter(fh, CSV_COLUMNS)
        w.writeheader()
        for r in results:
            for row in csv_rows(r):
                w.writerow(row)
    return js, cs


def csv_rows(r) -> list:
    """Rows of ``summary.csv`` for one bag: one per alarm, or one saying why there is none."""
    base = {'bag': r.bag, 'output': r.output,
            'baseline': (f'{r.baseline.get("source")} {r.baseline.get("start_s")}-'
                         f'{r.baseline.get("end_s")} s ({r.baseline.get("check")})'
                         if r.baseline else ''),
            'channels_absent': ' '.join(r.absent)}
    if not r.ok:
        return [dict(base, status='failed', note=r.error)]
    alarms = raised(r)
    if not alarms:
        return [dict(base, status='no alarm', note='; '.join(r.warnings[:3]))]
    rows = []
    for e in alarms:
        cleared = [c for c in r.events if c['event'] == 'cleared'
                   and c.get('alarm_id') == e['alarm_id']]
        rows.append(dict(base, status='alarm', alarm_id=e['alarm_id'], incident=e['incident'],
                         segment=e['segment'], segment_bottom_m=e['segment_bottom_m'],
                         segment_top_m=e['segment_top_m'], onset_s=e['onset_s'],
                         raised_s=e['t_s'], raised_utc=e['utc'],
                         cleared_s=cleared[0]['t_s'] if cleared else '',
                         cleared_utc=cleared[0]['utc'] if cleared else '',
                         magnitude_pa=e['magnitude_pa'],
                         peak_magnitude_pa=e['peak_magnitude_pa'], peak_s=e['peak_t_s'],
                         peak_utc=e['peak_utc'],
                         note='' if cleared else 'not cleared when the bag ends'))
    return rows


def print_summary(results, stream=None) -> None:
    """Print the summary table of a review; a failed bag gets one line saying why."""
    stream = stream or sys.stdout
    print('', file=stream)
    print(f'{"bag":<24}{"duration":>10}{"alarms":>8}  events', file=stream)
    for r in results:
        if not r.ok:
            print(f'{r.output:<24}{"-":>10}{"-":>8}  FAILED: {r.error}', file=stream)
            continue
        parts = []
        for e in raised(r):
            text = f'{e["incident"]} @ {e["t_s"]:.0f} s ({e["utc"]})'
            if e['segment'] is not None:
                text += f' seg {e["segment"]}'
            if e.get('peak_magnitude_pa') is not None:
                text += f' peak {bar(e["peak_magnitude_pa"]):+.1f} bar'
            parts.append(text)
        dur = f'{r.duration_s / 60:.1f} min'
        print(f'{r.output:<24}{dur:>10}{len(raised(r)):>8}  {"; ".join(parts) or "-"}',
              file=stream)
        if r.damage:
            print(f'{"":<24}  damaged bag: {r.damage}', file=stream)
        b = r.baseline
        if b:
            print(f'{"":<24}  baseline: {b["source"]} {b["start_s"]:.0f}-{b["end_s"]:.0f} s'
                  + (f' of {b["from"]}' if b.get('from') else '') + f' ({b["check"]})',
                  file=stream)
        if r.absent:
            print(f'{"":<24}  without: {", ".join(r.absent)}', file=stream)
        outs = [n for n in r.sensor_notes if 'out of use' in n or 'back in use' in n]
        for n in outs:
            print(f'{"":<24}  sensor: {n.split(": ", 1)[1]}', file=stream)
