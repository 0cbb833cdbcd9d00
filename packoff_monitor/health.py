"""The nodes' ``/diagnostics`` statuses, ROS-free: one small function per status.

In the manner of diagnostic_updater's ``Updater.add(name, task)``: each
status is a function of a snapshot record (what the node counted, or what
an offline review counts on a bag) that returns the product's ROS-free
:class:`packoff_monitor.alarm.Status`. The observer node fills the
snapshots and sends the statuses; the offline review can build the very same
statuses from a bag. Levels, words and keys are those of docs/deployment.md
("Watch it").
"""

from dataclasses import dataclass, field
import math
from typing import Callable, List, Optional, Tuple

from packoff_monitor.alarm import LEVELS, Status
from packoff_monitor.text import l_min

#: Screening reasons counted per input (packoff_monitor.core.screen.REASONS names).
COUNTED_REASONS = ('implausible', 'spike', 'frozen')

#: The observer's own status; the input statuses are :func:`input_status_name`.
OBSERVER_STATUS = 'packoff_monitor/observer'


def input_status_name(topic: str) -> str:
    """Name of the status of input ``topic`` (its default, relative name)."""
    return f'{OBSERVER_STATUS}/input/{topic}'


def fmt(value) -> str:
    """Format a value for a KeyValue: numbers plain, None and NaN empty, booleans lowercase."""
    if value is None:
        return ''
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return '' if math.isnan(value) else repr(value)
    return str(value)


def make_status(name: str, level: str, message: str, hardware_id: str, values=()) -> Status:
    """Build a :class:`Status` from a level name and (key, value) pairs (:func:`fmt`)."""
    return Status(level=LEVELS[level], name=name, message=message, hardware_id=hardware_id,
                  values=tuple((str(k), fmt(v)) for k, v in values))


def status_prefix(namespace: str) -> str:
    """Prefix status names with ``namespace``: '' at the root, ``well7/`` in /well7.

    Two monitors on one computer, in two namespaces, then publish statuses
    that differ by name on the one ``/diagnostics`` topic.
    """
    ns = (namespace or '/').strip('/')
    return f'{ns}/' if ns else ''


def round_time(t_s, sample_rate_hz: float):
    """Round a sample time to the sample period (``2400.1000000000004`` -> ``2400.1``)."""
    if t_s is None or not math.isfinite(t_s) or sample_rate_hz <= 0:
        return t_s
    return round(t_s * sample_rate_hz) / sample_rate_hz


@dataclass(frozen=True)
class InputHealth:
    """What is known of one input topic when its status is built.

    Attributes
    ----------
    topic : str
        The resolved topic name (after namespace and remapping).
    messages, bad_values : int
        Messages received and non-finite values among them, since the start.
    last_value : float
        The last value received (SI unit of the channel); NaN before any.
    age_s : float or None
        Time since the last message, s; None if none was received.
    stale_timeout_s : float
        Older than this is stale, s.
    masked : dict
        Samples held out since the start, by reason (``implausible``, ``spike``, ``frozen``).
    window : dict
        The same since the last status.
    reason : str
        The screen's verdict on the latest sample: ``ok`` or a reason name.
    out_of_use : bool
        An annulus sensor taken out of use (its two segments merged).
    out_what : str
        What being out of use means (``annulus segments 2 and 3 monitored as one``).
    frozen_s : float
        The screen's frozen time, s (for the text).
    new_duplicates, new_backwards : int
        Header-stamp anomalies since the last status.
    counters : tuple
        Further (key, value) pairs, in order (held, late, lost messages...).
    qos_problem : str
        Why no publisher can deliver here ('' if none): no publisher, or a
        publisher whose QoS is incompatible, with the parameter that fixes it.
    """

    topic: str
    messages: int = 0
    bad_values: int = 0
    last_value: float = math.nan
    age_s: Optional[float] = None
    stale_timeout_s: float = 1.0
    masked: dict = field(default_factory=dict)
    window: dict = field(default_factory=dict)
    reason: str = 'ok'
    out_of_use: bool = False
    out_what: str = ''
    frozen_s: float = 10.0
    new_duplicates: int = 0
    new_backwards: int = 0
    counters: tuple = ()
    qos_problem: str = ''


def _receiving(h: InputHealth) -> Tuple[str, str]:
    """Level and text from reception alone: no message, non-finite, stale, receiving."""
    topic = h.topic
    if h.age_s is None:
        if h.qos_problem:
            return 'error', f'no message received on {topic}: {h.qos_problem}'
        return 'error', f'no message received on {topic}'
    if not math.isfinite(h.last_value):
        return 'error', f'last value on {topic} is {h.last_value}'
    if h.age_s > h.stale_timeout_s:
        if h.qos_problem:
            return 'stale', f'{topic} stale for {h.age_s:.1f} s: {h.qos_problem}'
        return 'stale', f'{topic} stale for {h.age_s:.1f} s'
    return 'ok', 'receiving'


