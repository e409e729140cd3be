"""sysid.discrepancy.timing: the command timeline of held commands, and the replay using it.

Known answers: a 20 Hz controller clock held on a 50 Hz log grid is recovered with its leads
(the pattern exactly, the constant part to half the phase window); commands that change at
the grid rate leave the timing unresolved (one sample); the replay with the reconstructed
instants equals the exact response of a first-order loop driven at the controller's
instants, the grid-held replay does not; each log's clock is aligned to its attitude
response within its window (sysid.discrepancy.clocks); the attitude model refitted on the
timeline recovers the truth (sysid.discrepancy.timeline_fit).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from companion.config import load_vehicle
from companion.telemetry.flightlog import TIME_TOL_S, FlightLog
from sysid.discrepancy.bank import run_case
from sysid.discrepancy.clocks import (
    CONSISTENT_TOL_S,
    align_clocks,
    clocks_explain,
    common_error_sd,
    timing_resolution,
)
from sysid.discrepancy.data import LogInput, PrepOptions, Track, prepare
from sysid.discrepancy.logtiming import LoggerTiming, degrade
from sysid.discrepancy.model import simulate_axis
from sysid.discrepancy.synth import FlightSpec, fly, truth_from_vehicle
from sysid.discrepancy.timeline_fit import fit_attitude_on_timeline
from sysid.discrepancy.timing import change_samples, command_timing, infer_timing, interval_mean
from sysid.logs.stamps import command_stamps

H = 0.02
VEH = "hovergames_sim.toml"
T_CTRL = 0.05
H_COMMON = 0.01  # the grids' common divisor [s]


def _tick_off_the_tolerance(phase: float) -> bool:
    """Ticks fall on the rows' instants plus multiples of 10 ms; a tick at the hold tolerance
    itself (to rounding) is at and after its row at once: no truth to compare with."""
    return 1e-12 < (phase - TIME_TOL_S) % H_COMMON < H_COMMON - 1e-12


def _held(
    phase: float, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(grid times, held command, tick times) of a 20 Hz clock with ``phase`` on a 50 Hz grid."""
    t = np.arange(n) * H
    ticks = phase + np.arange(int(t[-1] / T_CTRL) + 2) * T_CTRL
    vals = rng.uniform(-0.2, 0.2, len(ticks))
    # latest tick at or before t_i, within the zero-order hold's own tolerance
    k = np.searchsorted(ticks, t + TIME_TOL_S, side="right") - 1
    u = np.where(k >= 0, vals[np.clip(k, 0, None)], 0.0)
    return t, u, ticks


@settings(max_examples=25, deadline=None)
@given(phase=st.floats(0.0, T_CTRL * 0.999), seed=st.integers(0, 2**16))
@example(phase=1e-12, seed=0)  # ticks 1 ps after rows: within the hold's tolerance, "at" them
def test_a_20_hz_clock_on_a_50_hz_grid_is_recovered(phase: float, seed: int) -> None:
    assume(_tick_off_the_tolerance(phase))
    t, u, ticks = _held(phase, 1500, np.random.default_rng(seed))
    changed = change_samples({"roll_cmd": u}, len(t))
    tm = infer_timing(t, changed, H)
    assert tm.kind == "lattice" and tm.period == pytest.approx(T_CTRL, rel=1e-4)
    # the true lead of every change: its pattern exactly, its constant part to half the phase
    # window, which is the grids' common divisor (10 ms)
    idx = np.flatnonzero(changed)
    k = np.searchsorted(ticks, t[idx] + TIME_TOL_S, side="right") - 1
    true = t[idx] - ticks[k]
    err = tm.lead[idx] - true
    assert np.ptp(err) < 1e-6
    assert tm.window == pytest.approx(0.010, abs=1e-6)
    assert abs(float(np.mean(err))) <= 0.5 * tm.window + 1e-9
    assert tm.resolution == pytest.approx(tm.window)  # an offset within it is not the vehicle's


