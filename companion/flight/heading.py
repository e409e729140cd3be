"""The heading sent in SET_ATTITUDE_TARGET's quaternion: the integral of the commanded yaw rate.

PX4's attitude controller tracks the quaternion's yaw (``MC_YAW_P``) and adds
``body_yaw_rate`` as a feed-forward. A quaternion that carries the *measured* yaw therefore
leaves the heading without feedback: on PX4 SIH the heading wandered by up to 40 deg in a lap
while the companion asked for no yaw rate (README, "The heading PX4 was never asked to hold").
:class:`HeadingSetpoint` holds the heading the controllers' model assumes instead: it starts at
the measured yaw and integrates the commanded yaw rate, so PX4 corrects any drift.
"""

from __future__ import annotations

import math

from companion.control.base import wrap_angle

MAX_LEAD = math.radians(30.0)
"""Largest heading setpoint lead over the measured yaw [rad]: a vehicle that cannot turn (on
the ground, saturated) does not wind the setpoint up."""


class HeadingSetpoint:
    """Heading setpoint [rad, ENU yaw] for a stream of yaw-rate commands [rad/s, ENU up]."""

    def __init__(self, max_lead: float = MAX_LEAD) -> None:
        if not 0.0 < max_lead <= math.pi:
            raise ValueError(f"max_lead = {max_lead!r} rad: allowed (0, pi]")
        self.max_lead = max_lead
        self._yaw: float | None = None
        self._t = 0.0
        self._rate = 0.0

    def anchor(self, yaw: float, t: float) -> float:
        """Restart at the measured ``yaw`` [rad] at time ``t`` [s] (no controller flying)."""
        self._yaw, self._t, self._rate = wrap_angle(yaw), t, 0.0
        return self._yaw

    def advance(self, yaw: float, yaw_rate: float, t: float) -> float:
        """The setpoint at time ``t`` [s] for the measured ``yaw`` [rad]: the previous setpoint
        moved by the previous command's rate over the elapsed time, kept within ``max_lead``
        of ``yaw``; ``yaw_rate`` [rad/s] is the rate commanded from ``t`` on."""
        if self._yaw is None or not t >= self._t:
            heading = wrap_angle(yaw)
        else:
            moved = self._yaw + self._rate * (t - self._t)
            lead = max(-self.max_lead, min(self.max_lead, wrap_angle(moved - yaw)))
            heading = wrap_angle(yaw + lead)
        self._yaw, self._t, self._rate = heading, t, yaw_rate
        return heading
