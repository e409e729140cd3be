"""``companion demo``: the whole mission against the bundled emulator, in minutes.

1. System identification: the sysid routines (roll, pitch, thrust wave, hover with weights on
   a small battery) flown and fitted; Tables 1-1 and 1-3 next to the thesis and the truth. The
   identified vehicle file is what every later stage flies with.
2. Wind map: active-learning exploration of the crossing-fan field and the SVGP map.
3. GP-MPCC: a lap of the lemniscate around the obstacle at the origin, without wind, in the
   wind without the GP, and in the wind with the GP (Table 3-2).
4. Discrepancy analysis: flights on an emulator with a hidden physical effect, diagnosed with
   the identified (nominal) simulation.

Everything goes into one results folder (``--out``, default ``results/<date-time>/``, never
overwritten): ``report.md`` with the tables, the PNG figures, and one MCAP per flight.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import logging
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.config import load_vehicle
from companion.embedded import CONFIG_DIR, DEFAULT_EMULATOR
from companion.modes.explore import ExploreOptions, run_explore
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.reproduce_ch3 import markdown as ch3_markdown
from companion.modes.session import SessionOptions
from companion.modes.sysid_flights import SysidOptions, run_sysid
from companion.modes.track_figure import lemniscate_track_figure

log = logging.getLogger(__name__)

WIND = CONFIG_DIR / "wind"
DEFAULT_VEHICLE = CONFIG_DIR / "vehicle" / "hovergames_sim.toml"
FIELD = "crossing_fans"
THRESHOLD = 1.5  # the thesis' threshold for the crossing fans [m/s^2]


class DemoError(RuntimeError):
    """The demo cannot start (e.g. the results folder exists)."""


@dataclass(frozen=True, slots=True)
class DemoOptions:
    """Where the results go and how the flights are made."""

    out: Path | None = None
    seed: int = 0
    connect: str | None = None
    progress: bool = True
    zenoh: bool = False


def new_results_dir(out: Path | None) -> Path:
    """``out`` if it does not exist yet, else a DemoError; default ``results/<date-time>``."""
    if out is None:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        out, n = Path("results") / stamp, 1
        while out.exists():
            out, n = Path("results") / f"{stamp}-{n}", n + 1
    if out.exists():
        raise DemoError(f"{out}: exists; the demo never overwrites results (choose another --out)")
    out.mkdir(parents=True)
    return out


def _say(text: str) -> None:
    print(text, flush=True)


def stage_sysid(out: Path, opts: DemoOptions) -> tuple[Path, str]:
    """Fly and fit; returns the identified vehicle file and the report section."""
    from sysid.reproduce import ReproduceOptions, run_reproduce  # composition only

    folder = out / "1-sysid"
    run_reproduce(
        ReproduceOptions(
            table="table-1-3",
            out=folder,
            seed=opts.seed,
            quick=True,
            progress=opts.progress,
            connect=opts.connect,
        ),
        say=_say,
    )
    vehicle = folder / "fit" / "vehicle.toml"
    text = (folder / "table-1-3.md").read_text()
    return vehicle, _demote(text).replace("`fit/report.md`", "[fit report](1-sysid/fit/report.md)")


def _session(
    opts: DemoOptions, vehicle: Path, record: Path | None, wind: str | None
) -> SessionOptions:
    return SessionOptions(
        vehicle=load_vehicle(vehicle),
        connect=opts.connect,
        seed=opts.seed,
        record=record,
        zenoh=opts.zenoh,
        wind=(WIND / f"{wind}.toml") if wind else (WIND / "none.toml"),
    )


def stage_wind_map(out: Path, opts: DemoOptions, vehicle: Path) -> tuple[Path, str]:
    """Active-learning exploration of the crossing fans; returns the map and the section."""
    folder = out / "2-wind-map"
    summary = run_explore(
        ExploreOptions(
            session=_session(opts, vehicle, folder / "explore.mcap", FIELD),
            threshold=THRESHOLD,
            out=folder,
            progress=opts.progress,
        )
    )
    keys = (
        "iterations",
        "exploration_time_s",
        "samples",
        "max_unc_2sigma",
        "mean_unc_2sigma",
        "train_time_s",
    )
    rows = "\n".join(f"| {k} | {_fmt(summary.get(k))} |" for k in keys)
    mse = summary.get("mse")
    if mse is not None:
        rows += f"\n| mse (vs the true field) | {_fmt(mse)} |"
    figures = sorted(p.name for p in folder.glob("*.png"))
    pics = "\n".join(f"![{name}](2-wind-map/{name})" for name in figures)
    text = (
        f"## Wind map: active learning on the crossing fans (threshold {THRESHOLD} m/s^2)\n\n"
        "Thesis Table 2-3 (crossing fans): 4 iterations, MSE 0.097, mean / max 2 sigma "
        "0.697 / 1.44, training 13.3 s.\n\n| figure | value |\n|---|---|\n"
        + rows
        + "\n\n"
        + pics
        + "\n"
    )
    return folder / "gp.npz", text


def stage_mpcc(out: Path, opts: DemoOptions, vehicle: Path, gp: Path) -> str:
    """The three Table 3-2 flights on the crossing fans; returns the section."""
    folder = out / "3-mpcc"
    folder.mkdir()
    cases = {
        "no wind, no GP": (None, None, "nowind_nogp"),
        "crossing fans: wind, no GP": (FIELD, None, "wind_nogp"),
        "crossing fans: wind, GP": (FIELD, gp, "wind_gp"),
    }
    rows: dict[str, Any] = {}
    for case, (wind, gp_file, name) in cases.items():
        _say(f"MPCC flight: {case}")
        rows[case] = run_fly(
            FlyOptions(
                session=_session(opts, vehicle, folder / f"{name}.mcap", wind),
                controller="mpcc",
                path="lemniscate",
                gp=gp_file,
                progress=opts.progress,
            )
        )
    (folder / "mpcc.json").write_text(json.dumps(rows, indent=2) + "\n")
    logs = [(case, folder / f"{name}.mcap") for case, (_, _, name) in cases.items()]
    tracks = lemniscate_track_figure(folder / "tracks.png", logs)
    return (
        _demote(ch3_markdown(rows, None, opts.seed)) + f"\n![flown tracks](3-mpcc/{tracks.name})\n"
    )


HIDDEN_EFFECT = "attitude_bias"  # what the demo hides in the "measured" flights
HIDDEN_TABLE = (
    "\n[effects.attitude_bias]  # hidden by companion demo\n"
    "enabled = true\nroll = 0.03\npitch = -0.02\n"
)


def hidden_effect_emulator(src: Path, dst: Path) -> Path:
    """A copy of emulator file ``src`` with the demo's hidden effect switched on."""
    from sysid.reproduce import quick_emulator  # copies with an absolute wind path

    quick_emulator(src, dst, capacity_Ah=1.0)
    dst.write_text(dst.read_text() + HIDDEN_TABLE)
    return dst


