"""PX4 flight modes and their MAVLink ``custom_mode`` / ``base_mode`` encoding.

PX4 packs ``custom_mode = (main_mode << 16) | (sub_mode << 24)``; DO_SET_MODE (176) carries
``param1`` = base mode (bit 0: custom mode enabled), ``param2`` = main mode, ``param3`` = sub
mode (PX4 ``px4_custom_mode.h``). The HEARTBEAT ``base_mode`` flags are those PX4 v1.16 SITL
sends (measured: Hold disarmed 29, Hold armed 157, Offboard armed 145, Position armed 209).
"""

from __future__ import annotations

import enum

FLAG_CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
FLAG_AUTO = 4
FLAG_GUIDED = 8
FLAG_STABILIZE = 16
FLAG_MANUAL_INPUT = 64
FLAG_ARMED = 128


class Mode(enum.Enum):
    """The PX4 modes the emulator implements, valued by (main, sub)."""

    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)  # "Hold"
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        """The HEARTBEAT ``custom_mode`` value."""
        main, sub = self.value
        return (main << 16) | (sub << 24)

    def base_mode(self, armed: bool) -> int:
        """The HEARTBEAT ``base_mode`` flags PX4 sends in this mode."""
        flags = FLAG_CUSTOM | FLAG_STABILIZE | (FLAG_ARMED if armed else 0)
        main: int = self.value[0]
        if main == 4:
            flags |= FLAG_AUTO | FLAG_GUIDED
        elif self is Mode.POSCTL:
            flags |= FLAG_MANUAL_INPUT
        return flags

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Mode | None:
        """The mode for DO_SET_MODE's (main, sub), or None when the emulator lacks it.

        PX4 treats AUTO with sub mode 0 as "auto, keep sub mode"; it is mapped to Hold here.
        """
        if main == 4 and sub == 0:
            return cls.AUTO_LOITER
        for mode in cls:
            if mode.value == (main, sub) or (mode.value[0] == main and main in (3, 6)):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Mode | None:
        """Decode a HEARTBEAT ``custom_mode``."""
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
