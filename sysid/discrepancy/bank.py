"""Bench: hide one effect in synthetic flights, ask diagnose to name it; the confusion matrix.

    python -m sysid.discrepancy.bank --seeds N [--k 1.0] [--jobs 2] [--effects NAME...]
                                     [--no-clean | --clean-only] [--json FILE]

Seed ``s`` hides ``CAUSE_NAMES[s % 17]`` (so every cause gets the same share); its shape (axis,
sign, position, ...) is drawn from physical ranges with ``np.random.default_rng(s)``, its
magnitude is set so that the **effect size** (RMS of the residual it leaves in the simulation
as given, on noise-free training flights, on its own channel) is ``k`` times that channel's
noise (attitude 0.003 rad; 0.1 s mean acceleration 0.141 m/s^2 from 0.01 m/s velocity noise),
within the physical range (when the range cannot reach it, its bound is used and the reached
multiple reported). Each seed also flies a clean control (the truth equals the vehicle file).

Per case: 3 training flights (charge 1.0, 0.6, 0.3), two validation (0.8, 0.5), one held out (0.4),
45 s each; diagnose sees the logs and the nominal vehicle file only (never the truth). A case is
**right** when the verdict is "discrepancy", the strongest finding is the hidden cause, its
parameter's deviation from the null is within 20 % of the truth's (a timing parameter's within
the logs' timing resolution, if that is more), and the held-out fit of its channel improves;
**ambiguous as expected** when the verdict names the hidden cause with its
rivals and they form a pair these flights cannot separate (:data:`INSEPARABLE`: the issue's
mass vs thrust_scale without a known payload), counted with the right ones; **ambiguous** when
the hidden cause is among other rivals; **wrong** when another cause is named first;
**missed** when the verdict is "none", or **below the practical gate** when the hidden effect
could not reach the practical gate's size within its physical range (a "none" is then what the
gate is for; counted apart); **unexplained** and **untested** when the verdict says so
(counted apart from right, wrong and missed). A clean control is **right** when the verdict is
"none", a **false alarm** when a cause is named, and **unexplained** or **untested** otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from companion.config import VehicleParams, load_vehicle
from sysid.discrepancy.catalog import CATALOG, CAUSE_NAMES, GATES
from sysid.discrepancy.causes.spec import Hidden, sign
from sysid.discrepancy.data import LogInput, PrepOptions, prepare
from sysid.discrepancy.diagnose import DiagnoseOptions, Diagnosis, diagnose
from sysid.discrepancy.fitting import Evaluator
from sysid.discrepancy.logtiming import degrade
from sysid.discrepancy.model import make_context, nominal_params
from sysid.discrepancy.synth import PHYSICS_DT, FlightSpec, fly, truth_from_vehicle
from sysid.discrepancy.timing import TimingMode
from windnav_config import config_path

VEHICLE = Path(config_path("vehicle", "hovergames_sim.toml"))
NOISE = {"position": 0.005, "velocity": 0.01, "attitude": 0.003}
ACC_NOISE = math.sqrt(2.0) * NOISE["velocity"] / (5 * 0.02)
SOC = {"train": (1.0, 0.6, 0.3), "validate": (0.8, 0.5), "holdout": (0.4,)}
CONTROL_PERIOD = 0.05  # [s] the controller clock of the logged source (20 Hz)
LOGGED_PHYSICS_DT = 0.0005
"""[s] the logged source's physics step (a fifth of :data:`PHYSICS_DT`, so its delays stay
whole steps). Its controller ticks fall on physics steps, so they take only ``window / step``
places in a lattice's phase window, whose mean is half a step off the window's centre (1.25 ms
at the 2.5 ms step: a delay in every log that no vehicle has); at 0.5 ms that is 0.25 ms."""
Source = Literal["emulator", "logged"]
SOURCES: tuple[Source, ...] = ("emulator", "logged")
"""Where the flights come from: ``emulator``: the emulator's physics flown by the synthetic
controller at the log rate, logged exactly (commands stamped on the grid); ``logged``: the same
physics, a 20 Hz controller at a random phase, and a real logger's timing (stamp jitter,
dropped and repeated rows, read back through the CSV path: :mod:`.logtiming`)."""
CHANNEL_OF = {name: c.size_channel for name, c in CATALOG.items()}
"""The channel of each cause's effect size (the catalog's ``size_channel``)."""
__all__ = ["Case", "Hidden", "Outcome", "confusion", "draw", "make_case", "run_case", "score"]


def draw(effect: str, vehicle: VehicleParams, rng: np.random.Generator) -> Hidden:
    """The shape of a hidden effect, from physical ranges (magnitude left to calibration): a
    random sign, then the catalog entry's generator."""
    if effect not in CATALOG:
        raise ValueError(f"unknown effect {effect!r}")
    sg = sign(rng)
    return CATALOG[effect].generator(vehicle, rng, sg)


