"""Reading bags: topics, raw messages, and the rig values in bulk; damaged bags.

Reading is the cost of a review (PLATFORM.md: deserialising each message is
~3x slower than iterating raw ones), so the fixed-layout rig messages
(``sensor_msgs/FluidPressure``, ``std_msgs/Float64``) of an intact, indexed
MCAP bag are gathered through its message index
(:mod:`packoff_monitor.bag.mcap_index`) and decoded with numpy
(:mod:`packoff_monitor.bag.codec`); otherwise the bag is iterated with
rosbags and the values decoded in bulk. A bag that rosbags cannot open (a
truncated file) is read from its start up to the damage.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np
from packoff_monitor.bag.codec import decode_values, gather_values
from packoff_monitor.bag.errors import BagError, IndexUnusable
from packoff_monitor.bag.mcap_index import IndexedFile, scan_chunks
from packoff_monitor.rig import FLOAT64, FLUID_PRESSURE
from rosbags.rosbag2 import Reader

#: Messages iterated between two bulk decodes (and progress reports).
_FLUSH_MESSAGES = 200_000
#: Chunks read between two progress reports.
_PROGRESS_CHUNKS = 20


@dataclass(frozen=True)
class ChannelData:
    """The raw time series of one channel as logged."""

    log_time_ns: np.ndarray   # int64, shape (n,), non-decreasing
    values: np.ndarray        # float, shape (n,)


def _one_line(exc: Exception) -> str:
    """First line of an exception's text."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def storage_path(path) -> tuple:
    """Where rosbags opens bag ``path``, and a note when that is not the bag directory.

    A rosbag2 directory is opened through its ``metadata.yaml``; a directory
    without one that holds a single storage file (``.mcap``, ``.db3``: a bag
    copied without its metadata, or a recorder stopped before writing it) is
    opened through that file, which rosbags reads on its own; a bare storage
    file is opened as it is.

    Returns
    -------
    (Path, str or None)
        The path to open and the one-line note (None for an ordinary bag).

    Raises
    ------
    BagError
        A path that does not exist, or a directory without ``metadata.yaml``
        that holds no storage file or several (which one would be the bag?).
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'{p}: bag not found')
    if not p.is_dir() or (p / 'metadata.yaml').exists():
        return p, None
    files = sorted(f for f in p.iterdir() if f.suffix in ('.mcap', '.db3') and f.is_file())
    if not files:
        raise BagError(f'{p}: cannot open bag: no metadata.yaml and no .mcap or .db3 file')
    if len(files) > 1:
        raise BagError(f'{p}: no metadata.yaml, and {len(files)} storage files '
                       f'({", ".join(f.name for f in files[:3])}...): restore it with '
                       '`ros2 bag reindex`, or give each file as a BAG of its own')
    return files[0], (f'{p}: no metadata.yaml; read the storage file {files[0].name} '
                      'on its own (its topics and times come from the file)')


def _open_reader(path) -> Reader:
    """Open a bag, turning every rosbags failure into a one-line BagError."""
    p, _ = storage_path(path)
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # noqa: B902 (rosbags raises several types)
        raise BagError(f'{p}: cannot open bag ({_one_line(exc)})') from None
    return reader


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


def _mcap_files(path: Path) -> list:
    if path.is_dir():
        return sorted(path.glob('*.mcap'))
    return [path] if path.suffix == '.mcap' else []


def _concat(times: list, values: list) -> ChannelData:
    """Join per-chunk pieces into one log-time ordered series."""
    tt = np.concatenate(times) if times else np.zeros(0, np.int64)
    vv = np.concatenate(values) if values else np.zeros(0)
    if np.any(np.diff(tt) < 0):
        order = np.argsort(tt, kind='stable')
        tt, vv = tt[order], vv[order]
    return ChannelData(tt, vv)


def _gather_chunk(chunk, topic_types, times, values, where) -> None:
    """Append a chunk's values of ``topic_types`` to ``times`` / ``values`` (per topic)."""
    for cid, entries in chunk.messages.items():
        info = chunk.channels.get(cid)
        if info is None or info.topic not in topic_types:
            continue
        msgtype = topic_types[info.topic]
        if info.msgtype and info.msgtype != msgtype:
            raise BagError(f'{where}: topic {info.topic} has type {info.msgtype}, '
                           f'expected {msgtype}')
        times[info.topic].append(entries.log_time_ns)
        values[info.topic].append(gather_values(chunk.records, entries.data_at, msgtype))


