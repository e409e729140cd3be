"""``companion reproduce table-1-1|table-1-3``: fly the identification routines on the bundled
emulator, identify, and set the result beside the thesis' tables and the emulator truth.

This is composition (it flies the emulator through the companion's modes and fits with
:mod:`sysid`), so it lives here and not in ``sysid``, which flies nothing itself.

The flights are those of ``companion sysid`` (:func:`companion.modes.sysid_flights.run_sysid`),
each one a fresh bundled emulator in lockstep (a full battery, deterministic for a seed), flown
with the companion's nominal vehicle (``--config``) against the truth of ``--emulator``:

- training set, seed ``N``: roll and pitch random binary signals (40 s), a thrust block wave,
  and hover with weights over :data:`TRAIN_MASSES` (the thesis' steps from minus the on-board
  computer to +1 kg), each hover from a full battery until the critical-battery landing;
- validation set (table-1-3 only), seed ``N + 1``: the same routines with other excitation and
  noise, and hover at masses between the training ones (:data:`VALIDATE_MASSES`), as the
  thesis validated on a different data set.

``--quick`` (tests, a first look): the hovers fly a copy of the emulator file with a
:data:`QUICK_CAPACITY_AH` battery, written to the out folder, over fewer masses
(:data:`QUICK_TRAIN_MASSES`, :data:`QUICK_VALIDATE_MASSES`). The attitude flights are the
same as without it (they take seconds).

Output in ``--out``: ``flights/<set>/<routine>/*.mcap`` (and each ``sysid.json``),
``fit/`` (``vehicle.toml``, ``fit.json``, ``report.md``, figures: :mod:`sysid.report`) and
``<table>.md`` with the table next to the thesis and the truth, plus ``reproduce.json`` with the
wall times. The truth values are read from the emulator file flown.

What the emulator data show (measured; ``tests/test_sysid_emulator.py`` pins them):

- k within 0.4 %, the delay exact (4 samples), validation fit about 97 %; tau 5-8 % short on
  the thesis' 0.02 s grid. The cause is the grid, not the emulator: the companion sends at
  20 Hz, so a command sent at an odd multiple of 50 ms falls between two 20 ms grid points and
  the zero-order-hold resampling shows it 10 ms late; the fit absorbs the early response as a
  faster lag. On a 0.01 s grid (every send time on the grid) tau is within 1 % and k within
  0.05 % (the "grid check" rows of the table; ``sysid fit --dt 0.01``). The 400 Hz physics
  step and the sensor noise (0.001 rad) are not visible at this level.
- The thrust map from hover with weights, exact form, within 0.2 %: b_T is identifiable
  there because the battery drains during each hover at constant T_d, and the emulator's
  truth uses the loaded (sagging) terminal voltage, which is the voltage the log carries; the
  heavier masses sag more, which shifts U across masses but does not bias the map. From a
  short thrust block wave it is not: the voltage moves there by the sag, a function of the
  thrust itself, and the 5 Hz voltage stream lags it; a free fit returns b_T near 0 with a
  steeper a_T (eq. 1-11 then absorbs the sag into the slope), so ``sysid fit`` holds b_T there.
"""

from __future__ import annotations

import json
import logging
import re
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.config import load_vehicle
from companion.embedded import default_emulator, default_vehicle
from companion.errors import UsageError
from companion.modes.session import SessionOptions
from companion.modes.sysid_flights import DEFAULT_MASSES, SysidOptions, run_sysid
from sysid.identify import FitOptions, Identification, identify
from sysid.report import read_truth, table_1_1, table_1_3, write_outputs

logger = logging.getLogger(__name__)

TABLES = ("table-1-1", "table-1-3")
TRAIN_MASSES: tuple[float, ...] = DEFAULT_MASSES
VALIDATE_MASSES: tuple[float, ...] = (-0.1, 0.25, 0.55, 0.85)
QUICK_TRAIN_MASSES: tuple[float, ...] = (0.0, 0.3, 0.6)
QUICK_VALIDATE_MASSES: tuple[float, ...] = (0.15, 0.45)
QUICK_CAPACITY_AH = 0.5
ATTITUDE_DURATION_S = 40.0
THRUST_DURATION_S = 40.0


@dataclass(frozen=True, slots=True)
class ReproduceOptions:
    """What ``companion reproduce table-1-1|table-1-3`` flies and where it writes."""

    table: str
    out: Path
    seed: int = 0
    quick: bool = False
    emulator: Path = field(default_factory=default_emulator)
    vehicle: Path = field(default_factory=default_vehicle)
    force: bool = False
    progress: bool = True
    connect: str | None = None  # fly an autopilot already running there instead
    attitude_duration_s: float | None = None  # default ATTITUDE_DURATION_S
    thrust_duration_s: float | None = None  # default THRUST_DURATION_S
    train_masses: tuple[float, ...] | None = None  # default: by ``quick``
    validate_masses: tuple[float, ...] | None = None
    battery_drain_s: float = 40.0  # PX4 SIH: one hover from full to low battery [s]
    truth: Mapping[str, float] | None = None  # default: read from ``emulator``


