"""Rosbag2 (MCAP) reading and writing with ``rosbags``; the only module that imports it.

Bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap`` file) as
``ros2 bag record -s mcap`` writes them, readable by ``ros2 bag play`` on a
rig computer. Topic names in bags are absolute (``/rig/pump_pressure``).

Reading is the cost of a review (PLATFORM.md: deserialising each message
is ~3x slower than iterating raw ones), so the fixed-layout rig messages
(``sensor_msgs/FluidPressure``, ``std_msgs/Float64``) are decoded in bulk
from their CDR bytes with numpy; anything else goes through the typestore.
:func:`decode_values` is tested against the typestore's own deserialiser.

Sampling (SPEC.md): sample ``k`` is at ``start_ns + k * period_ns`` where
``start_ns`` is the log time of the bag's first message; each channel's
value is the latest one logged at or before that time (zero-order hold),
NaN before its first message.
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
from packoff_monitor.errors import BagError
from packoff_monitor.rig import channels, FLOAT64, FLUID_PRESSURE, RigSeries
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import get_typestore, Stores

#: The Jazzy typestore, shared by every reader and writer here.
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)

_FLUSH_MESSAGES = 200_000

_NO_TIME = QosTime(sec=0, nsec=0)
#: Reliable + transient local, depth 1: how the alarm topics are offered (SPEC.md).
LATCHED_QOS = Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
                  durability=QosDurability.TRANSIENT_LOCAL, deadline=_NO_TIME,
                  lifespan=_NO_TIME, liveliness=QosLiveliness.AUTOMATIC,
                  liveliness_lease_duration=_NO_TIME, avoid_ros_namespace_conventions=False)


def absolute(topic: str) -> str:
    """Resolve a relative topic name against the root namespace."""
    return topic if topic.startswith('/') else '/' + topic


class BagWriter:
    """Write a rosbag2 MCAP bag (zstd chunk compression), one connection per topic.

    Use as a context manager::

        with BagWriter(path) as bag:
            bag.add_connection('/rig/pump_flow', 'std_msgs/msg/Float64')
            bag.write('/rig/pump_flow', t_ns, msg)       # a typestore message
            bag.write_raw('/rig/pump_flow', t_ns, cdr)   # or its CDR bytes
    """

    def __init__(self, path, *, compress: bool = True):
        """Prepare a bag at ``path`` (a directory that must not exist yet)."""
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path}: output bag already exists')
        self._writer = Writer(self.path, version=8, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._connections = {}

    def __enter__(self) -> 'BagWriter':
        """Open the bag."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer.open()
        return self

    def __exit__(self, *exc) -> None:
        """Close the bag (writes metadata.yaml)."""
        self._writer.close()

    def add_connection(self, topic: str, msgtype: str, *, latched: bool = False) -> None:
        """Declare ``topic`` of ``msgtype``; ``latched`` records transient-local QoS."""
        qos = (LATCHED_QOS,) if latched else ()
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=TYPESTORE, offered_qos_profiles=qos)

    def write(self, topic: str, t_ns: int, msg) -> None:
        """Serialise and write one typestore message at log time ``t_ns``."""
        conn = self._connections[topic]
        self._writer.write(conn, int(t_ns), TYPESTORE.serialize_cdr(msg, conn.msgtype))

    def write_raw(self, topic: str, t_ns: int, data: bytes) -> None:
        """Write one message's CDR bytes at log time ``t_ns``."""
        self._writer.write(self._connections[topic], int(t_ns), data)


# --------------------------------------------------------------------------- encoding

def _header_bytes(sec: np.ndarray, nsec: np.ndarray, frame_id: str) -> np.ndarray:
    """CDR bytes of std_msgs/Header after the encapsulation, shape (n, k)."""
    fid = frame_id.encode() + b'\0'
    n = len(sec)
    head = np.zeros((n, 12 + len(fid)), dtype=np.uint8)
    head[:, 0:4] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
    head[:, 4:8] = nsec.astype('<u4').view(np.uint8).reshape(n, 4)
    head[:, 8:12] = np.frombuffer(np.uint32(len(fid)).astype('<u4').tobytes(), np.uint8)
    head[:, 12:] = np.frombuffer(fid, np.uint8)
    return head


