"""The emulator's side of the wire: its state encoded as PX4 would send it (NED/FRD).

The emulator converts frames here and only here (the companion has its own conversion on
purpose, so that an encoding bug cannot hide by being the same on both sides).

Conventions on the wire: positions and velocities NED [m, m/s]; attitude quaternion (w, x, y,
z) rotating NED to FRD; ATTITUDE Euler angles Z-Y-X (PX4); body rates FRD [rad/s]; thrust
normalised 0..1; battery voltage [mV]; ``time_boot_ms`` the simulated time since boot.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.autopilot.commander import OffboardSetpoint
from sim_autopilot.physics import frames

# type_mask bits of SET_ATTITUDE_TARGET
IGNORE_ROLL_RATE = 1
IGNORE_PITCH_RATE = 2
IGNORE_YAW_RATE = 4
IGNORE_THRUST = 64
IGNORE_ATTITUDE = 128

# Origin of the local frame (GPS_GLOBAL_ORIGIN): PX4 SIH's default start point, SIH_LOC_LAT0,
# SIH_LOC_LON0 and SIH_LOC_H0 (PX4_HOME_* unset), so that altitudes are AMSL as on PX4 SITL
ORIGIN_LAT_DEG = 47.397742
ORIGIN_LON_DEG = 8.545594
ORIGIN_ALT_M = 489.4
EARTH_RADIUS_M = 6_378_137.0


def rotate_to_body(
    roll: float, pitch: float, yaw: float, v_enu: tuple[float, float, float]
) -> tuple[float, float, float]:
    """A world vector (ENU) expressed in the FLU body frame: ``R^T v``."""
    r = frames.euler_to_rotation(roll, pitch, yaw)
    x, y, z = v_enu
    return (
        float(r[0, 0] * x + r[1, 0] * y + r[2, 0] * z),
        float(r[0, 1] * x + r[1, 1] * y + r[2, 1] * z),
        float(r[0, 2] * x + r[1, 2] * y + r[2, 2] * z),
    )


def setpoint_from_wire(msg: mavlink.MAVLink_set_attitude_target_message) -> OffboardSetpoint:
    """Decode SET_ATTITUDE_TARGET per its type_mask into the emulator's frames.

    Raises ValueError for a non-finite or non-unit quaternion or a thrust outside 0..1, so the
    caller can count and drop it (PX4 ignores such setpoints).
    """
    mask = int(msg.type_mask)
    roll = pitch = yaw = yaw_rate = thrust = None
    if not mask & IGNORE_ATTITUDE:
        q = tuple(float(c) for c in msg.q)
        norm = math.sqrt(sum(c * c for c in q))
        if not all(math.isfinite(c) for c in q) or abs(norm - 1.0) > 0.01:
            raise ValueError(f"SET_ATTITUDE_TARGET.q = {q}: not a unit quaternion")
        w, x, y, z = (c / norm for c in q)
        roll, pitch, yaw = frames.q_ned_frd_to_euler((w, x, y, z))
    if not mask & IGNORE_YAW_RATE:
        rate = float(msg.body_yaw_rate)
        if not math.isfinite(rate):
            raise ValueError(f"SET_ATTITUDE_TARGET.body_yaw_rate = {rate}: not finite")
        yaw_rate = -rate  # FRD body z is down; ENU yaw is about up
    if not mask & IGNORE_THRUST:
        thrust = float(msg.thrust)
        if not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            raise ValueError(f"SET_ATTITUDE_TARGET.thrust = {thrust}: allowed range is [0, 1]")
    return OffboardSetpoint(roll, pitch, yaw, yaw_rate, thrust)


def local_to_global(x_e: float, y_n: float, z_u: float) -> tuple[int, int, int]:
    """Flat-earth ENU offset from the origin to (lat e7, lon e7, alt mm AMSL)."""
    lat = ORIGIN_LAT_DEG + math.degrees(y_n / EARTH_RADIUS_M)
    lon = ORIGIN_LON_DEG + math.degrees(
        x_e / (EARTH_RADIUS_M * math.cos(math.radians(ORIGIN_LAT_DEG)))
    )
    return round(lat * 1e7), round(lon * 1e7), round((ORIGIN_ALT_M + z_u) * 1000)


def global_to_local(lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """Flat-earth (lat, lon) [deg] to the ENU offset (east, north) [m] from the origin."""
    north = math.radians(lat_deg - ORIGIN_LAT_DEG) * EARTH_RADIUS_M
    east = math.radians(lon_deg - ORIGIN_LON_DEG) * EARTH_RADIUS_M
    return east * math.cos(math.radians(ORIGIN_LAT_DEG)), north


def amsl_to_up(alt_amsl_m: float) -> float:
    """An altitude above mean sea level [m] as the height in the local frame (ENU up) [m]."""
    return alt_amsl_m - ORIGIN_ALT_M
