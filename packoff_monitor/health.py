"""The nodes' ``/diagnostics`` statuses, ROS-free: one small function per status.

In the manner of diagnostic_updater's ``Updater.add(name, task)``: each
status is a function of a snapshot record (what the node counted, or what
an offline review counts on a bag) that returns the product's ROS-free
:class:`packoff_monitor.alarm.Status`. The observer node fills the
snapshots and sends the statuses; the offline review can build the very same
statuses from a bag. Levels, words and keys are those of docs/deployment.md
("Watch it").

Size: about 640 lines, because every status of both nodes (inputs, observer,
baseline, estimates, sensors, flow range) is written here as one table of
names, keys and texts beside the one KeyValue rendering they share, each with
its column form for a review's bag; split up, two nodes' statuses could drift
apart again.
"""

from dataclasses import dataclass, field
import math
from typing import Callable, List, Optional, Tuple

import numpy as np
from packoff_monitor.alarm import LEVELS, Status
from packoff_monitor.core.hydraulics import flow_range_text
from packoff_monitor.text import l_min

#: Screening reasons counted per input (packoff_monitor.core.screen.REASONS names).
COUNTED_REASONS = ('implausible', 'spike', 'frozen')

#: The observer's own status; the input statuses are :func:`input_status_name`.
OBSERVER_STATUS = 'packoff_monitor/observer'


def input_status_name(topic: str) -> str:
    """Name of the status of input ``topic`` (its default, relative name)."""
    return f'{OBSERVER_STATUS}/input/{topic}'


def fmt_column(values) -> list:
    """Format values for KeyValues at once: numbers plain, None and NaN empty, booleans lowercase.

    The one rendering of a value (:func:`fmt` is this with one value), by
    the values' numpy kind so that a column of a review's bag is formatted
    in one pass: floats as Python's ``repr`` of the float64 (the shortest
    text that reads back equal), integers by ``str``, booleans ``true`` and
    ``false``; an object column (None, or values numpy has no kind for) one
    value at a time by the same rules.

    Parameters
    ----------
    values : array_like, shape (n,)
        The values.

    Returns
    -------
    list of str
        One text per value.
    """
    a = np.asarray(values)
    kind = a.dtype.kind
    if kind in 'biuf' and a.ndim == 1 and len(a) > 1 and (a == a[0]).all():
        return fmt_column(a[:1]) * len(a)          # a column that does not change
    if kind == 'b':
        return np.where(a, 'true', 'false').tolist()
    if kind == 'f':
        # NaN is the only value unequal to itself: empty, as None is.
        return ['' if x != x else repr(x) for x in a.astype(float).tolist()]
    if kind == 'O':
        values = a.tolist()
        if all(type(v) is str for v in values):      # texts, as they are
            return values
        return [_fmt_object(v) for v in values]
    if kind in 'iu':
        return a.astype(str).tolist()               # the digits, as str() writes them
    return [str(x) for x in a.tolist()]


def _fmt_object(value) -> str:
    """Format one value by its numpy kind (:func:`fmt_column`), or ``str`` if it has none."""
    if value is None:
        return ''
    a = np.asarray([value])
    return str(value) if a.dtype.kind == 'O' or a.ndim != 1 else fmt_column(a)[0]


def fmt(value) -> str:
    """Format a value for a KeyValue: :func:`fmt_column` of the one value."""
    return _fmt_object(value)


@dataclass(frozen=True)
class Statuses:
    """One status at ``n`` instants, column by column (what :func:`make_statuses` builds).

    A review writes a status per input and second of bag: its columns are
    built from the bag's arrays at once, and the values formatted column by
    column when they are written (:meth:`texts`), not a :class:`Status` per
    instant. :meth:`status` gives the record of one instant.

    Attributes
    ----------
    name, hardware_id : str
        The same at every instant.
    level : ndarray of int8, shape (n,)
        Level code per instant (:data:`packoff_monitor.alarm.LEVELS`).
    message : ndarray of object (str), shape (n,)
        Message per instant.
    values : tuple of (str, str or ndarray, ndarray or None)
        (key, value, present) in order: the value one formatted text for every
        instant or an array of one value per instant (formatted by
        :func:`fmt_column`); ``present`` None when the key is there at every
        instant, else a bool array (a key that some instants leave out).
    """

    name: str
    hardware_id: str
    level: np.ndarray
    message: np.ndarray
    values: tuple

    def __len__(self) -> int:
        """Return the number of instants."""
        return len(self.level)

    def texts(self, rows=slice(None)) -> tuple:
        """Return the levels, messages and formatted values of instants ``rows``.

        Returns
        -------
        level : ndarray of int8
        message : list of str
        values : list of (str, str or list of str, ndarray or None)
            As :attr:`values`, each array column formatted (:func:`fmt_column`).
        """
        values = [(key, col if isinstance(col, str) else fmt_column(col[rows]),
                   None if present is None else present[rows])
                  for key, col, present in self.values]
        return self.level[rows], self.message[rows].tolist(), values

    def status(self, k: int) -> Status:
        """Return the :class:`Status` of instant ``k``."""
        level, (message,), values = self.texts(slice(k, k + 1))
        return Status(level=int(level[0]), name=self.name, message=message,
                      hardware_id=self.hardware_id,
                      values=tuple((key, text if isinstance(text, str) else text[0])
                                   for key, text, present in values
                                   if present is None or present[0]))


