"""The embedded default: start the bundled emulator as a child process and stop it after.

The emulator runs in its own process (as a real PX4 would), in lockstep on a free UDP port;
its readiness line ``listening udpin://HOST:PORT`` gives the port.
"""

from __future__ import annotations

import ctypes
import logging
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)
PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child (Linux): get SIGTERM when the companion dies, even by SIGKILL."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


CONFIG_DIR = Path(__file__).resolve().parent.parent / "config"
DEFAULT_EMULATOR = CONFIG_DIR / "emulator" / "default.toml"


@dataclass
class EmulatorProcess:
    """A running ``sim-autopilot``; use as a context manager."""

    emulator: Path = DEFAULT_EMULATOR
    wind: Path | None = None
    lockstep: bool = True
    seed: int = 0
    payload_kg: float = 0.0
    record: Path | None = None
    extra_args: list[str] = field(default_factory=list)
    url: str = ""
    _proc: subprocess.Popen[str] | None = None

    def start(self, timeout_s: float = 30.0) -> str:
        """Start it and return the URL to connect to (``udpout://127.0.0.1:PORT``)."""
        cmd = [
            sys.executable,
            "-m",
            "sim_autopilot",
            "--listen",
            "udpin://127.0.0.1:0",
            "--emulator",
            str(self.emulator),
            "--seed",
            str(self.seed),
        ]
        if self.wind is not None:
            cmd += ["--wind", str(self.wind)]
        if self.lockstep:
            cmd.append("--lockstep")
        if self.payload_kg:
            cmd += ["--payload", str(self.payload_kg)]
        if self.record is not None:
            cmd += ["--record", str(self.record)]
        cmd += self.extra_args
        log.info("starting emulator: %s", " ".join(cmd))
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, preexec_fn=_die_with_parent)
        self._proc = proc
        assert proc.stdout is not None
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if not sel.select(timeout=0.2):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if line.startswith("listening udpin://"):
                port = line.strip().rsplit(":", 1)[1]
                self.url = f"udpout://127.0.0.1:{port}"
                return self.url
            if not line:
                break
        self.stop()
        raise RuntimeError(f"the emulator did not start (exit code {proc.returncode})")

    def stop(self, timeout_s: float = 10.0) -> int | None:
        """SIGINT, then wait (kill after ``timeout_s``); returns the exit code."""
        proc = self._proc
        if proc is None:
            return None
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
        self._proc = None
        return proc.returncode

    def __enter__(self) -> EmulatorProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
