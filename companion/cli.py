"""``companion``: the windnav offboard app (the composition root).

    companion demo [--out DIR] [--connect URL]           # the whole mission
    companion fly --controller pid|lqr|mpcc --path square|lemniscate [--wind W.toml]
                  [--gp gp.npz] [--mpcc MPCC.toml]
    companion sysid --routine roll|pitch|thrust|hover-weights --out DIR
    companion explore --wind W.toml --strategy active|structured|lemniscate [--threshold T]
                      [--max-iterations K] [--out DIR] --json OUT
    companion train --data LOGS... --kernel se|matern15 [--exact] --model gp.npz
                    [--truth-wind W.toml] [--out DIR] --json OUT
    companion reproduce table-1-1|table-1-3|table-2-1|table-2-2|table-2-3|table-3-2|all
    companion --config-dir DIR MODE ...   # default config files from DIR (or $WINDNAV_CONFIG_DIR)
    companion campaign --laps N --wind W.toml [--gp gp.npz] [--constraints chance|ellipsoid]
                       [--delta D] [--vehicle V.toml] [--mpcc MPCC.toml] [--workers K]
                       [--ray-address ADDR] [--seed S] --json OUT

Without ``--connect`` the companion starts the bundled emulator in lockstep on a free port and
stops it at the end; with ``--connect udpout://HOST:PORT`` (or ``udpin://HOST:PORT``) it flies
whatever autopilot is there (on the wall clock, or in lockstep with an emulator started with
``--lockstep``). ``--json OUT`` writes the results. Ctrl-C stops
cleanly (the MCAP file is finalised) with exit code 0. Exit codes: 1 a flight failed; 2 bad
input (config, flag, log), the message naming it on one line; any other exception is a bug and
shows its traceback.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import logging
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from companion.config import load_vehicle
from companion.embedded import default_vehicle
from companion.errors import CompanionError
from companion.explore.active import ENVIRONMENT
from companion.flight.loop import FlightError
from companion.link.mavlink_link import LinkError
from companion.modes import campaign as campaign_mode
from companion.modes import px4_bank as px4_bank_mode
from companion.modes.arguments import add_vehicle_file_argument
from companion.modes.demo import DemoOptions, run_demo
from companion.modes.explore import (
    DEFAULT_MIN_BATCH_COVERAGE,
    DEFAULT_THRESHOLD,
    STRATEGIES,
    ExploreOptions,
    run_explore,
)
from companion.modes.fly import CONTROLLERS, PATHS, FlyOptions, run_fly
from companion.modes.reproduce import TABLES, reproduce
from companion.modes.session import SessionOptions
from companion.modes.sysid_flights import DEFAULT_MASSES, ROUTINES, SysidOptions, run_sysid
from companion.modes.train import (
    DEFAULT_KERNEL_NAME,
    DEFAULT_UNCERTAINTY,
    KERNELS,
    UNCERTAINTIES,
    TrainOptions,
    run_train,
)
from companion.telemetry.schemas import finite_or_null
from sim_autopilot.errors import SimAutopilotError
from sysid.errors import SysidError
from sysid.routines import RoutineError
from windnav_config import add_config_dir_flag, use_config_dir


def positive(text: str) -> float:
    """An argparse type: a finite number > 0."""
    value = float(text)
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"{text}: must be a number > 0")
    return value


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--connect",
        metavar="URL",
        default=None,
        help="autopilot endpoint, udpout://HOST:PORT or udpin://HOST:PORT "
        "(default: start the bundled emulator in lockstep)",
    )
    p.add_argument(
        "--target-system",
        type=int,
        default=None,
        metavar="N",
        help="the autopilot's MAVLink system id (default: whichever autopilot heartbeats)",
    )
    add_vehicle_file_argument(
        p,
        "vehicle TOML file, the companion's nominal model "
        "(default: vehicle/hovergames_sim.toml of the config folder)",
    )
    p.add_argument(
        "--emulator", type=Path, default=None, help="emulator truth file for the bundled emulator"
    )
    p.add_argument("--wind", type=Path, default=None, help="wind field for the bundled emulator")
    p.add_argument(
        "--record",
        type=Path,
        default=None,
        help="MCAP flight log (default: results/flights/<mode>-<time>.mcap)",
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing --record file")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    p.add_argument(
        "--json", type=Path, default=None, metavar="OUT", help="write machine-readable results here"
    )
    p.add_argument("--no-zenoh", action="store_true", help="do not publish on zenoh")
    p.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument("--vehicle-name", default="sim", help="zenoh key space windnav/<name>/...")
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        help="MAVLink 2 signing key file (64 hex characters, mode 600)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("-v", "--verbose", action="store_true")


def build_parser() -> argparse.ArgumentParser:
    # no abbreviated flags: "--vehicle" would otherwise have been taken as "--vehicle-name"
    parser = argparse.ArgumentParser(
        prog="companion", description=__doc__.split("\n")[0], allow_abbrev=False
    )
    add_config_dir_flag(parser)
    sub = parser.add_subparsers(dest="mode", required=True)
    fly = sub.add_parser("fly", allow_abbrev=False, help="fly a reference path")
    _common(fly)
    fly.add_argument(
        "--controller",
        choices=tuple(CONTROLLERS),
        default="pid",
        help="pid or lqr: the path by time at --speed; mpcc: the GP-MPCC by progress",
    )
    fly.add_argument("--path", choices=PATHS, default="square")
    fly.add_argument("--speed", type=positive, default=1.0, help="path speed [m/s]")
    fly.add_argument("--altitude", type=positive, default=1.0, help="flight altitude [m]")
    fly.add_argument("--gp", type=Path, default=None, help="mpcc: GP wind map (gp.npz)")
    fly.add_argument(
        "--mpcc",
        type=Path,
        default=None,
        metavar="FILE",
        help="mpcc: settings TOML (companion.mpcc.config.MpccConfig; default: its defaults)",
    )
    fly.add_argument(
        "--constraints",
        choices=("chance", "ellipsoid"),
        default=None,
        help="mpcc: obstacle constraints, Gaussian chance eq. 3-26 or ellipsoid "
        "(default: the settings', chance)",
    )
    fly.add_argument(
        "--delta",
        type=float,
        default=None,
        help="mpcc: collision probability (default: the settings', 0.05)",
    )
    fly.add_argument("--no-obstacle", action="store_true", help="without the obstacle at 0,0")
    fly.add_argument(
        "--no-compile",
        action="store_true",
        help="mpcc: do not build the solver's compiled code (about 10x slower)",
    )
    sysid = sub.add_parser("sysid", allow_abbrev=False, help="fly system-identification routines")
    _common(sysid)
    sysid.add_argument("--routine", choices=ROUTINES, required=True)
    sysid.add_argument("--out", type=Path, required=True, help="folder for the flight logs")
    sysid.add_argument("--signal", choices=("block", "rbs"), default="rbs")
    sysid.add_argument("--amplitude-deg", type=float, default=15.0, help="12..24 deg")
    sysid.add_argument("--period", type=float, default=2.0, help="block-wave period [s]")
    sysid.add_argument("--duration", type=float, default=40.0, help="excitation [s]")
    sysid.add_argument(
        "--battery-drain",
        type=float,
        default=40.0,
        metavar="S",
        help="hover-weights on PX4 SIH: seconds from a full to a low battery (SIM_BAT_DRAIN)",
    )
    sysid.add_argument(
        "--masses",
        type=float,
        nargs="+",
        default=list(DEFAULT_MASSES),
        help="added masses [kg] for hover-weights",
    )
    explore = sub.add_parser(
        "explore", allow_abbrev=False, help="fly the field and learn the wind map"
    )
    _common(explore)
    _explore_flags(explore)
    train = sub.add_parser("train", allow_abbrev=False, help="train the wind map from flight logs")
    _common(train)
    _train_flags(train)
    demo = sub.add_parser(
        "demo", allow_abbrev=False, help="the whole mission against the bundled emulator"
    )
    demo.add_argument(
        "--out",
        type=Path,
        default=None,
        help="results folder (default results/<date-time>; never overwritten)",
    )
    demo.add_argument(
        "--connect",
        default=None,
        metavar="URL",
        help="fly an autopilot already running there (e.g. sim-autopilot "
        "--lockstep) instead of the bundled emulator",
    )
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument(
        "--mpcc",
        type=Path,
        default=None,
        metavar="FILE",
        help="the MPCC flights' settings TOML (e.g. config/mpcc/px4.toml; default: the defaults)",
    )
    demo.add_argument("--zenoh", action="store_true", help="publish telemetry on zenoh")
    demo.add_argument("--no-progress", action="store_true")
    demo.add_argument("--json", type=Path, default=None, metavar="OUT")
    demo.add_argument("-v", "--verbose", action="store_true")
    campaign = sub.add_parser(
        "campaign", allow_abbrev=False, help="seeded GP-MPCC laps in parallel on Ray"
    )
    campaign_mode.add_arguments(campaign)
    px4_bank = sub.add_parser(
        "px4-bank", allow_abbrev=False, help="the discrepancy bank with PX4 SIH as the truth"
    )
    px4_bank_mode.add_arguments(px4_bank)
    rep = sub.add_parser("reproduce", allow_abbrev=False, help="regenerate the thesis' tables")
    rep.add_argument("table", choices=TABLES)
    rep.add_argument("--out", type=Path, default=None)
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--quick", action="store_true", help="shorter runs (a first look)")
    rep.add_argument(
        "--flights",
        type=int,
        default=0,
        help="table-3-2: chance-constraint Monte Carlo flights (>= 50 for the check)",
    )
    rep.add_argument(
        "--emulator", type=Path, default=None, help="table-1-x: emulator truth file to fly"
    )
    rep.add_argument(
        "--config", type=Path, default=None, help="table-1-x: the companion's prior vehicle file"
    )
    rep.add_argument("--force", action="store_true", help="table-1-x: overwrite flight logs")
    rep.add_argument("--no-progress", action="store_true")
    rep.add_argument("--json", type=Path, default=None, metavar="OUT")
    rep.add_argument("-v", "--verbose", action="store_true")
    return parser


def _explore_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--strategy", choices=STRATEGIES, default="active")
    p.add_argument(
        "--threshold",
        type=float,
        default=DEFAULT_THRESHOLD,
        metavar="T",
        help="active: stop when the largest 2 sigma on the grid is below T [m/s^2] "
        f"(default {DEFAULT_THRESHOLD:g}, the thesis' value for the x-fan field; it used 1.5 "
        "for crossing fans)",
    )
    p.add_argument(
        "--max-iterations",
        type=int,
        default=8,
        metavar="K",
        help="active: at most K flown batches, the initial points included (default 8)",
    )
    p.add_argument(
        "--confirm",
        type=int,
        default=2,
        help="active: stop when the threshold holds on this many consecutive retrains (2)",
    )
    p.add_argument(
        "--min-batch-coverage",
        type=float,
        default=DEFAULT_MIN_BATCH_COVERAGE,
        metavar="F",
        help="active: a retrain counts only if the map before it held this fraction of the "
        "batch flown since within its 2 sigma, per output (default %(default)s; 0: the "
        "thesis' rule)",
    )
    p.add_argument("--n-initial", type=int, default=10, help="active: initial points (10)")
    p.add_argument("--points", type=int, default=10, help="active: points per iteration (10)")
    p.add_argument("--radius", type=float, default=2.0, help="active: suppression radius [m]")
    p.add_argument("--speed", type=positive, default=2.0, help="flight speed [m/s]")
    p.add_argument("--altitude", type=positive, default=1.0, help="flight altitude [m]")
    p.add_argument(
        "--bounds",
        type=float,
        nargs=4,
        default=None,
        metavar=("XMIN", "XMAX", "YMIN", "YMAX"),
        help="the field [m] (default -10 10 -10 10, the thesis' 20 m x 20 m)",
    )
    p.add_argument(
        "--margin", type=float, default=1.0, help="waypoints stay this far inside the field [m]"
    )
    p.add_argument("--kernel", choices=tuple(KERNELS), default=DEFAULT_KERNEL_NAME)
    _uncertainty_option(p)
    p.add_argument(
        "--combine",
        choices=("max", "sum"),
        default="max",
        help="active: uncertainty of a point from the two outputs' 2 sigma (default max)",
    )
    p.add_argument("--spacing", type=float, default=2.0, help="structured: lane spacing [m]")
    p.add_argument("--laps", type=float, default=1.0, help="lemniscate: laps")
    p.add_argument(
        "--truth-wind",
        type=Path,
        default=None,
        help="true wind field for the metrics (default: the bundled emulator's)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="write gp.npz, samples.npz, the pictures (and explore.mcap unless --record) here",
    )
    p.add_argument("--no-figures", action="store_true", help="with --out: no pictures")


def _train_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data", type=Path, nargs="+", required=True, metavar="LOG", help="MCAP or CSV logs"
    )
    p.add_argument("--kernel", choices=tuple(KERNELS), default=DEFAULT_KERNEL_NAME)
    p.add_argument(
        "--exact", action="store_true", help="also train the full GP on the same data (compare)"
    )
    p.add_argument("--model", type=Path, required=True, help="write the sparse map here (.npz)")
    p.add_argument(
        "--truth-wind", type=Path, default=None, help="true wind field: MSE and 2-sigma coverage"
    )
    p.add_argument(
        "--iterations",
        type=int,
        default=None,
        help="exploration iterations behind the data (batch size 10 x this; default: estimated)",
    )
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="write the pictures here")
    _uncertainty_option(p)


def _uncertainty_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--uncertainty",
        choices=UNCERTAINTIES,
        default=DEFAULT_UNCERTAINTY,
        help="correlated: noise inflated for the samples' lag-1 correlation, held-out "
        "coverage checked only (default); scaled: latent variance scaled on held-out samples",
    )


def default_record(mode: str) -> Path:
    """A new file name under results/flights/ that does not exist yet."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path("results") / "flights" / f"{mode}-{stamp}"
    path, n = base.with_suffix(".mcap"), 1
    while path.exists():
        path, n = Path(f"{base}-{n}.mcap"), n + 1
    return path


