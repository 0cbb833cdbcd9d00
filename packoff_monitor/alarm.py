"""What the alarm and location outputs say, independent of how they are sent.

The detector node (rclpy messages) and the offline review (bag messages and
``events.jsonl``) both build their outputs from these records, so that the
two say the same thing in the same words. ROS-free.
"""

from dataclasses import dataclass
import math

from packoff_monitor.core.screen import sensors_text

#: DiagnosticStatus levels (diagnostic_msgs/DiagnosticStatus constants, as ints).
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR, LEVEL_STALE = 0, 1, 2, 3
LEVELS = {'ok': LEVEL_OK, 'warn': LEVEL_WARN, 'error': LEVEL_ERROR, 'stale': LEVEL_STALE}

INCIDENT_STATUS = 'packoff_monitor/incident'
LOCATION_STATUS = 'packoff_monitor/location'
#: hardware_id of the statuses the review writes: the detector node's default
#: (its ``hardware_id`` parameter), so that both say the same.
HARDWARE_ID = 'rig'


@dataclass(frozen=True)
class Status:
    """The content of one diagnostic_msgs/DiagnosticStatus.

    ``values`` is a tuple of (key, value) string pairs, in a fixed order.
    """

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple


def _fmt(value) -> str:
    """Format a value for a DiagnosticStatus KeyValue (numbers plain, None empty)."""
    if value is None:
        return ''
    if isinstance(value, float):
        return '' if math.isnan(value) else repr(float(value))
    return str(value)


def incident_status(out, *, acknowledged: bool = False, hardware_id: str = HARDWARE_ID,
                    last_event=('', None), start_time_s=None) -> Status:
    """Build the ``packoff/alarm`` status from a detector output.

    Parameters
    ----------
    out : packoff_monitor.core.detector.DetectorOutput
        The latest detector output.
    acknowledged : bool
        Whether the operator acknowledged the active alarm.
    hardware_id : str
        The node's ``hardware_id`` parameter (the review uses the default).
    last_event : tuple of (str, float or None)
        Kind and time (s) of the last event of the run ('' and None before any).
    start_time_s : float or None
        Time of the run's first sample, s.
    """
    values = (
        ('incident', out.incident),
        ('segment', _fmt(out.segment)),
        ('segment_top_m', _fmt(out.segment_top_m)),
        ('segment_bottom_m', _fmt(out.segment_bottom_m)),
        ('magnitude_pa', _fmt(out.magnitude_pa)),
        ('g', _fmt(float(out.g_d))),
        ('h', _fmt(float(out.h_d))),
        ('g_location', _fmt(float(out.g_i))),
        ('h_location', _fmt(float(out.h_i))),
        ('onset_time', _fmt(out.onset_s)),
        ('time', _fmt(float(out.t_s))),
        ('acknowledged', 'true' if acknowledged else 'false'),
        ('learning_baseline', 'true' if out.learning else 'false'),
        ('annulus_sensors_out', sensors_text(getattr(out, 'sensors_out', 0), sep=',')),
        ('last_event', str(last_event[0])),
        ('last_event_time', _fmt(last_event[1])),
        ('start_time', _fmt(start_time_s)),
    )
    return Status(level=LEVELS[out.level], name=INCIDENT_STATUS, message=out.message,
                  hardware_id=hardware_id, values=values)


def location_status(out, *, hardware_id: str = HARDWARE_ID) -> Status:
    """Build the ``packoff/location`` status: segment, its depths, g of the location test."""
    if out.segment is None:
        message = 'No pack-off located'
        level = LEVEL_OK
    else:
        message = (f'Annulus segment {out.segment} '
                   f'({out.segment_bottom_m:.0f}-{out.segment_top_m:.0f} m)')
        level = LEVELS[out.level]
    values = (
        ('segment', _fmt(out.segment)),
        ('segment_top_m', _fmt(out.segment_top_m)),
        ('segment_bottom_m', _fmt(out.segment_bottom_m)),
        ('g', _fmt(float(out.g_i))),
        ('h', _fmt(float(out.h_i))),
        ('time', _fmt(float(out.t_s))),
    )
    return Status(level=level, name=LOCATION_STATUS, message=message,
                  hardware_id=hardware_id, values=values)


def alarm_key(out) -> tuple:
    """Return what makes the alarm "change" (SPEC: published on every change)."""
    return (out.level, out.incident, out.segment)


def append_event_log(path, record: dict) -> None:
    """Append one event to a JSON-lines log and force it to disk before returning.

    The log is the durable record of what the operator was told: each line is
    written, flushed and fsync'ed as the event happens, so a crash or a power
    cut loses none that was published.
    """
    import json
    import os

    line = json.dumps(record, sort_keys=False) + '\n'
    with open(path, 'a', encoding='utf-8') as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


def event_record(out) -> dict:
    """One ``events.jsonl`` object (docs/interface.md) for an output whose ``event`` is set."""
    return {
        'event': out.event,
        't_s': round(float(out.t_s), 3),
        'onset_s': None if out.onset_s is None else round(float(out.onset_s), 3),
        'incident': out.incident,
        'segment': None if out.segment is None else int(out.segment),
        'segment_top_m': None if out.segment_top_m is None else float(out.segment_top_m),
        'segment_bottom_m': (None if out.segment_bottom_m is None
                             else float(out.segment_bottom_m)),
        'magnitude_pa': (None if out.magnitude_pa is None or math.isnan(out.magnitude_pa)
                         else float(out.magnitude_pa)),
    }
