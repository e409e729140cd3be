"""The emulator's parameters as PX4 serves them over the MAVLink parameter protocol.

- PX4's own names, types and defaults (:mod:`.px4_params`, from PX4's metadata), with the
  values the PX4 SITL SIH quadrotor boots with where its airframe scripts change the default
  (measured with PARAM_REQUEST_LIST on ``../shared/px4_sih``). A parameter that changes the
  emulator's behaviour is PX4's parameter for it (COM_OF_LOSS_T, MIS_TAKEOFF_ALT, ...): its
  value lives in the emulator and is read and written through :class:`Param`'s accessors.
- The emulator's own SIM_* parameters (payload, battery swap, lockstep), which PX4 lacks.
- INT32 values travel byte-wise in the float field (PX4's PARAM_ENCODE_BYTEWISE).
- ``_HASH_CHECK`` (index 65535, UINT32, PX4's name) is a CRC32 over the names and values.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.mavlink.px4_params import PX4_PARAMS

M = mavlink
HASH_NAME = "_HASH_CHECK"
HASH_INDEX = 65535
TYPES = {"INT32": M.MAV_PARAM_TYPE_INT32, "REAL32": M.MAV_PARAM_TYPE_REAL32}
# PX4 SITL SIH quadrotor boot values that differ from the metadata default (rc.mc_defaults and
# airframe 10040_sihsim_quadx; measured 2026-12-16)
SITL_VALUES: dict[str, float] = {
    "SYS_AUTOSTART": 10040,
    "MAV_TYPE": 2,
    "MAV_PROTO_VER": 2,
    "NAV_ACC_RAD": 2.0,
    "RTL_RETURN_ALT": 30.0,
    "RTL_DESCEND_ALT": 10.0,
    "COM_RC_IN_MODE": 1,
    "COM_LOW_BAT_ACT": 3,
    "COM_CPU_MAX": -1.0,
    "COM_RAM_MAX": -1.0,
    "MC_AT_EN": 1,
    "SYS_FAILURE_EN": 1,
    "BAT1_N_CELLS": 4,
}


@dataclass
class Param:
    """One parameter: name, MAV_PARAM_TYPE, accessors and the allowed range on PARAM_SET
    (``set`` None: read-only)."""

    name: str
    kind: int
    get: Callable[[], float]
    set: Callable[[float], None] | None
    lo: float = -math.inf
    hi: float = math.inf


def stored(name: str, kind: int, value: float) -> Param:
    """A parameter that only keeps its value (no effect on the emulator)."""
    box = [value]

    def put(v: float) -> None:
        box[0] = v

    return Param(name, kind, lambda: box[0], put)


def to_wire(kind: int, value: float) -> float:
    """The PARAM_VALUE float for ``value``: INT32 and UINT32 byte-wise, REAL32 as it is."""
    if kind == M.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    if kind == M.MAV_PARAM_TYPE_UINT32:
        return float(struct.unpack("<f", struct.pack("<I", int(value) & 0xFFFFFFFF))[0])
    return float(value)


def from_wire(kind: int, raw: float, sent_kind: int) -> float:
    """A PARAM_SET value: INT32 byte-wise when the sender says INT32 (as QGC and MAVSDK do for
    PX4), otherwise the float as it is."""
    if kind == M.MAV_PARAM_TYPE_INT32 and sent_kind == M.MAV_PARAM_TYPE_INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


class ParamTable:
    """Ordered parameters with lookup by name and index."""

    def __init__(self, own: list[Param], overrides: dict[str, Param]) -> None:
        """``own``: emulator-only parameters; ``overrides``: PX4 names whose value the
        emulator owns (behaviour parameters)."""
        params: list[Param] = []
        for name, kind_name, default in PX4_PARAMS:
            if name in overrides:
                params.append(overrides[name])
            else:
                params.append(stored(name, TYPES[kind_name], SITL_VALUES.get(name, default)))
        missing = sorted(set(overrides) - {p.name for p in params})
        if missing:
            raise ValueError(f"behaviour parameters {missing} are not PX4 parameters")
        self.params = params + own
        self._index = {p.name: i for i, p in enumerate(self.params)}

    def __len__(self) -> int:
        return len(self.params)

    def find(self, name: str, index: int) -> int | None:
        """The index of ``name``, or of ``index`` when the name is empty (PARAM_REQUEST_READ)."""
        if name:
            return self._index.get(name)
        return index if 0 <= index < len(self.params) else None

    def value_message(self, index: int) -> mavlink.MAVLink_message:
        p = self.params[index]
        return M.MAVLink_param_value_message(
            p.name.encode(), to_wire(p.kind, p.get()), p.kind, len(self.params), index
        )

    def hash_message(self) -> mavlink.MAVLink_message:
        """``_HASH_CHECK``: CRC32 over every name and value (PX4 sends it after the list)."""
        crc = 0
        for p in self.params:
            crc = zlib.crc32(p.name.encode(), crc)
            crc = zlib.crc32(struct.pack("<f", to_wire(p.kind, p.get())), crc)
        return M.MAVLink_param_value_message(
            HASH_NAME.encode(),
            to_wire(M.MAV_PARAM_TYPE_UINT32, crc),
            M.MAV_PARAM_TYPE_UINT32,
            len(self.params),
            HASH_INDEX,
        )