def level_codes(names) -> np.ndarray:
    """Level codes (:data:`packoff_monitor.alarm.LEVELS`) of level names, one per instant.

    The few distinct names are looked up once each. Returns int8, shape (n,).
    """
    names, inv = np.unique(np.asarray(names).astype(str), return_inverse=True)
    return np.array([LEVELS[x] for x in names.tolist()], np.int8)[inv.reshape(-1)]


def _level_codes(level, n: int) -> np.ndarray:
    """Level codes, shape (n,), from one level name, names per instant or codes per instant."""
    if isinstance(level, str):
        return np.full(n, LEVELS[level], np.int8)
    a = np.asarray(level)
    if a.dtype.kind in 'UO':
        return level_codes(a)
    return np.broadcast_to(a.astype(np.int8), (n,))


def make_statuses(name: str, level, message, hardware_id: str, values=(), n: int = 1) -> Statuses:
    """Build :class:`Statuses` of ``n`` instants.

    Parameters
    ----------
    name : str
        The status name.
    level : str or ndarray, shape (n,)
        A level name, or names or codes per instant.
    message : str or sequence of str, shape (n,)
        One message for every instant, or one per instant.
    hardware_id : str
        The hardware id.
    values : sequence of (key, value) or (key, value, present)
        A value is one value for every instant (formatted once, :func:`fmt`)
        or an ndarray of shape (n,), one per instant; ``present`` (bool
        array) leaves the key out of the instants where it is False.
    n : int
        Number of instants.
    """
    cols = []
    for item in values:
        key, value = str(item[0]), item[1]
        present = None if len(item) < 3 else np.broadcast_to(np.asarray(item[2], bool), (n,))
        if isinstance(value, np.ndarray) and value.ndim == 1:
            if len(value) != n:
                raise ValueError(f'{name}: {key} has {len(value)} values for {n} instants')
            cols.append((key, value, present))
        else:
            cols.append((key, fmt(value), present))
    msg = (np.full(n, message, dtype=object) if isinstance(message, str)
           else np.asarray(message, dtype=object).reshape(n))
    return Statuses(name=name, hardware_id=hardware_id, level=_level_codes(level, n),
                    message=msg, values=tuple(cols))


def make_status(name: str, level: str, message: str, hardware_id: str, values=()) -> Status:
    """Build a :class:`Status` from a level name and (key, value) pairs (:func:`fmt`).

    :func:`make_statuses` of one instant.
    """
    return make_statuses(name, level, message, hardware_id, values, 1).status(0)


def _column(value, n: int, dtype=None) -> np.ndarray:
    """``value`` (one for every instant, or one per instant) as an array of shape (n,)."""
    return np.broadcast_to(np.asarray(value, dtype=dtype), (n,))


def _at(value, rows) -> list:
    """Return the values of instants ``rows`` as Python objects (for the message texts)."""
    if np.ndim(value) == 0:
        return [value] * len(rows)
    return np.asarray(value)[rows].tolist()


def _worst_first(n: int, rules, level: str, text: str) -> tuple:
    """Level codes and messages per instant: the first of ``rules`` that holds.

    Parameters
    ----------
    n : int
        Number of instants.
    rules : sequence of (holds, level, text)
        Worst first. ``holds``: bool, one per instant or one for all;
        ``level``: a level name; ``text``: the message, or a function of the
        instants' indices (ndarray) that returns their messages (formatted for
        the few instants where the rule decides, not for all).
    level, text : str
        Where no rule holds.
    """
    codes = np.full(n, LEVELS[level], np.int8)
    messages = np.full(n, text, dtype=object)
    free = np.ones(n, bool)
    for holds, lvl, what in rules:
        rows = np.flatnonzero(free & holds)
        if rows.size:
            free[rows] = False
            codes[rows] = LEVELS[lvl]
            messages[rows] = what if isinstance(what, str) else what(rows)
    return codes, messages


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


