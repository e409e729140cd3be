"""Regenerate the thesis' chapter 2 tables (2-1, 2-2, 2-3) from seeded lockstep flights.

    python -m companion.modes.reproduce_ch2 --out DIR [--seed N] [--quick]

Every number comes from flights against the bundled emulator (default truth: the HoverGames
with the thesis' model mismatch, wind noise std 0.1 m/s^2 = variance 0.01) flown in lockstep
with one seed, so a rerun with the same seed gives the same flights (the wall-clock training
and prediction times vary with the machine). Runs, each in its own folder of ``DIR`` with its
MCAP, ``gp.npz``, ``samples.npz`` and pictures:

- Table 2-1 (crossing fans, the field "with the wind acting in both x- and y-directions"):
  ``structured`` (lawnmower, 2 m lanes), ``lemniscate`` (4 laps of the 16 m x 8 m Gerono
  lemniscate) and ``active`` with four iterations (the stopping rule off), as the thesis;
- Table 2-2 (x-fan field, four active-learning iterations): the sparse GP (30 inducing points)
  and the full GP trained on the *same* samples;
- Table 2-3: active learning with the thesis' stopping rule, x-fan field to 1.0 m/s^2 and
  crossing fans to 1.5 m/s^2 (at most 8 iterations).

``quick`` (for a fast look, not for the numbers): 2 fixed iterations instead of 4, 4 m lanes,
one lemniscate lap, at most 4 iterations in Table 2-3.

Outputs: ``chapter2.md`` (the tables, ours next to the thesis'), ``chapter2.json`` (every
number, the per-run summaries, the goals checked below, the wall time) and
``fig_2_9_comparison.png`` (the three strategies' paths, means and uncertainties).

Goals measured, not asserted (``goals`` in the JSON): on crossing fans active learning reaches
the 1.5 m/s^2 threshold within 200 s of simulated flight with MSE <= 0.097 (thesis: 274 s,
0.097); SVGP training <= 3 s; whole-grid prediction <= 5 ms.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.config import load_vehicle
from companion.embedded import default_vehicle, wind_file
from companion.modes import train as tr
from companion.modes.explore import ExploreOptions, ExploreRun, explore
from companion.modes.session import SessionOptions

log = logging.getLogger(__name__)

NEVER = 1e-9
"""A threshold the stopping rule never meets: the run flies its fixed number of iterations."""

THESIS_2_1: dict[str, dict[str, float | None]] = {
    "structured": {
        "exploration_time_s": 471,
        "samples": 1864,
        "train_time_s": 46,
        "mse": 0.034,
        "mean_unc_2sigma": 0.589,
        "max_unc_2sigma": 1.34,
    },
    "lemniscate": {
        "exploration_time_s": None,
        "samples": 767,
        "train_time_s": 17,
        "mse": 0.282,
        "mean_unc_2sigma": 2.147,
        "max_unc_2sigma": 3.19,
    },
    "active": {
        "exploration_time_s": 274,
        "samples": 1196,
        "train_time_s": 18.03,
        "mse": 0.051,
        "mean_unc_2sigma": 0.529,
        "max_unc_2sigma": 1.12,
    },
}
THESIS_2_2: dict[str, dict[str, float]] = {
    "exact": {
        "mse": 0.025,
        "mean_unc_2sigma": 0.438,
        "max_unc_2sigma": 1.071,
        "train_time_s": 3.262,
        "predict_time_s": 9.224,
    },
    "sparse": {
        "mse": 0.029,
        "mean_unc_2sigma": 0.441,
        "max_unc_2sigma": 1.018,
        "train_time_s": 16.18,
        "predict_time_s": 0.063,
    },
}
THESIS_2_3: dict[str, dict[str, Any]] = {
    "fan_x": {
        "iterations": 3,
        "mse": 0.065,
        "mean_unc_2sigma": 0.435,
        "max_unc_2sigma": 0.828,
        "train_time_s": 14.76,
        "predict_time_s": 0.053,
        "lengthscales": {"d_vx": (4.65, 2.41), "d_vy": (4.66, 4.64)},
        "outputscale": {"d_vx": 0.384, "d_vy": 0.063},
    },
    "crossing_fans": {
        "iterations": 4,
        "mse": 0.097,
        "mean_unc_2sigma": 0.697,
        "max_unc_2sigma": 1.44,
        "train_time_s": 13.30,
        "predict_time_s": 0.053,
        "lengthscales": {"d_vx": (3.32, 3.31), "d_vy": (2.53, 3.72)},
        "outputscale": {"d_vx": 0.372, "d_vy": 0.431},
    },
}
GOALS = {
    "active_time_s": 200.0,
    "active_mse": 0.097,
    "svgp_train_time_s": 3.0,
    "grid_predict_time_s": 0.005,
}


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        return f"{v:.{nd}g}" if abs(v) < 1e-3 and v != 0 else f"{v:.{nd}f}"
    if isinstance(v, tuple | list):
        return "(" + ", ".join(_fmt(float(x), 2) for x in v) + ")"
    return str(v)


def _table(title: str, columns: Sequence[str], rows: Sequence[tuple[str, Sequence[Any]]]) -> str:
    head = f"| {title} | " + " | ".join(columns) + " |"
    rule = "|---" * (len(columns) + 1) + "|"
    body = [f"| {name} | " + " | ".join(_fmt(v) for v in vals) + " |" for name, vals in rows]
    return "\n".join([head, rule, *body])


class _Runner:
    """Flies the named runs into ``out/<name>`` with one vehicle and seed."""

    def __init__(self, out: Path, seed: int, vehicle_file: Path, progress: bool) -> None:
        self.out = out
        self.seed = seed
        self.vehicle = load_vehicle(vehicle_file)
        self.progress = progress
        self.runs: dict[str, ExploreRun] = {}

    def fly(self, name: str, wind: str, strategy: str, **kwargs: Any) -> ExploreRun:
        folder = self.out / name
        session = SessionOptions(
            vehicle=self.vehicle,
            wind=wind_file(wind),
            seed=self.seed,
            record=folder / "explore.mcap",
            force=True,
            zenoh=False,
            metadata=(("mode", "reproduce_ch2"), ("run", name), ("seed", str(self.seed))),
        )
        t0 = time.monotonic()
        run = explore(
            ExploreOptions(
                session=session, strategy=strategy, out=folder, progress=self.progress, **kwargs
            )
        )
        log.info("%s: flown and trained in %.1f s", name, time.monotonic() - t0)
        (folder / "explore.json").write_text(json.dumps(run.summary, indent=2) + "\n")
        self.runs[name] = run
        return run


def _row_2_1(run: ExploreRun) -> dict[str, Any]:
    s = run.summary
    keys = ("exploration_time_s", "samples", "train_time_s", "mse")
    return {k: s[k] for k in keys} | {
        "mean_unc_2sigma": s["mean_unc_2sigma"],
        "max_unc_2sigma": s["max_unc_2sigma"],
        "iterations": s["iterations"],
        "coverage_2sigma": s["coverage_2sigma"]["both"],
    }


def _row_2_3(run: ExploreRun) -> dict[str, Any]:
    s = run.summary
    return {
        "iterations": s["iterations"],
        "converged": s["converged"],
        "exploration_time_s": s["exploration_time_s"],
        "samples": s["samples"],
        "mse": s["mse"],
        "mean_unc_2sigma": s["mean_unc_2sigma"],
        "max_unc_2sigma": s["max_unc_2sigma"],
        "train_time_s": s["train_time_s"],
        "predict_time_s": s["predict_time_s"],
        "lengthscales": s["lengthscales"],
        "outputscale": s["outputscale"],
        "coverage_2sigma": s["coverage_2sigma"]["both"],
    }


def reproduce_chapter2(
    out: Path,
    seed: int = 0,
    quick: bool = False,
    *,
    vehicle_file: Path | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Fly the runs, write ``chapter2.md``, ``chapter2.json`` and the pictures into ``out``.

    Returns the JSON content. ``quick`` shortens every run (module docstring).
    """
    wall0 = time.monotonic()
    out.mkdir(parents=True, exist_ok=True)
    runner = _Runner(out, seed, vehicle_file or default_vehicle(), progress)
    fixed = 2 if quick else 4
    max_it = 4 if quick else 8

    # Table 2-1: crossing fans, three strategies
    runner.fly("t21_structured", "crossing_fans", "structured", spacing=4.0 if quick else 2.0)
    runner.fly("t21_lemniscate", "crossing_fans", "lemniscate", laps=1.0 if quick else 4.0)
    runner.fly("t21_active", "crossing_fans", "active", threshold=NEVER, max_iterations=fixed)
    t21 = {k: _row_2_1(runner.runs[f"t21_{k}"]) for k in ("structured", "lemniscate", "active")}

    # Table 2-2: x-fan, fixed iterations; sparse and full GP on the same samples
    r22 = runner.fly("t22_active_fan_x", "fan_x", "active", threshold=NEVER, max_iterations=fixed)
    samples = r22.samples
    grid = r22.grid
    truth = r22.truth
    sparse = tr.fit_map(samples, seed=seed, iterations=r22.summary["iterations"])
    mean, var = sparse.gp.predict(grid.points)
    _, _, t_torch = tr.torch_prediction(sparse.trained, grid.points)
    t22 = {
        "samples": len(samples),
        "sparse": {
            **tr.map_metrics(mean, var, truth),
            "train_time_s": sparse.report.train_time_s,
            "predict_time_s": tr.prediction_time_s(sparse.gp, grid.points),
            "predict_time_torch_s": t_torch,
        },
        "exact": tr.exact_comparison(samples, grid, truth, seed=seed),
    }

    # Table 2-3: active learning with the stopping rule
    r_fx = runner.fly("t23_fan_x", "fan_x", "active", threshold=1.0, max_iterations=max_it)
    r_cf = runner.fly(
        "t23_crossing_fans", "crossing_fans", "active", threshold=1.5, max_iterations=max_it
    )
    t23 = {"fan_x": _row_2_3(r_fx), "crossing_fans": _row_2_3(r_cf)}

    # the comparison picture (thesis Fig. 2-9)
    from companion.modes import wind_figures

    comparison = wind_figures.comparison_figure(
        out / "fig_2_9_comparison.png",
        runner.runs["t21_active"].grid,
        [
            (name, r.mean, r.var, r.flown, r.samples.xy)
            for name, r in (
                ("structured", runner.runs["t21_structured"]),
                ("lemniscate", runner.runs["t21_lemniscate"]),
                ("active", runner.runs["t21_active"]),
            )
        ],
        truth=runner.runs["t21_active"].truth,
    )

    cf = r_cf.summary
    train_times = [r.summary["train_time_s"] for r in runner.runs.values()]
    predict_times = [r.summary["predict_time_s"] for r in runner.runs.values()]
    goals = {
        "active_crossing_converged": cf["converged"],
        "active_crossing_exploration_time_s": cf["exploration_time_s"],
        "active_crossing_mse": cf["mse"],
        "active_crossing_met": bool(
            cf["converged"]
            and cf["exploration_time_s"] <= GOALS["active_time_s"]
            and cf["mse"] <= GOALS["active_mse"]
        ),
        "svgp_train_time_s_max": max(train_times),
        "svgp_train_met": max(train_times) <= GOALS["svgp_train_time_s"],
        "grid_predict_time_s_max": max(predict_times),
        "grid_predict_met": max(predict_times) <= GOALS["grid_predict_time_s"],
        "targets": GOALS,
    }
    wall = time.monotonic() - wall0
    result: dict[str, Any] = {
        "seed": seed,
        "quick": quick,
        "vehicle": str(vehicle_file),
        "table_2_1": {"here": t21, "thesis": THESIS_2_1},
        "table_2_2": {"here": t22, "thesis": THESIS_2_2},
        "table_2_3": {"here": t23, "thesis": THESIS_2_3},
        "goals": goals,
        "runs": {k: r.summary for k, r in runner.runs.items()},
        "figures": [str(comparison)],
        "wall_time_s": wall,
    }
    (out / "chapter2.json").write_text(json.dumps(result, indent=2, default=list) + "\n")
    (out / "chapter2.md").write_text(markdown(result))
    return result


