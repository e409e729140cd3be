"""``companion sysid --routine roll|pitch|thrust|hover-weights``: fly identification routines.

Every flight is one session (against the bundled emulator: a fresh emulator, hence a full
battery) and leaves one MCAP file in ``--out`` with metadata naming the routine, the axis, the
added mass and the seed. On the emulator the added mass is set over MAVLink (PARAM_SET
``SIM_PAYLOAD_KG``); on a real vehicle the routine stops and asks the operator to change the
weight and fit a full battery.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.flight.testbed import Testbed, detect
from companion.modes.session import Session, SessionOptions
from sysid import routines, signals

ROUTINES = ("roll", "pitch", "thrust", "hover-weights")
RBS_F_MIN_HZ = 0.25  # longest dwell 2 s: what a 4 m box allows at 12..24 deg
DEFAULT_MASSES = (-0.2, 0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


@dataclass(frozen=True, slots=True)
class SysidOptions:
    """What to fly and where to put it."""

    session: SessionOptions
    routine: str
    out: Path
    signal: str = "rbs"  # "block" | "rbs"
    amplitude_deg: float = 15.0
    period_s: float = 2.0
    duration_s: float = 40.0
    masses: tuple[float, ...] = DEFAULT_MASSES
    thrust_levels: tuple[float, ...] = (0.45, 0.75)
    progress: bool = True
    ask_operator: Callable[[str], str] = input
    battery_drain_s: float = 40.0  # PX4 SIH: one hover from full to low battery [s]


def _attitude_signal(opts: SysidOptions) -> signals.Signal:
    if opts.signal == "block":
        return signals.block_wave(opts.amplitude_deg, opts.period_s, duration_s=opts.duration_s)
    if opts.signal == "rbs":
        rng = np.random.default_rng(opts.session.seed)
        return signals.random_binary_signal(
            rng, opts.amplitude_deg, opts.duration_s, f_min_hz=RBS_F_MIN_HZ
        )
    raise ValueError(f"signal {opts.signal!r}: allowed 'block', 'rbs'")


def _flight(opts: SysidOptions, name: str, **metadata: str) -> SessionOptions:
    meta = {"mode": "sysid", "routine": name, "seed": str(opts.session.seed), **metadata}
    return dataclasses.replace(
        opts.session, record=opts.out / f"{name}.mcap", metadata=tuple(meta.items())
    )


def _summary(result: routines.RoutineResult, record: Path | None) -> dict[str, Any]:
    return {
        "name": result.name,
        "t_start_s": result.t_start,
        "t_end_s": result.t_end,
        "samples": len(result.states),
        "record": str(record) if record else None,
    }


def run_sysid(opts: SysidOptions) -> dict[str, Any]:
    """Fly the routine; returns the machine-readable summary (also written to OUT)."""
    if opts.routine not in ROUTINES:
        raise ValueError(f"routine {opts.routine!r}: allowed {list(ROUTINES)}")
    opts.out.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    vehicle = opts.session.vehicle
    flights: list[dict[str, Any]] = []
    if opts.routine in ("roll", "pitch"):
        session = _flight(opts, opts.routine, axis=opts.routine, signal=opts.signal)
        with Session(session) as s:
            result = routines.fly_attitude(
                s.loop, vehicle, opts.routine, _attitude_signal(opts), opts.duration_s
            )
        flights.append(_summary(result, session.record))
    elif opts.routine == "thrust":
        wave = signals.thrust_block_wave(
            opts.period_s,
            opts.thrust_levels,
            duration_s=opts.duration_s,
            rng=np.random.default_rng(opts.session.seed),
        )
        session = _flight(opts, "thrust", signal="thrust_block_wave")
        with Session(session) as s:
            result = routines.fly_thrust(s.loop, vehicle, wave, opts.duration_s)
        flights.append(_summary(result, session.record))
    else:
        flights = _hover_weights(opts)
    summary = {
        "mode": "sysid",
        "routine": opts.routine,
        "seed": opts.session.seed,
        "lockstep": opts.session.connect is None,
        "flights": flights,
        "wall_time_s": time.monotonic() - wall0,
    }
    (opts.out / "sysid.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _hover_weights(opts: SysidOptions) -> list[dict[str, Any]]:
    flights = []
    testbed: Testbed | None = None
    bar = tqdm(opts.masses, desc="hover with weights", unit="mass", disable=not opts.progress)
    for mass in bar:
        name = f"hover_{mass:+.2f}kg"
        session = _flight(opts, name, mass_added=f"{mass:.6g}")
        with Session(session) as s:
            if testbed is None:
                testbed = detect(s.link, opts.ask_operator)
                testbed.drain_s = opts.battery_drain_s
            try:
                testbed.prepare_hover(s.link, mass)
                s.loop.event(f"added mass {mass:+.3f} kg ({testbed.kind})")
                result = routines.fly_hover_until_low_battery(
                    s.loop,
                    opts.session.vehicle,
                    mass,
                    stop_at_battery_pct=testbed.stop_at_battery_pct,
                )
            finally:
                testbed.restore(s.link)
        summary = _summary(result, session.record) | {"mass_added_kg": mass}
        flights.append(summary)
        bar.set_postfix(mass=f"{mass:+.2f}", hover_s=f"{result.t_end - result.t_start:.0f}")
    return flights
