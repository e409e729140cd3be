"""The bank on a second physics engine: hidden effects in RotorPy flights, the confusion matrix.

    python -m sysid.discrepancy.rotorpy_source --seeds N [--first S] [--k 1.0] [--jobs 2]
                                               [--duration 45] [--id-duration 45]
                                               [--effects NAME...] [--no-clean | --clean-only]
                                               [--json FILE]

The truth is RotorPy's ``Multirotor`` (:mod:`.rotorpy_flight`: RotorPy's Hummingbird behind
our command abstraction, 20 Hz controller at a random phase, real-log timing through
:func:`.logtiming.degrade`). The vehicle file the diagnosis gets is **identified** from clean
RotorPy flights with our own tools (:func:`identified_simulation`), never typed from RotorPy's
constants: a hover trim gives the prior's thrust map, ``sysid.identify`` the attitude and
thrust models from excitation flights, and on :data:`ID_SETS` sets of flights flown with that
file the attitude refit on the command timeline and the discrepancy analysis' own refit the
rest (its updated vehicle, until it finds nothing or :data:`ID_ROUNDS` rounds).

Seed ``s`` hides ``EFFECTS[s % len(EFFECTS)]`` as a RotorPy parameter change (:func:`draw`),
magnitude calibrated to ``k`` noise standard deviations on its channel as the bank does
(:func:`.bank.effect_size`, on one noise-free training flight, in excess of the clean flight's
residual), plus one clean control per seed (the RotorPy vehicle the file was identified on,
other seeds). Scoring and the matrix are :mod:`.bank`'s (:func:`.bank.score`,
:func:`.bank.confusion`).

Causes and the RotorPy change that hides them (:data:`EFFECTS`):

========================== ==================================================================
``mass``                   payload at the centre of mass (RotorPy ``mass``), whole flight
``payload_change``         the same, set at a random time in each flight
``thrust_scale``           propeller ``k_eta`` of the body, the mixer keeps the nominal one
``thrust_lag``             motor time constant ``tau_m`` (shows in the attitude loop too)
``linear_drag``            rotor drag ``k_d`` (and the inflow drag ``k_z``, equal nominally)
``quadratic_drag``         parasitic drag ``C_D`` on all body axes (nominal 0)
``attitude_time_constant`` attitude gains slower/faster: ``kp_att / a^2``, ``kd_att / a``
``attitude_response``      less attitude damping: ``kd_att (1 - s)`` (an underdamped loop)
``wind``                   a fan's jet as the air's velocity (acts through the rotor drag)
========================== ==================================================================

Not expressible in RotorPy's physics (no case): ``delay`` (no transport delay in its loop),
``attitude_gain`` (its PD loop has unit steady-state gain), ``attitude_bias`` (no sensor
misalignment), ``rate_limit`` (no rate saturation in ``cmd_ctatt``), ``thrust_offset`` and
``thrust_curve`` (the thrust map is the bridge's, not RotorPy's), ``thrust_voltage`` (no
battery), ``ground_effect`` (only ground contact).

Expected parameters (what a right verdict must recover within 20 %): exact for ``mass``,
``payload_change``, ``quadratic_drag`` (``c = C_D``), ``thrust_scale`` (``a_T / (1 + s) - a_T``
of the identified file), ``wind`` (RMS of the wind's rotor-drag force over the mass along the
training flights); linearised for ``thrust_lag`` (``tau = Delta tau_m``), ``linear_drag``
(``Delta k_D = 4 w_hover Delta k_d``), ``attitude_time_constant`` (the identified ``tau``
scaled like the loop's time) and ``attitude_response`` (``omega_n = sqrt(kp_att)``, the loop
without its motors).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import hashlib
import json
import logging
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import AttitudeParams, BodyParams, ThrustParams, VehicleParams, load_vehicle
from companion.telemetry.flightlog import FlightLog
from sim_autopilot.config import EmulatorConfig
from sim_autopilot.physics.effects import enabled_effects
from sysid.discrepancy.bank import (
    CHANNEL_OF,
    Case,
    Outcome,
    calibrate,
    confusion,
    effect_size,
    jobs_for,
    score,
)
from sysid.discrepancy.causes.wind import draw_fan, fan_field
from sysid.discrepancy.data import LogInput, PrepOptions
from sysid.discrepancy.diagnose import DiagnoseOptions, diagnose
from sysid.discrepancy.logtiming import degrade
from sysid.discrepancy.refit import emulator_of, refit_on_clean
from sysid.discrepancy.rotorpy_flight import (
    NOISE,
    PHYSICS_DT,
    Bridge,
    RotorpyTruth,
    fly,
    nominal_params,
    nominal_truth,
)
from sysid.discrepancy.synth import FlightSpec
from sysid.discrepancy.timeline_fit import fit_attitude_on_timeline
from sysid.identify import FitOptions, identify
from windnav_config import config_path

logger = logging.getLogger(__name__)

EFFECTS: tuple[str, ...] = (
    "mass",
    "thrust_scale",
    "thrust_lag",
    "linear_drag",
    "quadratic_drag",
    "attitude_time_constant",
    "attitude_response",
    "wind",
    "payload_change",
)
"""The causes RotorPy can hide (module docstring), in the order seeds take them."""
CONTROL_PERIOD = 0.05  # [s] the controller's clock (20 Hz), at a random phase
ID_SEED = 1_000_000  # seeds of the identification flights (never a case's)
ID_ROUNDS = 3
ID_SETS = 3
"""Sets of a case's training and validation flights the file is refitted on."""
CALIBRATION_S = 20.0  # [s] the noise-free flight the magnitude is calibrated on
CALIBRATION_STEPS = 5  # halvings of the magnitude's log range in the calibration
Payload = Callable[[int, float], tuple[tuple[float, float], ...]]
"""Payload events of flight ``i`` of ``duration`` [s]: (time [s], added mass [kg]) pairs."""
SOURCE_VERSION = "12"  # the identified vehicle's cache key (12: attitude cause reruns)
PARTS = {"train": 3, "validate": 2, "holdout": 1}
"""Flights per part of a case, as the bank's."""