def input_statuses(name: str, hardware_id: str, h: InputHealth, n: int = 1) -> Statuses:
    """Return the statuses of one input topic at ``n`` instants (worst first: out of use, ...).

    The fields of ``h`` are one value for every instant or arrays of one per
    instant (``age_s``: NaN where None, no message yet; ``masked`` and
    ``window`` values likewise); ``topic`` and ``out_what`` are one string.
    """
    topic = h.topic
    last = _column(h.last_value, n, float)
    age = _column(np.nan if h.age_s is None else h.age_s, n, float)
    received = ~np.isnan(age)
    qos = _column(h.qos_problem, n, str)
    has_qos = qos != ''
    reason = _column(h.reason, n, str)
    window = {r: _column(h.window.get(r, 0), n) for r in ('implausible', 'spike')}
    with np.errstate(invalid='ignore'):
        stale = received & (age > h.stale_timeout_s)

    def out_of_use(rows):
        why = np.where(reason[rows] == 'ok', 'recovering', reason[rows]).tolist()
        return [f'{topic} out of use ({w}): {what}' for w, what in zip(why, _at(h.out_what, rows))]

    def frozen(rows):
        return [f'{topic} frozen at {v:.6g} (no change for {s:g} s)'
                for v, s in zip(last[rows].tolist(), _at(h.frozen_s, rows))]

    def implausible(rows):
        return [f'{topic}: {c} implausible value(s) held out, last {v:.6g} (wrong unit?)'
                for c, v in zip(window['implausible'][rows].tolist(), last[rows].tolist())]

    def stamps(rows):
        pairs = zip(_at(h.new_duplicates, rows), _at(h.new_backwards, rows))
        return [f'{topic}: {d} duplicate and {b} out-of-order header stamp(s); samples use '
                'receipt times' for d, b in pairs]

    level, text = _worst_first(n, (
        (_column(h.out_of_use, n, bool), 'error', out_of_use),
        (reason == 'frozen', 'error', frozen),
        (~received & has_qos, 'error',
         lambda rows: [f'no message received on {topic}: {q}' for q in qos[rows].tolist()]),
        (~received, 'error', f'no message received on {topic}'),
        (~np.isfinite(last), 'error',
         lambda rows: [f'last value on {topic} is {v}' for v in last[rows].tolist()]),
        (stale & has_qos, 'stale', lambda rows: [
            f'{topic} stale for {a:.1f} s: {q}'
            for a, q in zip(age[rows].tolist(), qos[rows].tolist())]),
        (stale, 'stale',
         lambda rows: [f'{topic} stale for {a:.1f} s' for a in age[rows].tolist()]),
        ((reason == 'implausible') | (window['implausible'] != 0), 'error', implausible),
        (window['spike'] != 0, 'warn', lambda rows: [
            f'{topic}: {c} spike(s) held out' for c in window['spike'][rows].tolist()]),
        ((_column(h.new_duplicates, n) != 0) | (_column(h.new_backwards, n) != 0), 'warn',
         stamps),
        (has_qos, 'warn', lambda rows: [f'receiving; {q}' for q in qos[rows].tolist()]),
    ), 'ok', 'receiving')
    values = [('topic', topic), ('messages', h.messages), ('bad_values', h.bad_values),
              ('last_value', h.last_value)]
    values += list(h.counters)
    values += [(f'{r}_samples', h.masked.get(r, 0)) for r in COUNTED_REASONS]
    values.append(('age_s', age, received))
    values.append(('qos', h.qos_problem or 'ok') if isinstance(h.qos_problem, str)
                  else ('qos', np.where(has_qos, qos, 'ok')))
    return make_statuses(name, level, text, hardware_id, values, n)


def input_status(name: str, hardware_id: str, h: InputHealth) -> Status:
    """Return the status of one input topic: :func:`input_statuses` at one instant."""
    return input_statuses(name, hardware_id, h, 1).status(0)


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


