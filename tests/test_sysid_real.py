"""Identification on real Crazyflie flights (NanoBench, CrazyPAD), read in place from
../shared/data/real beside the repository (never copied into it; licences kept beside the files).

Attitude (first order plus delay, thesis eq. 1-9): trained on one figure-8 flight, validated
on the other well-excited NanoBench flights. Thrust map (eq. 1-11) with and without the voltage
term. The assertions are what the data support, with a small margin below the measured values;
the numbers themselves are printed by::

    .venv/bin/python -m tests.test_sysid_real

Findings (details in the module's report and in the maps' comments):

- with the on-board attitude estimate as the output the project goal (>= 80 % validation fit)
  is met on the typical well-excited flight (median over the validation flights), not on every
  flight: the slow circle excites roll by only ~2 deg and reaches ~66 %;
- with the Vicon attitude as the output the fit is much worse, because the Vicon stream is
  merged onto the on-board log with a time offset that changes from flight to flight (the lag
  that best aligns Vicon roll with the on-board roll is +3 samples = 60 ms on the training
  flight, 0 or -1 on the others), and Vicon roll/pitch carry a per-flight bias of 0.2..1.7 deg;
- a static thrust map does not transfer between these flights (as in the thesis, Table 1-3:
  10.8 % real validation): the hover command differs from flight to flight by more than the
  voltage explains, and the NanoBench vehicle hovers at 87-94 % of full command, saturating.
"""

from __future__ import annotations

import dataclasses
import functools
import statistics
from pathlib import Path

import numpy as np
import pytest

from companion.telemetry.flightlog import FlightLog
from sysid.fit import FoptdFit, ThrustMapFit, fit_axis, fit_thrust_map, thrust_data, validate_axis
from sysid.logs import ColumnMap, airborne, airborne_segments, load_log, load_map

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL = SHARED / "data" / "real"
NANOBENCH = REAL / "nanobench_crazyflie"
CRAZYPAD = REAL / "crazypad_crazyflie"
MAPS = REPO / "config" / "maps"

pytestmark = pytest.mark.skipif(
    not (NANOBENCH.is_dir() and CRAZYPAD.is_dir()),
    reason=f"real datasets not found under {REAL}",
)

TRAIN = "B3_figure8_fast_rep2"
VALIDATE = (
    "B3_figure8_medium_rep2",
    "B2_circle_slow_rep2",
    "B8_star_fast_rep1",
    "B10_lissajous_fast_rep1",
)
WELL_EXCITED = ("B3_figure8_medium_rep2", "B8_star_fast_rep1", "B10_lissajous_fast_rep1")
WEAK = ("B6_linear_ramp_rep2",)  # vertical ramps: weak roll/pitch excitation, thrust flight
AXES = ("roll", "pitch")
U_REF_1S = 3.7  # [V] nominal 1S LiPo: the voltage reference of the Crazyflie thrust maps
SATURATED = 0.999  # thrust commands at or above this are clipped: not used in thrust fits

CRAZYPAD_MOTOR = (
    "normal_flight__E8_log00",
    "normal_flight__E8_log05",
    "add_weight_W1_near_M3_M4__E8_log00",
    "add_weight_W3_near_M3__E9_log00",
    "weight_on_string_W3_near_M3__E9_log00",
)


# -- data -----------------------------------------------------------------------------------------


@functools.cache
def nanobench(name: str, map_name: str = "nanobench") -> FlightLog:
    """The airborne part of a NanoBench flight on the 0.02 s grid."""
    log = load_log(NANOBENCH / f"{name}.csv", MAPS / f"{map_name}.toml")
    return airborne(log, thrust_min=0.1, z_min=0.3, margin_s=2.0)


