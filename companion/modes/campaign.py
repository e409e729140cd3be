"""``companion campaign``: seeded GP-MPCC laps of the lemniscate in parallel on Ray.

Each lap is one ``companion fly --controller mpcc --path lemniscate`` flight on its own bundled
emulator in lockstep (take-off, lap round the obstacle at the origin, landing), with the seed
``lap_seeds(seed, laps)[k]`` for lap ``k``. The laps run on Ray: a local Ray instance with
``workers`` CPUs by default, or the cluster at ``ray_address``. One actor per worker builds (or
finds in its cache) the compiled solver once and flies the laps it is given; the files the
laps need (vehicle, wind, GP map, MPCC settings) travel as bytes, so a remote node needs only
windnav installed.

Results depend on the seed only, not on the number of workers or the machine's load: every
lap has its own emulator and controller, its figures are put back in lap order, and the
solver's wall-time deadline is lifted (in lockstep the simulated time waits for the answer, so
a late answer costs nothing physically; with the deadline a busy machine would switch some
steps to the fallback input and change the flight). For the same reason the emulator's lockstep
timeout is raised from 1 s to 300 s: a lap process stalled for over a second by a loaded
machine would otherwise switch its emulator to real-time pacing (the failsafe for a dead
companion), and that lap would fly differently (seen once, at load average 7 on 2 cores).
The workers run at the driver's niceness
(Ray would start them at 15: on a shared machine every other job would go first).

Aggregates (keys of :func:`summarise`): ``laps``, ``laps_with_entry`` (laps with at least one
sample inside the r_quad + r_obst disc), ``entry_steps`` and ``steps_near`` (samples inside it,
and within 1.5 m of it, over all laps), ``per_step_violation_rate`` (their ratio),
``min_clearance_m`` (over all laps), ``contour_rmse_m`` {median, p95} and
``contour_rmse_away_m`` {median} (farther than 1.5 m from the disc: the tracking without the
detour), ``prediction_rmse_m`` {median} (1 s ahead), ``command_step_p90_near_deg`` {median}
(how much the roll and pitch commands jump between steps near the obstacle: chatter),
``quantile_scale_max`` (the largest scale the quantile calibration put on the constraints'
standard deviation in any lap, :mod:`companion.mpcc.tightening`; None with it off),
``laps_completed`` (laps that reached
the end of the path within :func:`~companion.modes.laps.lap_time_limit_s`; the others stopped
short, typically stalled in front of the obstacle), ``lap_time_s`` {median} (of the completed
laps; NaN when none), ``laps_per_min`` (wall clock) and ``workers``; plus the per-lap
figures and the time per lap (wall, the lap process's CPU and the emulator's CPU).

Ctrl-C (SIGINT) ends a campaign without losing the laps already flown: the laps in flight are
dropped, and the results are those of the finished laps (``interrupted`` true, ``laps`` of
``laps_planned``). Before the first lap finishes there is nothing to write.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import json
import logging
import math
import os
import resource
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from tqdm import tqdm

from companion.config import load, load_vehicle
from companion.embedded import default_vehicle
from companion.errors import CompanionError
from companion.gp.model import GPMap
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.laps import CONSTRAINTS, config_for_map
from companion.modes.session import SessionOptions
from companion.mpcc.config import MpccConfig
from companion.mpcc.controller import sqp_options, structure_of
from companion.mpcc.ocp import MpccOcp
from companion.mpcc.solver import SqpSolver, build
from companion.path.paths import named_path
from companion.telemetry.schemas import finite_or_null

log = logging.getLogger(__name__)

LAP_DEADLINE_S: Final = 10.0
"""The solver's wall-time budget in a campaign [s]: lifted, see the module docstring."""
LAP_LOCKSTEP_TIMEOUT_S: Final = 300.0
"""Wall seconds a lap's emulator waits for the companion's answer before it paces in real
time (default 1 s): raised, see the module docstring."""
PER_LAP_KEYS: Final = (
    "seed",
    "lap_completed",
    "progress_m",
    "lap_time_s",
    "contour_rmse_m",
    "contour_rmse_away_m",
    "command_step_p90_near_deg",
    "prediction_rmse_m",
    "min_clearance_m",
    "entry_steps",
    "steps_near",
    "collisions",
    "solver_failures",
    "solver_fallbacks",
    "deadline_misses",
    "quantile_scale",
)


