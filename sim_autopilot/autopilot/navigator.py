"""The autopilot's navigator: flies a route of legs (missions, Return, DO_REPOSITION).

A leg is a goal in the local ENU frame [m] (a NaN coordinate: where the vehicle is when the leg
starts), flown straight with a setpoint (the "carrot") that moves toward the goal at the cruise
speed horizontally (MPC_XY_CRUISE, or DO_CHANGE_SPEED's) and at most ``CLIMB_RATE`` vertically,
never more than ``LEAD_M`` ahead of the vehicle; the hold controller tracks it with the
carrot's velocity as feedforward. A leg is reached within NAV_ACC_RAD horizontally and
``ALT_RADIUS_M`` vertically (PX4's NAV_ACC_RAD, NAV_MC_ALT_RAD). A landing leg flies to its
(x, y) at the current height, then descends at MPC_LAND_SPEED until the vehicle is landed. A
speed leg only changes the cruise speed. Reached mission items are queued in ``reached``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

Vec = tuple[float, float, float]
CLIMB_RATE = 1.5  # [m/s] vertical speed of the carrot (PX4's MPC_TKO_SPEED default)
LEAD_M = 2.0  # how far the carrot may run ahead of the vehicle [m]
ALT_RADIUS_M = 0.8  # NAV_MC_ALT_RAD [m]
DECEL = 1.5  # [m/s^2] the carrot slows down toward each goal (sqrt(2 a d))


@dataclass(frozen=True, slots=True)
class Leg:
    """Fly to ``goal`` (ENU [m], NaN: the vehicle's coordinate at the leg's start); ``land``:
    descend there until landed; ``speed`` [m/s]: only set the cruise speed; ``seq``: the
    mission item it completes (None: not a mission item)."""

    goal: Vec = (math.nan, math.nan, math.nan)
    land: bool = False
    speed: float | None = None
    seq: int | None = None


@dataclass(frozen=True, slots=True)
class NavSetpoint:
    """What the hold controller tracks: position and velocity feedforward (ENU)."""

    target: Vec
    v_ff: Vec
    landing: bool  # descending to land: idle on the ground


class Navigator:
    """The route being flown; empty when there is none."""

    def __init__(self) -> None:
        self.legs: deque[Leg] = deque()
        self.reached: deque[int] = deque()
        self.speed: float | None = None  # DO_CHANGE_SPEED override of the cruise speed
        self._goal: Vec | None = None
        self._carrot: Vec = (0.0, 0.0, 0.0)
        self.last_goal: Vec | None = None  # where the route ended: hold there

    @property
    def active(self) -> bool:
        return bool(self.legs)

    def start(self, legs: list[Leg], p: Vec) -> None:
        """Fly ``legs`` from position ``p``."""
        self.legs = deque(legs)
        self.speed = None
        self._goal = None
        self._carrot = p
        self.last_goal = None

    def clear(self) -> None:
        self.legs.clear()
        self._goal = None

    def step(
        self, dt: float, p: Vec, landed: bool, cruise: float, land_speed: float, acc_radius: float
    ) -> NavSetpoint | None:
        """Advance the carrot by ``dt`` [s] from the vehicle at ``p``; None: route done."""
        while self.legs and self.legs[0].speed is not None:
            self.speed = self.legs[0].speed
            self._finish()
        if not self.legs:
            return None
        leg = self.legs[0]
        if self._goal is None:
            self._goal = tuple(
                g if math.isfinite(g) else c for g, c in zip(leg.goal, p, strict=True)
            )  # type: ignore[assignment]
        goal = self._goal
        assert goal is not None
        horizontal = math.hypot(goal[0] - p[0], goal[1] - p[1])
        speed = self.speed if self.speed is not None else cruise
        speed = min(speed, math.sqrt(2.0 * DECEL * horizontal))
        if leg.land and horizontal <= acc_radius:
            if landed:
                self._finish()
                self.last_goal = p  # on the ground where it landed
                return NavSetpoint(p, (0.0, 0.0, 0.0), True)
            z = max(p[2] - LEAD_M, self._carrot[2] - land_speed * dt)
            self._carrot = (goal[0], goal[1], z)
            return NavSetpoint(self._carrot, (0.0, 0.0, -land_speed), True)
        aim = (goal[0], goal[1], p[2] if leg.land else goal[2])
        if not leg.land and horizontal <= acc_radius and abs(goal[2] - p[2]) <= ALT_RADIUS_M:
            self._finish()
            return NavSetpoint(aim, (0.0, 0.0, 0.0), False)
        v_ff = self._move_carrot(dt, p, aim, speed)
        return NavSetpoint(self._carrot, v_ff, False)

    def _move_carrot(self, dt: float, p: Vec, aim: Vec, speed: float) -> Vec:
        c = self._carrot
        dx, dy, dz = aim[0] - c[0], aim[1] - c[1], aim[2] - c[2]
        dist = math.hypot(dx, dy)
        step = min(dist, speed * dt)
        ux, uy = (dx / dist, dy / dist) if dist > 1e-9 else (0.0, 0.0)
        sz = max(-CLIMB_RATE * dt, min(CLIMB_RATE * dt, dz))
        c = (c[0] + ux * step, c[1] + uy * step, c[2] + sz)
        off = (c[0] - p[0], c[1] - p[1], c[2] - p[2])
        lead = math.sqrt(sum(o * o for o in off))
        if lead > LEAD_M:
            k = LEAD_M / lead
            c = (p[0] + off[0] * k, p[1] + off[1] * k, p[2] + off[2] * k)
        self._carrot = c
        vz = CLIMB_RATE * math.copysign(1.0, dz) if abs(dz) > CLIMB_RATE * dt else 0.0
        return (
            ux * speed if dist > speed * dt else 0.0,
            uy * speed if dist > speed * dt else 0.0,
            vz,
        )

    def _finish(self) -> None:
        leg = self.legs.popleft()
        if self._goal is not None:
            self.last_goal = self._goal
        self._goal = None
        if leg.seq is not None:
            self.reached.append(leg.seq)
