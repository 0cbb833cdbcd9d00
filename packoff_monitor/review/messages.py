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


class DiagnosticsTable:
    """``/diagnostics`` at ``n`` instants: the statuses the nodes publish, column by column.

    ``statuses`` holds one :class:`~packoff_monitor.health.Statuses` per
    status name, in the order the nodes send them; message ``i`` (at
    ``t_s[i]``) is status ``i`` of each. Iterating gives ``(t_s, [Status,
    ...])`` per message, as the nodes' DiagnosticArrays; the bag writer
    encodes the columns as they are (:func:`packoff_monitor.bag.write.write_diagnosis_bag`).
    """

    def __init__(self, t_s, statuses):
        """Hold the message times (s) and the status columns."""
        self.t_s = np.asarray(t_s, dtype=float)
        self.statuses = list(statuses)
        if any(len(s) != len(self.t_s) for s in self.statuses):
            raise ValueError('every status needs one value per message')

    def __len__(self) -> int:
        """Return the number of messages."""
        return len(self.t_s)

    def __getitem__(self, i: int) -> tuple:
        """Return message ``i``: its time, s, and its statuses."""
        return float(self.t_s[i]), [s.status(i) for s in self.statuses]

    def __iter__(self):
        """Yield ``(t_s, [Status, ...])`` per message."""
        return (self[i] for i in range(len(self)))