def quick_emulator(src: Path, dst: Path, capacity_Ah: float = QUICK_CAPACITY_AH) -> Path:
    """Copy the emulator file ``src`` to ``dst`` with ``[battery] capacity_Ah`` replaced and
    the wind file made absolute (it is relative to the emulator file). Comments are kept."""
    text = src.read_text()
    doc = tomllib.loads(text)
    try:
        wind_rel = doc["wind"]["file"]
        doc["battery"]["capacity_Ah"]
    except (KeyError, TypeError):
        raise UsageError(f"{src}: needs [battery] capacity_Ah and [wind] file") from None
    wind_abs = (src.parent / str(wind_rel)).resolve()

    def in_section(section: str, key: str, value: str, body: str) -> str:
        pat = re.compile(
            rf"(^\[{section}\][^\[]*?^{key}\s*=\s*)([^#\n]*?)(\s*(#.*)?$)", re.MULTILINE | re.DOTALL
        )
        new, n = pat.subn(lambda m: m.group(1) + value + m.group(3), body, count=1)
        if n != 1:
            raise UsageError(f"{src}: cannot rewrite [{section}] {key}")
        return new

    text = in_section("battery", "capacity_Ah", repr(float(capacity_Ah)), text)
    text = in_section("wind", "file", json.dumps(str(wind_abs)), text)
    header = (
        f"# Quick copy of {src} for `companion reproduce --quick`: battery capacity_Ah = "
        f"{capacity_Ah:g} (short hovers), wind file made absolute. Otherwise unchanged.\n"
    )
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(header + text)
    check = tomllib.loads(dst.read_text())
    if check["battery"]["capacity_Ah"] != float(capacity_Ah):
        raise UsageError(f"{dst}: capacity_Ah not rewritten")
    return dst


@dataclass(frozen=True, slots=True)
class _Set:
    name: str
    seed: int
    masses: tuple[float, ...]


def _fly(
    opts: ReproduceOptions,
    flight_set: _Set,
    emulator: Path,
    hover_emulator: Path,
    say: Callable[[str], None],
) -> tuple[list[Path], float]:
    vehicle = load_vehicle(opts.vehicle)
    base = opts.out / "flights" / flight_set.name
    paths: list[Path] = []
    t0 = time.monotonic()
    plan: list[tuple[str, Path]] = [
        ("roll", emulator),
        ("pitch", emulator),
        ("thrust", emulator),
        ("hover-weights", hover_emulator),
    ]
    for i, (routine, emu) in enumerate(plan, 1):
        w0 = time.monotonic()
        extra = f" over {len(flight_set.masses)} masses" if routine == "hover-weights" else ""
        say(
            f"{flight_set.name} flight {i}/{len(plan)}: {routine}{extra} "
            f"(seed {flight_set.seed}, {opts.connect or emu.name})"
        )
        session = SessionOptions(
            vehicle=vehicle,
            emulator=emu,
            seed=flight_set.seed,
            zenoh=False,
            force=opts.force,
            connect=opts.connect,
        )
        if routine == "thrust":
            duration = opts.thrust_duration_s or THRUST_DURATION_S
        else:
            duration = opts.attitude_duration_s or ATTITUDE_DURATION_S
        summary = run_sysid(
            SysidOptions(
                session=session,
                routine=routine,
                out=base / routine,
                signal="rbs",
                duration_s=duration,
                masses=flight_set.masses,
                progress=opts.progress,
                battery_drain_s=opts.battery_drain_s,
            )
        )
        paths += [Path(f["record"]) for f in summary["flights"]]
        say(f"  done in {time.monotonic() - w0:.1f} s wall")
    return paths, time.monotonic() - t0


GRID_CHECK_DT = 0.01


def _grid_check(ident: Identification, vehicle: Path) -> list[str]:
    """Rows of the attitude fit on the :data:`GRID_CHECK_DT` grid (attitude logs only)."""
    att_train = [f.path for f in ident.train if set(f.kinds) & {"roll", "pitch"}]
    att_val = [f.path for f in ident.validate if set(f.kinds) & {"roll", "pitch"}]
    if not att_train:
        return []
    fine = identify(
        FitOptions(
            vehicle=vehicle,
            train=tuple(att_train),
            validate=tuple(att_val),
            dt=GRID_CHECK_DT,
            parts=("roll", "pitch"),
        ),
        ident.prior,
    )
    rows = []
    for axis, res in fine.attitude.items():
        f = res.fit
        fv = "-" if res.fit_validation is None else f"{res.fit_validation:.2f}"
        rows.append(
            f"| {axis} | {f.k:.4f} | {f.tau:.4f} | {f.delay:.3f} | {f.fit_train:.2f} | {fv} |"
        )
    return rows