def input_status(name: str, hardware_id: str, h: InputHealth) -> Status:
    """Return the status of one input topic (worst first: out of use, frozen, reception...)."""
    level, text = _receiving(h)
    topic = h.topic
    if h.out_of_use:
        why = h.reason if h.reason != 'ok' else 'recovering'
        level, text = 'error', f'{topic} out of use ({why}): {h.out_what}'
    elif h.reason == 'frozen':
        level, text = 'error', (f'{topic} frozen at {h.last_value:.6g} (no change for '
                                f'{h.frozen_s:g} s)')
    elif level != 'ok':
        pass
    elif h.reason == 'implausible' or h.window.get('implausible', 0):
        level, text = 'error', (f'{topic}: {h.window.get("implausible", 0)} implausible '
                                f'value(s) held out, last {h.last_value:.6g} (wrong unit?)')
    elif h.window.get('spike', 0):
        level, text = 'warn', f'{topic}: {h.window["spike"]} spike(s) held out'
    elif h.new_duplicates or h.new_backwards:
        level, text = 'warn', (f'{topic}: {h.new_duplicates} duplicate and {h.new_backwards} '
                               'out-of-order header stamp(s); samples use receipt times')
    elif h.qos_problem:
        level, text = 'warn', f'receiving; {h.qos_problem}'
    values = [('topic', topic), ('messages', h.messages), ('bad_values', h.bad_values),
              ('last_value', h.last_value)]
    values += list(h.counters)
    values += [(f'{r}_samples', h.masked.get(r, 0)) for r in COUNTED_REASONS]
    if h.age_s is not None:
        values.append(('age_s', h.age_s))
    values.append(('qos', h.qos_problem or 'ok'))
    return make_status(name, level, text, hardware_id, values)


@dataclass(frozen=True)
class ObserverHealth:
    """What is known of the observer when its status is built.

    Attributes
    ----------
    samples, valid_samples : int
        Samples formed and valid estimates, since the start.
    sample_rate_hz : float
        Samples formed per second since the last status (wall time).
    valid_now : bool
        Whether the latest estimate is valid.
    sensors_out_text : str
        Annulus sensors out of use (``3`` or ``2,3``), '' if none.
    sensor_1_out : bool
        Annulus sensor 1 (at the bit) out of use.
    merged_text : str
        The merged segments (``2-3, 4-5``) when sensors other than 1 are out.
    lost_messages, late_messages : int
        Input messages lost or late (replay), since the start.
    errors : int
        Callback errors since the last status; ``last_error`` the last one.
    values : tuple
        The status's (key, value) pairs, in order.
    """

    samples: int = 0
    valid_samples: int = 0
    sample_rate_hz: float = 0.0
    valid_now: bool = False
    sensors_out_text: str = ''
    sensor_1_out: bool = False
    merged_text: str = ''
    lost_messages: int = 0
    late_messages: int = 0
    errors: int = 0
    last_error: str = ''
    values: tuple = ()


def observer_status(name: str, hardware_id: str, h: ObserverHealth) -> Status:
    """Return the observer's status: estimating, warm-up, sensors out of use, losses, errors."""
    if h.samples == 0:
        level, text = 'warn', 'no sample formed yet'
    elif not h.valid_now:
        level, text = 'warn', 'estimates invalid (warm-up, pumps off or bad input)'
    else:
        level, text = 'ok', 'estimating'
    if h.sensor_1_out:
        level, text = 'error', ('annulus sensor 1 out of use: the bit and annulus segment 1 '
                                'cannot be told apart, estimates invalid')
    elif h.sensors_out_text:
        level, text = 'warn', (f'estimating with annulus sensor(s) {h.sensors_out_text} out '
                               f'of use: segments {h.merged_text} monitored as one')
    if h.lost_messages or h.late_messages:
        level, text = 'warn', (f'{h.lost_messages} input message(s) lost, {h.late_messages} '
                               'late: estimates may differ from the offline review')
    if h.errors:
        level, text = 'error', f'{h.errors} callback error(s), last: {h.last_error}'
    return make_status(name, level, text, hardware_id, h.values)


class Updater:
    """Status tasks by name, as diagnostic_updater's ``Updater.add(name, task)``.

    A task is a function of the status name returning a :class:`Status`;
    :meth:`run` calls each in the order added. A task that raises gives an
    ERROR status naming the exception, so one broken task never hides the others.
    """

    def __init__(self, hardware_id: str, prefix: str = ''):
        """Start with no task; names are ``prefix + name``."""
        self.hardware_id = hardware_id
        self.prefix = prefix
        self._tasks: List[Tuple[str, Callable[[str], Status]]] = []

    def add(self, name: str, task: Callable[[str], Status]) -> None:
        """Add ``task``, called with the full status name."""
        self._tasks.append((self.prefix + name, task))

    def run(self) -> List[Status]:
        """Return every task's status, in order."""
        out = []
        for name, task in self._tasks:
            try:
                out.append(task(name))
            except Exception as exc:  # noqa: B902 - a broken task is reported, not fatal
                out.append(make_status(name, 'error', f'status failed: {exc}',
                                       self.hardware_id))
        return out