def _spec(duration: float, rng: np.random.Generator) -> FlightSpec:
    phase = PHYSICS_DT * int(rng.integers(0, round(CONTROL_PERIOD / PHYSICS_DT)))
    return FlightSpec(duration=duration, control_period=CONTROL_PERIOD, control_phase=phase)


def flights(
    truth: RotorpyTruth,
    vehicle: VehicleParams,
    seed: int,
    *,
    duration: float = 45.0,
    noise: bool = True,
    which: Sequence[str] = ("train", "validate", "holdout"),
    payload: Payload = lambda i, d: (),
) -> tuple[dict[str, list[LogInput]], dict[str, list[dict[str, np.ndarray]]]]:
    """The bank's six flights (:data:`PARTS`: 3 training, 2 validation, 1 held out) of
    ``duration`` [s] each in RotorPy; ``payload(i, duration)`` the payload events of flight
    ``i``. With ``noise`` the logs carry sensor noise and real-log timing (:func:`degrade`)."""
    logs: dict[str, list[LogInput]] = {}
    truths: dict[str, list[dict[str, np.ndarray]]] = {}
    k = 0
    for part in ("train", "validate", "holdout"):
        for _ in range(PARTS[part]):
            k += 1
            if part not in which:
                continue
            rng = np.random.default_rng([seed, k])
            spec = dataclasses.replace(
                _spec(duration, rng), payload_events=payload(k - 1, duration)
            )
            log, tru = fly(truth, vehicle, rng, spec, noise=noise)
            stamps = None
            if noise:  # read as a CSV: its rows' stamps are known
                log, stamps = degrade(log, rng)
            logs.setdefault(part, []).append(LogInput(f"rotorpy_{part}{k}", log, stamps=stamps))
            truths.setdefault(part, []).append(tru)
    return logs, truths


# --- the vehicle file, identified from clean RotorPy flights -------------------------------


def hover_trim(truth: RotorpyTruth, seconds: float = 12.0) -> float:
    """The normalised thrust command that holds a level hover [0..1]: a PI altitude loop on
    ``T_c`` for ``seconds`` [s], averaged over its last third (a hover-trim flight)."""
    br = Bridge(truth, (0.0, 0.0, 1.0))
    tc, integ, out = 0.5, 0.0, []
    n = round(seconds / PHYSICS_DT)
    for i in range(n):
        e = 1.0 - float(br.state["x"][2])
        integ += e * PHYSICS_DT
        tc = min(max(0.5 + 0.4 * e + 0.3 * integ - 0.3 * float(br.state["v"][2]), 0.0), 1.0)
        br.step(0.0, 0.0, 0.0, tc)
        if i >= 2 * n // 3:
            out.append(tc)
    return float(np.mean(out))


