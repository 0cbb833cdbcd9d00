"""Writing bags: rig bags (the simulator's, the tests') and a review's diagnosis bag.

Bags are rosbag2 directories (``metadata.yaml`` + one ``.mcap`` file) as
``ros2 bag record -s mcap`` writes them, readable by ``ros2 bag play`` on a
rig computer; topic names are absolute (``/rig/pump_pressure``). The
fixed-layout messages are encoded in bulk by :mod:`packoff_monitor.bag.codec`,
the others by rosbags' typestore.
"""

from pathlib import Path
import struct

import numpy as np
from packoff_monitor.bag.codec import (DIAGNOSTIC_ARRAY, encode_diagnostic_arrays,
                                       encode_values, FLOAT64_MULTI_ARRAY, multiarray_prefix,
                                       StatusColumns)
from packoff_monitor.bag.errors import BagError
from packoff_monitor.bag.topics import absolute
from packoff_monitor.bag.typestore import TYPESTORE
from packoff_monitor.rig import channels, FLOAT64, OPTIONAL_KEYS, RigSeries
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                QosReliability, QosTime)
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

_NO_TIME = QosTime(sec=0, nsec=0)
#: Reliable + transient local, depth 1: how the alarm topics are offered (docs/interface.md).
LATCHED_QOS = Qos(history=QosHistory.KEEP_LAST, depth=1, reliability=QosReliability.RELIABLE,
                  durability=QosDurability.TRANSIENT_LOCAL, deadline=_NO_TIME,
                  lifespan=_NO_TIME, liveliness=QosLiveliness.AUTOMATIC,
                  liveliness_lease_duration=_NO_TIME, avoid_ros_namespace_conventions=False)


#: An MCAP message record up to its data: opcode, record length, channel id,
#: sequence, log time and publish time (rosbags writes 0 and the log time twice).
_RECORD_HEAD = struct.Struct('<BQHIQQ')
#: ... of which the record length counts what follows the opcode and itself.
_RECORD_LENGTH_OVER_DATA = _RECORD_HEAD.size - 9
#: rosbags' MCAP chunk size: a chunk is closed once it holds more.
_CHUNK_BYTES = 2**20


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

    def write_raw_many(self, topic: str, t_ns, datas) -> None:
        """Write many messages of ``topic`` in order: log times ``t_ns`` (int), CDR bytes.

        The bag :meth:`write_raw` one by one writes, byte for byte (the same
        records, chunks and indexes), with the MCAP message records framed
        here a chunk at a time instead of through rosbags' writer a message
        at a time (which costs several microseconds each: a review's
        ``packoff/estimates`` of a 24 h bag are 864 000). Needs rosbags' MCAP
        storage writer as ``rosbags`` 0.11 has it; any other goes one by one.
        """
        from rosbags.rosbag2.storage_mcap import McapWriter

        conn = self._connections[topic]
        times = [int(t) for t in t_ns]
        fixed = isinstance(datas, np.ndarray)       # rows of one length: framed by numpy
        if not fixed:
            datas = list(datas)
        if len(times) != len(datas):
            raise ValueError(f'{topic}: {len(times)} log times for {len(datas)} messages')
        writer = self._writer
        storage = getattr(writer, 'storage', None)
        if (type(storage) is not McapWriter or writer.compression_mode == CompressionMode.MESSAGE
                or conn not in writer.connections):
            for t, data in zip(times, datas):
                writer.write(conn, t, data.tobytes() if fixed else data)
            return
        cid = conn.id
        if fixed:
            records = _records(cid, times, datas)
            sizes = np.full(len(times), records.shape[1], np.int64)
        else:
            sizes = np.fromiter((_RECORD_HEAD.size + len(d) for d in datas), np.int64,
                                len(datas))
        a = 0
        while a < len(times):
            chunk = storage.chunk
            at = chunk.bio.tell()
            # rosbags closes a chunk after the message that takes it past 1 MiB.
            ends = at + np.cumsum(sizes[a:])
            b = a + min(int(np.searchsorted(ends, _CHUNK_BYTES, side='right')) + 1,
                        len(times) - a)
            run = times[a:b]
            starts = (ends[:b - a] - sizes[a:b]).tolist()
            chunk.bio.write(records[a:b].tobytes() if fixed else b''.join(
                [_RECORD_HEAD.pack(5, len(d) + _RECORD_LENGTH_OVER_DATA, cid, 0, t, t) + d
                 for t, d in zip(run, datas[a:b])]))
            chunk.msgs[cid].extend(zip(run, starts))
            lo, hi = min(run), max(run)
            chunk.message_start_time = min(lo, chunk.message_start_time)
            chunk.message_end_time = max(hi, chunk.message_end_time)
            storage.message_start_time = min(lo, storage.message_start_time)
            storage.message_end_time = max(hi, storage.message_end_time)
            storage.channel_stats[cid] += b - a
            writer.counts[cid] += b - a
            writer.min_timestamp = min(lo, writer.min_timestamp)
            writer.max_timestamp = max(hi, writer.max_timestamp)
            if chunk.bio.tell() > _CHUNK_BYTES:
                storage.close_chunk()
            a = b