class CampaignError(CompanionError, ValueError):
    """A campaign option out of range (the message names it and the allowed range)."""


@dataclass(frozen=True, slots=True)
class CampaignOptions:
    """What to fly: ``laps`` laps on ``wind`` with the nominal model ``vehicle`` (TOML files),
    the map ``gp`` (npz, optional), the MPCC settings ``mpcc`` (TOML, optional: the
    defaults), ``constraints`` ``"chance"`` or ``"ellipsoid"`` at ``delta``; ``workers`` Ray
    CPUs (local instance) or the cluster at ``ray_address``."""

    laps: int
    wind: Path
    vehicle: Path
    gp: Path | None = None
    mpcc: Path | None = None
    constraints: str = "chance"
    delta: float = 0.05
    workers: int = 2
    ray_address: str | None = None
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.laps <= 100_000:
            raise CampaignError(f"--laps {self.laps!r}: allowed 1..100000")
        if not 1 <= self.workers <= 1024:
            raise CampaignError(f"--workers {self.workers!r}: allowed 1..1024")
        if self.constraints not in CONSTRAINTS:
            raise CampaignError(
                f"--constraints {self.constraints!r}: allowed {sorted(CONSTRAINTS)}"
            )
        if not 0.0 < self.delta < 0.5:
            raise CampaignError(f"--delta {self.delta!r}: allowed (0, 0.5)")
        for name in ("wind", "vehicle", "gp", "mpcc"):
            p = getattr(self, name)
            if p is not None and not Path(p).is_file():
                raise CampaignError(f"--{name} {p}: no such file")
        if self.mpcc is not None:
            load(MpccConfig, self.mpcc)  # a bad key or value fails here, naming the file


def lap_seeds(seed: int, laps: int) -> list[int]:
    """Independent emulator seeds (uint32) for ``laps`` laps, from ``seed`` alone."""
    if seed < 0:
        raise CampaignError(f"--seed {seed!r}: allowed >= 0")
    state = np.random.SeedSequence(seed).generate_state(laps, dtype=np.uint32)
    return [int(s) for s in state]


@dataclass(frozen=True, slots=True)
class LapFiles:
    """The contents of the files a lap needs (sent to the workers as bytes)."""

    vehicle: bytes
    wind: bytes
    gp: bytes | None
    mpcc: bytes | None = None

    @classmethod
    def of(cls, options: CampaignOptions) -> LapFiles:
        """The files ``options`` names, read."""
        return cls(
            vehicle=options.vehicle.read_bytes(),
            wind=options.wind.read_bytes(),
            gp=options.gp.read_bytes() if options.gp is not None else None,
            mpcc=options.mpcc.read_bytes() if options.mpcc is not None else None,
        )


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``companion campaign`` flags."""
    p.add_argument("--laps", type=int, required=True, help="number of seeded laps (1..100000)")
    p.add_argument("--wind", type=Path, required=True, help="wind field of the emulator (TOML)")
    p.add_argument("--gp", type=Path, default=None, help="GP wind map (gp.npz); none: no GP")
    p.add_argument(
        "--mpcc",
        type=Path,
        default=None,
        metavar="FILE",
        help="MPCC settings TOML (companion.mpcc.config.MpccConfig; default: its defaults)",
    )
    p.add_argument("--constraints", choices=sorted(CONSTRAINTS), default="chance")
    p.add_argument("--delta", type=float, default=0.05, help="collision probability (0, 0.5)")
    p.add_argument(
        "--vehicle",
        type=Path,
        default=None,
        help="the companion's vehicle file (default: the nominal HoverGames model)",
    )
    p.add_argument("--workers", type=int, default=2, help="Ray workers (CPUs), 1..1024")
    p.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="an existing Ray cluster (default: a local Ray instance with --workers CPUs)",
    )
    p.add_argument("--seed", type=int, default=0, help="campaign seed (every lap's seed)")
    p.add_argument("--json", type=Path, required=True, metavar="OUT", help="results file")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("-v", "--verbose", action="store_true")


def options_from_args(args: argparse.Namespace) -> CampaignOptions:
    """:class:`CampaignOptions` from parsed :func:`add_arguments` flags."""
    return CampaignOptions(
        laps=args.laps,
        wind=args.wind,
        vehicle=args.vehicle if args.vehicle is not None else default_vehicle(),
        gp=args.gp,
        mpcc=args.mpcc,
        constraints=args.constraints,
        delta=args.delta,
        workers=args.workers,
        ray_address=args.ray_address,
        seed=args.seed,
        progress=not args.no_progress,
    )


def _set_niceness(niceness: int) -> None:
    """This process's niceness to ``niceness`` (Ray starts its workers at 15, below every
    other job on a shared machine); logged, not raised, when not permitted."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
    except OSError as exc:
        log.warning(
            "campaign worker keeps niceness %d (%s)", os.getpriority(os.PRIO_PROCESS, 0), exc
        )


