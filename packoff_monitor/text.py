"""Text for people: field units (bar, L/min) and one-line alarm messages.

Field units appear only here; everything else in the package is SI.
"""

PA_PER_BAR = 1.0e5
M3_S_PER_L_MIN = 1.0e-3 / 60.0

#: Incident keys (docs/interface.md) and how an operator reads them.
INCIDENT_NAMES = {
    'none': 'no incident',
    'lost_circulation': 'LOST CIRCULATION',
    'drillstring_washout': 'DRILLSTRING WASHOUT',
    'gas_influx': 'GAS INFLUX',
    'bit_nozzle_plugging': 'BIT NOZZLE PLUGGING',
    'pack_off': 'PACK-OFF',
}


def bar(pressure_pa: float) -> float:
    """Pa -> bar."""
    return pressure_pa / PA_PER_BAR


def l_min(flow_m3_s: float) -> float:
    """m³/s -> L/min."""
    return flow_m3_s / M3_S_PER_L_MIN


def m3_s(flow_l_min: float) -> float:
    """L/min -> m³/s."""
    return flow_l_min * M3_S_PER_L_MIN


def incident_message(incident: str, *, confirmed: bool, segment=None, top_m=None,
                     bottom_m=None, magnitude_pa=None, last_segment=None,
                     detected: bool = False) -> str:
    """One line for the driller, e.g. ``PACK-OFF in annulus segment 2 (1980-1230 m), +2.9 bar``.

    Parameters
    ----------
    incident : str
        One of :data:`INCIDENT_NAMES`.
    confirmed : bool
        False while the change is detected but not yet confirmed.
    segment : int or None
        1-based annulus segment (pack-off only).
    top_m, bottom_m : float or None
        Depths of the segment's upper and lower sensors, m.
    magnitude_pa : float or None
        Estimated pack-off friction pressure drop, Pa.
    last_segment : int or None
        With an annulus sensor out of use, the shallowest segment merged
        with ``segment`` (``segments 2-3``).
    detected : bool
        A change is detected (a warning); with ``incident`` ``'none'`` it is
        not yet plausible as any one incident, and the line names none.
    """
    if incident == 'none':
        return 'Change detected, type not yet clear' if detected else 'No incident'
    name = INCIDENT_NAMES.get(incident, incident.upper())
    text = name if confirmed else f'Change detected, looks like {name}'
    if segment is not None:
        if last_segment is not None and last_segment != segment:
            text += f' in annulus segments {segment}-{last_segment}'
        else:
            text += f' in annulus segment {segment}'
        if top_m is not None and bottom_m is not None:
            text += f' ({bottom_m:.0f}-{top_m:.0f} m)'
    if magnitude_pa is not None:
        text += f', {bar(magnitude_pa):+.1f} bar'
    return text
