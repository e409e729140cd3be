"""Killing either side mid-flight (subprocesses, SIGKILL): the failsafes and the flight logs.

- The companion dies (SIGKILL) while it flies a real-time emulator started on its own: as PX4
  v1.16 with default parameters and no RC, the emulator falls back to Position mode
  (COM_OBL_RC_ACT 0) COM_OF_LOSS_T (1.0 s) after the last setpoint, descends at MPC_LAND_SPEED,
  lands, disarms, and says so in STATUSTEXT and in its truth recording (``/events``); the
  companion's MCAP reads up to its last chunk.
- The emulator dies (SIGKILL): the companion streams a level hover, asks for HOLD and exits
  with code 1 and a clear message; its MCAP is finalised; the emulator's truth MCAP reads up to
  its last chunk. Both in real time (``--connect``) and in lockstep (the bundled emulator).

Timing is asserted in simulated time only, from the truth log the emulator stamps itself (the
failsafe delays, the hold time): wall-clock times are bounds of the waits, never margins, so a
loaded machine changes nothing.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.telemetry.mcap_reader import read_recording
from tests.conftest import start_emulator
from tests.paths import ROOT

if TYPE_CHECKING:
    from conftest import EmulatorFactory

pytestmark = pytest.mark.slow

M = mavlink
HOST = "127.0.0.1"
OFFBOARD, POSCTL = (6, 0), (3, 0)
COM_OF_LOSS_T = 1.0  # config/emulator/default.toml
LAND_SPEED = 0.7  # MPC_LAND_SPEED [m/s]
WAIT_S = 30.0  # wall bound of any single wait
START_WAIT_S = 90.0
"""Wall bound [s] of a companion's start to offboard: its process, connection, arming and a
real-time take-off (once over 30 s here at load average 3.5)."""


def main_sub(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def text_of(msg: M.MAVLink_message) -> str:
    raw = msg.text
    return (raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)).rstrip("\0")


@dataclass
class Listener:
    """A passive ground station of a real-time emulator: heartbeats every 0.5 s (so that it
    stays a client), keeps every message with the wall time it arrived."""

    port: int
    log: list[tuple[float, M.MAVLink_message]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.sock.settimeout(0.1)
        self.mav = M.MAVLink(None, 250, 190)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self._last_hb = -math.inf

    def _heartbeat(self) -> None:
        now = time.monotonic()
        if now - self._last_hb > 0.5:
            data = M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(self.mav)
            self.sock.sendto(data, (HOST, self.port))
            self._last_hb = now

    def until(
        self, predicate: Callable[[M.MAVLink_message], bool], what: str, timeout_s: float = WAIT_S
    ) -> tuple[float, M.MAVLink_message]:
        """Receive until a message satisfies ``predicate``; returns (wall time, message)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._heartbeat()
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            now = time.monotonic()
            for msg in self.parser.parse_buffer(data) or []:
                if msg.get_type() == "BAD_DATA":
                    continue
                self.log.append((now, msg))
                if predicate(msg):
                    return now, msg
        raise AssertionError(f"{what}: not within {timeout_s} s")

    def listen(self, seconds: float) -> None:
        """Keep receiving for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        with contextlib.suppress(AssertionError):
            self.until(lambda m: time.monotonic() > end, "listen", seconds + 1.0)

    def close(self) -> None:
        self.sock.close()


def heartbeat(mode: tuple[int, int], armed: bool | None = None) -> Callable[..., bool]:
    def predicate(m: M.MAVLink_message) -> bool:
        if m.get_type() != "HEARTBEAT" or m.get_srcSystem() != 1:
            return False
        is_armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        return main_sub(m.custom_mode) == mode and (armed is None or is_armed == armed)

    return predicate


def text(*words: str) -> Callable[..., bool]:
    return lambda m: (
        m.get_type() == "STATUSTEXT" and all(w.lower() in text_of(m).lower() for w in words)
    )


def disarmed(m: M.MAVLink_message) -> bool:
    return m.get_type() == "HEARTBEAT" and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def companion_fly(port: int, record: Path, stderr: Path) -> subprocess.Popen[str]:
    with stderr.open("w") as err:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion",
                "fly",
                "--connect",
                f"udpout://{HOST}:{port}",
                "--path",
                "lemniscate",
                "--altitude",
                "3",  # high enough for the fallback's descent to be measured
                "--no-zenoh",
                "--no-progress",
                "--record",
                str(record),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=err,
            text=True,
        )


def test_sigkill_of_the_companion_holds_then_lands(
    emulator_factory: EmulatorFactory, tmp_path: Path
) -> None:
    truth, flight = tmp_path / "truth.mcap", tmp_path / "flight.mcap"
    emu = emulator_factory(lockstep=False, extra=("--record", str(truth)))
    listener = Listener(emu.port)
    companion = companion_fly(emu.port, flight, tmp_path / "companion.stderr")
    try:
        listener.until(heartbeat(OFFBOARD, armed=True), "the companion in offboard", START_WAIT_S)
        listener.listen(1.5)  # some offboard flight
        companion.send_signal(signal.SIGKILL)
        companion.wait(10)

        t_lost, _ = listener.until(text("failsafe", "offboard"), "offboard loss detected")
        # the timing (COM_OF_LOSS_T after the last setpoint) is checked in simulated time below
        listener.until(heartbeat(POSCTL, armed=True), "Position (COM_OBL_RC_ACT 0)", 3.0)
        t_off, _ = listener.until(disarmed, "disarmed after touchdown")
        # PX4 v1.16: after the disarm the heartbeat shows the user's mode, OFFBOARD, again
        listener.until(heartbeat(OFFBOARD, armed=False), "OFFBOARD, disarmed", 3.0)
        assert emu.proc.poll() is None, "the emulator survived"
    finally:
        if companion.poll() is None:
            companion.kill()
            companion.wait(10)
        listener.close()

    positions = [m for _, m in listener.log if m.get_type() == "LOCAL_POSITION_NED"]
    descent = [
        m
        for t, m in listener.log
        if t_lost < t < t_off and m.get_type() == "LOCAL_POSITION_NED" and m.vz > 0.2
    ]
    assert descent, "no descent in Position mode"
    late = descent[len(descent) // 2 :]
    assert max(math.hypot(m.vx, m.vy) for m in late) < 0.3, "not holding x, y"
    # MPC_LAND_SPEED 0.7 m/s (PX4 SIH: 0.61-0.84 m/s in this fallback); a crash shows several m/s
    assert max(m.vz for m in descent) < LAND_SPEED + 0.3, "a hard descent (NED vz is down)"
    assert -positions[-1].z == pytest.approx(0.0, abs=0.05)

    assert emu.stop() == 0
    rec = read_recording(truth)
    assert not rec.truncated
    events = {m.data["text"]: m.data["t"] for m in rec.topic("/events")}
    lost = events["Failsafe activated: offboard lost, POSCTL"]
    assert {"Armed by external command", "Landing detected", "Disarmed by landing"} <= set(events)
    rows = rec.topic("/truth/flightlog")
    modes = [r.data["mode"] for r in rows]
    first_offboard = modes.index("OFFBOARD")
    after = list(dict.fromkeys(modes[first_offboard:]))
    assert after[:2] == ["OFFBOARD", "POSCTL"]
    assert modes[-1] == "OFFBOARD"  # disarmed: the fallback has ended
    last_offboard_t = max(
        r.data["t"] for r in rows if r.data["mode"] == "OFFBOARD" and r.data["t"] < lost + 1.0
    )
    assert last_offboard_t <= lost + 0.05
    # COM_OF_LOSS_T after the last setpoint, in simulated time: the command the emulator applies
    # changes with every setpoint of the lemniscate and holds the last one until the failsafe
    # (roll, pitch and thrust: the applied yaw rate goes on turning to the quaternion's heading)
    keys = ("roll_cmd", "pitch_cmd", "thrust_cmd")
    offboard = [r.data for r in rows if r.data["mode"] == "OFFBOARD" and r.data["t"] < lost + 1.0]
    cmds = [(d["t"], tuple(d[k] for k in keys)) for d in offboard]
    last_setpoint = max(t for (t, c), (_, c0) in zip(cmds[1:], cmds[:-1], strict=True) if c != c0)
    print(f"offboard loss {lost - last_setpoint:.3f} s (simulated) after the last setpoint")
    assert lost - last_setpoint == pytest.approx(COM_OF_LOSS_T, abs=0.03)
    assert rows[-1].data["armed"] is False and rows[-1].data["z"] < 0.05

    # the companion was killed: its log reads up to its last chunk
    flown = read_recording(flight)
    assert flown.truncated
    assert len(flown.topic("/state")) > 100


def _wait_for_offboard(port: int) -> Listener:
    listener = Listener(port)
    listener.until(heartbeat(OFFBOARD, armed=True), "the companion in offboard", START_WAIT_S)
    listener.listen(1.0)
    return listener


def test_sigkill_of_the_emulator_stops_the_companion_cleanly(tmp_path: Path) -> None:
    truth, flight = tmp_path / "truth.mcap", tmp_path / "flight.mcap"
    emu = start_emulator(tmp_path / "emu.stderr", lockstep=False, extra=("--record", str(truth)))
    companion = companion_fly(emu.port, flight, tmp_path / "companion.stderr")
    try:
        listener = _wait_for_offboard(emu.port)
        listener.close()
        emu.proc.send_signal(signal.SIGKILL)
        emu.proc.wait(10)
        code = companion.wait(WAIT_S)
    finally:
        for proc in (companion, emu.proc):
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        if emu.proc.stdout is not None:
            emu.proc.stdout.close()
    err = (tmp_path / "companion.stderr").read_text()
    assert code == 1, err
    assert "flight failed: telemetry lost" in err and "HOLD requested" in err
    assert "Traceback" not in err

    rec = read_recording(flight)
    assert not rec.truncated, "the companion finalises its log on a link failure"
    failsafe = [m.data for m in rec.topic("/events") if m.data["kind"] == "failsafe"]
    assert failsafe and "telemetry lost" in failsafe[0]["text"]

    truth_rec = read_recording(truth)  # SIGKILLed: up to the last chunk (<= 1 s lost)
    assert truth_rec.truncated
    rows = truth_rec.topic("/truth/flightlog")
    assert any(r.data["mode"] == "OFFBOARD" for r in rows)
    assert "Armed by external command" in [m.data["text"] for m in truth_rec.topic("/events")]


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_sigkill_of_the_bundled_lockstep_emulator_stops_the_companion(tmp_path: Path) -> None:
    flight = tmp_path / "flight.mcap"
    with (tmp_path / "companion.stderr").open("w") as err:
        companion = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion",
                "fly",
                "--path",
                "lemniscate",
                "--speed",
                "0.5",
                "--no-zenoh",
                "--no-progress",
                "--record",
                str(flight),
            ],
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=err,
            text=True,
        )
    try:
        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and (
            not flight.exists() or flight.stat().st_size < 100_000
        ):
            if companion.poll() is not None:
                break
            time.sleep(0.05)
        (emulator_pid,) = _children(companion.pid)
        os.kill(emulator_pid, signal.SIGKILL)
        code = companion.wait(WAIT_S)
    finally:
        if companion.poll() is None:
            companion.kill()
            companion.wait(10)
    err_text = (tmp_path / "companion.stderr").read_text()
    assert code == 1, err_text
    assert "flight failed: telemetry lost" in err_text and "no step request" in err_text
    rec = read_recording(flight)
    assert not rec.truncated
    assert any(m.data["kind"] == "failsafe" for m in rec.topic("/events"))