def _session(args: argparse.Namespace) -> SessionOptions:
    return SessionOptions(
        vehicle=load_vehicle(args.config or default_vehicle()),
        connect=args.connect,
        emulator=args.emulator,
        wind=args.wind,
        seed=args.seed,
        record=args.record if args.record is not None else default_record(args.mode),
        force=args.force,
        zenoh=not args.no_zenoh,
        zenoh_connect=tuple(args.zenoh_connect),
        vehicle_name=args.vehicle_name,
        signing_key=args.signing_key,
        target_system=args.target_system,
        metadata=(("mode", args.mode), ("seed", str(args.seed))),
    )


def _fly(args: argparse.Namespace) -> dict[str, Any]:
    return run_fly(
        FlyOptions(
            session=_session(args),
            controller=args.controller,
            path=args.path,
            speed=args.speed,
            altitude=args.altitude,
            progress=not args.no_progress,
            gp=args.gp,
            mpcc=args.mpcc,
            constraints=args.constraints,
            delta=args.delta,
            obstacle=not args.no_obstacle,
            compile=not args.no_compile,
        )
    )


def _sysid(args: argparse.Namespace) -> dict[str, Any]:
    return run_sysid(
        SysidOptions(
            session=_session(args),
            routine=args.routine,
            out=args.out,
            signal=args.signal,
            amplitude_deg=args.amplitude_deg,
            period_s=args.period,
            duration_s=args.duration,
            battery_drain_s=args.battery_drain,
            masses=tuple(args.masses),
            progress=not args.no_progress,
        )
    )


