"""MAVLink messages PX4 sends that pymavlink 2.4.50's dialects lack.

PROTOCOL_VERSION (id 300, MAVLink 2 only): ``version``, ``min_version``, ``max_version``
(uint16, e.g. 200 for MAVLink 2.0), ``spec_version_hash`` and ``library_version_hash`` (8 bytes
each). CRC extra 217, computed from the field list as pymavlink's generator does.
"""

from __future__ import annotations

import struct
from typing import ClassVar

from pymavlink.dialects.v20 import common as mavlink

PROTOCOL_VERSION_ID = 300
PROTOCOL_VERSION_CRC_EXTRA = 217
_PACKER = struct.Struct("<HHH8B8B")


class ProtocolVersionMessage(mavlink.MAVLink_message):  # type: ignore[misc]
    """PROTOCOL_VERSION, packed like pymavlink's generated messages."""

    id = PROTOCOL_VERSION_ID
    msgname = "PROTOCOL_VERSION"
    fieldnames: ClassVar[list[str]] = [
        "version",
        "min_version",
        "max_version",
        "spec_version_hash",
        "library_version_hash",
    ]
    crc_extra = PROTOCOL_VERSION_CRC_EXTRA

    def __init__(self, version: int, min_version: int, max_version: int) -> None:
        mavlink.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = [0] * 8
        self.library_version_hash = [0] * 8

    def pack(self, mav: mavlink.MAVLink, force_mavlink1: bool = False) -> bytes:
        payload = _PACKER.pack(
            self.version,
            self.min_version,
            self.max_version,
            *self.spec_version_hash,
            *self.library_version_hash,
        )
        data: bytes = self._pack(mav, self.crc_extra, payload, force_mavlink1=force_mavlink1)
        return data


def unpack_protocol_version(payload: bytes) -> tuple[int, int, int]:
    """(version, min_version, max_version) of a PROTOCOL_VERSION payload (MAVLink 2 trims
    trailing zero bytes, so it is padded back first)."""
    version, lo, hi = struct.unpack_from("<HHH", payload.ljust(_PACKER.size, b"\0"))
    return int(version), int(lo), int(hi)
