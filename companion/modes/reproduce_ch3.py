"""Thesis chapter 3 reproduced: Table 3-2 and the chance-constraint check.

Table 3-2: the GP-MPCC flies one lap of the lemniscate around the obstacle at the origin, on
the bundled emulator in lockstep: without wind and without GP; then, for the x-fan and the
crossing-fan fields, in the wind without GP and in the wind with a GP map learned first by
active-learning exploration of that field (``companion explore``, thresholds 1.0 and 1.5
m/s^2 as the thesis). The thesis calls its figure "goodness of fit"; here it is read as the
RMSE between the positions the controller predicted and those flown (the full-horizon, 1 s
ahead prediction: ``prediction_rmse_m``), reported with the contouring RMSE of the lap, the
closest approach and the solve times.

Chance-constraint check: ``flights`` seeded flights (wind noise differs by seed) with the GP on
the crossing fans, each lap checked for entering the disc of radius ``r_quad + r_obst`` around
the obstacle (the region eq. 3-26 keeps the vehicle out of with probability ``1 - delta`` at
each step). Reported: the fraction of flights that entered it at least once, and the fraction
of the steps within 1.5 m of the obstacle that were inside it.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from companion.config import load_vehicle
from companion.embedded import default_vehicle, wind_file
from companion.modes.explore import ExploreOptions, run_explore
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.session import SessionOptions
from companion.telemetry.mcap_reader import read_flight_log

FIELDS = {"x-fan field": ("fan_x", 1.0), "crossing fans": ("crossing_fans", 1.5)}
THESIS_3_2: dict[tuple[str, str], dict[str, float | None]] = {
    ("no wind", "no GP"): {"x-fan field": 0.030, "crossing fans": None},
    ("wind", "no GP"): {"x-fan field": 0.127, "crossing fans": 0.160},
    ("wind", "GP"): {"x-fan field": 0.075, "crossing fans": 0.076},
}
NEAR_M = 1.5


def _fly(
    out: Path,
    name: str,
    seed: int,
    wind: str | None,
    gp: Path | None,
    vehicle: Path,
    delta: float = 0.05,
) -> dict[str, Any]:
    session = SessionOptions(
        vehicle=load_vehicle(vehicle),
        seed=seed,
        record=out / f"{name}.mcap",
        force=True,
        zenoh=False,
        wind=wind_file(wind or "none"),
    )
    return run_fly(
        FlyOptions(
            session=session,
            controller="mpcc",
            path="lemniscate",
            gp=gp,
            delta=delta,
            progress=False,
        )
    )


def learn_map(
    out: Path, field: str, threshold: float, seed: int, vehicle: Path
) -> tuple[Path, dict[str, Any]]:
    """Explore ``field`` with active learning to ``threshold``; the map file and the summary."""
    folder = out / f"explore_{field}"
    session = SessionOptions(
        vehicle=load_vehicle(vehicle),
        seed=seed,
        wind=wind_file(field),
        zenoh=False,
        record=folder / "explore.mcap",
        force=True,
    )
    summary = run_explore(
        ExploreOptions(session=session, threshold=threshold, out=folder, progress=False)
    )
    return folder / "gp.npz", summary


def table_3_2(out: Path, seed: int = 0, vehicle: Path | None = None) -> dict[str, Any]:
    """Fly the Table 3-2 cases; returns results by (case, field)."""
    vehicle = vehicle or default_vehicle()
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, Any] = {"no wind, no GP": _fly(out, "nowind_nogp", seed, None, None, vehicle)}
    for label, (field, threshold) in tqdm(FIELDS.items(), desc="table 3-2", unit="field"):
        gp, summary = learn_map(out, field, threshold, seed, vehicle)
        rows[f"{label}: wind, no GP"] = _fly(out, f"{field}_nogp", seed, field, None, vehicle)
        rows[f"{label}: wind, GP"] = _fly(out, f"{field}_gp", seed, field, gp, vehicle)
        rows[f"{label}: exploration"] = {
            k: summary.get(k) for k in ("exploration_time_s", "iterations", "samples")
        }
    return rows


def chance_check(
    out: Path,
    flights: int,
    seed: int = 0,
    delta: float = 0.05,
    vehicle: Path | None = None,
    field: str = "crossing_fans",
) -> dict[str, Any]:
    """Monte Carlo of the obstacle chance constraint (module docstring)."""
    vehicle = vehicle or default_vehicle()
    out.mkdir(parents=True, exist_ok=True)
    gp, _ = learn_map(out, field, FIELDS["crossing fans"][1], seed, vehicle)
    r = load_vehicle(vehicle).body.radius + 0.3
    entered, near, inside, min_clear = 0, 0, 0, []
    for k in tqdm(range(flights), desc="chance-constraint check", unit="flight"):
        res = _fly(out, f"mc_{k:03d}", seed + 1 + k, field, gp, vehicle, delta)
        log = read_flight_log(out / f"mc_{k:03d}.mcap")
        d = np.hypot(log.column("x"), log.column("y"))
        z_ok = log.column("z") > 0.3
        entered += int(res["collisions"] > 0)
        near += int(np.sum((d < r + NEAR_M) & z_ok))
        inside += int(np.sum((d < r) & z_ok))
        min_clear.append(res["min_clearance_m"])
        (out / f"mc_{k:03d}.mcap").unlink()  # keep the folder small; the JSON has the figures
    return {
        "flights": flights,
        "delta": delta,
        "flights_entering": entered,
        "flight_violation_rate": entered / flights,
        "steps_near_obstacle": near,
        "steps_inside": inside,
        "step_violation_rate_near": inside / near if near else float("nan"),
        "min_clearance_m": {"min": float(np.min(min_clear)), "median": float(np.median(min_clear))},
    }


def markdown(
    rows: dict[str, Any],
    mc: dict[str, Any] | None,
    seed: int,
    flown_on: str = "bundled emulator in lockstep (default truth)",
) -> str:
    """The tables next to the thesis' numbers; ``flown_on`` names the autopilot."""
    lines = [
        f"# Chapter 3 reproduced (seed {seed})",
        "",
        "GP-MPCC, one lap of the lemniscate (Bernoulli, half-width 4 m) around the obstacle at",
        f"the origin (r_obst 0.3 m, r_quad 0.325 m), {flown_on}.",
        "Prediction RMSE: plan positions 1 s ahead (N = 20) vs flown. Thesis column: Table 3-2.",
        "Contour RMSE away: samples more than 1.5 m from the r_quad + r_obst disc (no detour).",
        "",
        "| case | prediction RMSE [m] | thesis | 1-step [m] | contour RMSE [m] | contour RMSE"
        " away [m] | min clearance [m] | entry steps | solve median / p95 [ms] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for case, res in rows.items():
        if "prediction_rmse_m" not in res:
            continue
        wind_case = "no wind" if case.startswith("no wind") else "wind"
        gp_case = "GP" if case.endswith(", GP") else "no GP"
        field = case.split(":")[0] if ":" in case else "x-fan field"
        thesis = THESIS_3_2[(wind_case, gp_case)].get(field)
        s = res["solve_ms"]
        lines.append(
            f"| {case} | {res['prediction_rmse_m']:.3f} | "
            f"{thesis if thesis is not None else '-'} | {res['prediction_rmse_1step_m']:.3f} | "
            f"{res['contour_rmse_m']:.3f} | {res['contour_rmse_away_m']:.3f} | "
            f"{res['min_clearance_m']:.3f} | {res['entry_steps']} | "
            f"{s['median']:.2f} / {s['p95']:.2f} |"
        )
    explorations = {k: v for k, v in rows.items() if k.endswith("exploration")}
    if explorations:
        lines += [
            "",
            "Wind maps used: "
            + "; ".join(
                f"{k.split(':')[0]}: {v['iterations']} iterations, {v['exploration_time_s']:.0f} s"
                for k, v in explorations.items()
            ),
        ]
    if mc is not None:
        lines += [
            "",
            f"## Chance-constraint check ({mc['flights']} flights, crossing fans, GP, "
            f"delta = {mc['delta']})",
            "",
            f"- flights that entered the r_quad + r_obst disc: {mc['flights_entering']} of "
            f"{mc['flights']} ({mc['flight_violation_rate']:.1%})",
            f"- steps inside the disc among the {mc['steps_near_obstacle']} steps within "
            f"{NEAR_M} m of it: {mc['steps_inside']} ({mc['step_violation_rate_near']:.2%})",
            f"- closest approach over the flights: {mc['min_clearance_m']['min']:.3f} m "
            f"(median {mc['min_clearance_m']['median']:.3f} m)",
        ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m companion.modes.reproduce_ch3", description=__doc__)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--flights", type=int, default=0, help="chance-constraint Monte Carlo (>= 50)")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    rows = table_3_2(args.out, args.seed)
    mc = chance_check(args.out / "chance", args.flights, args.seed) if args.flights else None
    (args.out / "chapter3.json").write_text(
        json.dumps({"table_3_2": rows, "chance": mc}, indent=2) + "\n"
    )
    (args.out / "chapter3.md").write_text(markdown(rows, mc, args.seed))
    print((args.out / "chapter3.md").read_text())
    print(f"wall time {time.monotonic() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