def _fast_read(path: Path, topic_types: Mapping[str, str], progress) -> dict | None:
    """Bulk read of the fixed-layout rig topics of an MCAP bag; None if not possible."""
    if any(m not in (FLOAT64, FLUID_PRESSURE) for m in topic_types.values()):
        return None
    files = _mcap_files(path)
    if not files:
        return None
    times = {t: [] for t in topic_types}
    values = {t: [] for t in topic_types}
    try:
        for f in files:
            with IndexedFile(f) as mcap:
                cids = [cid for cid, c in mcap.channels.items() if c.topic in topic_types]
                for k, chunk in enumerate(mcap.chunks(cids)):
                    _gather_chunk(chunk, topic_types, times, values, f)
                    if progress is not None and k % _PROGRESS_CHUNKS == 0:
                        progress(k / max(len(mcap), 1))
    except (IndexUnusable, OSError, ValueError, IndexError):
        return None
    return {t: _concat(times[t], values[t]) for t in topic_types}


def _read_damaged(path: Path, topic_types: Mapping[str, str], optional=()) -> tuple:
    """Recover what a bag that rosbags cannot open holds, up to its damage."""
    files = _mcap_files(path)
    if not files:
        raise BagError(f'{path}: cannot open bag, and it holds no MCAP file to recover')
    times = {t: [] for t in topic_types}
    values = {t: [] for t in topic_types}
    starts, stops = [], []
    for f in files:
        try:
            for chunk in scan_chunks(f):
                _gather_chunk(chunk, topic_types, times, values, f)
                starts.append(chunk.start_ns)
                stops.append(chunk.end_ns)
        except (IndexUnusable, ValueError):
            pass   # the intact part ends at a chunk that does not hold together
    if not starts:
        raise BagError(f'{path}: bag is damaged before its first complete chunk')
    data = {t: _concat(times[t], values[t]) for t in topic_types}
    for t, d in list(data.items()):
        if len(d.log_time_ns) == 0:
            if t in optional:
                del data[t]
                continue
            raise BagError(f'{path}: topic {t} is not in the intact part of the bag')
    start_ns = min(starts)
    damage = (f'{path}: bag is damaged (truncated or corrupt); read up to log time '
              f'{(max(stops) - start_ns) * 1e-9:.1f} s')
    return data, start_ns, damage


def missing_topics_text(path, missing, present: Mapping[str, str]) -> str:
    """One line: the topics not in a bag, and the topics (with types) the bag holds."""
    held = ', '.join(f'{t} [{m}]' for t, m in sorted(present.items())) or 'no topic'
    if len(missing) == 1:
        what = f'topic {missing[0]} is not in the bag'
    else:
        what = f'topics {", ".join(missing)} are not in the bag'
    return f'{path}: {what}; the bag holds {held} (--remap FROM:=TO or --remap-file)'


def read_channels(path, topic_types: Mapping[str, str], *,
                  stop_on_damage: bool = False, progress=None, fast: bool = True,
                  optional=()) -> tuple:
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
    optional : collection of str
        Topics the bag may lack (a channel the rig does not have): left out
        of ``data`` when absent.

    Returns
    -------
    data : dict
        topic -> :class:`ChannelData` (an absent optional topic has no entry).
    start_ns : int
        The bag's first log time (any topic).
    damage : str or None
        The one-line damage message when ``stop_on_damage`` kept a partial read.
    """
    storage_path(path)     # no bag at all, or no metadata and no one storage file: not damage
    try:
        present = bag_topics(path)
    except BagError:
        if not stop_on_damage or not Path(path).exists():
            raise
        return _read_damaged(Path(path), topic_types, optional)
    missing = [t for t in topic_types if t not in present and t not in optional]
    if missing:
        raise BagError(missing_topics_text(path, missing, present))
    topic_types = {t: m for t, m in topic_types.items() if t in present}
    for topic, msgtype in topic_types.items():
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
                try:
                    chunks_v[t].append(decode_values(topic_types[t], raws[t]))
                except ValueError as exc:
                    raise BagError(f'{path}: topic {t}: {exc}') from None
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