def run_reproduce(
    opts: ReproduceOptions, say: Callable[[str], None] = logger.info
) -> tuple[Identification, dict[str, Any]]:
    """Fly, identify, write (module docstring). ``say`` gets the progress lines."""
    if opts.table not in TABLES:
        raise UsageError(f"table {opts.table!r}: allowed {list(TABLES)}")
    wall0 = time.monotonic()
    opts.out.mkdir(parents=True, exist_ok=True)
    emulator = opts.emulator.resolve()
    if opts.quick:
        hover_emulator = quick_emulator(emulator, opts.out / "emulator_quick.toml")
        train_masses, val_masses = QUICK_TRAIN_MASSES, QUICK_VALIDATE_MASSES
    else:
        hover_emulator = emulator
        train_masses, val_masses = TRAIN_MASSES, VALIDATE_MASSES
    train = _Set("train", opts.seed, opts.train_masses or train_masses)
    val = _Set("validate", opts.seed + 1, opts.validate_masses or val_masses)
    truth = dict(opts.truth) if opts.truth is not None else read_truth(emulator)
    if opts.truth is None and read_truth(hover_emulator) != truth:
        raise UsageError(f"{hover_emulator}: attitude/thrust truth differs from {emulator}")
    timings: dict[str, float] = {}
    train_paths, timings["fly_train"] = _fly(opts, train, emulator, hover_emulator, say)
    val_paths: list[Path] = []
    if opts.table == "table-1-3":
        val_paths, timings["fly_validate"] = _fly(opts, val, emulator, hover_emulator, say)
    say(f"identifying from {len(train_paths)} training and {len(val_paths)} validation logs")
    t_fit = time.monotonic()
    fit_opts = FitOptions(vehicle=opts.vehicle, train=tuple(train_paths), validate=tuple(val_paths))
    ident = identify(fit_opts, load_vehicle(opts.vehicle))
    timings["identify"] = time.monotonic() - t_fit
    grid = _grid_check(ident, opts.vehicle)
    t_rep = time.monotonic()
    fit_dir = opts.out / "fit"
    title = f"System identification on the emulator ({opts.table}, seed {opts.seed})"
    write_outputs(ident, fit_dir, opts.vehicle, truth=truth, title=title, timings=timings)
    timings["report"] = time.monotonic() - t_rep
    timings["total"] = time.monotonic() - wall0
    table = table_1_1(ident, truth) if opts.table == "table-1-1" else table_1_3(ident)
    heading = {
        "table-1-1": "Table 1-1: identified values (emulator) vs the emulator truth vs the thesis",
        "table-1-3": "Table 1-3: goodness of fit [%], training and validation",
    }[opts.table]
    doc = [
        f"# {heading}",
        "",
        f"`companion reproduce {opts.table}{' --quick' if opts.quick else ''} --seed {opts.seed}`: "
        + (f"autopilot at {opts.connect}" if opts.connect else f"emulator truth `{emulator}`")
        + f", companion prior `{opts.vehicle}`; training seed "
        f"{train.seed}, masses {list(train.masses)} kg"
        + (
            f"; validation seed {val.seed}, masses {list(val.masses)} kg"
            if opts.table == "table-1-3"
            else ""
        )
        + (f"; hovers on `{hover_emulator.name}`" if opts.quick and not opts.connect else "")
        + ".",
        "",
        table,
        "",
    ]
    if opts.table == "table-1-3":
        doc += ["Identified values (Table 1-1 layout):", "", table_1_1(ident, truth), ""]
    if grid:
        doc += [
            f"Grid check: the same attitude logs on a {GRID_CHECK_DT:g} s grid (the common "
            "divisor of the 50 ms control period and the 20 ms telemetry period; on the 20 ms "
            "grid a command sent at an odd multiple of 50 ms appears 10 ms late, which the fit "
            "absorbs as a shorter tau):",
            "",
            "| axis | k | tau [s] | delay [s] | fit train % | fit validation % |",
            "|---|---|---|---|---|---|",
            *grid,
            "",
        ]
    doc += [
        f"Wall time: {timings['total']:.0f} s ("
        + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items() if k != "total")
        + "). Details: `fit/report.md`, `fit/fit.json`.",
        "",
    ]
    (opts.out / f"{opts.table}.md").write_text("\n".join(doc))
    summary: dict[str, Any] = {
        "table": opts.table,
        "seed": opts.seed,
        "quick": opts.quick,
        "emulator": str(emulator),
        "hover_emulator": str(hover_emulator),
        "train_logs": [str(p) for p in train_paths],
        "validation_logs": [str(p) for p in val_paths],
        "timings_s": timings,
        "table_md": str(opts.out / f"{opts.table}.md"),
        "fit_dir": str(fit_dir),
        "not_identified": dict(ident.not_identified),
    }
    (opts.out / "reproduce.json").write_text(json.dumps(summary, indent=2) + "\n")
    return ident, summary
