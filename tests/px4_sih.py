"""Start and stop the bundled PX4 SITL (SIH quadrotor) from ``../shared/px4_sih``.

    python -m tests.px4_sih [-i N] [--speed K]     # start one, print its PID and URL, wait

Every test that flies PX4 starts one instance on an instance number of its own (the first
whose UDP ports are free), bounded in time, and stops it by its PID (SIGTERM, then SIGKILL);
its work directory (parameters, ``px4.log``, ULog files) is removed afterwards.
:func:`truth_stream` collects SIH's own state next to what PX4's estimator reports. Without the
bundle the tests are skipped with a one-line reason (a user's clone has no ``../shared``).

Real time (speed 1) goes through the bundle's ``run_sih.sh``. ``--speed K`` starts PX4 the way
``run_sih.sh`` does but with ``PX4_SIM_SPEED_FACTOR=K`` (the script clears that variable):
SIH then runs its 250 Hz loop K times faster than the wall clock, and PX4's startup script
lengthens its link-loss timeouts by K in simulated time.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from companion.flight.testbed import SIH_PATH_ALTITUDE_M
from companion.modes.fly import FlyOptions, run_fly
from companion.modes.session import SessionOptions
from companion.mpcc.config import MpccConfig

ROOT = Path(__file__).resolve().parent.parent
BUNDLE = ROOT.parent / "shared" / "px4_sih"
RUN_SCRIPT = BUNDLE / "run_sih.sh"
SKIP_REASON = f"PX4 SIH bundle not found at {BUNDLE} (a user's clone has no ../shared)"
OFFBOARD_REMOTE_PORT = 14540  # PX4 instance N sends its onboard link to 14540 + N
PORT_BASES = (14540, 14580, 18570, 19450, 19410)  # every UDP port an instance N uses, + N
TRUTH_PORT_BASE = 19410  # SIH sends its truth (HIL_STATE_QUATERNION) to 19410 + N
BOOT_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0
AIRFRAME_QUADX = "10040"


def available() -> bool:
    """True where the PX4 SIH bundle is present (CI, a developer's machine)."""
    return RUN_SCRIPT.is_file()


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(first: int = 0) -> int:
    """The first PX4 instance number >= ``first`` whose UDP ports are all free."""
    for n in range(first, 10):
        if all(_port_free(base + n) for base in PORT_BASES):
            return n
    raise RuntimeError("no free PX4 instance number (0..9): every one has a port in use")


@dataclass
class Px4Instance:
    """One running PX4: its PID, instance number and work directory."""

    pid: int
    instance: int
    workdir: Path
    speed: float = 1.0

    @property
    def system_id(self) -> int:
        """MAV_SYS_ID: the startup script sets instance + 1."""
        return self.instance + 1

    @property
    def url(self) -> str:
        """Where the companion listens for this instance's onboard link."""
        return f"udpin://127.0.0.1:{OFFBOARD_REMOTE_PORT + self.instance}"

    def log(self) -> str:
        path = self.workdir / "px4.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def alive(self) -> bool:
        try:
            os.kill(self.pid, 0)
        except ProcessLookupError:
            return False
        return True

    def stop(self) -> None:
        """SIGTERM (PX4 shuts down cleanly), SIGKILL after STOP_TIMEOUT_S; remove the work dir."""
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)
            deadline = time.monotonic() + STOP_TIMEOUT_S
            while self.alive() and time.monotonic() < deadline:
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(self.pid, os.WNOHANG)
                time.sleep(0.05)
            if not self.alive():
                break
        shutil.rmtree(self.workdir, ignore_errors=True)


@dataclass
class TruthStream:
    """SIH's own height (HIL_STATE_QUATERNION on UDP ``19410 + N``), collected in a thread.

    ``rows``: (wall time of arrival [s, ``time.monotonic``], height above the first sample
    [m]). SIH leaves ``time_usec`` at 0, hence the arrival time.
    """

    rows: list[tuple[float, float]] = field(default_factory=list)

    def heights(self) -> np.ndarray:
        """Heights [m] above where the stream started (on the ground before take-off)."""
        return np.array([h for _, h in self.rows])

    def touchdowns(self, airborne_m: float = 0.3, ground_m: float = 0.05) -> int:
        """How often the vehicle came down to the ground (within ``ground_m`` of it) after
        having been ``airborne_m`` above it: 1 for a flight that lands once at its end."""
        count, up = 0, False
        for h in self.heights():
            if h > airborne_m:
                up = True
            elif up and h < ground_m:
                count, up = count + 1, False
        return count


@contextlib.contextmanager
def truth_stream(px4: Px4Instance) -> Iterator[TruthStream]:
    """``with truth_stream(px4) as truth:`` SIH's truth of this instance while it runs."""
    stream = TruthStream()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{TRUTH_PORT_BASE + px4.instance}")
    stop = threading.Event()

    def collect() -> None:
        alt0 = None
        while not stop.is_set():
            msg = conn.recv_match(type="HIL_STATE_QUATERNION", blocking=True, timeout=0.2)
            if msg is None:
                continue
            alt = msg.alt * 1e-3  # [mm AMSL]
            alt0 = alt if alt0 is None else alt0
            stream.rows.append((time.monotonic(), alt - alt0))

    thread = threading.Thread(target=collect, name="sih-truth", daemon=True)
    thread.start()
    try:
        yield stream
    finally:
        stop.set()
        thread.join(5.0)
        conn.close()


