"""MCAP records and chunk indexes, read with the ``mcap`` library; message indexes with numpy.

The review reads a bag through its index, not message by message
(:mod:`packoff_monitor.bag.read`): the summary section's chunk indexes say
where each chunk and, per channel, its message index lie; a message index
lists (log time, offset) pairs, so a decompressed chunk's values are
gathered with numpy (:func:`packoff_monitor.bag.codec.gather_values`) with
no Python per message.

The records (header, footer, summary, schema, channel, chunk index, chunk
and its decompression) are read by the ``mcap`` package, the MCAP format's
reference implementation (``mcap.records``, ``mcap.reader``,
``mcap.stream_reader``). Its ``MessageIndex.read`` is not used: it builds a
Python tuple per message. Measured side by side on the 2 h benchmark bag
(792 000 messages, 11 topics; ``bench/bench_review.py --hours 2`` and an
ad-hoc run, this shared 2-core machine under load): the rig values through
this module 0.54-0.9 s, as with the former hand-written record parser
(0.54 s); with ``mcap``'s message index records 7.7-8.3 s (9-14x);
``mcap``'s own message iteration 23.6 s and 36.9 s against rosbags' raw
iteration 16.3 s and 57.0 s in the same runs. So the message index
payloads are read here as numpy arrays of ``MESSAGE_INDEX_ENTRY``, with
the record framing and field offsets below named after the MCAP
specification (https://mcap.dev/spec).

A damaged (e.g. truncated) file has no summary: :func:`scan_chunks` walks
its records from the start, as far as they are complete.
"""

from dataclasses import dataclass
import io
from pathlib import Path
from typing import Iterator, Mapping

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Schema
from mcap.stream_reader import get_chunk_data_stream
import numpy as np
from packoff_monitor.bag.errors import BagError, IndexUnusable

#: The magic bytes at both ends of an MCAP file.
MAGIC = b'\x89MCAP0\r\n'
#: Every record starts with its opcode (uint8) and the length of its body (uint64).
RECORD_PREFIX_BYTES = 1 + 8
#: Message record body: channel_id (uint16), sequence (uint32), log_time, publish_time
#: (uint64 each), then the message's CDR bytes.
MESSAGE_DATA_AT = RECORD_PREFIX_BYTES + 2 + 4 + 8 + 8
#: Message index record body: channel_id (uint16), then the byte length (uint32) of its
#: entries.
MESSAGE_INDEX_CHANNEL_AT = RECORD_PREFIX_BYTES
MESSAGE_INDEX_LENGTH_AT = MESSAGE_INDEX_CHANNEL_AT + 2
MESSAGE_INDEX_ENTRIES_AT = MESSAGE_INDEX_LENGTH_AT + 4
#: One message index entry: the message's log time (ns) and its record's offset in the
#: decompressed chunk.
MESSAGE_INDEX_ENTRY = np.dtype([('log_time_ns', '<u8'), ('offset', '<u8')])


@dataclass(frozen=True)
class ChannelInfo:
    """An MCAP channel: its topic and message type (the schema's name; '' without one)."""

    topic: str
    msgtype: str


@dataclass(frozen=True)
class MessageEntries:
    """One channel's messages in a chunk, from its message index, in the index's order."""

    log_time_ns: np.ndarray   # int64, shape (n,)
    record_at: np.ndarray     # int64, shape (n,): Message record offsets in the chunk

    @property
    def data_at(self) -> np.ndarray:
        """Where each message's CDR bytes start in the decompressed chunk."""
        return self.record_at + MESSAGE_DATA_AT


@dataclass(frozen=True)
class IndexedChunk:
    """A decompressed chunk and the message indexes of the channels asked for."""

    start_ns: int                       # log time of its first message
    end_ns: int                         # log time of its last message
    records: np.ndarray                 # uint8: the decompressed records
    messages: Mapping[int, MessageEntries]
    channels: Mapping[int, ChannelInfo]


def _decompress(chunk: Chunk) -> np.ndarray:
    """Return the records of a chunk, decompressed by ``mcap``, as uint8."""
    stream, size = get_chunk_data_stream(chunk, validate_crc=False)
    data = stream.read(size)
    if len(data) != chunk.uncompressed_size:
        raise IndexUnusable('chunk size mismatch')
    return np.frombuffer(data, dtype=np.uint8)


def _entries(raw: bytes, chunk_size: int, records: np.ndarray | None) -> MessageEntries:
    """Parse a message index record body's entries; check they point at Message records."""
    pairs = np.frombuffer(raw, dtype=MESSAGE_INDEX_ENTRY)
    at = pairs['offset'].astype(np.int64)
    if len(at) and (at.max() + MESSAGE_DATA_AT > chunk_size or (
            records is not None and np.any(records[at] != Opcode.MESSAGE))):
        raise IndexUnusable('message index points at no message')
    return MessageEntries(pairs['log_time_ns'].astype(np.int64), at)


def _channel_info(channel: Channel, schemas: Mapping[int, Schema]) -> ChannelInfo:
    schema = schemas.get(channel.schema_id)
    return ChannelInfo(channel.topic, schema.name if schema is not None else '')