def stage_diagnose(out: Path, opts: DemoOptions, vehicle: Path) -> str:
    """Fly the routines on an emulator with a hidden effect, then ``sysid diagnose`` them
    with the identified vehicle (the diagnosis does not see the hidden emulator file)."""
    from sysid.discrepancy.cli import main as diagnose_main  # composition only

    folder = out / "4-discrepancy"
    hidden = hidden_effect_emulator(DEFAULT_EMULATOR, folder / "hidden" / "emulator.toml")
    logs: dict[str, list[str]] = {"train": [], "validate": []}
    for part, seed in (("train", opts.seed), ("validate", opts.seed + 1)):
        for routine in ("roll", "pitch", "thrust"):
            session = dataclasses.replace(
                _session(opts, vehicle, None, None), emulator=hidden, seed=seed
            )
            summary = run_sysid(
                SysidOptions(
                    session=session,
                    routine=routine,
                    out=folder / part / routine,
                    duration_s=30.0,
                    progress=opts.progress,
                )
            )
            logs[part] += [f["record"] for f in summary["flights"]]
    report = folder / "diagnosis"
    code = diagnose_main(
        [
            "-q",
            "diagnose",
            "--vehicle",
            str(vehicle),
            "--train",
            *logs["train"],
            "--validate",
            *logs["validate"],
            "--out",
            str(report),
            "--seed",
            str(opts.seed),
        ]
    )
    if code != 0:
        return f"## Discrepancy analysis\n\n`sysid diagnose` exited with {code}.\n"
    found = json.loads((report / "report.json").read_text())
    names = [f["effect"] for f in found.get("findings", [])]
    verdict = "found" if names[:1] == [HIDDEN_EFFECT] else "MISSED"
    head = (
        f"## Discrepancy analysis\n\nHidden in the emulator: `{HIDDEN_EFFECT}` "
        "(roll +0.03 rad, pitch -0.02 rad). "
        f"Verdict: {found.get('verdict')}; findings: {', '.join(names) or 'none'} "
        f"(hidden effect {verdict}). Full report: [4-discrepancy/diagnosis/report.md]"
        "(4-discrepancy/diagnosis/report.md).\n"
    )
    return head