def lap_session(vehicle: Path, wind: Path, seed: int) -> SessionOptions:
    """One lap's session: the bundled emulator in lockstep with ``seed``, no zenoh, and the
    emulator's lockstep timeout raised to :data:`LAP_LOCKSTEP_TIMEOUT_S` (module docstring)."""
    return SessionOptions(
        vehicle=load_vehicle(vehicle),
        seed=seed,
        wind=wind,
        zenoh=False,
        emulator_args=("--lockstep-timeout", f"{LAP_LOCKSTEP_TIMEOUT_S:g}"),
    )


class LapRunner:
    """Flies laps in one worker process; the solver is built (or found cached) once."""

    def __init__(
        self, files: LapFiles, constraints: str, delta: float, niceness: int | None = None
    ) -> None:
        if niceness is not None:
            _set_niceness(niceness)
        self._dir = Path(tempfile.mkdtemp(prefix="windnav-campaign-"))
        self.vehicle = self._write("vehicle.toml", files.vehicle)
        self.wind = self._write("wind.toml", files.wind)
        self.gp = self._write("gp.npz", files.gp) if files.gp is not None else None
        self.constraints = constraints
        self.delta = delta
        settings = (
            load(MpccConfig, self._write("mpcc.toml", files.mpcc))
            if files.mpcc is not None
            else MpccConfig()
        )
        self.config = config_for_map(
            dataclasses.replace(settings, deadline_s=LAP_DEADLINE_S),
            GPMap.load(self.gp) if self.gp is not None else None,
        )
        path = named_path("lemniscate", 1.0)
        ocp = MpccOcp(path, structure_of(self.config))
        build(ocp)
        self.solver = SqpSolver(ocp, sqp_options(self.config))  # every lap reuses it

    def ready(self) -> bool:
        """True once built (the driver waits for every worker before timing the laps)."""
        return True

    def _write(self, name: str, data: bytes) -> Path:
        p = self._dir / name
        p.write_bytes(data)
        return p

    def fly(self, index: int, seed: int) -> tuple[int, dict[str, Any]]:
        """Lap ``index`` with emulator seed ``seed``: its figures and times."""
        wall0, cpu0 = time.monotonic(), time.process_time()
        child0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        session = lap_session(self.vehicle, self.wind, seed)
        res = run_fly(
            FlyOptions(
                session=session,
                controller="mpcc",
                path="lemniscate",
                gp=self.gp,
                constraints=self.constraints,
                delta=self.delta,
                progress=False,
                compile=False,
                mpcc=self.config,
                mpcc_solver=self.solver,
            )
        )
        child1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = {k: res[k] for k in PER_LAP_KEYS}
        out["wall_s"] = time.monotonic() - wall0
        out["cpu_s"] = time.process_time() - cpu0
        out["emulator_cpu_s"] = (child1.ru_utime + child1.ru_stime) - (
            child0.ru_utime + child0.ru_stime
        )
        out["solve_cpu_ms_median"] = res["solve_cpu_ms"]["median"]
        out["sim_time_s"] = res["sim_time_s"]
        return index, out