def prior_vehicle(truth: RotorpyTruth, mass: float) -> VehicleParams:
    """The prior an engineer starts from: the HoverGames file's attitude model, a thrust map
    through zero from the hover trim (``a_T = T_c,hover / g``), the weighed ``mass`` [kg]."""
    hg = load_vehicle(Path(config_path("vehicle", "hovergames_sim.toml")))
    a_T = hover_trim(truth) / 9.81
    return VehicleParams(
        hg.attitude,
        ThrustParams(a_T=a_T, b_T=hg.thrust.b_T, T_h=0.0, U_ref=hg.thrust.U_ref),
        BodyParams(mass=mass, drag_kD=hg.body.drag_kD, radius=0.25),
    )


def _write_csv(logs: Sequence[LogInput], folder: Path) -> tuple[Path, ...]:
    paths = []
    for inp in logs:
        p = folder / f"{inp.name}.csv"
        inp.log.to_csv(p)
        paths.append(p)
    return tuple(paths)


HOVER_MASSES = (0.0, 0.1, 0.2)  # [kg] added in the hover-with-weights flights
HOVER_S = 30.0  # [s] each


def hover_logs(
    truth: RotorpyTruth, prior: VehicleParams, seconds: float = HOVER_S
) -> list[LogInput]:
    """Hover-with-weights flights (the thesis' thrust protocol) of ``seconds`` [s]: a position
    hold with each of :data:`HOVER_MASSES` on board, logged with a ``mass_added`` column."""
    still = FlightSpec(
        duration=seconds, box=0.0, z_range=(1.2, 1.2), low_z=(1.2, 1.2), attitude_step=0.0,
        thrust_step=0.0, control_period=CONTROL_PERIOD,
    )  # fmt: skip
    out = []
    for i, m in enumerate(HOVER_MASSES):
        rng = np.random.default_rng([ID_SEED, 100 + i])
        log, _ = fly(truth, prior, rng, dataclasses.replace(still, payload_events=((-1.0, m),)))
        log, _ = degrade(log, rng)  # identification reads the grid only
        cols = log.to_dict() | {"mass_added": np.full(len(log), m)}
        out.append(LogInput(f"rotorpy_hover{i}", FlightLog(cols)))
    return out


def identify_vehicle(
    truth: RotorpyTruth, mass: float, duration: float = 45.0
) -> tuple[VehicleParams, str | None, list[str]]:
    """Identify the vehicle file from clean flights of ``truth`` (module docstring): the prior
    (:func:`prior_vehicle`), ``sysid.identify`` on excitation flights (attitude) and hover with
    weights (thrust map), the attitude refitted on the command timeline
    (:mod:`.timeline_fit`) and again on flights flown with the file so far, then the discrepancy
    analysis' base-parameter refit on those flights (:func:`.extend.vehicle_params_of`), the
    effects a vehicle file cannot hold (a thrust lag: RotorPy's motors) written into an emulator
    file (:func:`.extend.emulator_toml`), until it finds nothing. Returns the vehicle, that
    emulator file's text (None when no such effect was found) and the notes of each step."""
    notes: list[str] = []
    prior = prior_vehicle(truth, mass)
    notes.append(f"prior: hover trim a_T {prior.thrust.a_T:.5f}, mass {mass} kg (weighed)")
    logs, _ = flights(truth, prior, ID_SEED, duration=duration, which=("train", "validate"))
    hover = hover_logs(truth, prior, min(HOVER_S, max(duration, 20.0)))
    with tempfile.TemporaryDirectory() as tmp:
        tr = _write_csv([*logs["train"], *hover], Path(tmp))
        va = _write_csv(logs["validate"], Path(tmp))
        opts = FitOptions(vehicle=Path("rotorpy-prior.toml"), train=tr, validate=va)
        ident = identify(opts, prior)
    vehicle = ident.vehicle
    notes.append(f"sysid.identify: {vehicle}; not identified {dict(ident.not_identified)}")
    notes += [f"  {n}" for n in ident.notes]
    vehicle = fit_attitude_on_timeline(vehicle, [*logs["train"], *logs["validate"]])
    notes.append(f"attitude on the command timeline: {vehicle.attitude}")
    # The first flights were flown on the prior: their commands, and so the best first order
    # plus delay of a loop that is not one, differ from those of flights on this file. And a
    # case has five logs: what the file was refitted on must resolve more than a case does,
    # or an effect at a case's threshold (RotorPy's motor lag) is in the file by chance.
    train: list[LogInput] = []
    validate: list[LogInput] = []
    for j in range(1, ID_SETS + 1):
        more, _ = flights(
            truth, vehicle, ID_SEED + j, duration=duration, which=("train", "validate")
        )
        train += more["train"]
        validate += more["validate"]
    vehicle, emulator_text, rounds = refit_on_clean(vehicle, train, validate, ID_ROUNDS)
    return vehicle, emulator_text, notes + rounds


