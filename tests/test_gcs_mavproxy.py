"""MAVProxy (a dev dependency) flies the emulator in real time, as a user would: parameter
download with MAVProxy's default settings, arm, takeoff, mode changes, land, and a 3-waypoint
mission loaded with ``wp load`` and flown to the end. Real clients keep wall-clock timeouts, so
this runs against the real-time emulator (DESIGN.md); wall bounds are generous, the checks are
on what MAVProxy's telemetry log (tlog) recorded."""

from __future__ import annotations

import math
import queue
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from pymavlink import mavutil

if TYPE_CHECKING:
    from conftest import EmulatorProcess

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        shutil.which("mavproxy.py", path=str(Path(sys.executable).parent)) is None,
        reason="MAVProxy not installed (pip install -e .[dev])",
    ),
]
WAIT_S = 60.0  # wall bound of any one wait (loaded CI machines)
HOME_LAT, HOME_LON, HOME_AMSL = 47.397742, 8.545594, 489.4  # PX4 SIH's default origin
TAKEOFF, MISSION, LAND = (4, 2), (4, 4), (4, 6)  # PX4 (main, sub) modes


def set_mode(mode: tuple[int, int]) -> str:
    """DO_SET_MODE through MAVProxy's ``long`` command. Its ``mode NAME`` fails for any PX4
    autopilot in MAVProxy 1.8.75: ``mode_mapping()`` returns PX4's (base, main, sub) tuple and
    ``set_mode_px4`` sends the tuple as param 1 ("required argument is not a float")."""
    return f"long DO_SET_MODE 1 {mode[0]} {mode[1]}"


class Mavproxy:
    """mavproxy.py on a pipe: commands in, output lines (with their wall time) out."""

    def __init__(self, port: int, cwd: Path) -> None:
        exe = Path(sys.executable).parent / "mavproxy.py"
        self.proc = subprocess.Popen(
            [sys.executable, str(exe), f"--master=udpout:127.0.0.1:{port}", "--nowait"],
            cwd=cwd,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.tlog = cwd / "mav.tlog"
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip())

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = WAIT_S) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append(line)
            if re.search(pattern, line):
                return line
        raise AssertionError(f"MAVProxy never printed {pattern!r}; last lines: {self.seen[-15:]}")

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


def read_tlog(path: Path) -> list[tuple[float, object]]:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (msg := log.recv_match(blocking=False)) is not None:
        out.append((msg._timestamp, msg))
    return out


@pytest.fixture
def mavproxy(realtime_emulator: EmulatorProcess, tmp_path: Path) -> Iterator[Mavproxy]:
    mp = Mavproxy(realtime_emulator.port, tmp_path)
    yield mp
    mp.close()


def test_param_fetch_with_default_settings(mavproxy: Mavproxy) -> None:
    """MAVProxy tries MAVLink FTP first; the NAK sends it to the parameter protocol."""
    got = mavproxy.expect(r"Received (\d+) parameters")
    count = int(re.search(r"(\d+)", got).group(1))  # type: ignore[union-attr]
    assert count >= 100
    log = read_tlog(mavproxy.tlog)
    first_hb = min(t for t, m in log if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1)
    last_value = max(t for t, m in log if m.get_type() == "PARAM_VALUE")
    ftp_requests = [
        m for _, m in log if m.get_type() == "FILE_TRANSFER_PROTOCOL" and m.get_srcSystem() != 1
    ]
    print(
        f"param fetch: {last_value - first_hb:.2f} s from the first heartbeat, "
        f"{count} parameters, {len(ftp_requests)} FTP requests"
    )
    assert len(ftp_requests) <= 6, "FTP retried instead of falling back"


def test_arm_takeoff_modes_and_land(mavproxy: Mavproxy) -> None:
    mavproxy.expect(r"Received \d+ parameters")
    mavproxy.send("arm throttle")
    mavproxy.expect(r"^ARMED")
    mavproxy.send(set_mode(TAKEOFF))  # PX4's Takeoff: MIS_TAKEOFF_ALT (2.5 m)
    mavproxy.expect(r"Mode TAKEOFF")
    mavproxy.expect(r"Mode LOITER")  # Takeoff ends in Hold
    mavproxy.send(set_mode(LAND))
    mavproxy.expect(r"Mode LAND")
    mavproxy.expect(r"DISARMED")
    log = read_tlog(mavproxy.tlog)
    top = max(m.relative_alt for _, m in log if m.get_type() == "GLOBAL_POSITION_INT") / 1e3
    assert top == pytest.approx(2.5, abs=0.3)


def north_east(north_m: float, east_m: float) -> tuple[float, float]:
    lat = HOME_LAT + math.degrees(north_m / 6_378_137.0)
    lon = HOME_LON + math.degrees(east_m / (6_378_137.0 * math.cos(math.radians(HOME_LAT))))
    return lat, lon


def test_wp_load_of_a_three_waypoint_mission_is_flown(mavproxy: Mavproxy, tmp_path: Path) -> None:
    rows = [(22, 0.0, 0.0), (16, 5.0, 0.0), (16, 5.0, 5.0), (16, 0.0, 5.0), (21, 0.0, 5.0)]
    lines = ["QGC WPL 110"]
    for seq, (command, north, east) in enumerate(rows):
        lat, lon = north_east(north, east) if command == 16 else (0.0, 0.0)
        alt = 0.0 if command == 21 else 3.0
        lines.append(
            f"{seq}\t{int(seq == 0)}\t3\t{command}\t0\t0\t0\t0\t{lat:.7f}\t{lon:.7f}\t{alt}\t1"
        )
    mission = tmp_path / "square.txt"
    mission.write_text("\n".join(lines) + "\n")
    mavproxy.expect(r"Received \d+ parameters")
    mavproxy.send(f"wp load {mission}")
    mavproxy.expect(r"Sent all 5 waypoints|Loaded 5 waypoints in")
    mavproxy.send("wp list")
    mavproxy.expect(r"Saved 5 waypoints|Requesting 5 waypoints")
    mavproxy.send("arm throttle")
    mavproxy.expect(r"^ARMED")
    mavproxy.send(set_mode(MISSION))
    mavproxy.expect(r"Mode MISSION")
    mavproxy.expect(r"DISARMED", 120.0)
    log = read_tlog(mavproxy.tlog)
    reached = [int(m.seq) for _, m in log if m.get_type() == "MISSION_ITEM_REACHED"]
    assert reached == [0, 1, 2, 3, 4]
    last = [m for _, m in log if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    lat, lon = north_east(0.0, 5.0)
    north = math.radians(last.lat / 1e7 - lat) * 6_378_137.0
    east = math.radians(last.lon / 1e7 - lon) * 6_378_137.0 * math.cos(math.radians(lat))
    # NAV_LAND without a position lands where it is: within NAV_ACC_RAD (2 m) of the last corner
    assert math.hypot(north, east) < 2.5
    assert last.relative_alt == pytest.approx(0, abs=100)