@dataclass
class Case:
    """The logs of one case and what was hidden."""

    effect: str
    seed: int
    train: list[LogInput]
    validate: list[LogInput]
    holdout: list[LogInput]
    expected: dict[str, float]
    size_target: float
    size_reached: float
    magnitude: float
    info: dict[str, Any]


def _flights(
    vehicle: VehicleParams,
    hidden: Hidden | None,
    s: float,
    seed: int,
    noise: bool,
    which: Sequence[str] = ("train", "validate", "holdout"),
    duration: float = 45.0,
    source: Source = "emulator",
) -> tuple[dict[str, list[LogInput]], dict[str, list[dict[str, np.ndarray]]]]:
    logs: dict[str, list[LogInput]] = {}
    truths: dict[str, list[dict[str, np.ndarray]]] = {}
    k = 0
    for part in ("train", "validate", "holdout"):
        for soc in SOC[part]:
            k += 1
            if part not in which:
                continue
            nz = NOISE if noise else {"position": 0.0, "velocity": 0.0, "attitude": 0.0}
            truth = truth_from_vehicle(
                vehicle,
                soc_initial=soc,
                position_noise=nz["position"],
                velocity_noise=nz["velocity"],
                attitude_noise=nz["attitude"],
            )
            spec = FlightSpec(duration=duration)
            wind = None
            if hidden is not None:
                truth = hidden.apply(truth, s)
                events = tuple(
                    (t * duration, m) if t >= 0 else (t, m) for t, m in hidden.payload(s, k - 1)
                )
                spec = dataclasses.replace(spec, payload_events=events)
                wind = hidden.wind(s)
            rng = np.random.default_rng([seed, k])
            dt = PHYSICS_DT
            if source == "logged":  # a 20 Hz controller at a random phase, a real logger
                dt = LOGGED_PHYSICS_DT
                phase = dt * int(rng.integers(0, round(CONTROL_PERIOD / dt)))
                spec = dataclasses.replace(spec, control_period=CONTROL_PERIOD, control_phase=phase)
            log, tru = fly(truth, vehicle, rng, spec, wind, dt)
            stamps = None
            if source == "logged" and noise:  # read as a CSV: its rows' stamps are known
                log, stamps = degrade(log, rng)
            logs.setdefault(part, []).append(LogInput(f"{part}{k}_soc{soc:g}", log, stamps=stamps))
            truths.setdefault(part, []).append(tru)
    return logs, truths


def effect_size(vehicle: VehicleParams, logs: Sequence[LogInput], channel: str) -> float:
    """RMS residual of the simulation as given on (noise-free) logs, on ``channel``."""
    prep = PrepOptions(attitude_tau=0.5 * (vehicle.attitude.tau_roll + vehicle.attitude.tau_pitch))
    tracks = [prepare(inp, i, prep) for i, inp in enumerate(logs)]
    ctx = make_context(vehicle, None, tracks)
    chans = {
        "att": ("roll", "pitch"),
        "acc": ("acc_x", "acc_y", "acc_z"),
        "acc_xy": ("acc_x", "acc_y"),
        "acc_z": ("acc_z",),
    }[channel]
    r = Evaluator(tracks, ctx, chans).residuals(nominal_params(vehicle))
    e = np.concatenate([r.cat(c) for c in chans])
    return float(np.sqrt(np.mean(e * e)))


