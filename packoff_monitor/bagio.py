"""Rosbag2 (MCAP) reading and writing with ``rosbags``; the only module that imports it.

Bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap`` file) as
``ros2 bag record -s mcap`` writes them, readable by ``ros2 bag play`` on a
rig computer. Topic names in bags are absolute (``/rig/pump_pressure``).

Reading is the cost of a review (PLATFORM.md: deserialising each message
is ~3x slower than iterating raw ones), so the fixed-layout rig messages
(``sensor_msgs/FluidPressure``, ``std_msgs/Float64``) are decoded in bulk
from their CDR bytes with numpy; anything else goes through the typestore.
:func:`decode_values` is tested against the typestore's own deserialiser.

Sampling (docs/interface.md): sample ``k`` is at ``start_ns + k * period_ns`` where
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
#: Reliable + transient local, depth 1: how the alarm topics are offered (docs/interface.md).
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
                  compress: bool = True, header_stamps_ns=None) -> Path:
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
    header_stamps_ns : dict of int to ndarray, or None
        Header stamps (ns, one per sample) of some channels (by column) in
        place of the sample times: a driver that repeats or reorders its
        stamps. Log times stay the sample times.
    """
    chans = channels(series.n_annulus)
    stamp_ns = series.start_ns + np.round(np.asarray(series.t_s) * 1e9).astype(np.int64)
    headers = header_stamps_ns or {}
    encoded = [encode_values(c.msgtype, headers.get(j, stamp_ns), series.matrix[:, j],
                             frame_id=frame_id)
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


class _NoIndex(Exception):
    """The MCAP file cannot be read through its index (the caller falls back)."""


_MCAP_MAGIC = b'\x89MCAP0\r\n'
_FOOTER_LEN = 1 + 8 + 20


def _zstd_decompress(data: bytes) -> bytes:
    """Decompress one zstd frame with the module rosbags itself uses."""
    try:
        from compression import zstd  # Python >= 3.14
    except ImportError:
        from backports import zstd
    return zstd.decompress(data)


def _mcap_string(buf, pos: int) -> tuple:
    """Read an MCAP string at ``pos``; return (text, next position)."""
    n = int.from_bytes(buf[pos:pos + 4], 'little')
    return bytes(buf[pos + 4:pos + 4 + n]).decode(), pos + 4 + n


def _mcap_summary(buf) -> tuple:
    """Channels (id -> topic) and chunk indexes of an MCAP file, from its summary section."""
    size = len(buf)
    if size < 8 + _FOOTER_LEN + 8 or bytes(buf[:8]) != _MCAP_MAGIC \
            or bytes(buf[size - 8:]) != _MCAP_MAGIC:
        raise _NoIndex('no footer')
    foot = size - 8 - _FOOTER_LEN
    if buf[foot] != 0x02:
        raise _NoIndex('no footer record')
    summary_start = int.from_bytes(buf[foot + 9:foot + 17], 'little')
    if summary_start == 0:
        raise _NoIndex('no summary section')
    channels, chunks = {}, []
    pos = summary_start
    while pos < foot:
        op = buf[pos]
        length = int.from_bytes(buf[pos + 1:pos + 9], 'little')
        body = pos + 9
        if op == 0x04:
            cid = int.from_bytes(buf[body:body + 2], 'little')
            topic, _ = _mcap_string(buf, body + 4)
            channels[cid] = topic
        elif op == 0x08:
            start_off = int.from_bytes(buf[body + 16:body + 24], 'little')
            map_len = int.from_bytes(buf[body + 32:body + 36], 'little')
            idx = {}
            for k in range(body + 36, body + 36 + map_len, 10):
                idx[int.from_bytes(buf[k:k + 2], 'little')] = \
                    int.from_bytes(buf[k + 2:k + 10], 'little')
            chunks.append((start_off, idx))
        pos = body + length
    chunks.sort()
    return channels, chunks


def _gather_values(buf: np.ndarray, data_at: np.ndarray, msgtype: str) -> np.ndarray:
    """Values of fixed-layout CDR messages whose data start at ``data_at`` in ``buf``."""
    if msgtype == FLOAT64:
        at = data_at + 4
    else:
        strlen = _gather(buf, data_at + 12, 4).view('<u4').ravel().astype(np.int64)
        end = 16 + strlen
        at = data_at + end + ((-(end - 4)) % 8)
    if len(at) and (at.max() + 8 > len(buf) or np.any(buf[data_at + 1] != 1)):
        raise _NoIndex('unexpected message layout')
    return _gather(buf, at, 8).view('<f8').ravel().copy()


def _read_mcap_indexed(mcap_path: Path, topic_types: Mapping[str, str], progress) -> dict:
    """Read the values of ``topic_types`` from one MCAP file through its message index.

    The chunk index in the summary section names, per chunk, where each
    channel's message index lies; a message index lists (log time, offset)
    pairs, so the values are gathered from each decompressed chunk with
    numpy and no per-message Python. Raises :class:`_NoIndex` when the file
    has no usable index (the caller then iterates with rosbags).
    """
    import mmap
    with open(mcap_path, 'rb') as fh:
        try:
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError:
            raise _NoIndex('empty file') from None
    try:
        buf = memoryview(mm)
        channels, chunks = _mcap_summary(buf)
        want = {cid: t for cid, t in channels.items() if t in topic_types}
        times = {t: [] for t in topic_types}
        values = {t: [] for t in topic_types}
        for n_done, (start, idx) in enumerate(chunks):
            cids = [c for c in idx if c in want]
            if not cids:
                continue
            if buf[start] != 0x06:
                raise _NoIndex('chunk index points at no chunk')
            body = start + 9
            uncompressed = int.from_bytes(buf[body + 16:body + 24], 'little')
            compression, pos = _mcap_string(buf, body + 28)
            n_rec = int.from_bytes(buf[pos:pos + 8], 'little')
            raw = bytes(buf[pos + 8:pos + 8 + n_rec])
            if compression == 'zstd':
                data = _zstd_decompress(raw)
            elif compression == '':
                data = raw
            else:
                raise _NoIndex(f'chunk compression {compression!r}')
            if len(data) != uncompressed:
                raise _NoIndex('chunk size mismatch')
            chunk = np.frombuffer(data, dtype=np.uint8)
            for cid in cids:
                off = idx[cid]
                if buf[off] != 0x07:
                    raise _NoIndex('message index points at no index')
                n_bytes = int.from_bytes(buf[off + 11:off + 15], 'little')
                pairs = np.frombuffer(bytes(buf[off + 15:off + 15 + n_bytes]), dtype='<u8')
                pairs = pairs.reshape(-1, 2)
                rec_at = pairs[:, 1].astype(np.int64)
                if len(rec_at) and (rec_at.max() + 31 > len(chunk)
                                    or np.any(chunk[rec_at] != 0x05)):
                    raise _NoIndex('message index points at no message')
                topic = want[cid]
                times[topic].append(pairs[:, 0].astype(np.int64))
                values[topic].append(_gather_values(chunk, rec_at + 31, topic_types[topic]))
            if progress is not None and n_done % 20 == 0:
                progress(n_done / max(len(chunks), 1))
        out = {}
        for t in topic_types:
            tt = np.concatenate(times[t]) if times[t] else np.zeros(0, np.int64)
            vv = np.concatenate(values[t]) if values[t] else np.zeros(0)
            if np.any(np.diff(tt) < 0):
                order = np.argsort(tt, kind='stable')
                tt, vv = tt[order], vv[order]
            out[t] = (tt, vv)
        return out
    finally:
        del buf
        mm.close()


def _walk_records(buf, pos: int, end: int, stop_at_message: bool):
    """Yield (opcode, body start, body end) of the MCAP records in ``buf[pos:end]``."""
    while pos + 9 <= end:
        op = buf[pos]
        body = pos + 9
        stop = body + int.from_bytes(buf[pos + 1:body], 'little')
        if stop > end:
            return
        if op == 0x05 and stop_at_message:
            return
        yield op, body, stop
        pos = stop


def _scan_mcap(mcap_path: Path, topic_types: Mapping[str, str]) -> tuple:
    """Read a damaged (e.g. truncated) MCAP file from its start, as far as it is intact.

    Walks the top-level records without the summary section: schemas and
    channels (also those inside chunks), chunks and the message indexes after
    them. A chunk counts only once its message indexes are complete.

    Returns
    -------
    data : dict
        topic -> (log_time_ns, values).
    start_ns : int or None
        The first log time read.
    stopped_ns : int or None
        The last log time of the intact part.
    """
    raw_file = Path(mcap_path).read_bytes()
    buf = memoryview(raw_file)
    if bytes(buf[:8]) != _MCAP_MAGIC:
        raise BagError(f'{mcap_path}: not an MCAP file')
    schemas, channels = {}, {}
    times = {t: [] for t in topic_types}
    values = {t: [] for t in topic_types}
    start_ns = stopped_ns = None
    pending = None   # (decompressed chunk, start, end, {cid: pairs})

    def note_defs(data, a, b, stop_at_message):
        for op, body, stop in _walk_records(data, a, b, stop_at_message):
            if op == 0x03:
                sid = int.from_bytes(data[body:body + 2], 'little')
                schemas[sid], _ = _mcap_string(data, body + 2)
            elif op == 0x04:
                cid = int.from_bytes(data[body:body + 2], 'little')
                sid = int.from_bytes(data[body + 2:body + 4], 'little')
                topic, _ = _mcap_string(data, body + 4)
                channels[cid] = (topic, sid)

    def commit(chunk_info):
        nonlocal start_ns, stopped_ns
        data, t_first, t_last, index = chunk_info
        chunk = np.frombuffer(data, dtype=np.uint8)
        if any(cid not in channels for cid in index):
            note_defs(memoryview(data), 0, len(data), False)
        for cid, pairs in index.items():
            topic, sid = channels.get(cid, (None, None))
            if topic not in topic_types:
                continue
            if schemas.get(sid, topic_types[topic]) != topic_types[topic]:
                raise BagError(f'{mcap_path}: topic {topic} has type {schemas[sid]}, '
                               f'expected {topic_types[topic]}')
            times[topic].append(pairs[:, 0].astype(np.int64))
            values[topic].append(_gather_values(chunk, pairs[:, 1].astype(np.int64) + 31,
                                                topic_types[topic]))
        start_ns = t_first if start_ns is None else min(start_ns, t_first)
        stopped_ns = t_last if stopped_ns is None else max(stopped_ns, t_last)

    for op, body, stop in _walk_records(buf, 8, len(buf), False):
        if op in (0x03, 0x04):
            note_defs(buf, body - 9, stop, False)
        elif op == 0x06:
            if pending is not None:
                commit(pending)
            t_first = int.from_bytes(buf[body:body + 8], 'little')
            t_last = int.from_bytes(buf[body + 8:body + 16], 'little')
            compression, pos = _mcap_string(buf, body + 28)
            n_rec = int.from_bytes(buf[pos:pos + 8], 'little')
            try:
                if compression == 'zstd':
                    data = _zstd_decompress(bytes(buf[pos + 8:pos + 8 + n_rec]))
                elif compression == '':
                    data = bytes(buf[pos + 8:pos + 8 + n_rec])
                else:
                    break
            except Exception:  # noqa: B902 (a damaged frame raises the codec's own error)
                pending = None
                break
            note_defs(memoryview(data), 0, len(data), True)
            pending = (data, t_first, t_last, {})
        elif op == 0x07 and pending is not None:
            cid = int.from_bytes(buf[body:body + 2], 'little')
            n_bytes = int.from_bytes(buf[body + 2:body + 6], 'little')
            pending[3][cid] = np.frombuffer(bytes(buf[body + 6:body + 6 + n_bytes]),
                                            dtype='<u8').reshape(-1, 2)
        elif op in (0x0F, 0x02):
            break
    else:
        # The walk ended on an incomplete record: the last chunk's indexes may be cut.
        pending = None
    if pending is not None:
        commit(pending)
    out = {}
    for t in topic_types:
        tt = np.concatenate(times[t]) if times[t] else np.zeros(0, np.int64)
        vv = np.concatenate(values[t]) if values[t] else np.zeros(0)
        order = np.argsort(tt, kind='stable')
        out[t] = (tt[order], vv[order])
    return out, start_ns, stopped_ns


def _fast_read(path: Path, topic_types: Mapping[str, str], progress):
    """Bulk read of the fixed-layout rig topics of an MCAP bag; None if not possible."""
    if any(m not in (FLOAT64, FLUID_PRESSURE) for m in topic_types.values()):
        return None
    files = sorted(path.glob('*.mcap')) if path.is_dir() else []
    if not files:
        return None
    parts = []
    try:
        for f in files:
            parts.append(_read_mcap_indexed(f, topic_types, progress))
    except (_NoIndex, OSError, ValueError, IndexError):
        return None
    data = {}
    for t in topic_types:
        tt = np.concatenate([p[t][0] for p in parts])
        vv = np.concatenate([p[t][1] for p in parts])
        if len(parts) > 1 and np.any(np.diff(tt) < 0):
            order = np.argsort(tt, kind='stable')
            tt, vv = tt[order], vv[order]
        data[t] = ChannelData(tt, vv)
    return data


def _read_damaged(path: Path, topic_types: Mapping[str, str]) -> tuple:
    """Recover what a bag that rosbags cannot open holds, up to its damage."""
    files = sorted(path.glob('*.mcap')) if path.is_dir() else (
        [path] if path.suffix == '.mcap' else [])
    if not files:
        raise BagError(f'{path}: cannot open bag, and it holds no MCAP file to recover')
    parts, starts, stops = [], [], []
    for f in files:
        data, start_ns, stopped_ns = _scan_mcap(f, topic_types)
        parts.append(data)
        if start_ns is not None:
            starts.append(start_ns)
            stops.append(stopped_ns)
    if not starts:
        raise BagError(f'{path}: bag is damaged before its first complete chunk')
    data = {}
    for t in topic_types:
        tt = np.concatenate([p[t][0] for p in parts])
        vv = np.concatenate([p[t][1] for p in parts])
        if len(tt) == 0:
            raise BagError(f'{path}: topic {t} is not in the intact part of the bag')
        data[t] = ChannelData(tt, vv)
    start_ns = min(starts)
    damage = (f'{path}: bag is damaged (truncated or corrupt); read up to log time '
              f'{(max(stops) - start_ns) * 1e-9:.1f} s')
    return data, start_ns, damage


def read_channels(path, topic_types: Mapping[str, str], *,
                  stop_on_damage: bool = False, progress=None, fast: bool = True) -> tuple:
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
    fast : bool
        Read an intact, indexed MCAP bag through its message index (no
        per-message work); otherwise, or if that is not possible (a truncated
        file, a writer that leaves out the index), iterate with rosbags.

    Returns
    -------
    data : dict
        topic -> :class:`ChannelData`.
    start_ns : int
        The bag's first log time (any topic).
    damage : str or None
        The one-line damage message when ``stop_on_damage`` kept a partial read.
    """
    try:
        present = bag_topics(path)
    except BagError:
        if not stop_on_damage or not Path(path).exists():
            raise
        return _read_damaged(Path(path), topic_types)
    for topic, msgtype in topic_types.items():
        if topic not in present:
            raise BagError(f'{path}: topic {topic} is not in the bag')
        if present[topic] != msgtype:
            raise BagError(f'{path}: topic {topic} has type {present[topic]}, '
                           f'expected {msgtype}')
    start_ns, total = _start_and_count(path, topic_types)
    if fast:
        data = _fast_read(Path(path), topic_types, progress)
        if data is not None and sum(len(d.log_time_ns) for d in data.values()) == total:
            if progress is not None:
                progress(1.0)
            return data, start_ns, None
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
    """Sample a bag's rig channels by zero-order hold (docs/interface.md, "Sampling").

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
    last = [int(data[t].log_time_ns[-1]) for t in topics]
    # A damaged bag ends where its first channel ends: no channel is held past the damage.
    end_ns = min(last) if damage else max(last)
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

    ``layout.dim[0].label`` is the labels comma-separated (docs/interface.md); the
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
    """Build a typestore DiagnosticArray from :class:`packoff_monitor.alarm.Status` records."""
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
    """Write the output topics of a review as a rosbag2 MCAP bag.

    The topics are those of docs/interface.md, "Output topics".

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
    compress : bool
        zstd chunk compression.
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
