"""``report.png`` of one reviewed bag: what :func:`packoff_monitor.report.plot_report` draws."""

import numpy as np
from packoff_monitor.health import level_codes
from packoff_monitor.text import bar


def friction_deviations(model, well, series) -> dict:
    """Friction pressure drop per term minus the calibrated model's expectation, Pa.

    y_j (eq. 1e-1h, from the measured pressures) minus f_j(q_p) θ_j(q_p)
    (eq. 2 with the θ the observer converges to at that flow without any
    incident, :meth:`~packoff_monitor.core.hydraulics.HydraulicsModel.expected_theta`):
    near 0 in a fault-free well whatever the flow, and a pack-off's pressure
    drop in its own segment.
    """
    m = np.asarray(series.matrix, dtype=float)
    q = np.asarray(series.column('pump_flow_m3_s'), dtype=float)
    with np.errstate(invalid='ignore'):
        y = model.measured_friction_pa(m)
        f = model.friction_pa(np.nan_to_num(q))
    # expected_theta takes one flow: evaluate it per flow rounded to 1 L/min.
    key = np.round(np.nan_to_num(q) * 6e4).astype(np.int64)
    uniq, inv = np.unique(key, return_inverse=True)
    theta = np.array([model.expected_theta(u / 6e4) for u in uniq])[inv]
    dev = y - f * theta
    dev[~np.isfinite(q)] = np.nan
    depths = list(well.annulus_sensor_depths_m) + [0.0]
    names = ['drillstring', 'bit', 'annulus']
    names += [f'segment {i + 1} ({depths[i]:.0f}-{depths[i + 1]:.0f} m)'
              for i in range(well.n_annulus)]
    return {n: dev[:, j] for j, n in enumerate(names[:dev.shape[1]])}


def alarm_spans(records, t_end_s: float) -> list:
    """Timeline bars of the raised alarms of ``events.jsonl`` records."""
    from packoff_monitor.report import AlarmSpan

    spans = []
    for e in (r for r in records if r['event'] == 'raised'):
        own = [r for r in records if r.get('alarm_id') == e['alarm_id']]
        cleared = [r['t_s'] for r in own if r['event'] == 'cleared']
        label = e['incident']
        if e['segment'] is not None:
            label += (f' seg {e["segment"]} ({e["segment_bottom_m"]:.0f}-'
                      f'{e["segment_top_m"]:.0f} m)')
        if e.get('peak_magnitude_pa') is not None:
            label += f', peak {bar(e["peak_magnitude_pa"]):+.1f} bar'
        label += f', {e["utc"]}'
        spans.append(AlarmSpan(incident=e['incident'], start_s=e['t_s'],
                               end_s=cleared[0] if cleared else t_end_s, label=label,
                               cleared=bool(cleared)))
    return spans


def write_report(path, name, well, series, diag, truth, choice, records, warnings,
                 model=None) -> None:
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
    setpoint = series.column('mpd_setpoint_pa')
    if np.isfinite(setpoint).any():
        pressures['MPD set point'] = setpoint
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
    where = (f'baseline {base.start_s:.0f}-{base.end_s:.0f} s ({choice.source})'
             if choice.in_bag else f'baseline {choice.source_text}')
    data = ReportData(
        title=(f'{name}: {well.name}, {where}, M = {base.window_samples}, '
               f'P_FA = {base.p_fa:g}'),
        t_s=est.t_s, pressures_pa=pressures, pump_pressure_hat_pa=col('p_p_hat_pa'),
        flows_m3_s=flows,
        theta={'θ̂_d': col('theta_d'), 'θ̂_b': col('theta_b'), 'θ̂_a': col('theta_a')},
        delta_q_m3_s=col('delta_q_m3_s'),
        theta_segments=np.column_stack([col(f'theta_a{i + 1}') for i in range(n)]),
        g_d=run.g_d, g_i=run.g_i, h_d=(base.h_d, base.chi2_d), h_i=(base.h_i, base.chi2_i),
        incident=run.incident, segment=seg,
        level=level_codes(run.level),
        magnitude_pa=run.magnitude_pa, truth=spans, truth_magnitude=truth_mag,
        alarms=alarm_spans(records, float(est.t_s[-1]) if len(est.t_s) else 0.0),
        deviations_pa=None if model is None else friction_deviations(model, well, series),
        baseline_span_s=(float(base.start_s), float(base.end_s)) if choice.in_bag else None,
        notes=[w.split(': ', 1)[-1] for w in warnings])
    plot_report(path, data)
