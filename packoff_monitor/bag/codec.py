"""CDR layouts of the messages read and written without a typestore: the one place (ROS-free).

The rig messages (``sensor_msgs/FluidPressure``, ``std_msgs/Float64``) and
the estimates (``std_msgs/Float64MultiArray``) have fixed layouts, so their
bytes are computed here directly: in bulk with numpy for bags (the review,
the simulator's writer) and one message at a time with :mod:`struct` for the
observer node, which subscribes with ``raw=True`` (several times cheaper
than building the Python message). Both use the offsets below. The
review's ``/diagnostics`` (a DiagnosticArray a second of bag) are encoded
here too (:func:`encode_diagnostic_array`). Tested
against rosbags' and rclpy's own serialisers (``test/test_bagio.py``,
``test/test_nodes_sampling.py``). Imports numpy only, neither rclpy nor
rosbags.

Layout (XCDR1, OMG DDS-XTypes): a 4-byte encapsulation header (byte 1:
1 = little endian, 0 = big endian), then the fields, each aligned to its
size counted from the end of the encapsulation header.
"""

import struct
from typing import NamedTuple

import numpy as np
from packoff_monitor.rig import FLOAT64, FLUID_PRESSURE

#: ``std_msgs/msg/Float64MultiArray`` (``packoff/estimates``).
FLOAT64_MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'

#: Bytes of the encapsulation header; every field offset counts from its end.
ENCAPSULATION_BYTES = 4
#: Offset of the byte that gives the endianness (1: CDR_LE, 0: CDR_BE).
ENDIANNESS_AT = 1
CDR_LE = 1

#: ``std_msgs/Float64.data``.
FLOAT64_DATA_AT = ENCAPSULATION_BYTES
#: ``std_msgs/Header`` at the start of a message: ``stamp.sec`` (int32),
#: ``stamp.nanosec`` (uint32), ``frame_id`` (uint32 length with the NUL, then the bytes).
STAMP_SEC_AT = ENCAPSULATION_BYTES
STAMP_NANOSEC_AT = STAMP_SEC_AT + 4
FRAME_ID_LENGTH_AT = STAMP_NANOSEC_AT + 4
FRAME_ID_AT = FRAME_ID_LENGTH_AT + 4
#: ``sensor_msgs/FluidPressure`` after the header: ``fluid_pressure``, ``variance`` (float64).
FLUID_PRESSURE_BYTES_AFTER_HEADER = 16

_F64_LE, _U32_LE, _I32_LE = struct.Struct('<d'), struct.Struct('<I'), struct.Struct('<i')
_F64_BE, _U32_BE, _I32_BE = struct.Struct('>d'), struct.Struct('>I'), struct.Struct('>i')


def aligned(offset, size: int):
    """Return ``offset`` (message offset, int or int array) rounded up to a multiple of ``size``.

    Alignment counts from the end of the encapsulation header.
    """
    return offset + (-(offset - ENCAPSULATION_BYTES)) % size


def fluid_pressure_at(frame_id_bytes):
    """Offset of ``fluid_pressure`` in a FluidPressure message.

    ``frame_id_bytes`` is the frame id's CDR length (its bytes and the NUL),
    an int or an int array.
    """
    return aligned(FRAME_ID_AT + frame_id_bytes, 8)


def _structs(raw) -> tuple:
    if len(raw) < ENCAPSULATION_BYTES:
        raise ValueError(f'CDR message of {len(raw)} bytes is too short')
    if raw[ENDIANNESS_AT] & 1:
        return _F64_LE, _U32_LE, _I32_LE
    return _F64_BE, _U32_BE, _I32_BE


# --------------------------------------------------------------------------- one message

def decode_float64(raw) -> float:
    """``std_msgs/Float64.data`` from CDR bytes."""
    f64, _, _ = _structs(raw)
    return f64.unpack_from(raw, FLOAT64_DATA_AT)[0]