def encode_values(msgtype: str, stamp_ns: np.ndarray, values: np.ndarray, *,
                  frame_id: str = '') -> list:
    """CDR-encode many FluidPressure or Float64 messages at once.

    Parameters
    ----------
    msgtype : str
        ``sensor_msgs/msg/FluidPressure`` or ``std_msgs/msg/Float64``.
    stamp_ns : ndarray of int, shape (n,)
        Header stamps (ns since the epoch); unused for Float64.
    values : ndarray of float, shape (n,)
        ``fluid_pressure`` (Pa) or ``data``.
    frame_id : str
        Header frame id (FluidPressure).

    Returns
    -------
    list of bytes
        One little-endian CDR message each, as ``TYPESTORE.serialize_cdr`` gives.
    """
    values = np.ascontiguousarray(values, dtype='<f8')
    n = len(values)
    if msgtype == FLOAT64:
        body = np.zeros((n, 12), dtype=np.uint8)
        body[:, 1] = 1  # CDR_LE encapsulation
        body[:, 4:12] = values.view(np.uint8).reshape(n, 8)
    elif msgtype == FLUID_PRESSURE:
        stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
        head = _header_bytes(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000, frame_id)
        end = 4 + head.shape[1]
        pad = (-(end - 4)) % 8
        start = end + pad
        body = np.zeros((n, start + 16), dtype=np.uint8)
        body[:, 1] = 1
        body[:, 4:end] = head
        body[:, start:start + 8] = values.view(np.uint8).reshape(n, 8)
        # variance stays 0.0 (unknown), bytes start+8:start+16
    else:
        raise ValueError(f'bulk encoding not supported for {msgtype}')
    return [row.tobytes() for row in body]


def decode_values(msgtype: str, raws: list) -> np.ndarray:
    """Decode the value of many FluidPressure or Float64 CDR messages at once.

    Returns the ``fluid_pressure`` (Pa) or ``data`` fields, shape (n,). Big-
    endian messages (rare) fall back to the typestore deserialiser.
    """
    n = len(raws)
    if n == 0:
        return np.zeros(0)
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    offsets = np.zeros(n, dtype=np.int64)
    np.cumsum(lengths[:-1], out=offsets[1:])
    buf = np.frombuffer(b''.join(raws), dtype=np.uint8)
    little = buf[offsets + 1] == 1
    if msgtype == FLOAT64:
        at = offsets + 4
    elif msgtype == FLUID_PRESSURE:
        strlen = _gather(buf, offsets + 12, 4).view('<u4').ravel().astype(np.int64)
        end = 16 + strlen
        at = offsets + end + ((-(end - 4)) % 8)
    else:
        raise ValueError(f'bulk decoding not supported for {msgtype}')
    if np.any(at + 8 > offsets + lengths):
        raise BagError(f'{msgtype}: message too short for its type')
    out = _gather(buf, at, 8).view('<f8').ravel().copy()
    if not np.all(little):
        field = 'data' if msgtype == FLOAT64 else 'fluid_pressure'
        for k in np.flatnonzero(~little):
            out[k] = getattr(TYPESTORE.deserialize_cdr(raws[k], msgtype), field)
    return out


