"""Benchmark: the companion against PX4 SIH run faster than real time.

    python -m tests.px4_speed_bench [--speeds 1 2 4 8] [--config V.toml]

For each ``PX4_SIM_SPEED_FACTOR`` it boots one PX4 (``tests/px4_sih.py``), flies the PID
square and prints the loop's speed-up (simulated / wall seconds), the share of the 20 Hz
control steps it made (steps x 50 ms / simulated time), the contour RMSE and the lap time.
Timings depend on the machine's load: this prints what it measured, nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from companion.config import load_vehicle
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.session import SessionOptions
from tests import px4_sih
from tests.paths import ROOT


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.px4_speed_bench", description=__doc__)
    parser.add_argument("--speeds", type=float, nargs="+", default=[1.0, 2.0, 4.0, 8.0])
    parser.add_argument(
        "--config", type=Path, default=ROOT / "config" / "vehicle" / "px4_sih_prior.toml"
    )
    args = parser.parse_args()
    vehicle = load_vehicle(args.config)
    print("| speed factor | loop speed-up | steps made / due | contour RMSE [m] | lap time [s] |")
    print("|---|---|---|---|---|")
    for speed in args.speeds:
        with px4_sih.running(speed=speed) as px4:
            session = SessionOptions(vehicle=vehicle, connect=px4.url, zenoh=False)
            r = run_fly(FlyOptions(session=session, path="square", progress=False))
        made = r["steps"] * 0.05 / r["sim_time_s"]
        print(
            f"| {speed:g} | {r['loop_speedup']:.2f} | {made:.2f} | {r['contour_rmse_m']:.3f} | "
            f"{r['lap_time_s']:.1f} |",
            flush=True,
        )
        print(json.dumps({"speed": speed, **{k: r[k] for k in ("sim_time_s", "wall_time_s")}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