def decode_fluid_pressure(raw) -> float:
    """``sensor_msgs/FluidPressure.fluid_pressure`` (Pa) from CDR bytes."""
    f64, u32, _ = _structs(raw)
    return f64.unpack_from(raw, fluid_pressure_at(u32.unpack_from(raw, FRAME_ID_LENGTH_AT)[0]))[0]


def decode_stamp_ns(raw) -> int:
    """``header.stamp`` of a message that starts with a std_msgs/Header, ns."""
    _, u32, i32 = _structs(raw)
    return (i32.unpack_from(raw, STAMP_SEC_AT)[0] * 1_000_000_000
            + u32.unpack_from(raw, STAMP_NANOSEC_AT)[0])


_DECODE_ONE = {FLOAT64: decode_float64, FLUID_PRESSURE: decode_fluid_pressure}


# --------------------------------------------------------------------------- in bulk

def _gather(buf: np.ndarray, starts: np.ndarray, width: int) -> np.ndarray:
    """Bytes ``buf[s:s+width]`` for each start, shape (n, width), contiguous."""
    return np.ascontiguousarray(buf[starts[:, None] + np.arange(width)])


def gather_values(buf: np.ndarray, starts: np.ndarray, msgtype: str,
                  ends: np.ndarray | None = None) -> np.ndarray:
    """Values of many FluidPressure or Float64 messages that lie in one buffer.

    Parameters
    ----------
    buf : ndarray of uint8
        The bytes (a decompressed MCAP chunk, or messages joined).
    starts : ndarray of int, shape (n,)
        Where each message's CDR bytes start in ``buf``.
    msgtype : str
        ``sensor_msgs/msg/FluidPressure`` or ``std_msgs/msg/Float64``.
    ends : ndarray of int, shape (n,), or None
        Where each message ends; without it, the end of ``buf`` bounds them.

    Returns
    -------
    ndarray of float, shape (n,)
        ``fluid_pressure`` (Pa) or ``data``. Big-endian messages (rare) are
        decoded one by one.

    Raises
    ------
    ValueError
        A message is too short for its type, or ``msgtype`` has no fixed layout.
    """
    starts = np.asarray(starts, dtype=np.int64)
    if len(starts) == 0:
        return np.zeros(0)
    limit = np.full(len(starts), len(buf), np.int64) if ends is None else np.asarray(ends)
    if np.any(starts + ENCAPSULATION_BYTES > limit):
        raise ValueError(f'{msgtype}: message too short for its type')
    little = buf[starts + ENDIANNESS_AT] == CDR_LE
    if msgtype == FLOAT64:
        at = starts + FLOAT64_DATA_AT
    elif msgtype == FLUID_PRESSURE:
        if np.any(starts + FRAME_ID_AT > limit):
            raise ValueError(f'{msgtype}: message too short for its type')
        n_fid = _gather(buf, starts + FRAME_ID_LENGTH_AT, 4).view('<u4').ravel()
        at = starts + fluid_pressure_at(n_fid.astype(np.int64))
    else:
        raise ValueError(f'bulk decoding not supported for {msgtype}')
    at[~little] = starts[~little]   # big endian: decoded one by one below
    if np.any(at + 8 > limit):
        raise ValueError(f'{msgtype}: message too short for its type')
    out = _gather(buf, at, 8).view('<f8').ravel().copy()
    if not np.all(little):
        decode = _DECODE_ONE[msgtype]
        for k in np.flatnonzero(~little):
            try:
                out[k] = decode(bytes(buf[starts[k]:limit[k]]))
            except struct.error:
                raise ValueError(f'{msgtype}: message too short for its type') from None
    return out


def decode_values(msgtype: str, raws: list) -> np.ndarray:
    """Decode the value of many FluidPressure or Float64 CDR messages at once.

    Returns the ``fluid_pressure`` (Pa) or ``data`` fields, shape (n,).
    """
    n = len(raws)
    if n == 0:
        return np.zeros(0)
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=n)
    ends = np.cumsum(lengths)
    buf = np.frombuffer(b''.join(raws), dtype=np.uint8)
    return gather_values(buf, ends - lengths, msgtype, ends)