def _cache_file(duration: float) -> Path:
    key = hashlib.sha256(
        repr((sorted(nominal_params().items()), duration, SOURCE_VERSION)).encode()
    ).hexdigest()[:16]
    root = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "windnav"
    return root / f"rotorpy_vehicle_{key}.json"


def identified_simulation(
    duration: float = 45.0,
) -> tuple[VehicleParams, EmulatorConfig | None]:
    """The simulation identified on the nominal RotorPy vehicle from flights of ``duration``
    [s] (:func:`identify_vehicle`): the vehicle file and the emulator file of the effects it
    cannot hold (None when there are none), cached on disk (``$XDG_CACHE_HOME/windnav``,
    keyed by RotorPy's parameters, the duration and :data:`SOURCE_VERSION`)."""
    path = _cache_file(duration)
    if path.exists():
        d = json.loads(path.read_text())
        vehicle = VehicleParams(
            AttitudeParams(**d["attitude"]), ThrustParams(**d["thrust"]), BodyParams(**d["body"])
        )
        text = d["emulator_toml"]
    else:
        truth = nominal_truth()
        vehicle, text, notes = identify_vehicle(truth, float(truth.body["mass"]), duration)
        for n in notes:
            logger.info("%s", n)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        record = dataclasses.asdict(vehicle) | {"emulator_toml": text, "notes": notes}
        tmp.write_text(json.dumps(record, indent=1))
        tmp.replace(path)
    return vehicle, None if text is None else emulator_of(text)


# --- hidden effects ------------------------------------------------------------------------


@dataclass(frozen=True)
class Hidden:
    """A hidden RotorPy change at magnitude ``s`` (:func:`draw`): ``apply(truth, s)``, the
    range of ``s``, the payload events ``payload(s)(i, duration)`` and the parameters the
    analysis must recover, ``expected(s)``."""

    effect: str
    apply: Callable[[RotorpyTruth, float], RotorpyTruth]
    s_range: tuple[float, float]
    expected: Callable[[float], dict[str, float]]
    payload: Callable[[float], Payload] = lambda s: lambda i, d: ()
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


def _with(truth: RotorpyTruth, body: dict[str, Any] | None = None, **auto: float) -> RotorpyTruth:
    b = copy.deepcopy(dict(truth.body))
    b.update(body or {})
    a = copy.deepcopy(dict(truth.autopilot))
    a.update(auto)
    return dataclasses.replace(truth, body=b, autopilot=a)


