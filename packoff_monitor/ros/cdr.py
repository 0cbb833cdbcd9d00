"""Reading the one value of a rig message straight from its CDR bytes (ROS-free).

The observer subscribes with ``raw=True`` and decodes only the field it
needs: several times cheaper than building the Python message, which is
what limits how fast a replayed bag can be fed to the node.

Layout (XCDR1, OMG DDS-XTypes): a 4-byte encapsulation header (byte 1: 1 =
little endian), then the fields aligned to their size, counted from the end
of the header.
"""

import struct

_LE = (struct.Struct('<d'), struct.Struct('<I'))
_BE = (struct.Struct('>d'), struct.Struct('>I'))


def _structs(raw):
    if len(raw) < 4:
        raise ValueError(f'CDR message of {len(raw)} bytes is too short')
    return _LE if raw[1] & 1 else _BE


def decode_float64(raw) -> float:
    """``std_msgs/Float64.data`` from CDR bytes."""
    f64, _ = _structs(raw)
    return f64.unpack_from(raw, 4)[0]


def decode_fluid_pressure(raw) -> float:
    """``sensor_msgs/FluidPressure.fluid_pressure`` (Pa) from CDR bytes.

    After the header: stamp (int32 sec, uint32 nanosec), frame_id (uint32
    length incl. the NUL, then the bytes), then the float64 aligned to 8.
    """
    f64, u32 = _structs(raw)
    n = u32.unpack_from(raw, 12)[0]
    offset = 12 + n
    offset += -offset % 8
    return f64.unpack_from(raw, 4 + offset)[0]


def decode_stamp_ns(raw) -> int:
    """``header.stamp`` of a message that starts with a std_msgs/Header, ns."""
    _, u32 = _structs(raw)
    sec = u32.unpack_from(raw, 4)[0]
    if sec >= 1 << 31:
        sec -= 1 << 32                      # int32
    return sec * 1_000_000_000 + u32.unpack_from(raw, 8)[0]
