"""The output topics of the nodes, from a review's batch run (what ``diagnosis.mcap`` holds).

``packoff/alarm`` and ``packoff/location`` as the detector node publishes them
(on every change and once a second), ``/diagnostics`` once a second with the
statuses both nodes publish, built by the same code as the nodes'
(:mod:`packoff_monitor.alarm`, :mod:`packoff_monitor.health`).
"""

import numpy as np
from packoff_monitor.alarm import HARDWARE_ID, incident_status, location_status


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


def health_messages(diag, series, sample_rate_hz: float, well, model,
                    baseline_from=None, outside=None) -> list:
    """``/diagnostics`` once a second: the statuses the observer and detector nodes publish.

    The same builders (:mod:`packoff_monitor.health`) and names as the nodes'.
    What a bag cannot tell is filled from the samples: ``messages`` counts the
    samples that held a value, ``age_s`` is 0 for a present value; the held,
    late and lost counters of a live sampler are 0 offline. ``baseline_from``
    names where a baseline not learned from this bag came from (a baseline
    file, another bag): it is then in use from the first sample. ``model``
    (the calibrated :class:`~packoff_monitor.core.hydraulics.HydraulicsModel`)
    gives the calibrated flow range; ``outside`` (bool per sample, optional)
    is its ``outside_flow_range`` of the estimates' pump flow, when the caller
    has it already.
    """
    from packoff_monitor.core.screen import merged_groups, OK, REASONS, sensors_text
    from packoff_monitor.health import (baseline_status, DETECTOR_BASELINE_STATUS,
                                        DETECTOR_ESTIMATES_STATUS, DETECTOR_SENSORS_STATUS,
                                        DETECTOR_FLOW_STATUS, estimates_status,
                                        flow_range_status, input_status, input_status_name,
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
    q_p = est.column('q_p_m3_s')
    if outside is None:
        outside = model.outside_flow_range(q_p)
    outside = np.cumsum(outside)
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
        if baseline_from is not None:
            level, text = 'ok', (f'baseline {baseline_from}, h_D={base.h_d:.1f}, '
                                 f'h_I={base.h_i:.1f}')
        elif t < base.end_s:
            level, text = 'warn', (f'learning the baseline {base.start_s:g}-{base.end_s:g} s '
                                   '(review: applied to the whole bag)')
        else:
            level, text = 'ok', (f'baseline {base.start_s:g}-{base.end_s:g} s, '
                                 f'h_D={base.h_d:.1f}, h_I={base.h_i:.1f}')
        statuses.append(baseline_status(DETECTOR_BASELINE_STATUS, HARDWARE_ID, level, text,
                                        base, baseline_from is None and t < base.end_s))
        statuses.append(estimates_status(
            DETECTOR_ESTIMATES_STATUS, HARDWARE_ID, 'ok', 'receiving estimates',
            rate_hz=float(per_s), expected_rate_hz=float(sample_rate_hz), age_s=0.0,
            estimates=k + 1, invalid=k + 1 - int(n_valid[k]), time_s=t))
        statuses.append(sensors_status(DETECTOR_SENSORS_STATUS, HARDWARE_ID, well, mask))
        q = float(q_p[k])
        statuses.append(flow_range_status(DETECTOR_FLOW_STATUS, HARDWARE_ID, model,
                                          q if q == q else None,
                                          float(outside[k]) / sample_rate_hz))
        out.append((t, statuses))
    return out