def fly_path(
    px4: Px4Instance,
    session: SessionOptions,
    controller: str,
    path: str,
    altitude: float = SIH_PATH_ALTITUDE_M,
    mpcc: MpccConfig | None = None,
) -> tuple[TruthStream, dict[str, Any]]:
    """Fly ``path`` with ``controller`` (``mpcc``: its settings, None the defaults) at
    ``altitude`` [m] on ``px4`` with SIH's truth collected; returns the truth and the flight's
    results (``run_fly``)."""
    options = FlyOptions(
        session=session,
        controller=controller,
        path=path,
        altitude=altitude,
        progress=False,
        mpcc=mpcc,
    )
    with truth_stream(px4) as truth:
        result = run_fly(options)
    return truth, result


def _parse_keys(text: str) -> dict[str, str]:
    keys = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep and key.isupper():
            keys[key] = value.split()[0] if value.split() else ""
    return keys


def start(
    instance: int | None = None, *, speed: float = 1.0, params: dict[str, float] | None = None
) -> Px4Instance:
    """Boot one PX4 SIH quadrotor and wait for "Ready for takeoff" (bounded).

    ``params``: PX4 parameters set at boot (``PX4_PARAM_<NAME>``).
    """
    if not available():
        raise FileNotFoundError(SKIP_REASON)
    n = free_instance() if instance is None else instance
    env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
    env.update({f"PX4_PARAM_{k}": f"{v:g}" for k, v in (params or {}).items()})
    if speed == 1.0:
        done = subprocess.run(
            ["sh", str(RUN_SCRIPT), "-i", str(n), "-t", str(int(BOOT_TIMEOUT_S))],
            capture_output=True,
            text=True,
            env=env,
            timeout=BOOT_TIMEOUT_S + 10.0,
            check=False,
        )
        keys = _parse_keys(done.stdout)
        if "PX4_PID" not in keys:
            raise RuntimeError(f"run_sih.sh -i {n} failed: {done.stdout}\n{done.stderr}")
        px4 = Px4Instance(int(keys["PX4_PID"]), n, Path(keys["PX4_WORKDIR"]))
        if keys.get("PX4_STATE") != "ready":
            px4.stop()
            raise RuntimeError(f"PX4 instance {n} not ready: {done.stdout}\n{done.stderr}")
        return px4
    return _start_fast(n, speed, env)


def _start_fast(n: int, speed: float, env: dict[str, str]) -> Px4Instance:
    """``run_sih.sh``'s start, with ``PX4_SIM_SPEED_FACTOR`` kept."""
    workdir = Path(tempfile.mkdtemp(prefix="px4-sih-fast."))
    env |= {
        "PX4_SIMULATOR": "sihsim",
        "PX4_SIM_MODEL": "sihsim_quadx",
        "PX4_SYS_AUTOSTART": AIRFRAME_QUADX,
        "PX4_SIM_SPEED_FACTOR": f"{speed:g}",
    }
    bin_dir = BUNDLE / "bin"
    if not (bin_dir / "px4-commander").exists():  # the bundle lost its links: make them
        bin_dir = workdir / "bin"
        bin_dir.mkdir()
        (bin_dir / "px4").symlink_to(BUNDLE / "bin" / "px4")
        shutil.copy(BUNDLE / "bin" / "px4-alias.sh", bin_dir)
        for name in (BUNDLE / "bin" / "commands.txt").read_text().split():
            (bin_dir / name).symlink_to("px4")
    log = (workdir / "px4.log").open("w")
    proc = subprocess.Popen(
        [str(bin_dir / "px4"), "-d", "-i", str(n), "-w", str(workdir), str(BUNDLE / "etc")],
        cwd=workdir,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )
    px4 = Px4Instance(proc.pid, n, workdir, speed)
    deadline = time.monotonic() + BOOT_TIMEOUT_S
    while "Ready for takeoff" not in px4.log():
        if proc.poll() is not None or time.monotonic() > deadline:
            text = px4.log()[-2000:]
            px4.stop()
            raise RuntimeError(f"PX4 instance {n} (speed {speed:g}) did not boot:\n{text}")
        time.sleep(0.1)
    return px4


@contextlib.contextmanager
def running(
    instance: int | None = None, *, speed: float = 1.0, params: dict[str, float] | None = None
) -> Iterator[Px4Instance]:
    """``with running() as px4:`` one PX4, always stopped by its PID at the end."""
    px4 = start(instance, speed=speed, params=params)
    try:
        yield px4
    finally:
        px4.stop()


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.px4_sih", description=__doc__)
    parser.add_argument("-i", "--instance", type=int, default=None)
    parser.add_argument("--speed", type=float, default=1.0, help="PX4_SIM_SPEED_FACTOR")
    args = parser.parse_args()
    with running(args.instance, speed=args.speed) as px4:
        print(f"PX4_PID={px4.pid} instance {px4.instance} speed {px4.speed:g}: {px4.url}")
        print("Ctrl-C stops it", flush=True)
        with contextlib.suppress(KeyboardInterrupt):
            while px4.alive():
                time.sleep(0.5)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
