"""``sysid diagnose``: the discrepancy analysis from the command line.

    sysid diagnose --vehicle V.toml [--emulator E.toml] --train LOG... --validate LOG...
                   [--holdout LOG...] [--map M.toml] --out DIR [--dt 0.02] [--seed N]
                   [--timing infer|grid] [--no-plots] [--force]

A LOG is any file :func:`sysid.logs.read_log` reads (MCAP, ULog, CSV with the flight-log
header or through ``--map``), optionally with a time window ``FILE@T0:T1`` [s, log time] (e.g.
one leg of a flight for training and the other for validation). Our MCAP recordings without a
window are cut to their OFFBOARD span: in the autopilot's own modes (take-off, loiter, land)
the logged setpoints are not what the vehicle flew. ``--holdout`` logs are never
seen by the selection; they only get the final fit %.

Writes ``DIR/report.json``, ``DIR/report.md``, PNG plots, ``DIR/extended_emulator.toml`` and
``DIR/updated_vehicle.toml``. Exit codes: 0 analysis done (verdict none, discrepancy,
ambiguous or unexplained); 1 verdict untested (the reasons are in the report and on stderr);
2 bad arguments, configuration or log.

Register in ``sysid/cli.py`` with ``sysid.discrepancy.cli.add_parser(sub)`` and dispatch
``args.command == "diagnose"`` to :func:`run_diagnose`; ``python -m sysid.discrepancy`` runs it
on its own.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.config import load_vehicle
from companion.errors import CompanionError
from sim_autopilot.config import load_emulator
from sim_autopilot.errors import SimAutopilotError
from sysid.discrepancy.data import DataError, LogInput, PrepOptions
from sysid.discrepancy.diagnose import DiagnoseOptions, diagnose
from sysid.discrepancy.extend import write_extended
from sysid.discrepancy.reporting import finding_line, summary_line, write_report
from sysid.errors import SysidError
from sysid.logs import read_log
from sysid.logs.modes import offboard_window

log = logging.getLogger("sysid.diagnose")

EXIT_OK, EXIT_NOTHING_TESTABLE, EXIT_USAGE = 0, 1, 2


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``diagnose`` subcommand to an ``argparse`` subparsers object."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "diagnose",
        help="replay measured flights through the simulation, name what it gets wrong",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--vehicle", type=Path, required=True, help="vehicle TOML (base parameters)")
    p.add_argument("--emulator", type=Path, default=None, help="emulator TOML (its effects)")
    p.add_argument("--train", nargs="+", required=True, metavar="LOG", help="training logs")
    p.add_argument("--validate", nargs="+", required=True, metavar="LOG", help="validation logs")
    p.add_argument(
        "--holdout", nargs="+", default=[], metavar="LOG", help="held-out logs (final fit only)"
    )
    p.add_argument("--map", type=Path, default=None, help="column map for CSV logs")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--dt", type=float, default=0.02, help="resampling grid [s] (0.02)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    p.add_argument(
        "--timing",
        choices=("infer", "grid"),
        default="infer",
        help="command timing: infer the change instants from the held values (default), or "
        "'grid': the setpoints are stamped on the log grid (simulated logs)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out")
    return p


def parse_log_arg(arg: str) -> tuple[Path, tuple[float, float] | None]:
    """``FILE`` or ``FILE@T0:T1`` -> (path, window)."""
    if "@" in arg:
        path, _, win = arg.rpartition("@")
        try:
            a, b = (float(x) for x in win.split(":"))
        except ValueError:
            raise DataError(f"{arg}: the window must read FILE@T0:T1 (seconds)") from None
        if not b > a:
            raise DataError(f"{arg}: window end must be after its start")
        return Path(path), (a, b)
    return Path(arg), None


def load_inputs(args: Sequence[str], map_path: Path | None, dt: float) -> list[LogInput]:
    """Read the logs of the command line (errors name the file). An MCAP recording without a
    window is cut to its OFFBOARD span (:mod:`.modes`)."""
    out = []
    for a in args:
        path, window = parse_log_arg(a)
        use_map = map_path if path.suffix.lower() == ".csv" else None
        loaded = read_log(path, use_map, dt)
        if window is None and path.suffix.lower() == ".mcap":
            window = offboard_window(path)
            if window is not None:
                log.info("%s: replaying the OFFBOARD span %.2f..%.2f s", path, *window)
        name = path.name if window is None else f"{path.name}@{window[0]:g}:{window[1]:g}"
        out.append(LogInput(name, loaded.log, loaded.report.defaulted, window, loaded.stamps))
    return out


def run_diagnose(args: argparse.Namespace) -> int:
    """Run ``sysid diagnose`` with parsed arguments (see the module docstring)."""
    try:
        if not args.dt > 0.0:
            raise DataError(f"--dt {args.dt}: must be a positive number of seconds")
        out: Path = args.out
        if out.exists() and any(out.iterdir()) and not args.force:
            raise DataError(f"{out}: exists and is not empty (use --force)")
        vehicle = load_vehicle(args.vehicle)
        emulator = load_emulator(args.emulator) if args.emulator is not None else None
        train = load_inputs(args.train, args.map, args.dt)
        validate = load_inputs(args.validate, args.map, args.dt)
        holdout = load_inputs(args.holdout, args.map, args.dt)
        d = diagnose(
            vehicle,
            train,
            validate,
            emulator=emulator,
            holdout=holdout,
            options=DiagnoseOptions(seed=args.seed, prep=PrepOptions(timing=args.timing)),
        )
    except (CompanionError, SimAutopilotError, SysidError) as exc:  # else a bug: a traceback
        print(f"sysid diagnose: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    paths = write_extended(d, out, str(args.vehicle), emulator)
    inputs = {
        "vehicle": [str(args.vehicle)],
        "emulator": [str(args.emulator)] if args.emulator else [],
        "train": list(args.train),
        "validate": list(args.validate),
        "holdout": list(args.holdout),
    }
    rep = write_report(
        d,
        out,
        inputs,
        {k: str(v) for k, v in paths.items()},
        plots=not args.no_plots,
    )
    print(summary_line(d))
    for f in d.findings[1:]:
        print(f"  also: {finding_line(f)}")
    for eff, why in d.untestable:
        print(f"sysid diagnose: cannot test {eff}: {why}", file=sys.stderr)
    print(f"wrote {rep['json']}, {rep['md']}, {paths['emulator']}, {paths['vehicle']}")
    if d.verdict == "untested":
        return EXIT_NOTHING_TESTABLE
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sysid.discrepancy diagnose ...``."""
    parser = argparse.ArgumentParser(prog="sysid")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    sub = parser.add_subparsers(dest="command", required=True)
    add_parser(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else logging.INFO,
        format="sysid: %(message)s",
        stream=sys.stderr,
    )
    for noisy in ("matplotlib", "PIL"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    try:
        return run_diagnose(args)
    except KeyboardInterrupt:
        print("sysid diagnose: interrupted", file=sys.stderr)
        return EXIT_OK
