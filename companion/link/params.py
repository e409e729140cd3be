"""MAVLink parameter values as PX4 puts them on the wire.

PX4 (like most autopilots) encodes integer parameters *bytewise*: a MAV_PARAM_TYPE_INT32
value travels as the float32 whose four bytes are the integer's (``param_value`` of an INT32
parameter 4 reads 5.6e-45 as a float). A REAL32 parameter is the float itself.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

from companion.errors import UsageError

M = mavlink
_INT_FORMATS = {
    M.MAV_PARAM_TYPE_UINT8: "<B",
    M.MAV_PARAM_TYPE_INT8: "<b",
    M.MAV_PARAM_TYPE_UINT16: "<H",
    M.MAV_PARAM_TYPE_INT16: "<h",
    M.MAV_PARAM_TYPE_UINT32: "<I",
    M.MAV_PARAM_TYPE_INT32: "<i",
}


def decode(wire_value: float, param_type: int) -> float:
    """The parameter's value from ``param_value`` and ``param_type`` (bytewise integers)."""
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(wire_value)
    raw = struct.pack("<f", wire_value)
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, raw[:size])[0])


def encode(value: float, param_type: int) -> float:
    """``param_value`` to send for ``value`` of a parameter of ``param_type``.

    Raises UsageError for an integer type given a non-integer or out-of-range value, and for
    the few integers whose bytes are a signalling NaN (a Python float, pymavlink's field type,
    cannot carry them).
    """
    fmt = _INT_FORMATS.get(param_type)
    if fmt is None:
        return float(value)
    if value != int(value):
        raise UsageError(f"parameter value {value!r}: an integer parameter needs an integer")
    size = struct.calcsize(fmt)
    try:
        raw = struct.pack(fmt, int(value)) + b"\x00" * (4 - size)
    except struct.error as exc:
        raise UsageError(f"parameter value {value!r}: out of range for {fmt[1:]}") from exc
    wire = float(struct.unpack("<f", raw)[0])
    if decode(wire, param_type) != int(value):
        raise UsageError(f"parameter value {value!r}: its bytes are a NaN a float cannot carry")
    return wire