def calibrate(
    size: Callable[[float], float],
    lo: float,
    hi: float,
    target: float,
    increasing: bool = True,
    steps: int = 8,
) -> float:
    """The magnitude in ``[lo, hi]`` (> 0) whose ``size`` is ``target``: bisection in log
    magnitude, ``steps`` halvings (the size is monotone in the magnitude, ``increasing`` or
    not); the bound nearest to it when the range cannot reach it."""
    a, b = math.log(lo), math.log(hi)
    fa, fb = size(lo), size(hi)
    if (fb if increasing else fa) <= target:
        return hi if increasing else lo
    if (fa if increasing else fb) >= target:
        return lo if increasing else hi
    for _ in range(steps):
        m = 0.5 * (a + b)
        if (size(math.exp(m)) < target) == increasing:
            a = m
        else:
            b = m
    return math.exp(0.5 * (a + b))


def make_case(
    effect: str,
    seed: int,
    k: float = 1.0,
    vehicle: VehicleParams | None = None,
    duration: float = 45.0,
    source: Source = "emulator",
) -> Case:
    """The logs of one case: ``effect`` ("clean" for none) hidden at ``k`` times the noise,
    flights of ``duration`` [s], from ``source`` (:data:`SOURCES`)."""
    vehicle = vehicle or load_vehicle(VEHICLE)
    if effect == "clean":
        logs, _ = _flights(vehicle, None, 0.0, seed, True, duration=duration, source=source)
        return Case(
            effect, seed, logs["train"], logs["validate"], logs["holdout"], {}, 0.0, 0.0, 0.0, {}
        )
    rng = np.random.default_rng(seed)
    hidden = draw(effect, vehicle, rng)
    ch = CHANNEL_OF[effect]
    target = k * (NOISE["attitude"] if ch == "att" else ACC_NOISE)
    lo, hi = hidden.s_range

    def size(s: float) -> float:
        logs, _ = _flights(vehicle, hidden, s, seed, False, ("train",), duration, source)
        return effect_size(vehicle, logs["train"], ch)

    s = calibrate(size, lo, hi, target, hidden.increasing)
    reached = size(s)
    logs, truths = _flights(vehicle, hidden, s, seed, True, duration=duration, source=source)
    expected = hidden.param(s)
    if hidden.expected_from_truth is not None:
        expected = hidden.expected_from_truth(truths["train"])
    return Case(
        effect,
        seed,
        logs["train"],
        logs["validate"],
        logs["holdout"],
        expected,
        target,
        reached,
        s,
        hidden.info,
    )


INSEPARABLE = (frozenset({"mass", "thrust_scale"}),)
"""Causes the bank's flights cannot tell apart (none carries a known added mass): for these
"ambiguous", naming both, is the right answer (each cause's ``separated_by`` names the flight
that would separate them)."""


@dataclass(frozen=True, slots=True)
class Outcome:
    """How diagnose did on one case."""

    effect: str
    seed: int
    verdict: str
    top: str
    rivals: tuple[str, ...]
    status: str
    param_ok: bool
    param_detail: dict[str, tuple[float, float]]
    gain_holdout: float
    k_reached: float
    seconds: float
    names: tuple[str, ...]


_INFINITE_NULL = {
    ps.name for c in CATALOG.values() for ps in c.all_params if ps.transform in ("inverse", "rsqrt")
}
"""Reported parameters whose null is infinite (a rate limit, a natural frequency): their
deviation is their value."""


def deviation(d: Diagnosis, name: str) -> float | None:
    """The top finding's deviation of a reported parameter from its null."""
    f = d.findings[0]
    if name not in f.parameters:
        return None
    v = f.parameters[name]
    if name in _INFINITE_NULL:
        return v
    return v - f.null.get(name, 0.0)