def _records(cid: int, times: list, datas: np.ndarray) -> np.ndarray:
    """MCAP message records of messages of one length (rows of ``datas``), one row each."""
    n, length = datas.shape
    head = np.zeros(n, np.dtype([('op', 'u1'), ('length', '<u8'), ('channel', '<u2'),
                                 ('sequence', '<u4'), ('log', '<u8'), ('publish', '<u8')]))
    head['op'] = 5
    head['length'] = length + _RECORD_LENGTH_OVER_DATA
    head['channel'] = cid
    head['log'] = head['publish'] = np.asarray(times, dtype=np.uint64)
    return np.concatenate([head.view(np.uint8).reshape(n, _RECORD_HEAD.size),
                           np.asarray(datas, np.uint8)], axis=1)


def written_columns(series: RigSeries) -> list:
    """Return the columns of ``series`` that :func:`write_rig_bag` writes as topics.

    Every channel but one a rig may not have (:data:`packoff_monitor.rig.OPTIONAL_KEYS`)
    whose column is NaN throughout: the rig has no such channel.
    """
    return [j for j, c in enumerate(channels(series.n_annulus))
            if c.key not in OPTIONAL_KEYS or not np.isnan(series.matrix[:, j]).all()]


def write_rig_bag(path, series: RigSeries, *, frame_id: str = '', extra=None,
                  compress: bool = True, header_stamps_ns=None) -> Path:
    """Write the rig channels of ``series`` as a bag, log time = header stamp = sample time.

    Parameters
    ----------
    path : path-like
        The bag directory to create.
    series : RigSeries
        Samples; NaN values are written as they are (a sensor that lies), on the
        topics of :func:`written_columns`.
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
    keep = written_columns(series)
    stamp_ns = series.start_ns + np.round(np.asarray(series.t_s) * 1e9).astype(np.int64)
    headers = header_stamps_ns or {}
    encoded = [encode_values(chans[j].msgtype, headers.get(j, stamp_ns), series.matrix[:, j],
                             frame_id=frame_id)
               for j in keep]
    with BagWriter(path, compress=compress) as bag:
        for j in keep:
            bag.add_connection(absolute(chans[j].topic), chans[j].msgtype)
        topics = [absolute(chans[j].topic) for j in keep]
        for k, t_ns in enumerate(stamp_ns.tolist()):
            for j, topic in enumerate(topics):
                bag.write_raw(topic, t_ns, encoded[j][k])
        if extra is not None:
            extra(bag)
    return Path(path)


def write_diagnosis_bag(path, *, start_ns: int, t_s, labels, values, magnitude,
                        alarms, locations, diagnostics, compress: bool = True,
                        single_file: bool = False) -> Path:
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
    diagnostics : list of (t_s, list of Status), or a table of status columns
        ``/diagnostics`` messages (:func:`diagnostics_cdr`).
    compress : bool
        zstd chunk compression.
    single_file : bool
        Write ``path`` as one MCAP file (what ``review`` writes as
        ``diagnosis.mcap``) instead of a bag directory: the bag is written
        beside it and its one storage file moved into place. The file holds
        the rosbag2 metadata record, schemas and QoS of a ``ros2 bag record``
        MCAP, so rosbags' ``Reader``, the ``mcap`` library and ``ros2 bag
        play FILE.mcap`` read it as they are. An existing ``path`` is replaced.
    """
    path = Path(path)
    if single_file:
        import shutil

        tmp = path.with_name(f'.{path.name}.partial')
        for old in (tmp, path):
            if old.is_dir():
                shutil.rmtree(old)
            elif old.exists():
                old.unlink()
        write_diagnosis_bag(tmp, start_ns=start_ns, t_s=t_s, labels=labels, values=values,
                            magnitude=magnitude, alarms=alarms, locations=locations,
                            diagnostics=diagnostics, compress=compress)
        (storage,) = tmp.glob('*.mcap')
        storage.replace(path)
        shutil.rmtree(tmp)
        return path
    stamps = start_ns + np.round(np.asarray(t_s) * 1e9).astype(np.int64)
    prefix = multiarray_prefix(labels)
    vals = np.ascontiguousarray(values, dtype='<f8')
    mag_t, mag_v = magnitude
    mag_ns = start_ns + np.round(np.asarray(mag_t) * 1e9).astype(np.int64)
    mag_raw = encode_values(FLOAT64, mag_ns, np.asarray(mag_v, dtype=float))
    # Every estimate has one length: all of them as rows of one array (no bytes each).
    estimates = np.concatenate([np.broadcast_to(np.frombuffer(prefix, np.uint8),
                                                (len(vals), len(prefix))),
                                vals.view(np.uint8).reshape(len(vals), 8 * len(labels))],
                               axis=1)
    streams = [
        ('/packoff/estimates', stamps.tolist(), estimates),
        ('/packoff/magnitude', mag_ns.tolist(), mag_raw),
    ]
    with BagWriter(path, compress=compress) as bag:
        bag.add_connection('/packoff/estimates', FLOAT64_MULTI_ARRAY)
        bag.add_connection('/packoff/alarm', DIAGNOSTIC_ARRAY, latched=True)
        bag.add_connection('/packoff/location', DIAGNOSTIC_ARRAY, latched=True)
        bag.add_connection('/packoff/magnitude', FLOAT64)
        bag.add_connection('/diagnostics', DIAGNOSTIC_ARRAY)
        for topic, times, raws in streams:
            bag.write_raw_many(topic, times, raws)
        for topic, items in (('/packoff/alarm', [(t, [s]) for t, s in alarms]),
                             ('/packoff/location', [(t, [s]) for t, s in locations]),
                             ('/diagnostics', diagnostics)):
            encoded = diagnostics_cdr(start_ns, items)
            bag.write_raw_many(topic, [t for t, _ in encoded], [raw for _, raw in encoded])
    return Path(path)