def _demote(markdown: str) -> str:
    """Headings one level down (the stage reports become sections of the demo report)."""
    return "\n".join("#" + line if line.startswith("#") else line for line in markdown.splitlines())


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, dict):
        return ", ".join(f"{k} {_fmt(v)}" for k, v in value.items())
    return str(value)


def run_demo(opts: DemoOptions) -> dict[str, Any]:
    """Run every stage; returns the machine-readable summary (also in ``summary.json``)."""
    out = new_results_dir(opts.out)
    wall0 = time.monotonic()
    timings: dict[str, float] = {}
    sections: list[str] = []

    def timed(name: str, fn: Callable[[], Any]) -> Any:
        _say(f"== {name} ==")
        t0 = time.monotonic()
        result = fn()
        timings[name] = time.monotonic() - t0
        _say(f"== {name}: {timings[name]:.0f} s ==")
        return result

    vehicle, text = timed("system identification", lambda: stage_sysid(out, opts))
    sections.append(text)
    shutil.copy(vehicle, out / "vehicle_identified.toml")
    gp, text = timed("wind map", lambda: stage_wind_map(out, opts, vehicle))
    sections.append(text)
    sections.append(timed("GP-MPCC flights", lambda: stage_mpcc(out, opts, vehicle, gp)))
    sections.append(timed("discrepancy analysis", lambda: stage_diagnose(out, opts, vehicle)))
    total = time.monotonic() - wall0
    caveat = (
        "Over --connect every flight uses the truth the autopilot was started with: the wind "
        "field is its own for all three MPCC cases (not none / crossing fans as labelled), and "
        "no effect can be hidden, so the diagnosis section tests the autopilot as it is.\n\n"
        if opts.connect is not None
        else ""
    )
    head = [
        "# windnav demo",
        "",
        f"Run {dt.datetime.now():%Y-%m-%d %H:%M}, seed {opts.seed}, "
        + (
            "bundled emulator in lockstep"
            if opts.connect is None
            else f"autopilot at {opts.connect}"
        )
        + f"; wall time {total:.0f} s ("
        + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        + ").",
        "",
    ]
    (out / "report.md").write_text("\n".join(head) + "\n" + caveat + "\n\n".join(sections) + "\n")
    summary = {
        "mode": "demo",
        "out": str(out),
        "seed": opts.seed,
        "wall_time_s": total,
        "stages_s": timings,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _say(f"report: {out / 'report.md'}")
    return summary
