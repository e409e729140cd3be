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
overwritten): ``report.md`` with the tables, the PNG figures, one MCAP per flight, and
``summary.json``: the autopilot (AUTOPILOT_VERSION), the identified vehicle file, the hover
thrust the identified map predicts at the measured voltage beside the one measured in steady
hover, each MPCC flight's results (as ``companion fly --json``) and the diagnosis' verdict and
findings.

Against PX4 SITL with SIH (``--connect``, found by its ``SIH_MASS`` parameter; real time) the
same mission is planned for the autopilot's clock and for what SIH is: the identification
starts from ``config/vehicle/px4_sih_prior.toml`` (the mass weighed, the rest a prior), the
added weights are SIH_MASS changes and the battery is PX4's battery simulator, with shorter
excitations; the diagnosis runs right after it (the bundled emulator's physics with the
identified vehicle as the simulation, the PX4 flights as the measured data) and its updated
vehicle file is what the later stages fly; the wind map is learnt over a smaller field (SIH
has no wind: the map must come out near zero with an honest uncertainty); the MPCC flies the
lap without and with that map. Stage 4's hidden effect needs the bundled emulator and is not
flown there. ``--mpcc FILE`` gives the MPCC flights their settings (for example
``config/mpcc/px4.toml``); the file is checked before anything flies.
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

import numpy as np

from companion.config import load, load_vehicle
from companion.embedded import default_emulator, default_vehicle, wind_file
from companion.errors import CompanionError
from companion.flight.testbed import detect, path_altitude
from companion.gp.model import OUTPUTS
from companion.link.mavlink_link import MavlinkLink
from companion.link.thrust import thrust_command
from companion.modes.explore import ExploreOptions, run_explore
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.reproduce_ch3 import markdown as ch3_markdown
from companion.modes.session import SessionOptions
from companion.modes.sysid_flights import SysidOptions, run_sysid
from companion.modes.track_figure import lemniscate_track_figure
from companion.mpcc.config import MpccConfig
from windnav_config import config_path

log = logging.getLogger(__name__)

FIELD = "crossing_fans"
THRESHOLD = 1.5  # the thesis' threshold for the crossing fans [m/s^2]
G = 9.81


class DemoError(CompanionError, RuntimeError):
    """The demo cannot start (e.g. the results folder exists)."""


@dataclass(frozen=True, slots=True)
class DemoOptions:
    """Where the results go and how the flights are made."""

    out: Path | None = None
    seed: int = 0
    connect: str | None = None
    progress: bool = True
    zenoh: bool = False
    mpcc: Path | None = None  # the MPCC flights' settings TOML; None: the defaults


@dataclass(frozen=True, slots=True)
class Target:
    """The autopilot the demo flies: ``kind`` "emulator" (bundled or started on its own),
    "px4_sih" or "vehicle"; its flight software; for PX4 SIH the thrust map's truth
    (SIH's rotor thrust is SIH_T_MAX times the command: a_T = m / (4 T_max), T_h = b_T = 0)."""

    kind: str
    autopilot: str
    sih_truth: dict[str, float] | None = None


def probe(connect: str | None) -> Target:
    """Who answers at ``connect`` (None: the bundled emulator, not started here)."""
    if connect is None:
        return Target("emulator", "windnav sim_autopilot (bundled, lockstep)")
    thrust = load_vehicle(default_vehicle()).thrust
    with MavlinkLink(connect, thrust) as link:
        link.connect()
        deadline = time.monotonic() + 5.0
        while link.autopilot_version is None and time.monotonic() < deadline:
            link.poll(0.1)
        kind = detect(link).kind
        version = link.autopilot_version or "unknown (no AUTOPILOT_VERSION)"
        truth = None
        if kind == "px4_sih":
            mass, t_max = link.get_param("SIH_MASS"), link.get_param("SIH_T_MAX")
            if mass is None or t_max is None:
                raise DemoError(f"{connect}: PX4 SIH without SIH_MASS / SIH_T_MAX")
            truth = {"a_T": mass / (4.0 * t_max), "b_T": 0.0, "T_h": 0.0, "U_ref": 14.5}
    if kind == "emulator":
        version += " (windnav sim_autopilot)"
    return Target(kind, f"{version}, system {link.target_system}", truth)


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


