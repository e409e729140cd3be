"""Benchmarks of the companion stack; prints what it measured, nothing is asserted.

    python -m companion.bench            # full-stack lockstep speed: 60 s PID hover

The full-stack figure includes the emulator process (physics, autopilot, MAVLink encoding),
the UDP round trip of every 50 ms step and the companion's PID and link.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

from companion.config import load_vehicle
from companion.control.base import HoldReference
from companion.control.pid import PositionPID
from companion.embedded import default_vehicle
from companion.flight import mission
from companion.model.quadrotor import NominalModel
from companion.modes.session import Session, SessionOptions


def lockstep_hover(duration_s: float, seed: int = 0) -> tuple[float, float]:
    """Hover ``duration_s`` [s] in OFFBOARD with the PID; returns (simulated s, wall s)."""
    vehicle = load_vehicle(default_vehicle())
    with Session(SessionOptions(vehicle=vehicle, seed=seed, zenoh=False)) as session:
        loop = session.loop
        mission.wait_ready(loop)
        hover = mission.take_off(loop, 1.0)
        hold = HoldReference(mission.takeoff_hold_point(hover, 1.0))
        pid = PositionPID(NominalModel.from_vehicle(vehicle), hold)
        mission.start_offboard(loop, pid)
        t0, w0 = loop.last_state.t if loop.last_state else 0.0, time.perf_counter()
        mission.fly_for(loop, pid, duration_s)
        wall = time.perf_counter() - w0
        sim = (loop.last_state.t if loop.last_state else 0.0) - t0
    return sim, wall


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.bench", description=__doc__)
    p.add_argument("--duration", type=float, default=60.0, help="hover duration [s]")
    args = p.parse_args(argv)
    sim, wall = lockstep_hover(args.duration)
    print(
        f"full-stack lockstep hover (emulator + MAVLink + PID): {sim:.1f} s simulated in "
        f"{wall:.2f} s wall = {sim / wall:.0f}x real time ({sim / 0.05:.0f} steps, "
        f"{wall / (sim / 0.05) * 1e3:.2f} ms/step)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