def crazypad_pwm_map() -> ColumnMap:
    """crazypad_motor.toml with thrust_cmd from the PWM AFTER battery compensation."""
    cmap = load_map(MAPS / "crazypad_motor.toml")
    spec = cmap.column("thrust_cmd")
    assert spec is not None
    pwm = dataclasses.replace(spec, sources=tuple(f"pwm.m{i}_pwm" for i in range(1, 5)))
    cols = tuple(pwm if c.name == "thrust_cmd" else c for c in cmap.columns)
    return dataclasses.replace(cmap, columns=cols)


@functools.cache
def crazypad_thrust(name: str, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T_c, T_d, U) of the airborne legs of a CrazyPAD motor_data flight, unsaturated.

    ``which``: "motor" (command before battery compensation) or "pwm" (after)."""
    cmap = load_map(MAPS / "crazypad_motor.toml") if which == "motor" else crazypad_pwm_map()
    log = load_log(CRAZYPAD / f"motor_data__{name}.csv", cmap)
    legs = airborne_segments(log, thrust_min=0.15, z_min=0.2, margin_s=1.0)
    parts = [thrust_data(log.between(*leg)) for leg in legs]
    tc, td, u = (np.concatenate(x) for x in zip(*parts, strict=True))
    keep = tc < SATURATED
    return tc[keep], td[keep], u[keep]


def nanobench_thrust(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    tc, td, u = thrust_data(nanobench(name))
    keep = tc < SATURATED
    return tc[keep], td[keep], u[keep]


# -- reports --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AxisResult:
    fit: FoptdFit
    validation: dict[str, float]  # flight -> fit [%]

    @property
    def median_well_excited(self) -> float:
        return statistics.median(self.validation[f] for f in VALIDATE)


@functools.cache
def attitude(map_name: str = "nanobench", train: str = TRAIN) -> dict[str, AxisResult]:
    out: dict[str, AxisResult] = {}
    flights = [f for f in (*VALIDATE, *WEAK, "B3_figure8_fast_rep2") if f != train]
    for axis in AXES:
        fit = fit_axis(nanobench(train, map_name), axis)
        val = {f: validate_axis(fit, nanobench(f, map_name), axis) for f in flights}
        out[axis] = AxisResult(fit, val)
    return out


@dataclasses.dataclass(frozen=True)
class ThrustResult:
    fit: ThrustMapFit
    validation: dict[str, tuple[float, float, float]]  # flight -> (fit %, rmse, mean offset)


def _thrust(
    train: tuple[np.ndarray, np.ndarray, np.ndarray],
    others: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
    with_voltage: bool,
) -> ThrustResult:
    tc, td, u = train
    fit = fit_thrust_map(tc, td, u if with_voltage else None, U_ref=U_REF_1S)
    val = {}
    for name, (c, d, v) in others.items():
        r = fit.residual(c, d, v if with_voltage else None)
        val[name] = (
            fit.validate(c, d, v if with_voltage else None),
            float(np.sqrt(np.mean(r**2))),
            float(np.mean(r)),
        )
    return ThrustResult(fit, val)


@functools.cache
def thrust_nanobench(with_voltage: bool) -> ThrustResult:
    others = {f: nanobench_thrust(f) for f in (TRAIN, *VALIDATE)}
    return _thrust(nanobench_thrust(WEAK[0]), others, with_voltage)


CRAZYPAD_CONTROLLER = ("normal_flight__E8_log00", "normal_flight__E8_log02")


@functools.cache
def thrust_crazypad_controller() -> ThrustResult:
    """Without voltage (controller_data has none): T_d = 9.81 * accelz, body-z specific force."""
    data = {}
    for name in CRAZYPAD_CONTROLLER:
        log = load_log(CRAZYPAD / f"controller_data__{name}.csv", MAPS / "crazypad_controller.toml")
        legs = airborne_segments(log, thrust_min=0.15, z_min=0.2, margin_s=1.0)
        parts = [thrust_data(log.between(*leg)) for leg in legs]
        tc, td, u = (np.concatenate(x) for x in zip(*parts, strict=True))
        keep = tc < SATURATED
        data[name] = (tc[keep], td[keep], u[keep])
    return _thrust(
        data[CRAZYPAD_CONTROLLER[0]], {CRAZYPAD_CONTROLLER[1]: data[CRAZYPAD_CONTROLLER[1]]}, False
    )


@functools.cache
def thrust_crazypad(which: str, with_voltage: bool) -> ThrustResult:
    others = {f: crazypad_thrust(f, which) for f in CRAZYPAD_MOTOR[1:]}
    return _thrust(crazypad_thrust(CRAZYPAD_MOTOR[0], which), others, with_voltage)


def best_lag(a: np.ndarray, b: np.ndarray, max_lag: int = 6) -> int:
    """The shift [samples] of ``b`` against ``a`` with the largest correlation."""
    a = a - a.mean()
    b = b - b.mean()
    n = len(a)

    def corr(k: int) -> float:
        if k >= 0:
            return float(a[k:] @ b[: n - k])
        return float(a[: n + k] @ b[-k:])

    return max(range(-max_lag, max_lag + 1), key=corr)


@functools.cache
def vicon_vs_onboard_lags() -> dict[str, int]:
    """Per flight: lag [samples] of Vicon roll against the on-board roll estimate."""
    out = {}
    for f in (TRAIN, *VALIDATE):
        onboard, vicon = nanobench(f), nanobench(f, "nanobench_vicon")
        # the same span of the same file (both grids are k * 0.02 s from the file's start)
        t0, t1 = max(onboard.t[0], vicon.t[0]), min(onboard.t[-1], vicon.t[-1])
        a, b = onboard.between(t0, t1), vicon.between(t0, t1)
        assert len(a) == len(b) and abs(a.t[0] - b.t[0]) < 1e-9
        out[f] = best_lag(b.column("roll"), a.column("roll"), max_lag=15)
    return out


# -- tests ----------------------------------------------------------------------------------------


def test_licences_and_sources_are_kept_with_the_data() -> None:
    for d in (NANOBENCH, CRAZYPAD):
        assert (d / "LICENSE").is_file() and (d / "README_SOURCE.md").is_file()
    for top in ("companion", "sim_autopilot", "sysid", "tests", "config"):
        copied = [p for p in (REPO / top).rglob("*.csv") if p.name.startswith(("B3_", "motor_"))]
        assert not copied, f"real data must be read in place, not copied: {copied}"


def test_nanobench_attitude_first_order_plus_delay() -> None:
    res = attitude()
    for axis in AXES:
        r = res[axis]
        fit = r.fit
        assert fit.fit_train >= 85.0, (axis, fit.fit_train)
        assert 0.7 < fit.k < 1.0 and 0.01 < fit.tau < 0.1, (axis, fit.k, fit.tau)
        assert 0.04 <= fit.delay <= 0.10, (axis, fit.delay)
        assert fit.delay_ci[0] <= fit.delay <= fit.delay_ci[1]
        # the goal (>= 80 %) on the typical well-excited flight, and on none far below it
        assert r.median_well_excited >= 80.0, (axis, r.validation)
        for f in WELL_EXCITED:
            assert r.validation[f] >= 77.0, (axis, f, r.validation[f])
        assert r.validation["B2_circle_slow_rep2"] >= 60.0, (axis, r.validation)


def test_vicon_attitude_fits_worse_because_of_a_varying_time_offset() -> None:
    onboard, vicon = attitude(), attitude("nanobench_vicon")
    for axis in AXES:
        assert vicon[axis].median_well_excited < onboard[axis].median_well_excited - 5.0
    lags = vicon_vs_onboard_lags()
    assert max(lags.values()) - min(lags.values()) >= 3, lags  # >= 60 ms between flights


def test_thrust_map_nanobench_with_and_without_voltage() -> None:
    for with_v in (False, True):
        r = thrust_nanobench(with_v)
        fit = r.fit
        assert fit.a_T_ci[0] > 0.0  # more thrust acceleration needs more command
        hover = fit.command([9.81], [U_REF_1S] if with_v else None)[0]
        assert 0.8 < hover < 1.0  # the vehicle hovers near saturation
        assert 40.0 < fit.fit_train < 70.0, fit.fit_train
        # it does not transfer to other flights (offsets of a few % of full thrust)
        assert statistics.median(v[0] for v in r.validation.values()) < 50.0


def test_thrust_map_crazypad_battery_compensation_shows_in_the_voltage_term() -> None:
    pre = thrust_crazypad("motor", True).fit  # command before battery compensation
    post = thrust_crazypad("pwm", True).fit  # PWM after it
    assert post.b_T_ci is not None and post.b_T_ci[1] < 0.0  # lower voltage -> more PWM
    assert pre.b_T > post.b_T  # the command before compensation does not need it
    for which in ("motor", "pwm"):
        assert thrust_crazypad(which, False).fit.a_T > 0.0
    ctrl = thrust_crazypad_controller().fit  # cmd_thrust vs body-z specific force, no voltage
    assert ctrl.a_T_ci[0] > 0.0 and not ctrl.with_voltage


# -- the printed report ---------------------------------------------------------------------------


def _ci(ci: tuple[float, float] | None, fmt: str = ".4f") -> str:
    return "-" if ci is None else f"[{ci[0]:{fmt}}, {ci[1]:{fmt}}]"


def report() -> str:
    lines = ["# sysid on real Crazyflie data", ""]
    for map_name in ("nanobench", "nanobench_vicon"):
        for train in (TRAIN, "B3_figure8_medium_rep2"):
            res = attitude(map_name, train)
            lines.append(f"## attitude, map {map_name}, trained on {train}")
            lines.append(
                "| axis | k | tau [s] | delay [s] | train fit % | "
                + " | ".join(f[:16] for f in res["roll"].validation)
                + " |"
            )
            for axis in AXES:
                f = res[axis].fit
                vals = " | ".join(f"{v:.1f}" for v in res[axis].validation.values())
                k = f"{f.k:.3f} {_ci(f.k_ci, '.3f')}"
                tau = f"{f.tau:.3f} {_ci(f.tau_ci, '.3f')}"
                delay = f"{f.delay:.2f} {_ci(f.delay_ci, '.2f')}"
                lines.append(f"| {axis} | {k} | {tau} | {delay} | {f.fit_train:.1f} | {vals} |")
            lines.append("")
    lines.append(f"Vicon vs on-board roll lag [samples of 20 ms]: {vicon_vs_onboard_lags()}")
    lines.append("")
    cases = [("NanoBench B6_linear_ramp (cmd_thrust)", thrust_nanobench)]
    for title, get in cases:
        for with_v in (False, True):
            r = get(with_v)
            lines.append(_thrust_line(f"{title}, voltage term {with_v}", r))
    for which in ("motor", "pwm"):
        for with_v in (False, True):
            r = thrust_crazypad(which, with_v)
            lines.append(
                _thrust_line(f"CrazyPAD {CRAZYPAD_MOTOR[0]} ({which}), voltage term {with_v}", r)
            )
    lines.append(
        _thrust_line(
            f"CrazyPAD controller_data {CRAZYPAD_CONTROLLER[0]} (cmd_thrust, accelz), no voltage",
            thrust_crazypad_controller(),
        )
    )
    return "\n".join(lines)


def _thrust_line(title: str, r: ThrustResult) -> str:
    f = r.fit
    val = "; ".join(
        f"{k[:22]}: fit {v[0]:.1f} %, rmse {v[1]:.3f}, offset {v[2]:+.3f}"
        for k, v in r.validation.items()
    )
    return (
        f"- {title}: a_T = {f.a_T:.4f} {_ci(f.a_T_ci)}, b_T = {f.b_T:.4f} {_ci(f.b_T_ci)}, "
        f"T_h = {f.T_h:.4f} {_ci(f.T_h_ci)} (U_ref {f.U_ref} V), train fit {f.fit_train:.1f} %, "
        f"n = {f.n}. Validation: {val}"
    )


def main() -> int:
    print(report())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