def stage_sysid(out: Path, opts: DemoOptions, target: Target) -> tuple[Path, dict[str, Any], str]:
    """Fly and fit; returns the identified vehicle file, the flights and the report section."""
    from companion.modes.reproduce_ch1 import ReproduceOptions, run_reproduce

    folder = out / "1-sysid"
    options = ReproduceOptions(
        table="table-1-3",
        out=folder,
        seed=opts.seed,
        quick=True,
        progress=opts.progress,
        connect=opts.connect,
    )
    if target.kind == "px4_sih":  # real time: short excitations, SIH_MASS, PX4's battery
        options = dataclasses.replace(
            options,
            vehicle=config_path("vehicle", "px4_sih_prior.toml"),
            attitude_duration_s=20.0,
            thrust_duration_s=20.0,
            train_masses=(-0.2, 0.3),
            validate_masses=(0.0,),
            battery_drain_s=30.0,
            truth=target.sih_truth,
        )
    _, summary = run_reproduce(options, say=_say)
    vehicle = folder / "fit" / "vehicle.toml"
    text = (folder / "table-1-3.md").read_text()
    section = _demote(text).replace("`fit/report.md`", "[fit report](1-sysid/fit/report.md)")
    return vehicle, summary, section


def hover_thrust_check(vehicle: Path, logs: list[str]) -> dict[str, Any]:
    """The hover command the identified map predicts (T_d = g at the measured mean voltage)
    beside the mean command measured in steady hover (OFFBOARD part), on the first hover log
    without added mass (validation logs first)."""
    from sysid.identify.classify import load_flight  # composition only
    from sysid.identify.thrust import hover_mask

    params = load_vehicle(vehicle).thrust
    for path in logs:
        flight = load_flight(Path(path))
        if flight.mass_added != 0.0:
            continue
        log = flight.log
        mask = hover_mask(log)
        if not np.any(mask):
            continue
        voltage = float(np.mean(log.column("voltage")[mask]))
        measured = float(np.mean(log.column("thrust_cmd")[mask]))
        predicted = thrust_command(params, G, voltage)
        return {
            "predicted": predicted,
            "measured": measured,
            "error": predicted - measured,
            "voltage_V": voltage,
            "samples": int(np.count_nonzero(mask)),
            "log": path,
        }
    return {"predicted": None, "measured": None, "why": "no steady hover without added mass"}


def _session(
    opts: DemoOptions, vehicle: Path, record: Path | None, wind: str | None
) -> SessionOptions:
    return SessionOptions(
        vehicle=load_vehicle(vehicle),
        connect=opts.connect,
        seed=opts.seed,
        record=record,
        zenoh=opts.zenoh,
        wind=wind_file(wind or "none"),
    )


PX4_FIELD = (-4.0, 4.0, -4.0, 4.0)  # [m] a smaller field in real time (SIH has no wind)


def stage_wind_map(out: Path, opts: DemoOptions, vehicle: Path, target: Target) -> tuple[Path, str]:
    """Active-learning exploration of the crossing fans; returns the map and the section."""
    folder = out / "2-wind-map"
    px4 = target.kind == "px4_sih"
    explore = ExploreOptions(
        session=_session(opts, vehicle, folder / "explore.mcap", FIELD),
        threshold=THRESHOLD,
        out=folder,
        progress=opts.progress,
    )
    if px4:
        explore = dataclasses.replace(
            explore,
            bounds=PX4_FIELD,
            max_iterations=3,
            n_initial=6,
            n_points=6,
            altitude=path_altitude(target.kind),
        )
    summary = run_explore(explore)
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
        cov = summary["coverage_2sigma"]
        rows += (
            "\n| true field within 2 sigma, d_vx / d_vy (goal 93-97 %) | "
            f"{100 * cov['d_vx']:.1f} / {100 * cov['d_vy']:.1f} % |"
        )
        cal = summary["coverage_2sigma_if_calibrated"]
        ranges = [
            "{:.1f}-{:.1f} %".format(*(100 * x for x in cal[n]["interval_95"]))
            + ("" if cal[n]["consistent"] else " (measured outside)")
            for n in OUTPUTS
        ]
        rows += (
            f"\n| a calibrated map would show (95 % interval), d_vx / d_vy | {' / '.join(ranges)} |"
        )
    figures = sorted(p.name for p in folder.glob("*.png"))
    pics = "\n".join(f"![{name}](2-wind-map/{name})" for name in figures)
    if px4:
        rows += f"\n| mean / max of the learnt mean [m/s^2] | {_map_magnitude(folder / 'gp.npz')} |"
        title = (
            f"## Wind map: active learning on PX4 SIH over {PX4_FIELD} m (threshold "
            f"{THRESHOLD} m/s^2)\n\nSIH has no wind: the map should be near zero, its 2 sigma "
            "the uncertainty that is left.\n\n"
        )
    else:
        title = (
            f"## Wind map: active learning on the crossing fans (threshold {THRESHOLD} m/s^2)\n\n"
            "Thesis Table 2-3 (crossing fans): 4 iterations, MSE 0.097, mean / max 2 sigma "
            "0.697 / 1.44, training 13.3 s.\n\n"
        )
    text = title + "| figure | value |\n|---|---|\n" + rows + "\n\n" + pics + "\n"
    return folder / "gp.npz", text


