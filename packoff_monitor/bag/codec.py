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
    """
    out = bytearray(b'\x00\x01\x00\x00')
    pack_u32 = _U32_LE.pack

    def u32(v: int) -> None:
        out.extend(b'\x00' * ((-(len(out) - ENCAPSULATION_BYTES)) % 4))
        out.extend(pack_u32(v))

    def string(text: str) -> None:
        b = text.encode('utf-8')
        u32(len(b) + 1)
        out.extend(b)
        out.append(0)

    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    out.extend(_I32_LE.pack(sec))
    out.extend(pack_u32(nsec))
    string(frame_id)
    u32(len(statuses))
    for s in statuses:
        out.append(int(s.level) & 0xFF)
        string(s.name)
        string(s.message)
        string(s.hardware_id)
        u32(len(s.values))
        for k, v in s.values:
            string(k)
            string(v)
    return bytes(out)