def _gather(buf: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """Bytes ``buf[s:s+width]`` for each start, shape (n, width), contiguous."""
    return np.ascontiguousarray(buf[starts[:, None] + np.arange(width)])


def write_rig_bag(path, series: RigSeries, *, frame_id: str = '', extra=None,
                  compress: bool = True) -> Path:
    """Write the rig channels of ``series`` as a bag, log time = header stamp = sample time.

    Parameters
    ----------
    path : path-like
        The bag directory to create.
    series : RigSeries
        Samples; NaN values are written as they are (a sensor that lies).
    frame_id : str
        Header frame id for the pressure messages.
    extra : callable or None
        ``extra(bag: BagWriter)`` is called before closing, to add further
        topics (e.g. the simulator's ground truth).
    compress : bool
        zstd chunk compression (PLATFORM.md: ~3x smaller).
    """
    chans = channels(series.n_annulus)
    stamp_ns = series.start_ns + np.round(np.asarray(series.t_s) * 1e9).astype(np.int64)
    encoded = [encode_values(c.msgtype, stamp_ns, series.matrix[:, j], frame_id=frame_id)
               for j, c in enumerate(chans)]
    with BagWriter(path, compress=compress) as bag:
        for c in chans:
            bag.add_connection(absolute(c.topic), c.msgtype)
        topics = [absolute(c.topic) for c in chans]
        for k, t_ns in enumerate(stamp_ns.tolist()):
            for j, topic in enumerate(topics):
                bag.write_raw(topic, t_ns, encoded[j][k])
        if extra is not None:
            extra(bag)
    return Path(path)


# --------------------------------------------------------------------------- reading

def _open_reader(path) -> Reader:
    """Open a bag, turning every rosbags failure into a one-line BagError."""
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: bag not found')
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # noqa: B902 (rosbags raises several types)
        raise BagError(f'{p}: cannot open bag ({_one_line(exc)})') from None
    return reader


def _one_line(exc: Exception) -> str:
    """First line of an exception's text."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def bag_topics(path) -> dict:
    """Topics of a bag and their message types."""
    reader = _open_reader(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def bag_start_ns(path) -> int:
    """Log time of a bag's first message (ns)."""
    reader = _open_reader(path)
    try:
        return int(reader.start_time)
    finally:
        reader.close()


def _start_and_count(path, topics) -> tuple:
    """First log time of a bag (ns) and how many messages ``topics`` hold."""
    reader = _open_reader(path)
    try:
        count = sum(c.msgcount for c in reader.connections if c.topic in topics)
        return int(reader.start_time), count
    finally:
        reader.close()


def iter_raw(path, topics=None) -> Iterator[tuple]:
    """Yield ``(topic, msgtype, log_time_ns, cdr_bytes)`` in log-time order.

    ``topics`` restricts to those (absolute) names. A bag that breaks off
    part-way raises :class:`BagError` saying after which log time.
    """
    reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        last = None
        try:
            for conn, t_ns, raw in reader.messages(connections=conns):
                last = t_ns
                yield conn.topic, conn.msgtype, t_ns, raw
        except Exception as exc:  # noqa: B902 (corrupt storage raises several types)
            where = f'after log time {last} ns' if last is not None else 'at the start'
            raise BagError(f'{path}: bag is damaged {where} ({_one_line(exc)})') from None
    finally:
        reader.close()


@dataclass(frozen=True)
class ChannelData:
    """The raw time series of one channel as logged."""

    log_time_ns: np.ndarray
    values: np.ndarray


def read_channels(path, topic_types: Mapping[str, str], *,
                  stop_on_damage: bool = False, progress=None) -> tuple:
    """Read the values of the given topics from a bag, decoded in bulk.

    Parameters
    ----------
    path : path-like
        The bag.
    topic_types : mapping
        Absolute topic name -> expected message type.
    stop_on_damage : bool
        If the bag breaks off part-way, return what was read before the
        damage instead of raising.
    progress : callable or None
        Called now and then with the fraction (0-1) of messages read.

    Returns
    -------
    data : dict
        topic -> :class:`ChannelData`.
    start_ns : int
        The bag's first log time (any topic).
    damage : str or None
        The one-line damage message when ``stop_on_damage`` kept a partial read.
    """
    present = bag_topics(path)
    for topic, msgtype in topic_types.items():
        if topic not in present:
            raise BagError(f'{path}: topic {topic} is not in the bag')
        if present[topic] != msgtype:
            raise BagError(f'{path}: topic {topic} has type {present[topic]}, '
                           f'expected {msgtype}')
    start_ns, total = _start_and_count(path, topic_types)
    times = {t: [] for t in topic_types}
    raws = {t: [] for t in topic_types}
    chunks_t = {t: [] for t in topic_types}
    chunks_v = {t: [] for t in topic_types}
    count = 0

    def flush():
        for t in topic_types:
            if raws[t]:
                chunks_v[t].append(decode_values(topic_types[t], raws[t]))
                chunks_t[t].append(np.asarray(times[t], dtype=np.int64))
                raws[t].clear()
                times[t].clear()

    damage = None
    try:
        for topic, _, t_ns, raw in iter_raw(path, set(topic_types)):
            times[topic].append(t_ns)
            raws[topic].append(raw)
            count += 1
            if count % _FLUSH_MESSAGES == 0:
                flush()
                if progress is not None:
                    progress(count / max(total, 1))
    except BagError as exc:
        if not stop_on_damage:
            raise
        damage = str(exc)
    flush()
    if progress is not None:
        progress(1.0)
    data = {}
    for t in topic_types:
        tt = np.concatenate(chunks_t[t]) if chunks_t[t] else np.zeros(0, np.int64)
        vv = np.concatenate(chunks_v[t]) if chunks_v[t] else np.zeros(0)
        data[t] = ChannelData(tt, vv)
    return data, start_ns, damage


def zero_order_hold(data: ChannelData, grid_ns: np.ndarray) -> np.ndarray:
    """Latest value logged at or before each grid time; NaN before the first."""
    idx = np.searchsorted(data.log_time_ns, grid_ns, side='right') - 1
    out = np.full(len(grid_ns), np.nan)
    ok = idx >= 0
    out[ok] = data.values[idx[ok]]
    return out


@dataclass(frozen=True)
class BagSeries:
    """A bag's rig channels sampled on the pipeline's grid."""

    series: RigSeries
    damage: str | None   # None, or where a damaged bag stopped


def read_rig_series(path, n_annulus: int, *, sample_rate_hz: float = 10.0,
                    remap: Mapping[str, str] | None = None,
                    stop_on_damage: bool = False, progress=None) -> RigSeries | BagSeries:
    """Sample a bag's rig channels by zero-order hold (SPEC.md, "Sampling").

    Parameters
    ----------
    path : path-like
        The bag.
    n_annulus : int
        N_a, from the well file.
    sample_rate_hz : float
        The pipeline's rate.
    remap : mapping or None
        Default topic (relative or absolute) -> the bag's topic name.
    stop_on_damage : bool
        Return a :class:`BagSeries` that holds what was read up to the damage
        of a truncated bag, instead of raising :class:`BagError`.
    progress : callable or None
        See :func:`read_channels`.

    Returns
    -------
    RigSeries
        (or :class:`BagSeries` when ``stop_on_damage``). ``t_s`` counts from
        the bag's first message; the grid ends at the last log time of the
        rig channels.
    """
    if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ValueError('sample_rate_hz must be > 0')
    remap = {absolute(k): absolute(v) for k, v in (remap or {}).items()}
    chans = channels(n_annulus)
    topics = [remap.get(absolute(c.topic), absolute(c.topic)) for c in chans]
    data, start_ns, damage = read_channels(
        path, {t: c.msgtype for t, c in zip(topics, chans)}, stop_on_damage=stop_on_damage,
        progress=progress)
    for t in topics:
        if len(data[t].log_time_ns) == 0:
            raise BagError(f'{path}: topic {t} has no messages')
    end_ns = max(int(data[t].log_time_ns[-1]) for t in topics)
    period_ns = int(round(1e9 / sample_rate_hz))
    n = (end_ns - start_ns) // period_ns + 1
    grid_ns = start_ns + np.arange(n, dtype=np.int64) * period_ns
    matrix = np.column_stack([zero_order_hold(data[t], grid_ns) for t in topics])
    series = RigSeries(t_s=(grid_ns - start_ns) * 1e-9, matrix=matrix, start_ns=start_ns)
    if stop_on_damage:
        return BagSeries(series, damage)
    return series


# --------------------------------------------------------------------------- outputs

FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'


def multiarray_prefix(labels) -> bytes:
    """CDR bytes of a Float64MultiArray up to its data, for labels given as one dimension.

    ``layout.dim[0].label`` is the labels comma-separated (SPEC.md); the
    message is ``prefix + values.astype('<f8').tobytes()``; tested against the
    typestore's serialiser.
    """
    types = TYPESTORE.types
    n = len(labels)
    dim = types['std_msgs/msg/MultiArrayDimension'](label=','.join(labels), size=n, stride=n)
    layout = types['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
    probe = types[FLOAT64_MULTI_ARRAY](layout=layout, data=np.zeros(n, dtype=np.float64))
    raw = bytes(TYPESTORE.serialize_cdr(probe, FLOAT64_MULTI_ARRAY))
    return raw[:len(raw) - 8 * n]


def diagnostic_array(stamp_ns: int, statuses) -> object:
    """A typestore DiagnosticArray from :class:`packoff_monitor.alarm.Status` records."""
    types = TYPESTORE.types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    header = types['std_msgs/msg/Header'](
        stamp=types['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec), frame_id='')
    kv = types['diagnostic_msgs/msg/KeyValue']
    status = [types['diagnostic_msgs/msg/DiagnosticStatus'](
        level=int(s.level), name=s.name, message=s.message, hardware_id=s.hardware_id,
        values=[kv(key=k, value=v) for k, v in s.values]) for s in statuses]
    return types[DIAGNOSTIC_ARRAY](header=header, status=status)


def write_diagnosis_bag(path, *, start_ns: int, t_s, labels, values, magnitude,
                        alarms, locations, diagnostics, compress: bool = True) -> Path:
    """Write the output topics of a review as a rosbag2 MCAP bag (SPEC.md, "Output topics").

    Parameters
    ----------
    path : path-like
        Bag directory to create.
    start_ns : int
        Absolute time of ``t_s = 0``, ns.
    t_s : ndarray, shape (n,)
        Sample times of the estimates, s.
    labels : sequence of str
        Estimate labels.
    values : ndarray, shape (n, len(labels))
        ``packoff/estimates``.
    magnitude : (t_s array, values array)
        ``packoff/magnitude`` samples, s and Pa.
    alarms, locations : list of (t_s, Status)
        ``packoff/alarm`` and ``packoff/location`` messages (on change and at 1 Hz).
    diagnostics : list of (t_s, list of Status)
        ``/diagnostics`` messages.
    """
    stamps = start_ns + np.round(np.asarray(t_s) * 1e9).astype(np.int64)
    prefix = multiarray_prefix(labels)
    vals = np.ascontiguousarray(values, dtype='<f8')
    mag_t, mag_v = magnitude
    mag_ns = start_ns + np.round(np.asarray(mag_t) * 1e9).astype(np.int64)
    mag_raw = encode_values(FLOAT64, mag_ns, np.asarray(mag_v, dtype=float))
    streams = [
        ('/packoff/estimates', stamps.tolist(), (prefix + row.tobytes() for row in vals)),
        ('/packoff/magnitude', mag_ns.tolist(), iter(mag_raw)),
    ]
    with BagWriter(path, compress=compress) as bag:
        bag.add_connection('/packoff/estimates', FLOAT64_MULTI_ARRAY)
        bag.add_connection('/packoff/alarm', DIAGNOSTIC_ARRAY, latched=True)
        bag.add_connection('/packoff/location', DIAGNOSTIC_ARRAY, latched=True)
        bag.add_connection('/packoff/magnitude', FLOAT64)
        bag.add_connection('/diagnostics', DIAGNOSTIC_ARRAY)
        for topic, times, raws in streams:
            for t_ns, raw in zip(times, raws):
                bag.write_raw(topic, t_ns, raw)
        for topic, items in (('/packoff/alarm', alarms), ('/packoff/location', locations)):
            for t, status in items:
                t_ns = start_ns + int(round(t * 1e9))
                bag.write(topic, t_ns, diagnostic_array(t_ns, [status]))
        for t, statuses in diagnostics:
            t_ns = start_ns + int(round(t * 1e9))
            bag.write('/diagnostics', t_ns, diagnostic_array(t_ns, statuses))
    return Path(path)