def _map_magnitude(gp: Path) -> str:
    """Mean and max |mean disturbance| [m/s^2] of a map over the PX4 field (0.5 m grid)."""
    from companion.gp.model import GPMap

    x0, x1, y0, y1 = PX4_FIELD
    xx, yy = np.meshgrid(np.arange(x0, x1 + 0.25, 0.5), np.arange(y0, y1 + 0.25, 0.5))
    mean = GPMap.load(gp).predict_mean(np.column_stack([xx.ravel(), yy.ravel()]))
    norm = np.hypot(mean[:, 0], mean[:, 1])
    return f"{float(np.mean(norm)):.3f} / {float(np.max(norm)):.3f}"


def stage_mpcc(
    out: Path, opts: DemoOptions, vehicle: Path, gp: Path, target: Target
) -> tuple[dict[str, Any], str]:
    """The Table 3-2 flights; returns each flight's results and the section."""
    folder = out / "3-mpcc"
    folder.mkdir()
    cases: dict[str, tuple[str | None, Path | None, str]]
    if target.kind == "px4_sih":  # SIH has no wind: without and with the (near-zero) map
        cases = {
            "no wind, no GP": (None, None, "nowind_nogp"),
            "no wind, GP (learnt on SIH)": (None, gp, "nowind_gp"),
        }
    else:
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
                altitude=path_altitude(target.kind),
                gp=gp_file,
                progress=opts.progress,
                mpcc=opts.mpcc,
            )
        )
    (folder / "mpcc.json").write_text(json.dumps(rows, indent=2) + "\n")
    flown_on = (
        "bundled emulator in lockstep (default truth)"
        if opts.connect is None
        else f"{target.autopilot} ({target.kind}), vehicle `{vehicle.name}`"
    )
    if opts.mpcc is not None:
        flown_on += f", MPCC settings `{opts.mpcc}`"
    logs = [(case, folder / f"{name}.mcap") for case, (_, _, name) in cases.items()]
    tracks = lemniscate_track_figure(folder / "tracks.png", logs)
    section = _demote(ch3_markdown(rows, None, opts.seed, flown_on))
    return rows, section + f"\n![flown tracks](3-mpcc/{tracks.name})\n"


HIDDEN_EFFECT = "attitude_bias"  # what the demo hides in the "measured" flights
HIDDEN_TABLE = (
    "\n[effects.attitude_bias]  # hidden by companion demo\n"
    "enabled = true\nroll = 0.03\npitch = -0.02\n"
)


def hidden_effect_emulator(src: Path, dst: Path) -> Path:
    """A copy of emulator file ``src`` with the demo's hidden effect switched on."""
    from companion.modes.reproduce_ch1 import quick_emulator  # with an absolute wind path

    quick_emulator(src, dst, capacity_Ah=1.0)
    dst.write_text(dst.read_text() + HIDDEN_TABLE)
    return dst


def diagnose_logs(
    folder: Path, vehicle: Path, train: list[str], validate: list[str], seed: int
) -> dict[str, Any]:
    """``sysid diagnose`` of the logs with ``vehicle``; its report.json (empty on failure)."""
    from sysid.discrepancy.cli import main as diagnose_main  # composition only

    report = folder / "diagnosis"
    code = diagnose_main(
        [
            *("-q", "diagnose", "--vehicle", str(vehicle), "--train", *train),
            *("--validate", *validate, "--out", str(report), "--seed", str(seed)),
        ]
    )
    if code != 0 or not (report / "report.json").exists():
        return {"verdict": f"diagnose exited with {code}", "findings": []}
    found: dict[str, Any] = json.loads((report / "report.json").read_text())
    return found


def _findings(found: dict[str, Any]) -> list[str]:
    return [str(f["effect"]) for f in found.get("findings", [])]


def stage_diagnose_hidden(
    out: Path, opts: DemoOptions, vehicle: Path
) -> tuple[dict[str, Any], str]:
    """Fly the routines on an emulator with a hidden effect, then ``sysid diagnose`` them
    with the identified vehicle (the diagnosis does not see the hidden emulator file)."""
    folder = out / "4-discrepancy"
    hidden = hidden_effect_emulator(default_emulator(), folder / "hidden" / "emulator.toml")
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
    found = diagnose_logs(folder, vehicle, logs["train"], logs["validate"], opts.seed)
    names = _findings(found)
    verdict = "found" if names[:1] == [HIDDEN_EFFECT] else "MISSED"
    head = (
        f"## Discrepancy analysis\n\nHidden in the emulator: `{HIDDEN_EFFECT}` "
        "(roll +0.03 rad, pitch -0.02 rad). "
        f"Verdict: {found.get('verdict')}; findings: {', '.join(names) or 'none'} "
        f"(hidden effect {verdict}). Full report: [4-discrepancy/diagnosis/report.md]"
        "(4-discrepancy/diagnosis/report.md).\n"
    )
    return found, head


