"""``sysid``: identify the vehicle from flight logs, or diagnose what the simulation gets wrong.

    sysid fit --vehicle V.toml --train LOG... [--validate LOG...] [--map M.toml] --out DIR
              [--dt 0.02] [--thrust-form exact|eq_1_12] [--max-delay 0.3]
              [--only roll pitch thrust] [--truth EMULATOR.toml] [--allow-truncated]
    sysid diagnose --vehicle V.toml [--emulator E.toml] --train LOG... --validate LOG... --out DIR

``fit`` reads every log (MCAP, PX4 ULog, CSV: a flight-log header, or any header through
``--map``), decides per log what it identifies (metadata of our recordings, else excitation
energy: :mod:`sysid.identify`), fits roll and pitch first order plus delay and the thrust map,
validates on the ``--validate`` logs and writes ``DIR/vehicle.toml`` (values not identified are
copied from ``--vehicle``, and say so), ``DIR/fit.json``, ``DIR/report.md`` and PNG figures.

Exit codes: 0 everything asked for was identified; 3 some part could not be identified (the
outputs are written, the reasons printed); 2 bad arguments, configuration or log (nothing
written; the message names the file and the problem). Ctrl-C stops with exit code 0.
Progress goes to stderr (``-q`` silences it). The thesis' Tables 1-1 and 1-3, which fly the
emulator, are ``companion reproduce table-1-1|table-1-3`` (sysid flies nothing itself).
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from companion.config import load_vehicle
from companion.errors import CompanionError
from sim_autopilot.errors import SimAutopilotError
from sysid.discrepancy.cli import add_parser as add_diagnose_parser
from sysid.discrepancy.cli import run_diagnose
from sysid.errors import SysidError
from sysid.identify import PARTS, FitOptions, Identification, IdentifyError, identify
from sysid.logs import RepairPolicy
from sysid.report import read_truth, write_outputs

log = logging.getLogger("sysid")

EXIT_OK, EXIT_USAGE, EXIT_PARTIAL = 0, 2, 3


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sysid", description=__doc__.split("\n")[0])
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug output")
    sub = parser.add_subparsers(dest="command", required=True)
    fit = sub.add_parser("fit", help="identify attitude and thrust models from flight logs")
    fit.add_argument("--vehicle", type=Path, required=True, help="prior vehicle TOML file")
    fit.add_argument("--train", type=Path, nargs="+", required=True, metavar="LOG")
    fit.add_argument("--validate", type=Path, nargs="+", default=[], metavar="LOG")
    fit.add_argument("--map", type=Path, default=None, help="column map for the CSV logs")
    fit.add_argument("--out", type=Path, required=True, help="output folder")
    fit.add_argument("--dt", type=float, default=0.02, help="resampling grid [s] (0.02)")
    fit.add_argument(
        "--thrust-form",
        choices=("exact", "eq_1_12"),
        default="exact",
        help="hover T_d from the added mass: exact g m_tot/m (default) or thesis eq. 1-12",
    )
    fit.add_argument("--max-delay", type=float, default=0.3, help="delay search limit [s]")
    fit.add_argument(
        "--only", nargs="+", choices=PARTS, default=list(PARTS), help="model parts to identify"
    )
    fit.add_argument(
        "--truth", type=Path, default=None, help="emulator file: add its truth to the report"
    )
    fit.add_argument(
        "--allow-truncated",
        action="store_true",
        help="use the complete part of a truncated MCAP file (reported)",
    )
    add_diagnose_parser(sub)
    return parser


def _summary(ident: Identification) -> list[str]:
    lines = []
    for axis, res in ident.attitude.items():
        f = res.fit
        fv = "n/a" if res.fit_validation is None else f"{res.fit_validation:.2f} %"
        lines.append(
            f"{axis}: k {f.k:.4f}  tau {f.tau:.4f} s  delay {f.delay:.3f} s  "
            f"fit train {f.fit_train:.2f} %  validation {fv}"
        )
    t = ident.thrust
    if t is not None:
        fv = "n/a" if t.fit_validation is None else f"{t.fit_validation:.2f} %"
        lines.append(
            f"thrust ({t.source}): a_T {t.map.a_T:.5f}  b_T {t.map.b_T:.5f}  T_h {t.map.T_h:.5f}"
            f"  fit train {t.map.fit_train:.2f} %  validation {fv}"
        )
    for part, why in ident.not_identified.items():
        lines.append(f"{part}: NOT IDENTIFIED: {why}")
    return lines


def _fit(args: argparse.Namespace) -> int:
    prior = load_vehicle(args.vehicle)
    if not (args.dt > 0.0):
        raise IdentifyError(f"--dt {args.dt}: must be a positive number of seconds")
    truth = read_truth(args.truth) if args.truth is not None else None
    opts = FitOptions(
        vehicle=args.vehicle,
        train=tuple(args.train),
        validate=tuple(args.validate),
        column_map=args.map,
        dt=args.dt,
        thrust_form=args.thrust_form,
        max_delay_s=args.max_delay,
        parts=tuple(dict.fromkeys(args.only)),
        policy=RepairPolicy(allow_truncated=args.allow_truncated),
    )
    ident = identify(opts, prior)
    paths = write_outputs(ident, args.out, args.vehicle, truth=truth)
    for line in _summary(ident):
        print(line)
    print(f"wrote {paths['vehicle']}, {paths['fit']}, {paths['report']}")
    if ident.not_identified:
        for part, why in ident.not_identified.items():
            print(f"sysid fit: {part} not identified: {why}", file=sys.stderr)
        return EXIT_PARTIAL
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO
    logging.basicConfig(level=level, format="sysid: %(message)s", stream=sys.stderr)
    for noisy in ("matplotlib", "PIL") + (() if args.verbose else ("companion",)):
        logging.getLogger(noisy).setLevel(logging.WARNING)  # flight events: only with -v
    try:
        if args.command == "fit":
            return _fit(args)
        return run_diagnose(args)
    except KeyboardInterrupt:
        print(f"sysid {args.command}: interrupted", file=sys.stderr)
        return EXIT_OK
    except (CompanionError, SimAutopilotError, SysidError) as exc:  # else a bug: a traceback
        hint = " (option --allow-truncated)" if "allow_truncated" in str(exc) else ""
        print(f"sysid {args.command}: error: {exc}{hint}", file=sys.stderr)
        return EXIT_USAGE


def entry() -> None:
    """Console script ``sysid``."""
    raise SystemExit(main())