#: Messages encoded together (bounds the memory of one block to tens of MB).
_BLOCK = 2048


def _stamps_ns(start_ns: int, t_s) -> list:
    """Log times, ns, of messages at ``t_s`` (as each message's ``int(round(t * 1e9))``)."""
    return [start_ns + int(round(t * 1e9)) for t in np.asarray(t_s, dtype=float).tolist()]


def diagnostics_cdr(start_ns: int, diagnostics) -> list:
    """Return ``(t_ns, CDR bytes)`` of DiagnosticArrays, encoded in blocks of messages.

    ``diagnostics``: a list of ``(t_s, [Status, ...])``, or a table with
    ``t_s`` and ``statuses`` (one :class:`packoff_monitor.health.Statuses` per
    status, as :func:`packoff_monitor.review.messages.health_messages` builds),
    whose value columns are formatted block by block as they are encoded
    (:func:`~packoff_monitor.bag.codec.encode_diagnostic_arrays`). A list's
    messages are grouped by their statuses' names and keys and each group
    encoded as columns.
    """
    if hasattr(diagnostics, 'statuses'):
        stamps = _stamps_ns(start_ns, diagnostics.t_s)
        out = []
        for a in range(0, len(stamps), _BLOCK):
            rows = slice(a, a + _BLOCK)
            cols = [StatusColumns(s.name, s.hardware_id, *s.texts(rows))
                    for s in diagnostics.statuses]
            out.extend(zip(stamps[rows], encode_diagnostic_arrays(stamps[rows], cols)))
        return out
    items = list(diagnostics)
    stamps = _stamps_ns(start_ns, [t for t, _ in items])
    groups = {}
    for i, (_, statuses) in enumerate(items):
        key = tuple((s.name, s.hardware_id, tuple(k for k, _ in s.values)) for s in statuses)
        groups.setdefault(key, []).append(i)
    raws = [b''] * len(items)
    for key, idx in groups.items():
        for a in range(0, len(idx), _BLOCK):
            block = idx[a:a + _BLOCK]
            cols = []
            for p, (name, hardware_id, keys) in enumerate(key):
                rows = [items[i][1][p] for i in block]
                cols.append(StatusColumns(
                    name, hardware_id, np.array([s.level for s in rows], np.int64),
                    [s.message for s in rows],
                    tuple((k, [s.values[v][1] for s in rows], None)
                          for v, k in enumerate(keys))))
            for i, raw in zip(block, encode_diagnostic_arrays([stamps[i] for i in block],
                                                              cols)):
                raws[i] = raw
    return list(zip(stamps, raws))