def stage_diagnose_autopilot(
    out: Path, opts: DemoOptions, vehicle: Path, sysid: dict[str, Any], target: Target
) -> tuple[dict[str, Any], Path, str]:
    """What the bundled emulator (the simulation, with the identified vehicle) gets wrong
    about the autopilot's own flights: the sysid flights, training and validation sets.
    Returns the report, the vehicle the later stages fly (the updated one when a cause was
    found) and the section."""
    folder = out / "4-discrepancy"
    found = diagnose_logs(folder, vehicle, sysid["train_logs"], sysid["validation_logs"], opts.seed)
    names = _findings(found)
    updated = folder / "diagnosis" / "updated_vehicle.toml"
    flown = updated if names and updated.exists() else vehicle
    text = (
        f"## Discrepancy analysis: the bundled emulator against {target.autopilot}\n\n"
        "The simulation is the emulator's physics with the identified vehicle; the measured "
        "data are the identification flights (training and validation sets). "
        f"Verdict: {found.get('verdict')}; findings: {', '.join(names) or 'none'}. "
        f"The later stages fly `{flown.relative_to(out)}`. Full report: "
        "[4-discrepancy/diagnosis/report.md](4-discrepancy/diagnosis/report.md).\n"
    )
    return found, flown, text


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
    if opts.mpcc is not None:
        load(MpccConfig, opts.mpcc)  # a bad settings file fails now, not after the sysid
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

    target = probe(opts.connect)
    _say(f"autopilot: {target.autopilot} ({target.kind})")
    vehicle, sysid, text = timed("system identification", lambda: stage_sysid(out, opts, target))
    sections.append(text)
    shutil.copy(vehicle, out / "vehicle_identified.toml")
    hover = hover_thrust_check(vehicle, sysid["validation_logs"] + sysid["train_logs"])
    sections.append(_hover_section(hover))
    flown = vehicle
    if target.kind == "px4_sih":
        found, flown, text = timed(
            "discrepancy analysis",
            lambda: stage_diagnose_autopilot(out, opts, vehicle, sysid, target),
        )
        sections.append(text)
    gp, text = timed("wind map", lambda: stage_wind_map(out, opts, flown, target))
    sections.append(text)
    mpcc, text = timed("GP-MPCC flights", lambda: stage_mpcc(out, opts, flown, gp, target))
    sections.append(text)
    if target.kind != "px4_sih":
        found, text = timed(
            "discrepancy analysis", lambda: stage_diagnose_hidden(out, opts, vehicle)
        )
        sections.append(text)
    total = time.monotonic() - wall0
    caveat = (
        "Over --connect every flight uses the truth the autopilot was started with: the wind "
        "field is its own for all three MPCC cases (not none / crossing fans as labelled), and "
        "no effect can be hidden, so the diagnosis section tests the autopilot as it is.\n\n"
        if opts.connect is not None and target.kind == "emulator"
        else ""
    )
    head = [
        "# windnav demo",
        "",
        f"Run {dt.datetime.now():%Y-%m-%d %H:%M}, seed {opts.seed}, autopilot "
        f"{target.autopilot}"
        + ("" if opts.connect is None else f" at {opts.connect}")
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
        "autopilot": target.autopilot,
        "target": target.kind,
        "vehicle": str(out / "vehicle_identified.toml"),
        "vehicle_flown": str(flown),
        "hover_thrust": hover,
        "mpcc": mpcc,
        "discrepancy": {"verdict": found.get("verdict"), "findings": _findings(found)},
        "wall_time_s": total,
        "stages_s": timings,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    _say(f"report: {out / 'report.md'}")
    return summary


def _hover_section(hover: dict[str, Any]) -> str:
    if hover.get("predicted") is None:
        return f"## Hover thrust check\n\nNot computed: {hover.get('why')}.\n"
    return (
        "## Hover thrust check\n\nThe identified map at the measured mean voltage "
        f"({hover['voltage_V']:.2f} V) predicts a hover command of {hover['predicted']:.3f}; "
        f"the mean command in steady hover was {hover['measured']:.3f} "
        f"(error {hover['error']:+.3f}, {hover['samples']} samples of `{hover['log']}`).\n"
    )