def markdown(result: dict[str, Any]) -> str:
    """The three tables (ours next to the thesis') and the goals, as markdown."""
    t21, th21 = result["table_2_1"]["here"], result["table_2_1"]["thesis"]
    strategies = ("structured", "lemniscate", "active")
    cols = [
        f"{s} {w}"
        for s in ("Structured", "Lemniscate", "Active learning")
        for w in ("here", "thesis")
    ]
    rows_21 = []
    for key, label in (
        ("exploration_time_s", "exploration time [s]"),
        ("samples", "data samples"),
        ("train_time_s", "training time [s]"),
        ("mse", "MSE [(m/s^2)^2]"),
        ("mean_unc_2sigma", "mean 2 sigma [m/s^2]"),
        ("max_unc_2sigma", "max 2 sigma [m/s^2]"),
        ("coverage_2sigma", "truth within 2 sigma (both outputs)"),
    ):
        vals: list[Any] = []
        for s in strategies:
            vals += [t21[s].get(key), th21[s].get(key)]
        rows_21.append((label, vals))
    t22, th22 = result["table_2_2"]["here"], result["table_2_2"]["thesis"]
    rows_22 = []
    for key, label in (
        ("mse", "MSE [(m/s^2)^2]"),
        ("mean_unc_2sigma", "mean 2 sigma [m/s^2]"),
        ("max_unc_2sigma", "max 2 sigma [m/s^2]"),
        ("train_time_s", "training time [s]"),
        ("predict_time_s", "prediction time, whole grid [s]"),
    ):
        rows_22.append(
            (
                label,
                [t22["exact"][key], th22["exact"][key], t22["sparse"][key], th22["sparse"][key]],
            )
        )
    rows_22.append(
        (
            "prediction time, GPyTorch [s]",
            [t22["exact"]["predict_time_s"], None, t22["sparse"]["predict_time_torch_s"], None],
        )
    )
    t23, th23 = result["table_2_3"]["here"], result["table_2_3"]["thesis"]
    rows_23 = []
    for key, label in (
        ("iterations", "AL iterations"),
        ("converged", "threshold reached"),
        ("exploration_time_s", "exploration time [s]"),
        ("samples", "data samples"),
        ("mse", "MSE [(m/s^2)^2]"),
        ("mean_unc_2sigma", "mean 2 sigma [m/s^2]"),
        ("max_unc_2sigma", "max 2 sigma [m/s^2]"),
        ("train_time_s", "training time [s]"),
        ("predict_time_s", "prediction time, whole grid [s]"),
        ("coverage_2sigma", "truth within 2 sigma (both outputs)"),
    ):
        vals23 = [
            t23["fan_x"].get(key),
            th23["fan_x"].get(key),
            t23["crossing_fans"].get(key),
            th23["crossing_fans"].get(key),
        ]
        rows_23.append((label, vals23))
    for key, label in (("lengthscales", "length scales [m]"), ("outputscale", "output variance")):
        for o in ("d_vx", "d_vy"):
            rows_23.append(
                (
                    f"{label} {o}",
                    [
                        t23["fan_x"][key][o],
                        th23["fan_x"][key][o],
                        t23["crossing_fans"][key][o],
                        th23["crossing_fans"][key][o],
                    ],
                )
            )
    g = result["goals"]
    reached = _fmt(g["active_crossing_converged"])
    t_cf = _fmt(g["active_crossing_exploration_time_s"])
    mse_cf = _fmt(g["active_crossing_mse"])
    t_train = _fmt(g["svgp_train_time_s_max"])

    def met(ok: bool) -> str:
        return "met" if ok else "not met"

    quick = " (quick: shortened runs, not for the numbers)" if result["quick"] else ""
    lines = [
        f"# Chapter 2 reproduced (seed {result['seed']}){quick}",
        "",
        "Flights: bundled emulator in lockstep (default truth, wind noise std 0.1 m/s^2); "
        "metrics on the 0.5 m grid over the 20 m x 20 m field; 2 sigma of the latent GP; "
        "times are wall clock on this machine. See companion/modes/reproduce_ch2.py.",
        "",
        "## Table 2-1: exploration strategies, crossing fans",
        "",
        _table("", cols, rows_21),
        "",
        f"## Table 2-2: full vs sparse GP, x-fan field ({t22['samples']} samples of the "
        "active-learning flight)",
        "",
        _table(
            "", ["Full GP here", "Full GP thesis", "Sparse GP here", "Sparse GP thesis"], rows_22
        ),
        "",
        "## Table 2-3: active learning to the threshold (x-fan 1.0, crossing fans 1.5 m/s^2)",
        "",
        _table("", ["x-fan here", "x-fan thesis", "crossing here", "crossing thesis"], rows_23),
        "",
        "## Goals (measured, not asserted)",
        "",
        f"- crossing fans, active learning to 1.5 m/s^2: reached {reached} in {t_cf} s with "
        f"MSE {mse_cf} (goal <= 200 s, <= 0.097): {met(g['active_crossing_met'])}",
        f"- SVGP training, slowest final model: {t_train} s (goal <= 3 s): "
        f"{met(g['svgp_train_met'])}",
        f"- whole-grid prediction, slowest: {1e3 * g['grid_predict_time_s_max']:.2f} ms "
        f"(goal <= 5 ms): {met(g['grid_predict_met'])}",
        "",
        f"Wall time of the whole reproduction: {result['wall_time_s']:.0f} s.",
        "",
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m companion.modes.reproduce_ch2", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="shortened runs")
    parser.add_argument("--config", type=Path, default=None, help="vehicle TOML")
    parser.add_argument("--progress", action="store_true")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    try:
        result = reproduce_chapter2(
            args.out, args.seed, args.quick, vehicle_file=args.config, progress=args.progress
        )
    except KeyboardInterrupt:
        print("reproduce_ch2: interrupted", file=sys.stderr)
        return 0
    print((args.out / "chapter2.md").read_text())
    print(f"wrote {args.out / 'chapter2.json'} in {result['wall_time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
