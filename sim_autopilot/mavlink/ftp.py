"""MAVLink FTP, answered with a NAK: the emulator has no file system to offer.

Every request gets the NAK a PX4 without the file gives (opcode 129, ``size`` 1, ``data[0]``
the error), so that a client (MAVProxy's parameter download, QGC's component information)
falls back to its other protocol at once instead of retrying until its timeout. Payload
layout (MAVLink FTP): seq uint16, session uint8, opcode uint8, size uint8, req_opcode uint8,
burst_complete uint8, padding uint8, offset uint32, data[239].
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

NAK = 129
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_NOT_FOUND = 10
OPEN_FILE_RO, LIST_DIRECTORY = 4, 3
_HEADER = struct.Struct("<HBBBBBBI")


def nak_for(payload: bytes | list[int], target: tuple[int, int]) -> mavlink.MAVLink_message:
    """The NAK answering an FTP request ``payload`` from ``target`` (system, component):
    FileNotFound for opening or listing, UnknownCommand for anything else."""
    raw = bytes(payload).ljust(_HEADER.size, b"\0")
    seq, session, opcode, _, _, _, _, _ = _HEADER.unpack_from(raw)
    error = ERR_FILE_NOT_FOUND if opcode in (OPEN_FILE_RO, LIST_DIRECTORY) else ERR_UNKNOWN_COMMAND
    header = _HEADER.pack((seq + 1) & 0xFFFF, session, NAK, 1, opcode, 0, 0, 0)
    body = header + bytes([error])
    return mavlink.MAVLink_file_transfer_protocol_message(
        0, target[0], target[1], list(body.ljust(251, b"\0"))
    )


def unpack(payload: bytes | list[int]) -> tuple[int, int, int, int, int]:
    """(seq, opcode, size, req_opcode, data[0]) of an FTP payload."""
    raw = bytes(payload).ljust(_HEADER.size + 1, b"\0")
    seq, _, opcode, size, req_opcode, _, _, _ = _HEADER.unpack_from(raw)
    return seq, opcode, size, req_opcode, raw[_HEADER.size]