def _header_bytes(stamp_ns: np.ndarray, frame_id: str) -> np.ndarray:
    """CDR bytes of std_msgs/Header after the encapsulation, shape (n, k)."""
    fid = frame_id.encode() + b'\0'
    n = len(stamp_ns)
    sec, nsec = np.divmod(stamp_ns, 1_000_000_000)
    head = np.zeros((n, FRAME_ID_AT - ENCAPSULATION_BYTES + len(fid)), dtype=np.uint8)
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
        One little-endian CDR message each, as the typestore's serialiser
        gives; ``variance`` is 0.0 (unknown).
    """
    values = np.ascontiguousarray(values, dtype='<f8')
    n = len(values)
    if msgtype == FLOAT64:
        body = np.zeros((n, FLOAT64_DATA_AT + 8), dtype=np.uint8)
        at = FLOAT64_DATA_AT
    elif msgtype == FLUID_PRESSURE:
        head = _header_bytes(np.asarray(stamp_ns, dtype=np.int64), frame_id)
        end = ENCAPSULATION_BYTES + head.shape[1]
        at = fluid_pressure_at(len(frame_id.encode()) + 1)
        body = np.zeros((n, at + FLUID_PRESSURE_BYTES_AFTER_HEADER), dtype=np.uint8)
        body[:, ENCAPSULATION_BYTES:end] = head
    else:
        raise ValueError(f'bulk encoding not supported for {msgtype}')
    body[:, ENDIANNESS_AT] = CDR_LE
    body[:, at:at + 8] = values.view(np.uint8).reshape(n, 8)
    return [row.tobytes() for row in body]


def multiarray_prefix(labels) -> bytes:
    """CDR bytes of a Float64MultiArray up to its data, for labels given as one dimension.

    ``layout.dim[0].label`` is the labels comma-separated, ``size`` and
    ``stride`` their number, ``layout.data_offset`` 0 (docs/interface.md);
    the message is ``prefix + values.astype('<f8').tobytes()`` with
    ``len(labels)`` values. Tested against the typestore's serialiser.
    """
    n = len(labels)
    label = ','.join(labels).encode() + b'\0'
    out = bytearray(ENCAPSULATION_BYTES)
    out[ENDIANNESS_AT] = CDR_LE
    out += _U32_LE.pack(1)                               # layout.dim: one dimension
    out += _U32_LE.pack(len(label)) + label              # dim[0].label
    out += bytes(aligned(len(out), 4) - len(out))
    out += _U32_LE.pack(n) + _U32_LE.pack(n)             # dim[0].size, dim[0].stride
    out += _U32_LE.pack(0)                               # layout.data_offset
    out += _U32_LE.pack(n)                               # data: n float64
    out += bytes(aligned(len(out), 8) - len(out))
    return bytes(out)


#: ``diagnostic_msgs/msg/DiagnosticArray`` (``/diagnostics``, the alarm and location topics).
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'


def encode_diagnostic_array(stamp_ns: int, statuses, frame_id: str = '') -> bytes:
    """Return the CDR (little endian) of a DiagnosticArray of ``statuses``, header stamped.

    ``statuses``: records with ``level`` (0-3), ``name``, ``message``,
    ``hardware_id`` and ``values`` (pairs of str), as
    :class:`packoff_monitor.health.Status`. Layout: the header, then a uint32
    count of DiagnosticStatus, each ``level`` (one byte), three strings and a
    uint32 count of KeyValue (two strings each); a string is its uint32 length
    with the NUL, its UTF-8 bytes and the NUL, and every uint32 is aligned to
    4 from the end of the encapsulation header. The review writes thousands of
    these per hour of bag; this is several times faster than a typestore's
    generic serialiser, and equal to it byte for byte (``test/test_bagio.py``).
    One message of :func:`encode_diagnostic_arrays`, the one encoder.
    """
    cols = [StatusColumns(s.name, s.hardware_id, np.array([s.level]), [s.message],
                          tuple((k, [v], None) for k, v in s.values)) for s in statuses]
    return encode_diagnostic_arrays([stamp_ns], cols, frame_id)[0]


class StatusColumns(NamedTuple):
    """One DiagnosticStatus in each of ``m`` DiagnosticArrays, column by column.

    Attributes
    ----------
    name, hardware_id : str
        The same in every message.
    level : ndarray of int, shape (m,)
        Level byte per message.
    message : str or list of str
        One text for every message or one per message.
    values : sequence of (str, str or list of str, ndarray or None)
        The KeyValues in order: key, value (one text or one per message) and
        ``present`` (None: in every message; else bool per message, the pair
        left out where False).
    """

    name: str
    hardware_id: str
    level: np.ndarray
    message: object
    values: tuple


class _Layout:
    """Where each field of ``m`` messages goes: offsets first, bytes written after.

    Fields the same in every message (a status name, a key, a value that does
    not change within the block) are gathered into runs: a run's bytes,
    padding included, depend only on where it starts modulo 4, so each run is
    encoded four times at most and copied whole into every message. Only the
    fields that differ between messages are placed one by one.
    """

    def __init__(self, m: int):
        """Start ``m`` messages after their encapsulation header."""
        self.m = m
        self.end = np.full(m, ENCAPSULATION_BYTES, np.int64)
        self.fields = []          # (offset per message, bytes as uint8 (m, k) or ragged)
        self._run = []            # the constant fields not placed yet: (aligned, bytes)

    def _flush(self) -> None:
        """Place the pending run of constant fields."""
        if not self._run:
            return
        variants = []
        for mod in range(4):
            out = bytearray()
            for align, data in self._run:
                if align:
                    out.extend(bytes((-(mod + len(out))) % 4))
                out.extend(data)
            variants.append(np.frombuffer(bytes(out), np.uint8))
        self._run = []
        at = self.end
        self.fields.append((at, variants, None))
        self.end = at + np.array([len(v) for v in variants])[at % 4]

    def u32(self, values, present=None, fmt='<u4') -> None:
        """Add a uint32 (or ``fmt``: another 4-byte integer), one for all or one per message."""
        raw = np.asarray(values).astype(fmt)
        if present is None and (raw.ndim == 0 or (raw == raw[0]).all()):
            self._run.append((True, raw.reshape(-1)[:1].tobytes()))
            return
        self._flush()
        at = aligned(self.end, 4)
        at = at if present is None else np.where(present, at, self.end)
        if raw.ndim == 0:
            raw = np.broadcast_to(np.frombuffer(raw.tobytes(), np.uint8), (self.m, 4))
        else:
            raw = np.ascontiguousarray(raw).view(np.uint8).reshape(self.m, 4)
        self.fields.append((at, raw, present))
        self.end = at + 4 if present is None else np.where(present, at + 4, self.end)

    def u8(self, values) -> None:
        """Add one byte per message."""
        raw = np.broadcast_to(np.asarray(values).astype(np.uint8), (self.m,))
        if (raw == raw[0]).all():
            self._run.append((False, raw[:1].tobytes()))
            return
        self._flush()
        self.fields.append((self.end, raw.reshape(self.m, 1), None))
        self.end = self.end + 1

    def string(self, text, present=None) -> None:
        """Add a string: its uint32 length with the NUL, its UTF-8 bytes and the NUL."""
        if present is not None:
            present = np.asarray(present, bool)
            if present.all():
                present = None
            elif not present.any():
                return
        if not isinstance(text, str) and present is None and len(set(text)) == 1:
            text = text[0]
        if isinstance(text, str) and present is None:
            b = text.encode('utf-8') + b'\0'
            self._run.append((True, _U32_LE.pack(len(b)) + b))
            return
        if isinstance(text, str):
            text = [text] * self.m
        # Many texts: joined with NULs and encoded in one call; each ends at its NUL.
        joined = np.frombuffer(('\0'.join(text) + '\0').encode('utf-8'), np.uint8)
        ends = np.flatnonzero(joined == 0)
        if len(ends) != self.m:      # a text holding a NUL itself: one at a time
            parts = [t.encode('utf-8') + b'\0' for t in text]
            joined = np.frombuffer(b''.join(parts), np.uint8)
            ends = np.cumsum([len(p) for p in parts]) - 1
        lengths = np.diff(ends, prepend=-1)
        self.u32(lengths, present)
        self._flush()                # the length may have joined the run: place it first
        used = lengths if present is None else np.where(present, lengths, 0)
        self.fields.append((self.end, (joined, ends + 1 - lengths, used), present))
        self.end = self.end + used

    def write(self) -> list:
        """Return the messages' bytes."""
        self._flush()
        size = self.end
        starts = np.concatenate([[0], np.cumsum(size)[:-1]])
        buf = np.zeros(int(size.sum()), np.uint8)
        buf[starts + ENDIANNESS_AT] = CDR_LE
        for at, raw, present in self.fields:
            if isinstance(raw, list):        # a run: the variant for where it starts
                mod = at % 4
                for k, variant in enumerate(raw):
                    rows = np.flatnonzero(mod == k)
                    _put(buf, starts[rows] + at[rows],
                         np.broadcast_to(variant, (len(rows), len(variant))))
                continue
            rows = slice(None) if present is None else np.flatnonzero(present)
            dst = starts[rows] + at[rows]
            if isinstance(raw, tuple):       # ragged: texts of their own lengths
                joined, src, used = raw
                used, src = used[rows], src[rows]
                for k in np.unique(used).tolist():   # the few lengths, each in one copy
                    same = used == k
                    _put(buf, dst[same], _windows(joined, k)[src[same]])
            else:
                _put(buf, dst, raw[rows])
        return [buf[a:a + s].tobytes() for a, s in zip(starts.tolist(), size.tolist())]