class IndexedFile:
    """An intact MCAP file read through its summary section.

    Use as a context manager; raises :class:`IndexUnusable` when the file
    has no usable summary or index (the caller then iterates with rosbags).
    """

    def __init__(self, path):
        """Open ``path`` and read its summary."""
        self.path = Path(path)
        self._fh = open(self.path, 'rb')
        try:
            summary = make_reader(self._fh).get_summary()
        except (McapError, OSError, ValueError, EOFError, StopIteration) as exc:
            self._fh.close()
            raise IndexUnusable(f'no summary ({exc})') from None
        if summary is None or not summary.chunk_indexes:
            self._fh.close()
            raise IndexUnusable('no summary section or no chunk index')
        #: Channel id -> :class:`ChannelInfo`.
        self.channels = {cid: _channel_info(c, summary.schemas)
                         for cid, c in summary.channels.items()}
        self._chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)

    def __enter__(self) -> 'IndexedFile':
        """Return the open file."""
        return self

    def __exit__(self, *exc) -> None:
        """Close the file."""
        self._fh.close()

    def __len__(self) -> int:
        """Return the number of chunks."""
        return len(self._chunks)

    def _read_at(self, offset: int, n: int) -> bytes:
        self._fh.seek(offset)
        data = self._fh.read(n)
        if len(data) != n:
            raise IndexUnusable('index points past the end of the file')
        return data

    def _chunk(self, index: ChunkIndex) -> np.ndarray:
        if self._read_at(index.chunk_start_offset, RECORD_PREFIX_BYTES)[0] != Opcode.CHUNK:
            raise IndexUnusable('chunk index points at no chunk')
        return _decompress(Chunk.read(ReadDataStream(self._fh)))

    def _message_index(self, offset: int, records: np.ndarray) -> MessageEntries:
        head = self._read_at(offset, MESSAGE_INDEX_ENTRIES_AT)
        if head[0] != Opcode.MESSAGE_INDEX:
            raise IndexUnusable('message index points at no index')
        n_bytes = int.from_bytes(head[MESSAGE_INDEX_LENGTH_AT:MESSAGE_INDEX_ENTRIES_AT],
                                 'little')
        return _entries(self._fh.read(n_bytes), len(records), records)

    def chunks(self, channel_ids) -> Iterator[IndexedChunk]:
        """Yield, in file order, the chunks holding any of ``channel_ids``, with their entries."""
        wanted = set(channel_ids)
        for index in self._chunks:
            cids = [c for c in index.message_index_offsets if c in wanted]
            if not cids:
                continue
            records = self._chunk(index)
            messages = {cid: self._message_index(index.message_index_offsets[cid], records)
                        for cid in cids}
            yield IndexedChunk(index.message_start_time, index.message_end_time, records,
                               messages, {cid: self.channels[cid] for cid in cids
                                          if cid in self.channels})


# --------------------------------------------------------------------------- damaged files

def _walk(buf, pos: int, end: int) -> Iterator[tuple]:
    """Yield (opcode, body start, body end) of the complete records in ``buf[pos:end]``."""
    while pos + RECORD_PREFIX_BYTES <= end:
        body = pos + RECORD_PREFIX_BYTES
        stop = body + int.from_bytes(buf[pos + 1:body], 'little')
        if stop > end:
            return
        yield buf[pos], body, stop
        pos = stop


def _body_stream(buf, body: int, stop: int) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(buf[body:stop])))


def scan_chunks(path) -> Iterator[IndexedChunk]:
    """Read a damaged (e.g. truncated) MCAP file from its start, as far as it is intact.

    Walks the top-level records without the summary section: schemas and
    channels (also those inside chunks), chunks and the message indexes
    after them. A chunk is yielded only once its message indexes are
    complete, with every channel's entries.

    Raises
    ------
    BagError
        The file is not an MCAP file.
    """
    buf = memoryview(Path(path).read_bytes())
    if bytes(buf[:len(MAGIC)]) != MAGIC:
        raise BagError(f'{path}: not an MCAP file')
    schemas, channels = {}, {}
    pending = None   # (Chunk, records, {cid: MessageEntries})

    def note(op, stream):
        if op == Opcode.SCHEMA:
            s = Schema.read(stream)
            schemas[s.id] = s
        elif op == Opcode.CHANNEL:
            c = Channel.read(stream)
            channels[c.id] = c

    def note_in_chunk(records, all_records):
        for op, body, stop in _walk(records, 0, len(records)):
            if op == Opcode.MESSAGE and not all_records:
                return
            note(op, _body_stream(records, body, stop))

    def done(item) -> IndexedChunk:
        chunk, records, messages = item
        if any(cid not in channels for cid in messages):
            note_in_chunk(records, True)
        return IndexedChunk(chunk.message_start_time, chunk.message_end_time, records,
                            messages, {cid: _channel_info(channels[cid], schemas)
                                       for cid in messages if cid in channels})

    for op, body, stop in _walk(buf, len(MAGIC), len(buf)):
        if op in (Opcode.SCHEMA, Opcode.CHANNEL):
            note(op, _body_stream(buf, body, stop))
        elif op == Opcode.CHUNK:
            if pending is not None:
                yield done(pending)
                pending = None
            chunk = Chunk.read(_body_stream(buf, body, stop))
            try:
                records = _decompress(chunk)
            except Exception:  # noqa: B902 (a damaged frame raises the codec's own error)
                return
            note_in_chunk(records, False)
            pending = (chunk, records, {})
        elif op == Opcode.MESSAGE_INDEX and pending is not None:
            pos = body - RECORD_PREFIX_BYTES
            cid = int.from_bytes(buf[pos + MESSAGE_INDEX_CHANNEL_AT:
                                     pos + MESSAGE_INDEX_LENGTH_AT], 'little')
            n_bytes = int.from_bytes(buf[pos + MESSAGE_INDEX_LENGTH_AT:
                                         pos + MESSAGE_INDEX_ENTRIES_AT], 'little')
            at = pos + MESSAGE_INDEX_ENTRIES_AT
            pending[2][cid] = _entries(bytes(buf[at:at + n_bytes]), len(pending[1]), None)
        elif op in (Opcode.DATA_END, Opcode.FOOTER):
            break
    else:
        # The walk ended on an incomplete record: the last chunk's indexes may be cut.
        return
    if pending is not None:
        yield done(pending)