def observer_statuses(name: str, hardware_id: str, h: ObserverHealth, n: int = 1) -> Statuses:
    """Return the observer's statuses at ``n`` instants: estimating, warm-up, sensors out, ...

    The fields of ``h`` are one value for every instant or arrays of one per instant.
    """
    def errors(rows):
        return [f'{e} callback error(s), last: {x}'
                for e, x in zip(_at(h.errors, rows), _at(h.last_error, rows))]

    def losses(rows):
        pairs = zip(_at(h.lost_messages, rows), _at(h.late_messages, rows))
        return [f'{lost} input message(s) lost, {late} late: estimates may differ from the '
                'offline review' for lost, late in pairs]

    def sensors_out(rows):
        return [f'estimating with annulus sensor(s) {s} out of use: segments {m} monitored '
                'as one' for s, m in zip(_at(h.sensors_out_text, rows),
                                         _at(h.merged_text, rows))]

    level, text = _worst_first(n, (
        (_column(h.errors, n) != 0, 'error', errors),
        ((_column(h.lost_messages, n) != 0) | (_column(h.late_messages, n) != 0), 'warn',
         losses),
        (_column(h.sensor_1_out, n, bool), 'error',
         'annulus sensor 1 out of use: the bit and annulus segment 1 cannot be told apart, '
         'estimates invalid'),
        (_column(h.sensors_out_text, n, str) != '', 'warn', sensors_out),
        (_column(h.samples, n) == 0, 'warn', 'no sample formed yet'),
        (~_column(h.valid_now, n, bool), 'warn',
         'estimates invalid (warm-up, pumps off or bad input)'),
    ), 'ok', 'estimating')
    return make_statuses(name, level, text, hardware_id, h.values, n)


def observer_status(name: str, hardware_id: str, h: ObserverHealth) -> Status:
    """Return the observer's status: :func:`observer_statuses` at one instant."""
    return observer_statuses(name, hardware_id, h, 1).status(0)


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


def baseline_statuses(name: str, hardware_id: str, level, text, baseline, learning,
                      baseline_file: str = '', n: int = 1) -> Statuses:
    """Return the detector's baseline statuses at ``n`` instants.

    ``level`` and ``text`` are those of
    :meth:`packoff_monitor.core.session.DetectorSession.baseline_status` (or the
    review's own words for its interval), one for every instant or one per
    instant, as ``learning``; ``baseline`` the
    :class:`~packoff_monitor.core.baseline.Baseline` in use, or None.
    """
    b = baseline
    return make_statuses(name, level, text, hardware_id, [
        ('h_d', None if b is None else float(b.h_d)),
        ('h_i', None if b is None else float(b.h_i)),
        ('samples', None if b is None else int(b.n_samples)),
        ('interval_s', None if b is None else f'{b.start_s:g}-{b.end_s:g}'),
        ('learning', np.asarray(learning, bool) if np.ndim(learning) else bool(learning)),
        ('baseline_file', baseline_file or '')], n)


def baseline_status(name: str, hardware_id: str, level: str, text: str, baseline,
                    learning: bool, baseline_file: str = '') -> Status:
    """Return the detector's baseline status: :func:`baseline_statuses` at one instant."""
    return baseline_statuses(name, hardware_id, level, text, baseline, learning,
                             baseline_file, 1).status(0)


def estimates_statuses(name: str, hardware_id: str, level, text, *, rate_hz, expected_rate_hz,
                       age_s, estimates, invalid, time_s, n: int = 1) -> Statuses:
    """Return the detector's statuses of its input stream (rate, freshness, counts).

    Each value one for every instant or an array of one per instant.
    """
    return make_statuses(name, level, text, hardware_id, [
        ('rate_hz', rate_hz), ('expected_rate_hz', expected_rate_hz), ('age_s', age_s),
        ('estimates', estimates), ('invalid', invalid), ('time_s', time_s)], n)


def estimates_status(name: str, hardware_id: str, level: str, text: str, *, rate_hz: float,
                     expected_rate_hz: float, age_s, estimates: int, invalid: int,
                     time_s) -> Status:
    """Return the detector's status of its input stream: :func:`estimates_statuses`, once."""
    return estimates_statuses(name, hardware_id, level, text, rate_hz=rate_hz,
                              expected_rate_hz=expected_rate_hz, age_s=age_s,
                              estimates=estimates, invalid=invalid, time_s=time_s,
                              n=1).status(0)


