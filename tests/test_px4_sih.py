"""The companion against a real PX4 (v1.16 SITL with its SIH quadrotor), in real time.

Each test boots one PX4 instance on a free instance number (``tests/px4_sih.py``), is bounded
in time, and stops PX4 by its PID. Without ``../shared/px4_sih`` every test is skipped with a
one-line reason. PX4's rules checked here (each measured on this PX4): any system id (instance
N heartbeats as N + 1), takeoff altitude AMSL, arming and modes confirmed by HEARTBEAT, heights
from the arming position, paths flown high enough that SIH's truth stays off the ground, SIH_MASS
and the battery simulator for hover with weights, and PX4's own offboard-loss failsafe when the
companion dies.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.config import load_vehicle
from companion.flight.heading import HeadingSetpoint
from companion.flight.testbed import SIH_PATH_ALTITUDE_M
from companion.link.mavlink_link import MavlinkLink
from companion.modes.px4_bank import SIH_LIFT_M, sih_flight_spec
from companion.modes.session import Session, SessionOptions
from companion.modes.sysid_flights import SysidOptions, run_sysid
from companion.telemetry.flightlog import wrap_angle
from companion.telemetry.mcap_reader import read_recording
from sysid.discrepancy.cli import load_inputs
from sysid.routines import BANK_TAKEOFF_M, fly_bank_flight
from tests import px4_sih
from tests.paths import ROOT

pytestmark = [
    pytest.mark.slow,
    pytest.mark.xdist_group("px4"),  # one PX4 at a time, in one worker (make test: -n 3)
    pytest.mark.skipif(not px4_sih.available(), reason=px4_sih.SKIP_REASON),
]
PRIOR = ROOT / "config" / "vehicle" / "px4_sih_prior.toml"
IDENTIFIED = ROOT / "config" / "vehicle" / "px4_sih_identified.toml"
TEST_TIMEOUT_S = 120
LAP_FIGURES = (
    "lap_time_s",
    "min_clearance_m",
    "collisions",
    "command_step_p90_near_deg",
    "contour_rmse_m",
    "prediction_rmse_m",
    "quantile_scale",
    "solver_failures",
)


@pytest.fixture
def px4() -> Iterator[px4_sih.Px4Instance]:
    with px4_sih.running(px4_sih.free_instance(1)) as instance:  # never instance 0: N + 1 != 1
        yield instance


def _events(record: Path) -> str:
    return " | ".join(m.data["text"] for m in read_recording(record).topic("/events"))


def _session(px4: px4_sih.Px4Instance, record: Path, **kw: object) -> SessionOptions:
    return SessionOptions(
        vehicle=load_vehicle(PRIOR),
        connect=px4.url,
        record=record,
        zenoh=False,
        **kw,  # type: ignore[arg-type]
    )


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_connects_to_a_non_zero_instance(px4: px4_sih.Px4Instance) -> None:
    link = MavlinkLink(px4.url, load_vehicle(PRIOR).thrust)
    with link:
        state = link.connect(timeout_s=20.0)
        deadline = time.monotonic() + 10.0
        while (link.autopilot_version is None or link.home is None) and (
            time.monotonic() < deadline
        ):
            link.poll(0.1)
        assert link.target_system == px4.system_id > 1
        assert link.autopilot_version is not None and link.autopilot_version.startswith("PX4 1.")
        assert link.home is not None and link.home.altitude_amsl_m > 100.0  # AMSL, not 0
        assert state.landed and not state.armed
        assert link.get_param("SIH_MASS") == pytest.approx(1.0)
        assert link.get_param("BAT1_N_CELLS") == 4.0  # an INT32 parameter, decoded bytewise


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_takeoff_offboard_pid_square_land_disarm(px4: px4_sih.Px4Instance, tmp_path: Path) -> None:
    record = tmp_path / "square.mcap"
    truth, result = px4_sih.fly_path(px4, _session(px4, record), "pid", "square")
    events = _events(record)
    assert "armed; heights from the arming position" in events
    assert "AMSL" in events  # takeoff went out as an altitude above mean sea level
    assert result["contour_rmse_m"] < 0.6
    z = read_recording(record).flight_log().column("z")
    flown = z[z > 0.8 * SIH_PATH_ALTITUDE_M]  # the path, not the climb and the descent
    assert np.median(np.abs(flown - SIH_PATH_ALTITUDE_M)) < 0.2  # above the arming point
    assert truth.touchdowns() == 1  # on the ground only at the end
    assert result["lockstep"] is False and result["loop_speedup"] == pytest.approx(1.0, abs=0.2)


def _heading_error_deg(record: Path) -> np.ndarray:
    """|measured yaw - heading sent| [deg] over the MPCC lap (the first to the last plan). The
    heading sent is :class:`HeadingSetpoint` replayed over the recording: from the lap's first
    measured yaw, the integral of the commanded yaw rate, kept within its 30 deg lead of the
    measured yaw (a vehicle that lagged further lost that part of the integral for good)."""
    recording = read_recording(record)
    plans = recording.topic("/plan")
    log = recording.flight_log()
    t = log.column("t")
    lap = (t >= plans[0].data["t"]) & (t <= plans[-1].data["t"])
    t, yaw, rate = t[lap], log.column("yaw")[lap], log.column("yaw_rate_cmd")[lap]
    hold = HeadingSetpoint()
    hold.anchor(float(yaw[0]), float(t[0]))
    sent = np.array(
        [hold.advance(float(y), float(r), float(tk)) for y, r, tk in zip(yaw, rate, t, strict=True)]
    )
    out: np.ndarray = np.degrees(np.abs(wrap_angle(yaw - sent)))
    return out


def _fly_routine(px4: px4_sih.Px4Instance, tmp_path: Path, routine: str, duration_s: float) -> Any:
    summary = run_sysid(
        SysidOptions(
            session=_session(px4, tmp_path / f"{routine}.mcap"),
            routine=routine,
            out=tmp_path,
            duration_s=duration_s,
            progress=False,
        )
    )
    return read_recording(summary["flights"][0]["record"]).flight_log()


@pytest.mark.realtime_alone  # a starved companion answers late (README, "Limits")
@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_one_mpcc_lap_around_the_obstacle(px4: px4_sih.Px4Instance, tmp_path: Path) -> None:
    """The GP-MPCC flies the lemniscate around the thesis' obstacle on PX4 with the vehicle
    identified on PX4 SIH (``config/vehicle/px4_sih_identified.toml``) and the default MPCC
    (``config/mpcc/px4.toml``'s rate bound gave no fewer entries or stalls: README), lands and
    disarms; SIH's truth shows it on the ground only at the end."""
    record = tmp_path / "mpcc.mcap"
    session = dataclasses.replace(_session(px4, record), vehicle=load_vehicle(IDENTIFIED))
    truth, result = px4_sih.fly_path(px4, session, "mpcc", "lemniscate")
    seen = {k: result[k] for k in LAP_FIGURES}  # printed with any failure below
    assert truth.touchdowns() == 1 and truth.heights().max() > 1.5
    assert result["solver_failures"] == 0, seen
    # the whole lap was flown by progress; 4 of 70 PX4 laps on 2026-12-24 took 42-51 s, having
    # hovered beside the obstacle at the crossing or crept to the finish (README, "Limits")
    assert result["lap_time_s"] < 60.0, seen
    assert result["contour_rmse_m"] < 0.6, seen
    assert result["collisions"] == 0 and result["min_clearance_m"] > 0.0, seen
    # the commands do not jump between the tilt bounds near the obstacle (without the
    # input-change cost the 90th percentile of the step there was 31-71 deg on PX4, README)
    assert result["command_step_p90_near_deg"] < 25.0, seen
    assert "Mode: AUTO_LAND" in _events(record)
    assert not read_recording(record).topic("/state")[-1].data["armed"]
    # PX4 holds the quaternion's heading. Against the heading replayed from the recording, the
    # median error was 2.7-5.1 deg in 8 laps flown with the measured yaw sent (6 above 3), and
    # 0.95-2.3 deg in 10 laps with the companion's heading (README)
    heading = _heading_error_deg(record)
    assert np.median(heading) < 3.0, (np.median(heading), np.percentile(heading, 95))


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_sysid_attitude_routine(px4: px4_sih.Px4Instance, tmp_path: Path) -> None:
    log = _fly_routine(px4, tmp_path, "roll", 15.0)
    excited = np.ptp(log.column("roll_cmd"))
    assert excited > np.radians(20.0)
    assert np.ptp(log.column("roll")) > 0.7 * excited  # PX4 followed the excitation


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_sysid_thrust_wave_is_allowed_on_sih(px4: px4_sih.Px4Instance, tmp_path: Path) -> None:
    log = _fly_routine(px4, tmp_path, "thrust", 12.0)
    assert np.ptp(log.column("thrust_cmd")) > 0.15


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_hover_with_weights_sets_sih_mass_and_drains_the_simulated_battery(
    px4: px4_sih.Px4Instance, tmp_path: Path
) -> None:
    summary = run_sysid(
        SysidOptions(
            session=_session(px4, tmp_path / "hover.mcap"),
            routine="hover-weights",
            out=tmp_path,
            masses=(0.3,),
            battery_drain_s=20.0,
            progress=False,
        )
    )
    record = Path(summary["flights"][0]["record"])
    assert "added mass +0.300 kg (px4_sih)" in _events(record)
    log = read_recording(record).flight_log()
    hover = log.column("z") > 1.0
    assert np.ptp(log.column("voltage")[hover]) > 0.5  # PX4's battery simulator drained
    # heavier by 30 %: the hover command rises above the SIH's 0.49 for 1.0 kg
    assert np.median(log.column("thrust_cmd")[hover]) > 0.55
    link = MavlinkLink(px4.url, load_vehicle(PRIOR).thrust)
    with link:
        link.connect(timeout_s=20.0)
        assert link.get_param("SIH_MASS") == pytest.approx(1.0)  # restored
        assert link.get_param("SIM_BAT_DRAIN") == pytest.approx(60.0)


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_px4_failsafe_takes_over_when_the_companion_is_killed(
    px4: px4_sih.Px4Instance, tmp_path: Path
) -> None:
    """SIGKILL the companion in OFFBOARD at 3 m: PX4's own offboard-loss failsafe (COM_OF_LOSS_T,
    then COM_OBL_RC_ACT 0 with no RC: Position, which descends) takes over, and the vehicle
    comes down at a landing speed, not a fall, and disarms."""
    record = tmp_path / "killed.mcap"
    cmd = [sys.executable, "-m", "companion", "fly", "--connect", px4.url, "--config", str(PRIOR)]
    cmd += ["--path", "square", "--altitude", "3", "--no-zenoh", "--no-progress", "-v"]
    cmd += ["--record", str(record)]
    stderr = (tmp_path / "companion.err").open("w")
    proc = subprocess.Popen(cmd, stderr=stderr, stdout=subprocess.DEVNULL, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60.0
        while "offboard" not in (tmp_path / "companion.err").read_text():
            assert proc.poll() is None and time.monotonic() < deadline, "never reached offboard"
            time.sleep(0.1)
        time.sleep(2.0)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    link = MavlinkLink(px4.url, load_vehicle(PRIOR).thrust)
    seen: list[tuple[str, bool, float, float]] = []  # mode, armed, z [m], vz [m/s, up]
    with link:
        link.connect(timeout_s=10.0)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (seen and not seen[-1][1]):
            link.poll(0.05)
            state = link.state
            if state is not None:
                seen.append((state.mode, state.armed, float(state.p_enu[2]), state.v_enu[2]))
    armed_modes = {m for m, armed, _, _ in seen if armed}
    assert armed_modes & {"POSCTL", "AUTO_LOITER", "AUTO_LAND", "AUTO_RTL"}, armed_modes
    tail = [m for m, armed, _, _ in seen[len(seen) // 2 :] if armed]
    assert "OFFBOARD" not in tail, "PX4 stayed in OFFBOARD without setpoints"
    assert seen[-1][1] is False, "not disarmed within 30 s"
    assert min(vz for _, _, _, vz in seen) > -1.5  # a controlled descent (MPC_LAND_SPEED 0.7)


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_the_bank_flight_program_flies_on_px4(px4: px4_sih.Px4Instance, tmp_path: Path) -> None:
    """The discrepancy bank's flights (random waypoints, additive attitude and thrust steps)
    flown on PX4 through the companion, lifted as ``companion px4-bank`` flies them: its
    OFFBOARD span reads back as a diagnose input with the excitation in it, the vehicle stays
    in its box, and SIH's truth touches the ground only when it lands."""
    record = tmp_path / "bank.mcap"
    vehicle = load_vehicle(IDENTIFIED)
    spec = sih_flight_spec(15.0)
    session = dataclasses.replace(_session(px4, record), vehicle=vehicle)
    with px4_sih.truth_stream(px4) as truth, Session(session) as s:
        rng = np.random.default_rng(3)
        result = fly_bank_flight(s.loop, vehicle, spec, rng, BANK_TAKEOFF_M + SIH_LIFT_M)
    assert truth.touchdowns() == 1  # the landing: the program stays clear of the ground
    assert result.t_end - result.t_start > spec.duration
    (inp,) = load_inputs([str(record)], None, 0.02)
    assert inp.window is not None  # the OFFBOARD span: the settle, then the program
    t0, t1 = inp.window
    assert t1 - t0 > spec.duration
    log = inp.log
    span = (log.t >= t0) & (log.t <= t1)
    assert np.ptp(log.column("roll_cmd")[span]) > np.radians(10.0)
    assert np.ptp(log.column("thrust_cmd")[span]) > 0.1
    xy = np.stack([log.column("x"), log.column("y")], axis=1)
    assert np.all(np.abs(xy - xy[0]) < spec.box + 2.0)
    assert not read_recording(record).topic("/state")[-1].data["armed"]