def _explore(args: argparse.Namespace) -> dict[str, Any]:
    if args.record is None and args.out is not None:
        args.record = args.out / "explore.mcap"
    bounds = ENVIRONMENT if args.bounds is None else tuple(args.bounds)
    return run_explore(
        ExploreOptions(
            session=_session(args),
            strategy=args.strategy,
            threshold=args.threshold,
            max_iterations=args.max_iterations,
            confirm=args.confirm,
            min_batch_coverage=args.min_batch_coverage,
            n_initial=args.n_initial,
            n_points=args.points,
            radius=args.radius,
            speed=args.speed,
            altitude=args.altitude,
            margin=args.margin,
            kernel=KERNELS[args.kernel],  # type: ignore[arg-type]
            uncertainty=args.uncertainty,
            combine=args.combine,
            spacing=args.spacing,
            laps=args.laps,
            out=args.out,
            truth_wind=args.truth_wind,
            figures=not args.no_figures,
            progress=not args.no_progress,
            bounds=bounds,
        )
    )


def _train(args: argparse.Namespace) -> dict[str, Any]:
    return run_train(
        TrainOptions(
            vehicle=load_vehicle(args.config or default_vehicle()),
            data=tuple(args.data),
            model=args.model,
            kernel=args.kernel,
            exact=args.exact,
            truth_wind=args.truth_wind,
            out=args.out,
            seed=args.seed,
            iterations=args.iterations,
            uncertainty=args.uncertainty,
        )
    )


