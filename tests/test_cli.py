"""Subprocess smoke tests of the command-line tools (marked slow; CI runs them too)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from companion.telemetry.mcap_reader import read_flight_log, read_recording
from companion.telemetry.schemas import finite_or_null
from tests.paths import ROOT
from tests.procs import sigint_default

pytestmark = pytest.mark.slow


def run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def test_fly_writes_json_and_mcap(tmp_path: Path) -> None:
    out, rec = tmp_path / "out.json", tmp_path / "flight.mcap"
    proc = run(
        "companion",
        "fly",
        "--path",
        "lemniscate",
        "--speed",
        "1.5",
        "--no-zenoh",
        "--no-progress",
        "--record",
        str(rec),
        "--json",
        str(out),
        "--seed",
        "4",
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(out.read_text())
    assert result["path"] == "lemniscate" and result["lockstep"] is True
    assert result["contour_rmse_m"] < 0.3
    assert len(read_flight_log(rec)) > 100


def test_existing_record_is_not_overwritten(tmp_path: Path) -> None:
    rec = tmp_path / "flight.mcap"
    rec.write_bytes(b"precious")
    proc = run("companion", "fly", "--no-zenoh", "--no-progress", "--record", str(rec))
    assert proc.returncode == 2
    assert "exists" in proc.stderr
    assert rec.read_bytes() == b"precious"


def test_bad_config_names_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "vehicle.toml"
    text = (ROOT / "config" / "vehicle" / "hovergames_sim.toml").read_text()
    bad.write_text(text.replace("k_roll = 0.954", "k_roll = 7.0"))
    proc = run("companion", "fly", "--config", str(bad), "--no-zenoh")
    assert proc.returncode == 2
    assert str(bad) in proc.stderr and "attitude.k_roll" in proc.stderr
    assert "allowed range" in proc.stderr


def test_sigint_finalises_the_flight_log(tmp_path: Path) -> None:
    rec = tmp_path / "flight.mcap"
    proc = subprocess.Popen(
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
            str(rec),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=sigint_default,  # the runner may ignore SIGINT; a terminal's Ctrl-C does not
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not rec.exists() or rec.stat().st_size < 50_000):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    recording = read_recording(rec)
    assert not recording.truncated
    assert len(recording.topic("/state")) > 100


def _block_sigint() -> None:
    """``preexec_fn``: SIGINT blocked, as a Ray worker starts its children."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


@pytest.mark.parametrize("preexec", [None, _block_sigint], ids=["plain", "sigint-blocked"])
def test_sim_autopilot_readiness_line_and_clean_stop(preexec: Callable[[], None] | None) -> None:
    """One readiness line, then SIGINT stops it with exit code 0, also when it was started with
    SIGINT blocked (a Ray worker's child: the stop then waited for a kill)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_autopilot", "--listen", "udpin://127.0.0.1:0"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
        preexec_fn=preexec,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("listening udpin://127.0.0.1:")
        assert int(line.rsplit(":", 1)[1]) > 0
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        proc.kill()


def test_sim_autopilot_bad_emulator_file(tmp_path: Path) -> None:
    bad = tmp_path / "emu.toml"
    text = (ROOT / "config" / "emulator" / "default.toml").read_text()
    bad.write_text(text.replace("[battery]", "[battery]\nbogus = 1"))
    proc = run("sim_autopilot", "--emulator", str(bad), "--listen", "udpin://127.0.0.1:0")
    assert proc.returncode == 2
    assert "battery" in proc.stderr and "bogus" in proc.stderr


def test_results_are_strict_json_with_null_for_what_was_not_measured() -> None:
    """A summary with NaN (a median over no finished lap) and infinities becomes strict JSON:
    ``null`` where Python's json would write the invalid tokens NaN and Infinity."""
    results = {
        "lap_time_s": math.nan,
        "rows": [1.5, math.inf, np.float64(-math.inf)],
        "n": np.int64(3),
    }
    text = json.dumps(finite_or_null(results), allow_nan=False)

    def refuse(token: str) -> None:
        raise AssertionError(f"invalid JSON token {token}")

    assert json.loads(text, parse_constant=refuse) == {
        "lap_time_s": None,
        "rows": [1.5, None, None],
        "n": 3,
    }