def score(case: Case, d: Diagnosis, seconds: float) -> Outcome:
    """Classify a diagnosis of a case (module docstring)."""
    top = d.findings[0].effect if d.findings else "none"
    rivals = d.findings[0].rivals if d.findings else ()
    names = tuple(f.effect for f in d.findings)
    k_reached = case.size_reached / case.size_target if case.size_target else 0.0
    if case.effect == "clean":
        status = {"none": "right", "unexplained": "unexplained", "untested": "untested"}.get(
            d.verdict, "false_alarm"
        )
        return Outcome(
            case.effect,
            case.seed,
            d.verdict,
            top,
            rivals,
            status,
            True,
            {},
            0.0,
            0.0,
            seconds,
            names,
        )
    detail: dict[str, tuple[float, float]] = {}
    ok = True
    if top == case.effect:
        timing = {ps.name for ps in CATALOG[case.effect].all_params if ps.timing}
        res = d.selector.prob.timing_resolution if d.selector is not None else 0.0
        for name, want in case.expected.items():
            got = deviation(d, name)
            if got is None:
                ok = False
                continue
            detail[name] = (got, want)
            # a timing parameter is known to the logs' timing resolution at best
            if abs(got - want) > max(0.2 * abs(want), res if name in timing else 0.0):
                ok = False
    else:
        ok = False
    gain = 0.0
    if d.findings and "holdout" in d.fit:
        chans = d.findings[0].channel.split("+")
        g = [
            d.fit["holdout"][c]["after"] - d.fit["holdout"][c]["before"]
            for c in chans
            if c in d.fit["holdout"]
        ]
        gain = float(np.mean(g)) if g else 0.0
    named = frozenset((top, *rivals))
    if d.verdict in ("unexplained", "untested"):
        status = d.verdict
    elif d.verdict == "none":
        status = "below_gate" if k_reached < GATES.practical_floor else "missed"
    elif top == case.effect and d.verdict == "discrepancy":
        status = "right" if (ok and gain > 0.0) else "right_name"
    elif case.effect in named and any(named <= pair for pair in INSEPARABLE):
        status = "ambiguous_expected"
    elif case.effect in named:
        status = "ambiguous"
    else:
        status = "wrong"
    return Outcome(
        case.effect,
        case.seed,
        d.verdict,
        top,
        rivals,
        status,
        ok,
        detail,
        gain,
        k_reached,
        seconds,
        names,
    )


def run_case(effect: str, seed: int, k: float, source: Source = "emulator") -> Outcome:
    """Make, diagnose and score one case (the emulator source's commands are stamped on the
    grid; the logged source's timing is inferred, as for any real log)."""
    vehicle = load_vehicle(VEHICLE)
    case = make_case(effect, seed, k, vehicle, source=source)
    t0 = time.perf_counter()
    timing: TimingMode = "grid" if source == "emulator" else "infer"
    opts = DiagnoseOptions(seed=seed, prep=PrepOptions(timing=timing))
    d = diagnose(vehicle, case.train, case.validate, holdout=case.holdout, options=opts)
    return score(case, d, time.perf_counter() - t0)


def _run(args: tuple[str, int, float, Source]) -> Outcome:
    return run_case(*args)


