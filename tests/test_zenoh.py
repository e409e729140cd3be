"""Live telemetry: bus configuration, the in-memory sink, and a subscriber in another process.

Zenoh peers normally find each other by multicast scouting, which containers and CI often do
not carry; these tests connect explicitly (the publisher listens on 127.0.0.1, port 0, and
reports the port it got) with multicast scouting off.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO

import numpy as np
import pytest

import companion
from companion.state import VehicleState
from companion.telemetry import schemas
from companion.telemetry.mcap_recorder import McapRecorder
from companion.telemetry.sink import MemorySink, NullSink, TeeSink, TelemetrySink
from companion.telemetry.zenoh_bus import BusConfig, BusError, TelemetryBus
from tests.procs import sigint_default

REPO = Path(companion.__file__).resolve().parents[1]


def state(k: int) -> VehicleState:
    t = k * 0.05
    return VehicleState(t, np.array([t, 0.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 0.1]), 16.0)


def test_bus_config_validation_and_keys() -> None:
    cfg = BusConfig(vehicle="uav-1")
    assert cfg.key("state") == "windnav/uav-1/state"
    with pytest.raises(ValueError, match="vehicle name"):
        BusConfig(vehicle="a/b")
    with pytest.raises(ValueError, match="vehicle name"):
        BusConfig(vehicle="*")
    with pytest.raises(ValueError, match="connect: expected a tuple of endpoints"):
        BusConfig(connect="tcp/127.0.0.1:7447")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="zenoh mode"):
        BusConfig(mode="router")  # type: ignore[arg-type]


def test_constructing_a_bus_opens_nothing_and_publishing_needs_open() -> None:
    bus = TelemetryBus(BusConfig(listen=("tcp/127.0.0.1:0",), multicast_scouting=False))
    assert not bus.is_open
    with pytest.raises(BusError, match="not open"):
        bus.state(state(0))


def test_bad_endpoint_is_a_clear_error() -> None:
    bus = TelemetryBus(BusConfig(listen=("nosuchproto/1.2.3.4:1",), multicast_scouting=False))
    with pytest.raises(BusError, match="cannot open a zenoh peer session"):
        bus.open()


def test_sinks_share_one_protocol(tmp_path: Path) -> None:
    with McapRecorder(tmp_path / "f.mcap") as rec:
        for sink in (MemorySink(), NullSink(), TelemetryBus(), rec, TeeSink()):
            assert isinstance(sink, TelemetrySink)


def test_memory_sink_keeps_what_a_subscriber_would_see() -> None:
    mem, other = MemorySink(), MemorySink()
    sink = TeeSink(mem, other)
    s = VehicleState(0.5, np.zeros(3), np.zeros(3), np.zeros(3), float("nan"))
    sink.state(s)
    sink.setpoint(0.5, [0.1, 0.0, 0.0, 9.81], 0.45)
    sink.plan(0.5, np.zeros((2, 3)))
    sink.gp(0.5, [[0.0, 0.0]], [[0.1, 0.2]], [[0.01, 0.02]])
    sink.event(0.6, "fallback to PID", level="warning", kind="fallback")
    sink.close()
    sink.state(s)  # dropped after close
    assert [c for c, _ in mem.messages] == ["state", "setpoint", "plan", "gp", "events"]
    assert mem.messages == other.messages
    assert mem.of("state")[0]["voltage"] is None
    assert mem.of("setpoint")[0] == {"t": 0.5, "u": [0.1, 0.0, 0.0, 9.81], "thrust_cmd": 0.45}
    assert mem.of("events")[0]["level"] == "warning"


def test_locators_resolve_port_zero_and_close_is_idempotent(
    caplog: pytest.LogCaptureFixture,
) -> None:
    bus = TelemetryBus(BusConfig(listen=("tcp/127.0.0.1:0",), multicast_scouting=False))
    with bus:
        (loc,) = bus.locators()
        host, port = loc.removeprefix("tcp/").rsplit(":", 1)
        assert host == "127.0.0.1" and int(port) > 0
        bus.event(0.0, "hello")
        assert not bus.wait_for_subscribers("state", timeout_s=0.05)  # nobody listens
    bus.close()
    bus.state(state(0))  # dropped, with one warning
    assert any("after close is dropped" in r.message for r in caplog.records)
    with pytest.raises(BusError, match="closed"):
        bus.open()


def _lines(stream: IO[str], out: queue.Queue[str]) -> None:
    for line in stream:
        out.put(line.rstrip("\n"))
    out.put("")  # EOF


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_subscriber_in_another_process_receives_states_at_20_hz() -> None:
    n = 40
    cfg = BusConfig(vehicle="test1", listen=("tcp/127.0.0.1:0",), multicast_scouting=False)
    with TelemetryBus(cfg) as bus:
        (endpoint,) = bus.locators()
        cmd = [
            sys.executable,
            "-m",
            "companion.telemetry.subscribe",
            "windnav/test1/**",
            "--connect",
            endpoint,
            "--no-multicast",
            "--count",
            str(n),
            "--timeout",
            "30",
        ]
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, text=True, env=env, preexec_fn=sigint_default
        )
        try:
            assert proc.stdout is not None
            lines: queue.Queue[str] = queue.Queue()
            threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True).start()
            assert lines.get(timeout=20) == "subscribed windnav/test1/**"
            assert bus.wait_for_subscribers("state", timeout_s=20), "subscriber never matched"
            next_t = time.monotonic()
            for k in range(n):  # 20 Hz
                bus.state(state(k))
                next_t += 0.05
                time.sleep(max(0.0, next_t - time.monotonic()))
            received: list[dict[str, object]] = []
            deadline = time.monotonic() + 5  # the last ones are in flight; usually all arrive
            while len(received) < n:
                try:
                    line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    break
                if not line:
                    break
                key, payload = line.split(" ", 1)
                assert key == "windnav/test1/state"
                received.append(json.loads(payload))
            if len(received) < n:  # it still waits for the rest: stop it as Ctrl-C would
                proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=10) == 0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert len(received) >= int(0.9 * n)
    ts = [m["t"] for m in received]
    assert ts == sorted(ts)
    assert set(ts) <= {state(k).t for k in range(n)}
    assert set(received[0]) == set(schemas.STATE.schema["required"])


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_subscriber_exits_cleanly_on_ctrl_c() -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "companion.telemetry.subscribe", "--no-multicast"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, text=True, env=env, preexec_fn=sigint_default
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "subscribed windnav/**"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