def _rows_with_jitter(
    phase: float, n: int, jitter: float, rng: np.random.Generator
) -> tuple[FlightLog, np.ndarray]:
    """A logger's rows at the grid rate: each row holds the 20 Hz command at its grid instant
    and is stamped with ``jitter`` [s] (1 sigma, clipped to 3 sigma); and the clock's ticks."""
    t, u, ticks = _held(phase, n, rng)
    stamp = t + np.clip(rng.normal(0.0, jitter, n), -3 * jitter, 3 * jitter)
    cols = {c: np.zeros(n) for c in ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw")}
    cols |= {"yaw_rate_cmd": np.zeros(n), "pitch_cmd": np.zeros(n), "voltage": np.full(n, 16.0)}
    return FlightLog({"t": stamp, **cols, "roll_cmd": u, "thrust_cmd": np.full(n, 0.5)}), ticks


@settings(max_examples=20, deadline=None, derandomize=True)
@given(phase=st.floats(0.0, T_CTRL * 0.999), seed=st.integers(0, 2**16))
@example(phase=TIME_TOL_S + 1e-10, seed=10)  # next to the tolerance (hypothesis hit 1e-9)
# CI's run of 2026-12-22: the widest phase window tilted the lattice, its period 8e-5 off, and
# the leads drifted by 2.5 ms over the log; the period is now a least-squares fit
@example(phase=0.0078125, seed=760)
def test_the_clock_of_jittered_rows_is_recovered_from_their_stamps(phase: float, seed: int) -> None:
    assume(_tick_off_the_tolerance(phase))
    # held on the grid, a row stamped just after its instant shows its change a step late
    rows, ticks = _rows_with_jitter(phase, 1500, 0.001, np.random.default_rng(seed))
    grid = rows.resample(H, t_start=H * math.ceil(rows.t[0] / H), t_end=float(rows.t[-1]))
    t = grid.t
    changed = change_samples({"roll_cmd": grid.column("roll_cmd")}, len(t))
    tm = infer_timing(t, changed, H, command_stamps(rows))
    assert tm.kind == "lattice" and tm.period == pytest.approx(T_CTRL, rel=1e-3)
    idx = np.flatnonzero(changed)
    k = np.searchsorted(ticks, t[idx] + TIME_TOL_S, side="right") - 1
    true = t[idx] - ticks[k]  # one to two steps for a change the grid shows late
    assert np.mean(true >= H) > 0.05
    err = tm.lead[idx] - true
    assert np.mean(np.abs(err - np.median(err)) < 1e-3) > 0.95  # the pattern, to the jitter
    # the constant part, to half the window; the stamps jitter up to 3 ms, 1 ms beyond the
    # intervals' widening (timing.JITTER), and the period's drift over the log adds a little
    assert abs(float(np.median(err))) <= 0.5 * tm.window + 1.5e-3


def test_commands_changing_at_the_grid_rate_are_unresolved() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(1000, dtype=np.float64) * H
    cols = {"roll_cmd": rng.normal(size=1000)}
    tm = command_timing(t, cols, H, "infer")
    assert tm.kind == "unresolved" and tm.resolution == H and not tm.lead.any()
    g = command_timing(t, cols, H, "grid")
    assert g.kind == "grid" and g.resolution == 0.0
    with pytest.raises(ValueError, match="allowed"):
        command_timing(t, cols, H, "sometimes")  # type: ignore[arg-type]


def test_interval_mean_of_a_step_inside_an_interval() -> None:
    t = np.arange(5, dtype=np.float64) * H
    u = np.array([0.0, 0.0, 1.0, 1.0, 1.0])
    lead = np.array([0.0, 0.0, 0.005, 0.0, 0.0])  # the step logged at t_2 began 5 ms earlier
    m = interval_mean(t, u, lead)
    np.testing.assert_allclose(m, [0.0, 0.25, 1.0, 1.0])


def _log(t: np.ndarray, roll: np.ndarray, roll_cmd: np.ndarray) -> FlightLog:
    n = len(t)
    z = np.zeros(n)
    cols = {"t": t, "x": z, "y": z, "z": 1.0 + 0.1 * np.sin(t), "vx": z, "vy": z, "vz": z}
    cols.update(roll=roll, pitch=z, yaw=z, roll_cmd=roll_cmd, pitch_cmd=z, yaw_rate_cmd=z)
    cols.update(thrust_cmd=np.full(n, 0.6), voltage=np.full(n, 16.0))
    return FlightLog(cols)


def _exact_response(
    t: np.ndarray, u: np.ndarray, ticks: np.ndarray, tau: float, k: float, delay: float
) -> np.ndarray:
    """The exact response of ``tau y' + y = k u(t - delay)``, ``u`` switching at the ticks."""
    vals = u[np.searchsorted(t, ticks, side="left").clip(0, len(t) - 1)]
    y = np.zeros(len(t))
    for i in range(1, len(t)):
        a, b = t[i - 1], t[i]
        yi = y[i - 1]
        edges = [a, *[s + delay for s in ticks if a < s + delay < b], b]
        for lo, hi in itertools.pairwise(edges):
            j = np.searchsorted(ticks + delay, lo + 1e-12, side="right") - 1
            target = k * (vals[j] if j >= 0 else 0.0)
            yi = target + (yi - target) * math.exp(-(hi - lo) / tau)
        y[i] = yi
    return y


def test_replay_with_reconstructed_instants_is_exact() -> None:
    tau, k, delay = 0.07, 0.95, 0.08
    t, u, ticks = _held(0.013, 1500, np.random.default_rng(3))
    y = _exact_response(t, u, ticks, tau, k, delay)
    log = _log(t, y, u)
    # the constant part of the leads is known to the phase window: the replay's delay is the
    # true one plus that part's error (what the analysis cannot tell from a vehicle's delay)
    idx = np.flatnonzero(np.diff(u, prepend=u[0]) != 0.0)
    k_tick = np.searchsorted(ticks, t[idx] + 1e-12, side="right") - 1
    inferred = prepare(LogInput("x", log), 0, PrepOptions(timing="infer", align=False))
    offset = float(np.mean(inferred.timing.lead[idx] - (t[idx] - ticks[k_tick])))
    assert abs(offset) <= 0.5 * inferred.timing.window + 1e-9
    P = {"k_roll": k, "tau_roll": tau, "bias_roll": 0.0, "delay": delay + offset,
         "inv_rate": 0.0}  # fmt: skip
    err = {}
    for mode in ("infer", "grid"):
        tr = prepare(LogInput("x", log), 0, PrepOptions(timing=mode, align=False))
        sim = simulate_axis(tr, P, "roll")
        m = tr.att_mask
        assert m.sum() > 1000
        err[mode] = float(np.sqrt(np.mean((sim[m] - y[m]) ** 2)))
    assert err["infer"] < 1e-6 < 1e-3 < err["grid"], err


def test_a_logger_jitters_drops_and_repeats_rows_and_the_log_comes_back_on_its_grid() -> None:

    vehicle = load_vehicle(
        Path(__file__).resolve().parents[1] / "config/vehicle/hovergames_sim.toml"
    )
    spec = FlightSpec(duration=10.0, control_period=0.05, control_phase=0.0125)
    log, _ = fly(truth_from_vehicle(vehicle), vehicle, np.random.default_rng(1), spec)
    cmd = log.column("roll_cmd")
    gaps = np.diff(np.flatnonzero(np.diff(cmd) != 0.0))
    assert np.mean(np.isin(gaps, [2, 3])) > 0.95  # a 20 Hz clock held on the 50 Hz grid
    out, stamps = degrade(log, np.random.default_rng(2), LoggerTiming(0.001, 0.05, 0.05))
    assert out.dt == pytest.approx(H) and abs(len(out) - len(log)) <= 2  # ends jitter too
    # the rows' own change stamps time the 20 Hz clock that the grid alone does not
    cmds = {c: out.column(c) for c in ("roll_cmd", "pitch_cmd", "thrust_cmd")}
    ch = change_samples(cmds, len(out))
    assert infer_timing(out.t, ch, H, stamps).kind == "lattice"
    held = set(np.round(out.column("roll_cmd"), 12).tolist())
    assert held <= set(np.round(cmd, 12).tolist())  # commands held, never interpolated
    with pytest.raises(ValueError, match="jitter"):
        LoggerTiming(jitter_s=0.01)


def _two_clocks(delay: float) -> tuple[list[Track], list[float]]:
    """Two logs of one vehicle (tau 0.07 s, k 0.95, ``delay`` [s]) whose 20 Hz clocks run at
    other phases, and each lattice's error in its constant part [s]."""
    tracks, errors = [], []
    for i, phase in enumerate((0.004, 0.031)):
        t, u, ticks = _held(phase, 1500, np.random.default_rng(10 + i))
        log = _log(t, _exact_response(t, u, ticks, 0.07, 0.95, delay), u)
        tr = prepare(LogInput(f"log{i}", log), i, PrepOptions(timing="infer", align=False))
        idx = np.flatnonzero(np.diff(u, prepend=u[0]) != 0.0)
        k_tick = np.searchsorted(ticks, t[idx] + 1e-12, side="right") - 1
        errors.append(float(np.mean(tr.timing.lead[idx] - (t[idx] - ticks[k_tick]))))
        tracks.append(tr)
    return tracks, errors


def _roll_params(delay: float) -> dict[str, float]:
    return {"k_roll": 0.95, "tau_roll": 0.07, "bias_roll": 0.0, "delay": delay, "inv_rate": 0.0}


def test_clocks_that_explain_the_shifts_move_each_log_by_its_own_error() -> None:
    """Each lattice's constant part is off by its own amount (up to half its window). With the
    vehicle's own delay every log's best shift lies within its window, the clocks alone explain
    them, and each log is moved by its whole error: replayed as given, it is exact."""
    tracks, errors = _two_clocks(0.08)
    assert abs(errors[0] - errors[1]) > 1e-3  # the logs are off by different amounts
    ([first], [second]), moved, common = align_clocks(
        ([tracks[0]], [tracks[1]]), _roll_params(0.08), ["roll"]
    )
    assert common == 0.0
    for tr, aligned, err in ((tracks[0], first, errors[0]), (tracks[1], second, errors[1])):
        assert moved[tr.name] == pytest.approx(-err, abs=2e-4)
        assert aligned.timing.lead == pytest.approx(tr.timing.lead + moved[tr.name])
    sim = simulate_axis(second, _roll_params(0.08), "roll")
    m = second.att_mask
    assert float(np.sqrt(np.mean((sim[m] - second.cols["roll"][m]) ** 2))) < 1e-4


def test_the_identification_moves_each_log_by_its_error_less_the_logs_mean() -> None:
    """Estimating the delay (``null_first=False``), the alignment moves each log by its own
    error less the two logs' mean error, which it cannot tell from the vehicle's delay:
    replayed with the delay moved by that mean, it is exact."""
    tracks, errors = _two_clocks(0.08)
    mean_err = float(np.mean(errors))
    ([_], [second]), moved, common = align_clocks(
        ([tracks[0]], [tracks[1]]), _roll_params(0.08), ["roll"], null_first=False
    )
    assert common == pytest.approx(-mean_err, abs=2e-4)
    for tr, err in ((tracks[0], errors[0]), (tracks[1], errors[1])):
        assert moved[tr.name] == pytest.approx(mean_err - err, abs=2e-4)
    sim = simulate_axis(second, _roll_params(0.08 + mean_err), "roll")
    m = second.att_mask
    assert float(np.sqrt(np.mean((sim[m] - second.cols["roll"][m]) ** 2))) < 1e-4


def test_a_delay_common_to_every_log_is_left_to_the_analysis() -> None:
    """The vehicle's delay is 12 ms longer than the simulation's, more than half the phase
    window: no log's clock explains its shift, and the alignment hands the common part back
    (the moves it makes when estimating the delay) instead of absorbing half a window of it;
    with the right delay it hands back nothing."""
    tracks, _ = _two_clocks(0.092)
    _, right, none_back = align_clocks(([tracks[0]], [tracks[1]]), _roll_params(0.092), ["roll"])
    _, estimated, _ = align_clocks(
        ([tracks[0]], [tracks[1]]), _roll_params(0.092), ["roll"], null_first=False
    )
    _, wrong, back = align_clocks(([tracks[0]], [tracks[1]]), _roll_params(0.080), ["roll"])
    assert none_back == 0.0
    assert abs(back) == pytest.approx(0.012, abs=0.5 * max(tr.timing.window for tr in tracks))
    for name in right:
        assert wrong[name] == pytest.approx(estimated[name], abs=3e-4)
    # the old rule's resolution was the whole window; two logs already know the common part
    # (against a file as uncertain) to 2 sqrt(2) sd of their mean clock error, 0.58 windows
    assert timing_resolution(tracks) < 0.6 * min(tr.timing.window for tr in tracks)


def test_the_clocks_explain_shifts_within_their_half_windows() -> None:
    """Known answers: within the half windows (to the tolerance), and not beyond."""
    w = [0.01, 0.008]
    assert clocks_explain([0.005, -0.004], w)
    assert clocks_explain([0.005 + 0.9 * CONSISTENT_TOL_S, 0.0], w)
    assert not clocks_explain([0.0, -0.004 - 1.1 * CONSISTENT_TOL_S], w)
    assert clocks_explain([], [])


@pytest.mark.slow
def test_an_attitude_cause_on_the_clocks_as_given_reruns_with_the_mean_handed_back() -> None:
    """Logged seed 305: a second-order loop whose extra lag lies inside every log's phase
    window. The clocks as given absorb that lag and the loop is still named (its shape); the
    rerun hands the mean shift back, and omega_n comes out within the bank's 20 % (the
    absorbed lag gave it 24 % high)."""
    o = run_case("attitude_response", 305, 1.0, source="logged")
    assert o.status == "right", o
    assert o.param_ok, o.param_detail


def test_the_common_clock_error_is_known_to_the_windows_intersection() -> None:
    """Known answers: moves that agree leave a whole window, moves a window apart pin it."""
    w = [0.01] * 5
    assert common_error_sd(w, [0.0] * 5) == pytest.approx(0.01 / math.sqrt(12.0))
    assert common_error_sd(w, [0.0, 0.004, 0.001, 0.002, 0.0]) == pytest.approx(
        0.006 / math.sqrt(12.0)
    )
    assert common_error_sd(w, [-0.005, 0.005, 0.0, 0.0, 0.0]) == 0.0
    assert common_error_sd(w, [-0.006, 0.006, 0.0, 0.0, 0.0]) == 0.0  # noise: no intersection


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.tuples(st.floats(0.002, 0.02), st.floats(-1.0, 1.0)), min_size=1, max_size=8),
    st.floats(-0.01, 0.01),
)
def test_the_common_clock_error_spread_is_bounded_and_shift_invariant(
    logs: list[tuple[float, float]], c: float
) -> None:
    w = [a for a, _ in logs]
    moves = [0.5 * a * u for a, u in logs]  # within each half window
    sd = common_error_sd(w, moves)
    assert 0.0 <= sd <= min(w) / math.sqrt(12.0) + 1e-15
    assert common_error_sd(w, [o + c for o in moves]) == pytest.approx(sd, abs=1e-12)


