"""Physics-only lockstep speed benchmark: simulated seconds per wall-clock second.

Flies a hover of ``--duration`` simulated seconds (default 60 s, in the air at 1 m) with the
truth physics alone (no MAVLink, no autopilot): a new voltage-compensated hover command every
control period (20 Hz, as the companion sends) and :meth:`TruthVehicle.truth` read every
telemetry period (50 Hz). Prints one line with the real-time factor.

    python -m sim_autopilot.bench [--config FILE] [--wind FILE] [--dt S] [--duration S]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim_autopilot.config import EmulatorConfig, load_emulator
from sim_autopilot.physics.vehicle import (
    CONTROL_PERIOD,
    TELEMETRY_PERIOD,
    InnerLoopCommand,
    TruthVehicle,
    hover_thrust_acc,
    thrust_command_for,
)
from sim_autopilot.wind import WindField, load_wind
from windnav_config import config_path


@dataclass(frozen=True, slots=True)
class BenchResult:
    """Outcome of one run: simulated time [s], wall time [s], physics steps, final altitude [m]."""

    sim_s: float
    wall_s: float
    steps: int
    final_z: float

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_s / self.wall_s

    @property
    def us_per_step(self) -> float:
        """Wall time per physics step [us]."""
        return 1e6 * self.wall_s / self.steps


def run(
    cfg: EmulatorConfig, wind: WindField, dt: float, duration: float, seed: int = 0
) -> BenchResult:
    """Fly the hover and time it (``time.perf_counter``)."""
    vehicle = TruthVehicle(cfg, wind, np.random.default_rng(seed), dt, position=(0.0, 0.0, 1.0))
    n_steps = vehicle.steps_per(duration)
    n_control = vehicle.steps_per(CONTROL_PERIOD)
    n_telemetry = vehicle.steps_per(TELEMETRY_PERIOD)
    T_d = hover_thrust_acc(cfg.body.mass)
    cmd = InnerLoopCommand(0.0, 0.0, 0.0, 0.0)
    step = vehicle.step
    start = time.perf_counter()
    for k in range(n_steps):
        if k % n_control == 0:
            T_c = thrust_command_for(T_d, vehicle.voltage, cfg.thrust)
            cmd = InnerLoopCommand(0.0, 0.0, 0.0, T_c)
        step(cmd)
        if k % n_telemetry == 0:
            vehicle.truth()
    wall = time.perf_counter() - start
    return BenchResult(vehicle.t, wall, n_steps, vehicle.truth().p_enu[2])


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, run the benchmark, print one result line; returns the exit code."""
    parser = argparse.ArgumentParser(prog="python -m sim_autopilot.bench", description=__doc__)
    parser.add_argument("--config", type=Path, default=None, help="emulator file")
    parser.add_argument("--wind", type=Path, default=None, help="wind file (default: config's)")
    parser.add_argument("--dt", type=float, default=0.0025, help="physics step [s]")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated time [s]")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    config = args.config or Path(config_path("emulator", "default.toml"))
    cfg = load_emulator(config)
    wind_path = args.wind if args.wind is not None else Path(cfg.wind.file)
    wind = load_wind(wind_path)
    result = run(cfg, wind, args.dt, args.duration, args.seed)
    print(
        f"physics lockstep hover: {result.sim_s:.1f} s simulated in {result.wall_s:.3f} s wall "
        f"= {result.realtime_factor:.0f}x real time ({result.steps} steps at "
        f"{1.0 / args.dt:.0f} Hz, {result.us_per_step:.1f} us/step; "
        f"config {config.name}, wind {wind_path.name})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