def _windows(buf: np.ndarray, k: int) -> np.ndarray:
    """Return the ``k`` bytes from each offset of ``buf`` as rows (a view, no copy)."""
    return np.lib.stride_tricks.as_strided(buf, shape=(len(buf) - k + 1, k),
                                           strides=(buf.strides[0], buf.strides[0]))


def _put(buf: np.ndarray, dst: np.ndarray, rows: np.ndarray) -> None:
    """Copy each row of ``rows`` (shape (r, k)) to ``buf`` at its offset of ``dst``.

    Row by row through overlapping windows of ``buf``: numpy copies whole
    rows, several times faster than indexing every byte, and the
    destinations never overlap (one field of each message).
    """
    if len(dst) and rows.shape[1]:
        _windows(buf, rows.shape[1])[dst] = rows


def encode_diagnostic_arrays(stamp_ns, statuses, frame_id: str = '') -> list:
    """Return the CDR of ``m`` DiagnosticArrays at once, message ``i`` stamped ``stamp_ns[i]``.

    The bytes of :func:`encode_diagnostic_array` (the layout documented
    there), built with numpy for all messages together: the offset of every
    field from the lengths of the ones before it, message by message, then
    every field's bytes put in place at once. Message ``i`` holds, in order,
    row ``i`` of each :class:`StatusColumns` of ``statuses``. A review writes a
    DiagnosticArray per second of bag; this is what makes that cheap.
    """
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    m = len(stamp_ns)
    if m == 0:
        return []
    lay = _Layout(m)
    sec, nsec = np.divmod(stamp_ns, 1_000_000_000)
    lay.u32(sec, fmt='<i4')
    lay.u32(nsec)
    lay.string(frame_id)
    lay.u32(len(statuses))
    for s in statuses:
        lay.u8(s.level)
        lay.string(s.name)
        lay.string(s.message)
        lay.string(s.hardware_id)
        count = np.full(m, len(s.values), np.int64)
        for _, _, present in s.values:
            if present is not None:
                count -= ~np.asarray(present, bool)
        lay.u32(count)
        for key, value, present in s.values:
            present = None if present is None else np.asarray(present, bool)
            lay.string(key, present)
            lay.string(value, present)
    return lay.write()