def health_messages(diag, series, sample_rate_hz: float, well, model,
                    baseline_from=None, outside=None) -> DiagnosticsTable:
    """``/diagnostics`` once a second: the statuses the observer and detector nodes publish.

    The same builders (:mod:`packoff_monitor.health`) and names as the nodes',
    called once per status over all the seconds of the bag (their array form,
    which the nodes call with one instant). What a bag cannot tell is filled
    from the samples: ``messages`` counts the samples that held a value,
    ``age_s`` is 0 for a present value; the held, late and lost counters of a
    live sampler are 0 offline. ``baseline_from`` names where a baseline not
    learned from this bag came from (a baseline file, another bag): it is
    then in use from the first sample. ``model`` (the calibrated
    :class:`~packoff_monitor.core.hydraulics.HydraulicsModel`) gives the
    calibrated flow range; ``outside`` (bool per sample, optional) is its
    ``outside_flow_range`` of the estimates' pump flow, when the caller has
    it already.
    """
    from packoff_monitor.core.screen import merged_groups, OK, REASONS, sensors_text
    from packoff_monitor.health import (baseline_statuses, DETECTOR_BASELINE_STATUS,
                                        DETECTOR_ESTIMATES_STATUS, DETECTOR_FLOW_STATUS,
                                        DETECTOR_SENSORS_STATUS, estimates_statuses,
                                        flow_range_statuses, input_status_name,
                                        input_statuses, InputHealth, OBSERVER_STATUS,
                                        observer_statuses, ObserverHealth, sensors_statuses)
    from packoff_monitor.rig import channels

    est = diag.estimates
    per_s = max(1, int(round(sample_rate_hz)))
    base = diag.baseline
    ks = np.arange(0, len(est.t_s), per_s)        # the samples a status is sent at
    n = len(ks)
    prev = ks - per_s                             # the samples of the status before
    t = np.asarray(est.t_s, dtype=float)[ks]
    chans = channels(series.n_annulus)
    m = np.asarray(series.matrix, dtype=float)
    present = np.cumsum(np.isfinite(m), axis=0)[ks]
    valid = np.asarray(est.valid, dtype=bool)
    n_valid = np.cumsum(valid)[ks]
    masks = est.column('sensors_out').astype(np.int64)[ks]
    q_p = est.column('q_p_m3_s')
    if outside is None:
        outside = model.outside_flow_range(q_p)
    outside = np.cumsum(outside)[ks]
    reasons = diag.reasons
    # Samples held out by reason, since the start and since the status before.
    counted = {}
    if reasons is not None:
        for code, r in enumerate(REASONS):
            if code != OK:
                c = np.cumsum(reasons == code, axis=0)
                counted[r] = (c[ks], c[ks] - np.where((prev >= 0)[:, None], c[prev], 0))
        names = np.array(REASONS)
        reason_now = np.where(reasons[ks] != OK, names[reasons[ks]], 'ok')
    # The few distinct masks are worded once each.
    uniq, inv = np.unique(masks, return_inverse=True)
    inv = inv.reshape(-1)
    out_text = np.array([sensors_text(u) for u in uniq.tolist()], dtype=object)[inv]
    merged = np.array([', '.join(f'{g[0]}-{g[-1]}' for g in merged_groups(series.n_annulus, u)
                                 if len(g) > 1) for u in uniq.tolist()], dtype=object)[inv]
    n_fixed = len(chans) - series.n_annulus
    zeros = (('held_samples', 0), ('late_messages', 0), ('lost_messages', 0),
             ('duplicate_stamps', 0), ('out_of_order_stamps', 0))
    statuses = []
    for j, ch in enumerate(chans):
        i = j - n_fixed
        if ch.key == 'mpd_setpoint_pa' and not present[-1:, j].any():
            continue    # no MPD set point: the observer node does not subscribe to it
        statuses.append(input_statuses(input_status_name(ch.topic), HARDWARE_ID, InputHealth(
            topic='/' + ch.topic, messages=present[:, j], bad_values=0,
            last_value=m[ks, j], age_s=np.where(present[:, j] > 0, 0.0, np.nan),
            masked={r: tot[:, j] for r, (tot, _) in counted.items()},
            window={r: win[:, j] for r, (_, win) in counted.items()},
            reason=reason_now[:, j] if reasons is not None else 'ok',
            out_of_use=(masks >> i & 1).astype(bool) if i >= 0 else False,
            out_what=('diagnosis suspended' if i == 0 else
                      f'annulus segments {i} and {i + 1} monitored as one'),
            counters=zeros), n))
    statuses.append(observer_statuses(OBSERVER_STATUS, HARDWARE_ID, ObserverHealth(
        samples=ks + 1, valid_samples=n_valid, sample_rate_hz=float(per_s),
        valid_now=valid[ks], sensors_out_text=out_text, sensor_1_out=(masks & 1).astype(bool),
        merged_text=merged,
        values=(('samples', ks + 1), ('valid_samples', n_valid),
                ('sample_rate_hz', float(per_s)), ('time_mode', 'bag'),
                ('start_time_s', 0.0), ('annulus_sensors_out', out_text),
                ('held_samples', 0), ('late_messages', 0), ('lost_messages', 0),
                ('last_sensor_event', ''))), n))
    if baseline_from is not None:
        learning = False
        level, text = 'ok', (f'baseline {baseline_from}, h_D={base.h_d:.1f}, '
                             f'h_I={base.h_i:.1f}')
    else:
        learning = t < base.end_s
        level = np.where(learning, 'warn', 'ok')
        text = np.where(learning, f'learning the baseline {base.start_s:g}-{base.end_s:g} s '
                        '(review: applied to the whole bag)',
                        f'baseline {base.start_s:g}-{base.end_s:g} s, h_D={base.h_d:.1f}, '
                        f'h_I={base.h_i:.1f}').astype(object)
    statuses.append(baseline_statuses(DETECTOR_BASELINE_STATUS, HARDWARE_ID, level, text,
                                      base, learning, n=n))
    statuses.append(estimates_statuses(
        DETECTOR_ESTIMATES_STATUS, HARDWARE_ID, 'ok', 'receiving estimates',
        rate_hz=float(per_s), expected_rate_hz=float(sample_rate_hz), age_s=0.0,
        estimates=ks + 1, invalid=ks + 1 - n_valid, time_s=t, n=n))
    statuses.append(sensors_statuses(DETECTOR_SENSORS_STATUS, HARDWARE_ID, well, masks, n))
    statuses.append(flow_range_statuses(DETECTOR_FLOW_STATUS, HARDWARE_ID, model, q_p[ks],
                                        outside.astype(float) / sample_rate_hz, n))
    return DiagnosticsTable(t, statuses)