def test_logs_whose_clocks_agree_resolve_timing_no_better_than_one_log() -> None:
    """Two logs moved alike by the alignment: their errors did not average out, the common one
    is known to a whole window; moved half a window apart, to the prior's spread."""
    tracks, _ = _two_clocks(0.08)
    w = [tr.timing.window for tr in tracks]
    prior = timing_resolution(tracks)
    agree = timing_resolution(tracks, {tr.name: 0.001 for tr in tracks})
    apart = timing_resolution(tracks, {tracks[0].name: -0.25 * w[0], tracks[1].name: 0.25 * w[1]})
    assert agree == pytest.approx(2.0 * math.sqrt(2.0) * min(w) / math.sqrt(12.0), rel=0.05)
    assert agree > 1.3 * prior
    assert apart == pytest.approx(prior)


def test_the_attitude_model_is_refitted_on_the_command_timeline() -> None:
    """Grid-held 20 Hz commands driving tau y' + y = k u(t - delay), three logs whose clocks are
    off by their own amounts: the refit on the reconstructed instants, alternating with the
    clock alignment, recovers k and tau exactly from a file that had them wrong, and the delay
    to the logs' mean clock error (what no analysis can tell from the vehicle's delay)."""
    tau, k, delay = 0.07, 0.95, 0.08
    logs, errors = [], []
    for i, phase in enumerate((0.004, 0.017, 0.031)):
        t, u, ticks = _held(phase, 1500, np.random.default_rng(20 + i))
        log = _log(t, _exact_response(t, u, ticks, tau, k, delay), u)
        logs.append(LogInput(f"log{i}", log))
        tr = prepare(logs[-1], i, PrepOptions(timing="infer", align=False))
        idx = np.flatnonzero(np.diff(u, prepend=u[0]) != 0.0)
        k_tick = np.searchsorted(ticks, t[idx] + 1e-12, side="right") - 1
        errors.append(float(np.mean(tr.timing.lead[idx] - (t[idx] - ticks[k_tick]))))
    assert np.ptp(errors) > 2e-3  # the logs are off by different amounts
    vehicle = load_vehicle(Path(__file__).resolve().parents[1] / "config/vehicle" / VEH)
    wrong = dataclasses.replace(
        vehicle,
        attitude=dataclasses.replace(vehicle.attitude, k_roll=1.2, tau_roll=0.12, delay=0.04),
    )
    att = fit_attitude_on_timeline(wrong, logs).attitude
    # fitted as they are, the logs' responses a few ms apart average into a slower one
    assert att.k_roll == pytest.approx(k, rel=1e-3)
    assert att.tau_roll == pytest.approx(tau, rel=5e-3)
    assert att.delay == pytest.approx(delay + float(np.mean(errors)), abs=3e-4)
    assert (att.k_pitch, att.tau_pitch) == (vehicle.attitude.k_pitch, vehicle.attitude.tau_pitch)