def draw(effect: str, vehicle: VehicleParams, rng: np.random.Generator) -> Hidden:
    """The shape of a hidden RotorPy change (sign, times, fan), magnitude left to calibration."""
    sg = 1.0 if rng.random() < 0.5 else -1.0
    p = nominal_params()
    m, k_eta, k_d = float(p["mass"]), float(p["k_eta"]), float(p["k_d"])
    kp, kd = float(p["kp_att"]), float(p["kd_att"])
    w_h = math.sqrt(m * 9.81 / (4.0 * k_eta))
    a_T = vehicle.thrust.a_T
    info: dict[str, Any] = {"sign": sg}
    if effect in ("mass", "payload_change"):
        fracs = rng.uniform(0.25, 0.75, size=8)
        hi = 0.5 if sg > 0 else 0.25
        key = "mass" if effect == "mass" else "delta_mass"

        def events(s: float) -> Payload:
            if effect == "mass":
                return lambda i, d: ((-1.0, sg * s * m),)
            return lambda i, d: ((float(fracs[i]) * d, sg * s * m),)

        return Hidden(
            effect, lambda t, s: t, (0.002, hi), lambda s: {key: sg * s * m}, events, info
        )
    if effect == "thrust_scale":
        hi = 0.25 if sg > 0 else 0.2
        return Hidden(
            effect,
            lambda t, s: _with(t, {"k_eta": k_eta * (1 + sg * s)}),
            (0.001, hi),
            lambda s: {"a_T": a_T / (1 + sg * s) - a_T},
            info=info,
        )
    if effect == "thrust_lag":
        return Hidden(
            effect,
            lambda t, s: _with(t, {"tau_m": float(p["tau_m"]) + s}),
            (0.002, 0.2),
            lambda s: {"tau": s},
        )
    if effect == "linear_drag":
        hi = 3.0 if sg > 0 else 0.9
        return Hidden(
            effect,
            lambda t, s: _with(t, {"k_d": k_d * (1 + sg * s), "k_z": k_d * (1 + sg * s)}),
            (0.02, hi),
            lambda s: {"drag_kD": 4.0 * w_h * k_d * sg * s},
            info=info,
        )
    if effect == "quadratic_drag":
        return Hidden(
            effect,
            lambda t, s: _with(t, {"c_Dx": s, "c_Dy": s, "c_Dz": s}),
            (0.0005, 0.15),
            lambda s: {"coefficient": s},
        )
    if effect == "attitude_time_constant":
        hi = 1.0 if sg > 0 else 0.5
        a = vehicle.attitude

        def slower(t: RotorpyTruth, s: float) -> RotorpyTruth:
            f = 1.0 + sg * s
            return _with(t, kp_att=kp / f**2, kd_att=kd / f)

        return Hidden(
            effect,
            slower,
            (0.01, hi),
            lambda s: {"tau_roll": a.tau_roll * sg * s, "tau_pitch": a.tau_pitch * sg * s},
            info=info,
        )
    if effect == "attitude_response":
        return Hidden(
            effect,
            lambda t, s: _with(t, kd_att=kd * (1.0 - s)),
            (0.02, 0.75),
            lambda s: {"omega_n_roll": math.sqrt(kp), "omega_n_pitch": math.sqrt(kp)},
        )
    if effect == "wind":
        fan = draw_fan(rng)

        def blow(t: RotorpyTruth, s: float) -> RotorpyTruth:
            field = fan_field(fan, s)
            return dataclasses.replace(t, wind=field.acc)  # its values as velocities [m/s]

        return Hidden(
            effect,
            blow,
            (0.01, 20.0),
            lambda s: {"rms_acc": math.nan},  # from the flights (make_case)
            info={"fan": fan},
        )
    raise ValueError(f"effect {effect!r}: RotorPy cannot hide it; allowed {list(EFFECTS)}")


# --- cases ---------------------------------------------------------------------------------


def make_case(
    effect: str, seed: int, vehicle: VehicleParams, k: float = 1.0, duration: float = 45.0
) -> Case:
    """The logs of one case (``effect`` "clean" for none) at ``k`` noise standard deviations,
    flights of ``duration`` [s]."""
    base = nominal_truth()
    if effect == "clean":
        logs, _ = flights(base, vehicle, seed, duration=duration)
        return Case(
            effect, seed, logs["train"], logs["validate"], logs["holdout"], {}, 0.0, 0.0, 0.0, {}
        )
    hidden = draw(effect, vehicle, np.random.default_rng(seed))
    ch = CHANNEL_OF.get(effect, "acc_z")
    target = k * (NOISE["attitude"] if ch == "att" else math.sqrt(2.0) * NOISE["velocity"] / 0.1)
    d_cal = min(CALIBRATION_S, duration)

    def size(s: float | None) -> float:
        truth = base if s is None else hidden.apply(base, s)
        pl = (lambda i, d: ()) if s is None else hidden.payload(s)
        logs, _ = flights(
            truth, vehicle, seed, duration=d_cal, noise=False, which=("train",), payload=pl
        )
        return effect_size(vehicle, logs["train"][:1], ch)

    b0 = size(None)

    def excess(s: float) -> float:
        return math.sqrt(max(size(s) ** 2 - b0**2, 1e-30))

    # bisection (a power law through two points put a loop near its damping's end at 15x)
    s = calibrate(excess, *hidden.s_range, target, steps=CALIBRATION_STEPS)
    reached = excess(s)
    truth = hidden.apply(base, s)
    logs, truths = flights(truth, vehicle, seed, duration=duration, payload=hidden.payload(s))
    expected = hidden.expected(s)
    if effect == "wind":
        w = np.concatenate([t["wind_acc"] for t in truths["train"]])
        expected = {"rms_acc": float(np.sqrt(np.mean(w * w)))}
    info = dict(hidden.info, clean_size=b0)
    return Case(
        effect, seed, logs["train"], logs["validate"], logs["holdout"], expected, target,
        reached, s, info,
    )  # fmt: skip