# ---------------------------------------------------------------------- the detector's
#: The detector's statuses (under the node's namespace prefix).
DETECTOR_BASELINE_STATUS = 'packoff_monitor/detector/baseline'
DETECTOR_ESTIMATES_STATUS = 'packoff_monitor/detector/estimates'
DETECTOR_SENSORS_STATUS = 'packoff_monitor/detector/sensors'
DETECTOR_FLOW_STATUS = 'packoff_monitor/detector/flow_range'


def baseline_status(name: str, hardware_id: str, level: str, text: str, baseline,
                    learning: bool, baseline_file: str = '') -> Status:
    """Return the detector's baseline status.

    ``level`` and ``text`` are those of
    :meth:`packoff_monitor.core.session.DetectorSession.baseline_status` (or the
    review's own words for its interval); ``baseline`` the
    :class:`~packoff_monitor.core.baseline.Baseline` in use, or None.
    """
    b = baseline
    return make_status(name, level, text, hardware_id, [
        ('h_d', None if b is None else float(b.h_d)),
        ('h_i', None if b is None else float(b.h_i)),
        ('samples', None if b is None else int(b.n_samples)),
        ('interval_s', None if b is None else f'{b.start_s:g}-{b.end_s:g}'),
        ('learning', bool(learning)),
        ('baseline_file', baseline_file or '')])


def estimates_status(name: str, hardware_id: str, level: str, text: str, *, rate_hz: float,
                     expected_rate_hz: float, age_s, estimates: int, invalid: int,
                     time_s) -> Status:
    """Return the detector's status of its input stream (rate, freshness, counts)."""
    return make_status(name, level, text, hardware_id, [
        ('rate_hz', rate_hz), ('expected_rate_hz', expected_rate_hz), ('age_s', age_s),
        ('estimates', estimates), ('invalid', invalid), ('time_s', time_s)])


def sensors_status(name: str, hardware_id: str, well, sensors_out: int) -> Status:
    """Return the detector's status of the annulus sensors in use and what it monitors."""
    from packoff_monitor.core.screen import merged_groups, sensors_text

    if sensors_out & 1:
        level, text = 'error', ('annulus sensor 1 out of use: diagnosis suspended '
                                "(the observer's estimates are invalid)")
    elif sensors_out:
        groups = [g for g in merged_groups(well.n_annulus, sensors_out) if len(g) > 1]
        segs = well.segments
        level = 'warn'
        text = (f'annulus sensor(s) {sensors_text(sensors_out)} out of use: monitoring '
                + ', '.join(f'segments {g[0]}-{g[-1]} ({segs[g[0] - 1].bottom_m:.0f}-'
                            f'{segs[g[-1] - 1].top_m:.0f} m)' for g in groups)
                + ' as one')
    else:
        level, text = 'ok', 'all annulus sensors in use'
    return make_status(name, level, text, hardware_id,
                       [('annulus_sensors_out', sensors_text(sensors_out))])


def flow_range_status(name: str, hardware_id: str, model, flow_m3_s, outside_s: float) -> Status:
    """Return the detector's status of the pump flow against the calibrated range.

    WARN while the flow lies outside the calibration sweep
    (:meth:`~packoff_monitor.core.hydraulics.HydraulicsModel.outside_flow_range`):
    the friction's flow dependence is extrapolated there. It is not an
    incident by itself: μ0 is re-referenced after the change within the
    calibration's spread (docs/method.md §5). ``outside_s`` is the time spent
    outside since the start, s.
    """
    lo, hi = model.flow_range_m3_s
    q = flow_m3_s
    if not math.isfinite(lo):
        level, text = 'warn', ('the calibration holds no flow levels: the flow dependence '
                               'of the friction is not known')
    elif q is None or not math.isfinite(q):
        level, text = 'ok', 'no pump flow yet'
    elif bool(model.outside_flow_range(q)):
        where = 'above' if q > hi else 'below'
        level, text = 'warn', (f'pump flow {l_min(q):.0f} L/min {where} the calibrated '
                               f'range {l_min(lo):.0f}-{l_min(hi):.0f} L/min: the '
                               'friction is extrapolated there (not an incident by itself); '
                               'calibrate over this rate')
    else:
        level, text = 'ok', (f'pump flow {l_min(q):.0f} L/min within the calibrated '
                             f'range {l_min(lo):.0f}-{l_min(hi):.0f} L/min')
    return make_status(name, level, text, hardware_id, [
        ('flow_l_min', None if q is None else l_min(float(q))),
        ('calibrated_min_l_min', l_min(lo)), ('calibrated_max_l_min', l_min(hi)),
        ('outside_s', float(outside_s))])
