"""Benchmark: what PX4's estimator reports against SIH's truth, in the MPCC lap.

    python -m tests.px4_truth_bench [--altitudes 1 2.5] [--laps 3] [--input-change 5]
                                    [--offset-free 0 0.5] [--delta 0.05 0.01]
                                    [--rate-max 0 220]

For each altitude, MPCC ``input_change`` weight (default: the configured one), offset-free
filter time constant (``disturbance_tau_s``, default 0: off), collision probability per
constraint ``delta`` (default: the configured one), attitude rate limit of the command bounds
(``attitude_rate_max_deg``, default 0: none) and lap it boots one PX4
(``tests/px4_sih.py``), collects SIH's truth (HIL_STATE_QUATERNION) while the companion flies
the MPCC lemniscate with the vehicle identified on SIH, and prints per lap: how often the truth
touched the ground (1 is the landing at the end), the EKF height minus the true height while
airborne (percentiles 5, 50, 95 and the largest magnitude [m]), the lap time, the clearance the
companion measured on the estimate, the 90th percentile of the command step near the obstacle
(chatter), the contour error, the 1 s prediction error, the final offset-free estimate and the
largest quantile-calibration scale (:class:`companion.mpcc.tightening.QuantileCalibration`).
The truth carries no time stamp (SIH leaves ``time_usec`` at 0): it is placed on the log's
clock by the shift that best matches the two height series. This prints what it measured;
nothing is asserted (the test of the rule is in ``tests/test_px4_sih.py``).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import load_vehicle
from companion.modes.session import SessionOptions
from companion.mpcc.config import MpccConfig, MpccWeights
from companion.telemetry.mcap_reader import read_recording
from tests import px4_sih
from tests.paths import ROOT

IDENTIFIED = ROOT / "config" / "vehicle" / "px4_sih_identified.toml"
AIRBORNE_M = 0.3
GRID_S = 0.04


def height_error(truth: px4_sih.TruthStream, t_log: np.ndarray, z_log: np.ndarray) -> np.ndarray:
    """EKF height minus true height [m] at the log's samples while the estimate is airborne.

    ``t_log`` [s, autopilot clock] and ``z_log`` [m, above the arming point] from the log; the
    truth's arrival times are shifted onto ``t_log`` by the least-squares match of heights.
    """
    rows = np.array(truth.rows)
    t_true, h_true = rows[:, 0], rows[:, 1]
    grid = np.arange(t_log[0], t_log[-1], GRID_S)
    z = np.interp(grid, t_log, z_log)
    shifts = np.arange(t_true[0] - grid[0], t_true[-1] - grid[-1], GRID_S)
    if shifts.size == 0:
        raise ValueError("the truth stream does not cover the flight log")
    cost = [np.mean((np.interp(grid + s, t_true, h_true) - z) ** 2) for s in shifts]
    best = shifts[int(np.argmin(cost))]
    h = np.interp(t_log + best, t_true, h_true)
    air = z_log > AIRBORNE_M
    out: np.ndarray = (z_log - h)[air]
    return out


def fly_lap(
    altitude: float, record: Path, mpcc: MpccConfig
) -> tuple[px4_sih.TruthStream, dict[str, Any]]:
    """One MPCC lap at ``altitude`` [m] with ``mpcc`` on a fresh PX4 with SIH's truth
    collected, recorded to ``record``."""
    with px4_sih.running(px4_sih.free_instance(1)) as px4:
        session = SessionOptions(
            vehicle=load_vehicle(IDENTIFIED), connect=px4.url, record=record, zenoh=False
        )
        return px4_sih.fly_path(px4, session, "mpcc", "lemniscate", altitude, mpcc)


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.px4_truth_bench", description=__doc__)
    parser.add_argument("--altitudes", type=float, nargs="+", default=[1.0, 2.5])
    parser.add_argument("--laps", type=int, default=3)
    default_weight = MpccWeights().input_change
    parser.add_argument("--input-change", type=float, nargs="+", default=[default_weight])
    parser.add_argument("--offset-free", type=float, nargs="+", default=[0.0], metavar="TAU")
    parser.add_argument("--delta", type=float, nargs="+", default=[MpccConfig().delta])
    parser.add_argument("--rate-max", type=float, nargs="+", default=[0.0], metavar="DEG_S")
    args = parser.parse_args()
    print(
        "| altitude [m] | input change | offset-free tau [s] | delta | rate max [deg/s] | lap "
        "| touchdowns "
        "| EKF - true height p5 / p50 / p95, max abs [m] | lap time [s] "
        "| min clearance on the estimate [m] | entries | command step p90 near [deg] "
        "| contour RMSE [m] | prediction RMSE 1 s [m] "
        "| offset-free estimate [m/s^2] | quantile scale max |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    runs = [
        (a, w, tau, delta, rate, lap)
        for a in args.altitudes
        for w in args.input_change
        for tau in args.offset_free
        for delta in args.delta
        for rate in args.rate_max
        for lap in range(args.laps)
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for i, (altitude, weight, tau, delta, rate, lap) in enumerate(runs):
            mpcc = MpccConfig(
                weights=MpccWeights(input_change=weight),
                disturbance_tau_s=tau,
                delta=delta,
                attitude_rate_max_deg=rate,
            )
            record = Path(tmp) / f"lap-{i}.mcap"
            truth, r = fly_lap(altitude, record, mpcc)
            log = read_recording(record).flight_log()
            err = height_error(truth, log.t, log.column("z"))
            p5, p50, p95 = np.percentile(err, [5, 50, 95])
            est, scale = r["offset_free_estimate_mps2"], r["quantile_scale"]
            kappa = "-" if scale is None else f"{scale['max']:.2f}"
            print(
                f"| {altitude:g} | {weight:g} | {tau:g} | {delta:g} | {rate:g} | {lap} | "
                f"{truth.touchdowns()} | "
                f"{p5:+.2f} / {p50:+.2f} / {p95:+.2f}, {np.max(np.abs(err)):.2f} | "
                f"{r['lap_time_s']:.1f} | {r['min_clearance_m']:+.3f} | {r['collisions']} | "
                f"{r['command_step_p90_near_deg']:.1f} | {r['contour_rmse_m']:.3f} | "
                f"{r['prediction_rmse_m']:.3f} | "
                f"{'-' if est is None else f'{est[0]:+.2f}, {est[1]:+.2f}'} | "
                f"{kappa} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