def run_case(
    effect: str,
    seed: int,
    vehicle: VehicleParams,
    k: float = 1.0,
    duration: float = 45.0,
    emulator: EmulatorConfig | None = None,
) -> Outcome:
    """Make, diagnose against the identified simulation (``vehicle`` and the ``emulator``
    effects; command timing inferred, as for any real log) and score one case."""
    case = make_case(effect, seed, vehicle, k, duration)
    t0 = time.perf_counter()
    opts = DiagnoseOptions(seed=seed, prep=PrepOptions(timing="infer"))
    d = diagnose(
        vehicle, case.train, case.validate, emulator=emulator, holdout=case.holdout, options=opts
    )
    return score(case, d, time.perf_counter() - t0)


def _run(
    args: tuple[str, int, VehicleParams, float, float, EmulatorConfig | None],
) -> tuple[Outcome, float]:
    t0 = time.perf_counter()
    o = run_case(*args)
    return o, time.perf_counter() - t0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m sysid.discrepancy.rotorpy_source",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--seeds", type=int, default=9, help="number of seeds (one cause each)")
    p.add_argument("--first", type=int, default=0, help="first seed")
    p.add_argument("--k", type=float, default=1.0, help="effect size in noise standard deviations")
    p.add_argument("--jobs", type=int, default=2, help="worker processes")
    p.add_argument("--duration", type=float, default=45.0, help="flight duration [s]")
    p.add_argument(
        "--id-duration", type=float, default=45.0, help="identification flights' duration [s]"
    )
    p.add_argument("--effects", nargs="+", default=None, choices=EFFECTS)
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-clean", action="store_true", help="skip the clean controls")
    which.add_argument(
        "--clean-only", action="store_true", help="only the clean controls (the false alarms)"
    )
    p.add_argument("--json", type=Path, default=None, help="write the outcomes here")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    for name in ("sysid.discrepancy.diagnose", "sysid.discrepancy.selection", "sysid.identify"):
        logging.getLogger(name).setLevel(logging.WARNING)
    t0 = time.perf_counter()
    vehicle, emulator = identified_simulation(args.id_duration)
    print(f"# vehicle file (identified from clean RotorPy flights): {vehicle}", flush=True)
    if emulator is not None:
        on = {n: getattr(emulator.effects, n) for n in enabled_effects(emulator.effects)}
        print(f"# emulator effects (identified likewise): {on}", flush=True)
    todo = [
        (e, s, vehicle, args.k, args.duration, emulator)
        for e, s in jobs_for(
            args.seeds, args.first, args.effects or EFFECTS, not args.no_clean, not args.clean_only
        )
    ]
    outcomes: list[Outcome] = []
    walls: list[float] = []

    def report(o: Outcome, wall: float) -> None:
        outcomes.append(o)
        walls.append(wall)
        print(
            f"{o.effect:24s} seed {o.seed:4d}: {o.status:12s} named {list(o.names)} "
            f"(case {wall:.0f} s, diagnose {o.seconds:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
        if args.json is not None:  # written as cases finish: a stopped run keeps its cases
            args.json.write_text(json.dumps([dataclasses.asdict(x) for x in outcomes], indent=1))

    if args.jobs > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(args.jobs) as pool:
            for o, wall in pool.imap_unordered(_run, todo):
                report(o, wall)
    else:
        for j in todo:
            report(*_run(j))
    outcomes.sort(key=lambda o: (o.seed, o.effect))
    print(
        f"# discrepancy bank (rotorpy): {args.seeds} seeds from {args.first}, k = {args.k} noise "
        f"sd, {args.duration:g} s flights, {time.perf_counter() - t0:.0f} s wall, "
        f"{np.mean(walls) if walls else 0:.0f} s per case (one worker)"
    )
    print(confusion(outcomes))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