def _sensors_rule(well, sensors_out: int) -> tuple:
    """Level and text of the annulus sensors in use for one ``sensors_out`` mask."""
    from packoff_monitor.core.screen import merged_groups, sensors_text

    if sensors_out & 1:
        return 'error', ('annulus sensor 1 out of use: diagnosis suspended '
                         "(the observer's estimates are invalid)")
    if sensors_out:
        groups = [g for g in merged_groups(well.n_annulus, sensors_out) if len(g) > 1]
        segs = well.segments
        return 'warn', (f'annulus sensor(s) {sensors_text(sensors_out)} out of use: monitoring '
                        + ', '.join(f'segments {g[0]}-{g[-1]} ({segs[g[0] - 1].bottom_m:.0f}-'
                                    f'{segs[g[-1] - 1].top_m:.0f} m)' for g in groups)
                        + ' as one')
    return 'ok', 'all annulus sensors in use'


def sensors_statuses(name: str, hardware_id: str, well, sensors_out, n: int = 1) -> Statuses:
    """Return the detector's statuses of the annulus sensors in use and what it monitors.

    ``sensors_out``: the mask, one for every instant or an int array of one
    per instant (its few distinct masks are worded once each).
    """
    from packoff_monitor.core.screen import sensors_text

    masks, inv = np.unique(_column(sensors_out, n, np.int64), return_inverse=True)
    inv = inv.reshape(-1)
    rules = [_sensors_rule(well, int(m)) for m in masks.tolist()]
    level = np.array([LEVELS[lvl] for lvl, _ in rules], np.int8)[inv]
    text = np.array([t for _, t in rules], dtype=object)[inv]
    out = np.array([sensors_text(m) for m in masks.tolist()], dtype=object)[inv]
    return make_statuses(name, level, text, hardware_id, [('annulus_sensors_out', out)], n)


def sensors_status(name: str, hardware_id: str, well, sensors_out: int) -> Status:
    """Return the detector's status of the annulus sensors: :func:`sensors_statuses`, once."""
    return sensors_statuses(name, hardware_id, well, sensors_out, 1).status(0)


def flow_range_statuses(name: str, hardware_id: str, model, flow_m3_s, outside_s,
                        n: int = 1) -> Statuses:
    """Return the detector's statuses of the pump flow against the calibrated range.

    WARN while the flow lies outside the calibration sweep
    (:meth:`~packoff_monitor.core.hydraulics.HydraulicsModel.outside_flow_range`):
    the friction's flow dependence is extrapolated there. It is not an
    incident by itself: μ0 is re-referenced after the change within the
    calibration's spread (docs/method.md §5). ``flow_m3_s`` (None or NaN: no
    flow yet) and ``outside_s``, the time spent outside since the start, s:
    one for every instant or one per instant.
    """
    lo, hi = model.flow_range_m3_s
    q = _column(np.nan if flow_m3_s is None else flow_m3_s, n, float)
    finite = np.isfinite(q)
    outside = np.zeros(n, bool)
    outside[finite] = model.outside_flow_range(q[finite])

    span = flow_range_text((lo, hi))

    def out_of_range(rows):
        return [f'pump flow {l_min(x):.0f} L/min {"above" if x > hi else "below"} the '
                f'calibrated range {span}: the friction is '
                'extrapolated there (not an incident by itself); calibrate over this rate'
                for x in q[rows].tolist()]

    def within(rows):
        return [f'pump flow {l_min(x):.0f} L/min within the calibrated range {span}'
                for x in q[rows].tolist()]

    level, text = _worst_first(n, (
        (not math.isfinite(lo), 'warn', 'the calibration holds no flow levels: the flow '
         'dependence of the friction is not known'),
        (~finite, 'ok', 'no pump flow yet'),
        (outside, 'warn', out_of_range),
        (True, 'ok', within),
    ), 'ok', '')
    return make_statuses(name, level, text, hardware_id, [
        ('flow_l_min', l_min(q)),
        ('calibrated_min_l_min', l_min(lo)), ('calibrated_max_l_min', l_min(hi)),
        ('outside_s', np.asarray(outside_s, float) if np.ndim(outside_s)
         else float(outside_s))], n)


def flow_range_status(name: str, hardware_id: str, model, flow_m3_s, outside_s: float) -> Status:
    """Return the detector's status of the pump flow: :func:`flow_range_statuses`, once."""
    return flow_range_statuses(name, hardware_id, model, flow_m3_s, outside_s, 1).status(0)