def _demo(args: argparse.Namespace) -> dict[str, Any]:
    return run_demo(
        DemoOptions(
            out=args.out,
            seed=args.seed,
            connect=args.connect,
            progress=not args.no_progress,
            zenoh=args.zenoh,
            mpcc=args.mpcc,
        )
    )


def _reproduce(args: argparse.Namespace) -> dict[str, Any]:
    out = args.out
    if out is None:
        out = Path("results") / f"reproduce-{args.table}-{dt.datetime.now():%Y%m%d-%H%M%S}"
    given = {"emulator": args.emulator, "vehicle": args.config}
    return reproduce(
        args.table,
        out,
        args.seed,
        args.quick,
        args.flights,
        progress=not args.no_progress,
        paths={k: v for k, v in given.items() if v is not None},
        force=args.force,
    )


MODES: dict[str, Callable[[argparse.Namespace], dict[str, Any]]] = {
    "demo": _demo,
    "reproduce": _reproduce,
    "fly": _fly,
    "sysid": _sysid,
    "explore": _explore,
    "train": _train,
    "campaign": lambda args: campaign_mode.run_campaign(campaign_mode.options_from_args(args)),
    "px4-bank": lambda args: px4_bank_mode.run_px4_bank(px4_bank_mode.options_from_args(args)),
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )
    use_config_dir(args.config_dir)
    try:
        results = MODES[args.mode](args)
    except KeyboardInterrupt:
        print("companion: interrupted; flight log finalised", file=sys.stderr)
        return 0
    except (LinkError, FlightError, RoutineError) as exc:
        print(f"companion {args.mode}: flight failed: {exc}", file=sys.stderr)
        return 1
    except (CompanionError, SysidError, SimAutopilotError) as exc:  # anything else is a bug
        print(f"companion {args.mode}: {exc}", file=sys.stderr)
        return 2
    text = json.dumps(finite_or_null(results), indent=2, allow_nan=False)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    print(text)
    return 0


def entry() -> None:
    raise SystemExit(main())