def _median(values: Sequence[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


def summarise(per_lap: Sequence[dict[str, Any]], wall_s: float, workers: int) -> dict[str, Any]:
    """The campaign's aggregate figures (module docstring) from the per-lap figures."""
    entries = sum(int(r["entry_steps"]) for r in per_lap)
    near = sum(int(r["steps_near"]) for r in per_lap)
    contour = [float(r["contour_rmse_m"]) for r in per_lap]
    return {
        "laps": len(per_lap),
        "laps_with_entry": sum(1 for r in per_lap if int(r["entry_steps"]) > 0),
        "entry_steps": entries,
        "steps_near": near,
        "per_step_violation_rate": entries / near if near else math.nan,
        "min_clearance_m": min(float(r["min_clearance_m"]) for r in per_lap),
        "contour_rmse_m": {
            "median": _median(contour),
            "p95": float(np.percentile(contour, 95)),
        },
        "contour_rmse_away_m": {"median": _median([r["contour_rmse_away_m"] for r in per_lap])},
        "prediction_rmse_m": {"median": _median([r["prediction_rmse_m"] for r in per_lap])},
        "command_step_p90_near_deg": {
            "median": _median([r["command_step_p90_near_deg"] for r in per_lap])
        },
        "quantile_scale_max": max(
            (float(r["quantile_scale"]["max"]) for r in per_lap if r.get("quantile_scale")),
            default=None,
        ),
        "laps_completed": sum(1 for r in per_lap if r["lap_completed"]),
        "lap_time_s": {"median": _median([r["lap_time_s"] for r in per_lap if r["lap_completed"]])},
        "laps_per_min": 60.0 * len(per_lap) / wall_s if wall_s > 0 else math.nan,
        "workers": workers,
    }


def run_campaign(options: CampaignOptions) -> dict[str, Any]:
    """Fly the campaign on Ray; returns the JSON-ready results."""
    import ray  # optional dependency (the ``campaign`` extra)

    seeds = lap_seeds(options.seed, options.laps)
    files = LapFiles.of(options)
    wall0 = time.monotonic()
    cpu0 = os.times()
    if options.ray_address is None:
        ray.init(
            num_cpus=options.workers,
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    else:
        ray.init(address=options.ray_address, log_to_driver=False, configure_logging=False)
    try:
        runner_cls = ray.remote(num_cpus=1)(LapRunner)
        actors: list[Any] = [
            runner_cls.remote(
                files, options.constraints, options.delta, os.getpriority(os.PRIO_PROCESS, 0)
            )
            for _ in range(min(options.workers, options.laps))
        ]
        ray.get([a.ready.remote() for a in actors])
        t_ready = time.monotonic()
        pending = {actors[k % len(actors)].fly.remote(k, s): k for k, s in enumerate(seeds)}
        results: dict[int, dict[str, Any]] = {}
        interrupted = False
        with tqdm(
            total=options.laps, desc="campaign", unit="lap", disable=not options.progress
        ) as bar:
            try:
                while pending:
                    done, _ = ray.wait(list(pending), num_returns=1)
                    for ref in done:
                        k, lap = ray.get(ref)
                        results[k] = lap
                        del pending[ref]
                        bar.update(1)
                        bar.set_postfix(entries=sum(r["entry_steps"] for r in results.values()))
            except KeyboardInterrupt:
                if not results:
                    raise
                interrupted = True
                log.warning(
                    "interrupted: %d of %d laps flown; the results are theirs",
                    len(results),
                    options.laps,
                )
                for actor in actors:  # the laps in flight end with their processes
                    ray.kill(actor)
    finally:
        ray.shutdown()
    wall = time.monotonic() - wall0
    cpu1 = os.times()
    per_lap = [results[k] for k in sorted(results)]
    out: dict[str, Any] = {
        "mode": "campaign",
        "interrupted": interrupted,
        "laps_planned": options.laps,
        "seed": options.seed,
        "wind": str(options.wind),
        "gp": str(options.gp) if options.gp is not None else None,
        "mpcc": str(options.mpcc) if options.mpcc is not None else None,
        "vehicle": str(options.vehicle),
        "constraints": options.constraints,
        "delta": options.delta,
        "ray_address": options.ray_address,
    }
    out |= summarise(per_lap, wall, options.workers)
    out["timing"] = {
        "wall_s": wall,
        "startup_s": t_ready - wall0,
        "lap_wall_s": {"median": _median([r["wall_s"] for r in per_lap])},
        "lap_cpu_s": {"median": _median([r["cpu_s"] for r in per_lap])},
        "lap_emulator_cpu_s": {"median": _median([r["emulator_cpu_s"] for r in per_lap])},
        "driver_cpu_s": (cpu1.user + cpu1.system) - (cpu0.user + cpu0.system),
        "load_average": list(os.getloadavg()),
    }
    out["per_lap"] = per_lap
    return out


PROFILE_GROUPS: Final = (
    ("solver (SQP-RTI, HPIPM)", "companion/mpcc/solver.py", "solve"),
    ("covariance propagation (eq. 3-11)", "companion/mpcc/uncertainty.py", "propagate"),
    ("MPCC step, the rest", "companion/mpcc/controller.py", "command"),
    ("MAVLink receive and parse", "companion/link/mavlink_link.py", "poll"),
    ("MAVLink send", "companion/link/mavlink_link.py", "_send"),
    ("telemetry (sink encoding)", "companion/telemetry/sink.py", "_put"),
    ("companion process, whole lap", "companion/modes/campaign.py", "fly"),
)
"""Inclusive CPU times reported by :func:`profile_lap`: (label, file suffix, function)."""


def profile_lap(options: CampaignOptions) -> dict[str, Any]:
    """One lap of ``options`` (seed ``lap_seeds(seed, 1)[0]``) under cProfile with a CPU
    clock: inclusive CPU seconds per :data:`PROFILE_GROUPS` entry ("MPCC step, the rest" is
    the MPCC step less the solver and the covariance propagation), the emulator process's
    CPU time and the wall time. The profiler adds its own overhead to the companion figures.
    """
    files = LapFiles.of(options)
    runner = LapRunner(files, options.constraints, options.delta)
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    _, lap = runner.fly(0, lap_seeds(options.seed, 1)[0])
    prof.disable()
    prof.create_stats()
    stats: dict[tuple[str, int, str], tuple[Any, ...]] = prof.stats
    cum = {label: 0.0 for label, _, _ in PROFILE_GROUPS}
    for (file, _, func), row in stats.items():
        for label, suffix, name in PROFILE_GROUPS:
            if func == name and file.endswith(suffix):
                cum[label] += float(row[3])
    cum["MPCC step, the rest"] -= (
        cum["solver (SQP-RTI, HPIPM)"] + cum["covariance propagation (eq. 3-11)"]
    )
    return {
        "cpu_s": cum,
        "emulator_cpu_s": lap["emulator_cpu_s"],
        "wall_s": lap["wall_s"],
        "sim_time_s": lap["sim_time_s"],
        "load_average": list(os.getloadavg()),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m companion.modes.campaign --laps 1 --wind W.toml [...] --json OUT``: one
    profiled lap (:func:`profile_lap`), the breakdown printed and written."""
    p = argparse.ArgumentParser(prog="python -m companion.modes.campaign", description=__doc__)
    add_arguments(p)
    args = p.parse_args(argv)
    out = profile_lap(options_from_args(args))
    text = json.dumps(finite_or_null(out), indent=2, allow_nan=False)
    args.json.write_text(text + "\n")
    print(text)
    return 0


__all__ = [
    "CampaignError",
    "CampaignOptions",
    "LapRunner",
    "add_arguments",
    "lap_seeds",
    "options_from_args",
    "profile_lap",
    "run_campaign",
    "summarise",
]


if __name__ == "__main__":
    raise SystemExit(main())