def confusion(outcomes: Sequence[Outcome]) -> str:
    """The confusion matrix (rows: hidden; columns: the strongest finding) and the summary."""
    rows = [e for e in (*CAUSE_NAMES, "clean") if any(o.effect == e for o in outcomes)]
    cols = [*CAUSE_NAMES, "none"]
    abbrev = {c: "".join(w[:3] for w in c.split("_"))[:6] for c in cols}
    head = "hidden \\ named".ljust(24) + " ".join(abbrev[c].rjust(6) for c in cols)
    lines = [head]
    for r in rows:
        cnt = Counter(o.top for o in outcomes if o.effect == r)
        lines.append(
            r.ljust(24) + " ".join((str(cnt[c]) if cnt[c] else ".").rjust(6) for c in cols)
        )
    lines.append("")
    lines.append("columns: " + ", ".join(f"{abbrev[c]}={c}" for c in cols))
    st = Counter(o.status for o in outcomes if o.effect != "clean")
    n = sum(st.values())
    clean = [o for o in outcomes if o.effect == "clean"]
    fa = sum(o.status == "false_alarm" for o in clean)
    if n:
        ok = st["right"] + st["ambiguous_expected"]
        lines.append(
            f"hidden effects: {n} cases: right {st['right']} + ambiguous as expected "
            f"{st['ambiguous_expected']} = {ok} ({100 * ok / n:.1f} %), right name but "
            f"parameter/gain off {st['right_name']}, other ambiguous incl. the truth "
            f"{st['ambiguous']}, wrong name {st['wrong']} ({100 * st['wrong'] / n:.1f} %), "
            f"missed {st['missed']}, below the practical gate (k reached < "
            f"{GATES.practical_floor:g}) {st['below_gate']}, unexplained {st['unexplained']}, "
            f"untested {st['untested']}"
        )
    if clean:
        cst = Counter(o.status for o in clean)
        lines.append(
            f"clean controls: {len(clean)}, none {cst['right']}, false alarms {fa}, "
            f"unexplained {cst['unexplained']}, untested {cst['untested']}"
        )
    amb = Counter(
        tuple(sorted((o.top, *o.rivals)))
        for o in outcomes
        if o.status in ("ambiguous", "ambiguous_expected")
    )
    if amb:
        lines.append("ambiguous sets: " + "; ".join(f"{'/'.join(k)} x{v}" for k, v in amb.items()))
    bad = [o for o in outcomes if o.status not in ("right", "ambiguous_expected")]
    for o in bad:
        lines.append(
            f"  seed {o.seed} {o.effect}: {o.status}, named {list(o.names)} "
            f"(k reached {o.k_reached:.2f}) params {o.param_detail} holdout gain "
            f"{o.gain_holdout:.2f}"
        )
    return "\n".join(lines)


def jobs_for(
    seeds: int, first: int, effects: Sequence[str], clean: bool = True, hidden: bool = True
) -> list[tuple[str, int]]:
    """(effect, seed) of each case: seed ``s`` hides ``effects[s % len(effects)]``, and a
    clean control per seed ("clean")."""
    out: list[tuple[str, int]] = []
    for s in range(first, first + seeds):
        if hidden:
            out.append((effects[s % len(effects)], s))
        if clean:
            out.append(("clean", s))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sysid.discrepancy.bank", description=__doc__)
    p.add_argument("--seeds", type=int, default=32, help="number of seeds (cases per effect: N/17)")
    p.add_argument("--first", type=int, default=0, help="first seed")
    p.add_argument("--k", type=float, default=1.0, help="effect size in noise standard deviations")
    p.add_argument("--jobs", type=int, default=2, help="worker processes")
    p.add_argument("--effects", nargs="+", default=None, choices=CAUSE_NAMES)
    which = p.add_mutually_exclusive_group()
    which.add_argument("--no-clean", action="store_true", help="skip the clean controls")
    which.add_argument(
        "--clean-only", action="store_true", help="only the clean controls (the false alarms)"
    )
    p.add_argument("--json", type=Path, default=None, help="write the outcomes here")
    p.add_argument("--source", choices=SOURCES, default="emulator", help="flights' source")
    args = p.parse_args(argv)
    effects = args.effects or list(CAUSE_NAMES)
    todo = jobs_for(args.seeds, args.first, effects, not args.no_clean, not args.clean_only)
    jobs = [(e, s, args.k, args.source) for e, s in todo]
    t0 = time.perf_counter()
    if args.jobs > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(args.jobs) as pool:
            outcomes = []
            for o in pool.imap_unordered(_run, jobs):
                outcomes.append(o)
                print(
                    f"{o.effect:24s} seed {o.seed:4d}: {o.status:12s} named {list(o.names)} "
                    f"({o.seconds:.1f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    else:
        outcomes = []
        for j in jobs:
            o = _run(j)
            outcomes.append(o)
            print(
                f"{o.effect:24s} seed {o.seed:4d}: {o.status:12s} named {list(o.names)}",
                file=sys.stderr,
                flush=True,
            )
    outcomes.sort(key=lambda o: (o.seed, o.effect))
    print(
        f"# discrepancy bank ({args.source}): {args.seeds} seeds from {args.first}, "
        f"k = {args.k} noise sd, "
        f"{time.perf_counter() - t0:.0f} s wall"
    )
    print(confusion(outcomes))
    if args.json is not None:
        args.json.write_text(json.dumps([dataclasses.asdict(o) for o in outcomes], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
