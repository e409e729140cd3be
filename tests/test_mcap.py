"""MCAP recording and reading: round trip, Foxglove compatibility, determinism, truncation."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

import companion
from companion.state import VehicleState
from companion.telemetry import schemas
from companion.telemetry.flightlog import REQUIRED_COLUMNS, FlightLogError
from companion.telemetry.mcap_reader import (
    McapReadError,
    parse_recording,
    read_flight_log,
    read_recording,
)
from companion.telemetry.mcap_recorder import McapRecorder

REPO = Path(companion.__file__).resolve().parents[1]


def make_state(k: int, dt: float = 0.02) -> VehicleState:
    t = k * dt
    return VehicleState(
        t=t,
        p_enu=np.array([math.cos(t), math.sin(t), 1.0 + 0.1 * t]),
        v_enu=np.array([-math.sin(t), math.cos(t), 0.1]),
        euler=np.array(
            [0.05 * math.sin(3 * t), -0.04 * math.cos(2 * t), math.atan2(math.sin(t), math.cos(t))]
        ),
        voltage=16.8 - 0.01 * t,
        armed=True,
        mode="OFFBOARD",
        landed=False,
    )


def setpoint_at(j: int) -> tuple[float, list[float], float]:
    t = j * 0.05
    return t, [0.1 * math.sin(t), -0.1 * math.cos(t), 0.2, 9.81 + 0.5 * math.sin(t)], 0.3 + 0.01 * j


def record(path: Path, seconds: float = 4.0, **kw: object) -> None:
    """A flight: states at 50 Hz, setpoints at 20 Hz, a path, plans, an event, truth."""
    with McapRecorder(path, **kw) as rec:  # type: ignore[arg-type]
        rec.path([[0.0, 0.0, 1.0], [5.0, 0.0, 1.0], [5.0, 5.0, 1.0]])
        n = round(seconds / 0.02)
        j = 0
        for k in range(n):
            s = make_state(k)
            while j * 0.05 <= s.t + 1e-9:  # setpoints at 20 Hz, in time order
                rec.setpoint(*setpoint_at(j))
                j += 1
            rec.state(s)
            mass = 0.0 if k < n // 2 else 0.2
            rec.truth(s.t, a_enu=[0.0, 0.0, 0.1 * k], mass_added=mass, wind_xy=[0.5, -0.25])
            if k % 10 == 0:
                rec.plan(s.t, np.tile(s.p_enu, (5, 1)), np.tile(np.eye(2) * 0.01, (5, 1, 1)))
            if k == 50:
                rec.event(s.t, "mode OFFBOARD", kind="mode")


# -- round trip -----------------------------------------------------------------------------------


def test_round_trip_states_and_setpoints_into_the_table(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    record(path)
    log = read_flight_log(path)
    n = 200
    states = [make_state(k) for k in range(n)]
    t = np.array([s.t for s in states])
    np.testing.assert_allclose(log.t, t, rtol=1e-7)  # the state sample times
    f32 = {"rtol": 1e-6, "atol": 1e-7}
    np.testing.assert_allclose(log.column("x"), [s.p_enu[0] for s in states], **f32)
    np.testing.assert_allclose(log.column("vy"), [s.v_enu[1] for s in states], **f32)
    np.testing.assert_allclose(log.column("pitch"), [s.euler[1] for s in states], **f32)
    np.testing.assert_allclose(log.column("yaw"), [s.euler[2] for s in states], **f32)
    np.testing.assert_allclose(log.column("voltage"), [s.voltage for s in states], **f32)
    # commands: zero-order hold of the setpoint at or before each state time
    sp = [setpoint_at(j) for j in range(80)]
    for i in (0, 1, 2, 3, 57, 199):
        j = math.floor(t[i] / 0.05 + 1e-9)
        assert log.column("roll_cmd")[i] == pytest.approx(sp[j][1][0], rel=1e-6, abs=1e-7)
        assert log.column("yaw_rate_cmd")[i] == pytest.approx(sp[j][1][2], rel=1e-6)
        assert log.column("thrust_cmd")[i] == pytest.approx(sp[j][2], rel=1e-6)  # wire value
    np.testing.assert_allclose(log.column("wind_x"), 0.5)
    np.testing.assert_allclose(log.column("az"), 0.1 * np.arange(n), **f32)
    assert log.column("mass_added")[99] == 0.0 and log.column("mass_added")[100] == 0.2


def test_messages_round_trip_exactly(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    record(path, seconds=1.2)
    rec = read_recording(path)
    assert not rec.truncated
    back = [schemas.state_from_message(m.data) for m in rec.topic("/state")]
    for k, s in enumerate(back):
        want = make_state(k)
        assert s.t == want.t and s.mode == want.mode and s.armed and not s.landed
        np.testing.assert_array_equal(s.p_enu, want.p_enu)
        np.testing.assert_array_equal(s.euler, want.euler)
    assert rec.topic("/events")[0].data == {
        "t": 1.0,
        "level": "info",
        "kind": "mode",
        "text": "mode OFFBOARD",
    }
    plan = rec.topic("/plan")[0].data
    assert np.shape(plan["positions"]) == (5, 3) and np.shape(plan["covariances"]) == (5, 2, 2)


def test_resampled_grid_from_the_recording(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    record(path, seconds=1.0)
    log = read_flight_log(path, dt=0.05)
    assert log.dt == pytest.approx(0.05)
    np.testing.assert_allclose(log.t, np.arange(20) * 0.05, atol=1e-12)
    np.testing.assert_allclose(log.column("z"), 1.0 + 0.1 * log.t, rtol=1e-9)
    np.testing.assert_allclose(log.column("thrust_cmd"), 0.3 + 0.01 * np.arange(20), rtol=1e-12)


def test_table_starts_at_the_first_setpoint_and_voltage_nan_is_skipped(tmp_path: Path) -> None:
    path = tmp_path / "late.mcap"
    with McapRecorder(path) as rec:
        for k in range(20):
            s = make_state(k)
            if k < 3:  # no battery reading yet
                s = VehicleState(s.t, s.p_enu, s.v_enu, s.euler, math.nan)
            rec.state(s)
        rec.setpoint(0.1, [0.0, 0.0, 0.0, 9.81], 0.5)
    rec_msgs = read_recording(path).topic("/state")
    assert rec_msgs[0].data["voltage"] is None  # JSON null, not NaN
    log = read_flight_log(path)
    assert log.t[0] == pytest.approx(0.1)
    assert np.all(np.isfinite(log.column("voltage")))


def test_missing_setpoints_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "nosp.mcap"
    with McapRecorder(path) as rec:
        rec.state(make_state(0))
    with pytest.raises(FlightLogError, match=r"nosp\.mcap: no /setpoint messages"):
        read_flight_log(path)


def test_rows_with_the_column_names_are_read_as_they_are(tmp_path: Path) -> None:
    """The emulator's truth recording: JSON rows on /truth/flightlog keyed by column names."""
    from mcap.writer import Writer

    path = tmp_path / "truth.mcap"
    names = [*REQUIRED_COLUMNS, "wind_x", "mass_added"]
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("windnav.TruthRow", "jsonschema", b'{"type":"object"}')
        cid = w.register_channel("/truth/flightlog", "json", sid)
        for k in range(10):
            row = {c: float(k) for c in names} | {"t": 0.02 * k, "mode": "OFFBOARD"}
            w.add_message(cid, round(0.02 * k * 1e9), json.dumps(row).encode(), 0)
        w.finish()
    log = read_flight_log(path)
    assert log.columns == (*REQUIRED_COLUMNS, "mass_added", "wind_x")
    np.testing.assert_array_equal(log.column("vx"), np.arange(10.0))
    assert len(read_flight_log(path, dt=0.04)) == 5


# -- the file itself ------------------------------------------------------------------------------


def test_file_is_valid_mcap_with_foxglove_schemas(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    record(path, seconds=2.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        assert all(c.message_encoding == "json" for c in summary.channels.values())
        assert all(s.encoding == "jsonschema" for s in by_topic.values())
        assert by_topic["/tf"].name == "foxglove.FrameTransform"
        assert by_topic["/path"].name == "foxglove.SceneUpdate"
        assert by_topic["/track"].name == "foxglove.SceneUpdate"
        assert by_topic["/plan/poses"].name == "foxglove.PosesInFrame"
        assert by_topic["/state"].name == "windnav.State"
        for s in by_topic.values():
            assert json.loads(s.data)["title"] == s.name
        assert len(summary.chunk_indexes) > 1  # chunked
        n = sum(1 for _ in reader.iter_messages())
        assert n == summary.statistics.message_count
        tf = next(m for _, c, m in reader.iter_messages(topics=["/tf"]))
        body = json.loads(tf.data)
        assert body["parent_frame_id"] == "world" and body["child_frame_id"] == "base_link"
        assert set(body) == set(schemas.FRAME_TRANSFORM.schema["required"])
        assert tf.log_time == 0 and tf.publish_time == 0  # autopilot time, not the wall clock


def test_every_message_has_its_schemas_required_keys(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    record(path, seconds=1.2, track_period_s=0.5)
    rec = read_recording(path)
    for m in rec.messages:
        schema = schemas.MCAP_TOPICS[m.topic].schema
        assert m.schema_name == schemas.MCAP_TOPICS[m.topic].name
        assert set(schema["required"]) <= set(m.data), m.topic
        assert set(m.data) <= set(schema["properties"]), m.topic
    track = rec.topic("/track")
    assert len(track) >= 2
    line = track[0].data["entities"][0]["lines"][0]
    assert line["type"] == 0 and len(line["points"]) >= 2


@pytest.mark.parametrize(
    "euler",
    [(0.3, 0.0, 0.0), (0.0, 0.3, 0.0), (0.0, 0.0, 1.0), (0.2, -0.4, 2.5), (-1.0, 0.7, -3.0)],
)
def test_quaternion_matches_zxy_euler(euler: tuple[float, float, float]) -> None:
    phi, theta, psi = euler

    def rx(a: float) -> np.ndarray:
        return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])

    def ry(a: float) -> np.ndarray:
        return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])

    def rz(a: float) -> np.ndarray:
        return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    x, y, z, w = schemas.quaternion_from_euler_zxy(phi, theta, psi)
    r_q = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    np.testing.assert_allclose(r_q, rz(psi) @ rx(phi) @ ry(theta), atol=1e-12)


def test_positive_roll_tilts_body_y_axis_down() -> None:
    """A positive roll (FLU) lowers the right side: the body y (left) axis points up."""
    x, y, z, w = schemas.quaternion_from_euler_zxy(0.3, 0.0, 0.0)
    left_z = 2 * (y * z + x * w)  # world z of the body y axis
    assert left_z > 0


def test_same_flight_same_bytes(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    record(a, seconds=2.0, metadata={"seed": "7"})
    record(b, seconds=2.0, metadata={"seed": "7"})
    assert a.read_bytes() == b.read_bytes()
    assert read_recording(a).metadata == {"windnav": {"seed": "7"}}


def test_refuses_to_overwrite_unless_forced(tmp_path: Path) -> None:
    path = tmp_path / "flight.mcap"
    record(path, seconds=0.2)
    before = path.read_bytes()
    with pytest.raises(
        FileExistsError, match=r"flight\.mcap exists: refusing to overwrite.*force=True"
    ):
        McapRecorder(path)
    assert path.read_bytes() == before
    with McapRecorder(path, force=True) as rec:
        rec.event(0.0, "second flight")
    assert [m.topic for m in read_recording(path).messages] == ["/events", "/log"]


def test_close_is_idempotent_and_later_messages_are_dropped(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    rec = McapRecorder(tmp_path / "f.mcap")
    rec.state(make_state(0))
    rec.close()
    rec.close()
    with caplog.at_level(logging.WARNING):
        rec.state(make_state(1))
        rec.setpoint(0.1, [0, 0, 0, 9.81], 0.5)
    assert sum("after close is dropped" in r.message for r in caplog.records) == 1
    assert len(read_recording(tmp_path / "f.mcap").topic("/state")) == 1


def test_close_requested_during_a_write_completes_after_it(tmp_path: Path) -> None:
    """What a SIGINT handler calling close() in the middle of state() amounts to."""
    path = tmp_path / "f.mcap"
    rec = McapRecorder(path)
    original = rec._add

    def add_then_interrupt(*args: object) -> None:
        original(*args)  # type: ignore[arg-type]
        rec.close()  # re-entrant, as from a signal handler

    rec._add = add_then_interrupt  # type: ignore[method-assign]
    rec.state(make_state(0))
    assert rec.closed
    rec.state(make_state(1))  # dropped
    r = read_recording(path)
    assert not r.truncated
    assert [m.topic for m in r.messages] == ["/state", "/tf"]


@pytest.fixture
def ctrl_c_raises() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt here, as in a terminal, even when the runner inherited
    it ignored (``trap '' INT``: Python then installs no handler); restored afterwards."""
    saved = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, saved)


@pytest.mark.usefixtures("ctrl_c_raises")
def test_ctrl_c_inside_the_writer_is_held_until_the_write_is_done(tmp_path: Path) -> None:
    """A KeyboardInterrupt inside the mcap writer would leave half a record behind."""
    path = tmp_path / "f.mcap"
    with pytest.raises(KeyboardInterrupt), McapRecorder(path) as rec:
        rec.state(make_state(0))
        inner = rec._writer.add_message

        def add_message(*args: object, **kwargs: object) -> object:
            signal.raise_signal(signal.SIGINT)  # Ctrl-C arrives in the middle of a write
            return inner(*args, **kwargs)

        rec._writer.add_message = add_message
        rec.state(make_state(1))
        pytest.fail("the interrupt should surface once state() is done")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    r = read_recording(path)
    assert not r.truncated
    assert [m.data["t"] for m in r.topic("/state")] == [0.0, 0.02]
    assert len(r.topic("/tf")) == 2  # state(1) was completed before the interrupt


def test_ignored_sigint_stays_ignored_inside_the_writer(tmp_path: Path) -> None:
    """With SIGINT ignored, a SIGINT during a write changes nothing: no exception, the
    disposition is restored to SIG_IGN and the file is complete."""
    path = tmp_path / "f.mcap"
    saved = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with McapRecorder(path) as rec:
            inner = rec._writer.add_message

            def add_message(*args: object, **kwargs: object) -> object:
                signal.raise_signal(signal.SIGINT)
                return inner(*args, **kwargs)

            rec._writer.add_message = add_message
            rec.state(make_state(0))
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, saved)
    r = read_recording(path)
    assert not r.truncated and [m.data["t"] for m in r.topic("/state")] == [0.0]


def test_bad_inputs_are_errors(tmp_path: Path) -> None:
    with McapRecorder(tmp_path / "f.mcap") as rec:
        with pytest.raises(ValueError, match="u: expected shape 4"):
            rec.setpoint(0.0, [0.0, 0.0, 9.81], 0.5)
        with pytest.raises(ValueError, match="non-negative"):
            rec.event(-1.0, "before boot")
        with pytest.raises(ValueError, match="covariances"):
            rec.plan(0.0, np.zeros((3, 3)), np.zeros((2, 2, 2)))
        with pytest.raises(ValueError, match="no built-in schema"):
            rec.write("/custom", 0.0, {"a": 1})
        with pytest.raises(ValueError, match="event level"):
            rec.event(0.0, "x", level="fatal")


# -- truncated and corrupt files -------------------------------------------------------------------


def full_and_chunks(tmp_path: Path) -> tuple[bytes, list[tuple[int, int]]]:
    path = tmp_path / "flight.mcap"
    record(path, seconds=4.0, chunk_size=4096)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    spans = [
        (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes
    ]
    return path.read_bytes(), sorted(spans)


@pytest.mark.parametrize("fraction", [0.3, 0.5, 0.77, 0.95, 0.999])
def test_truncated_file_reads_up_to_the_last_complete_chunk(
    tmp_path: Path, fraction: float, caplog: pytest.LogCaptureFixture
) -> None:
    data, chunks = full_and_chunks(tmp_path)
    full = parse_recording(data)
    cut = int(len(data) * fraction)
    part_path = tmp_path / "cut.mcap"
    part_path.write_bytes(data[:cut])
    with caplog.at_level(logging.WARNING):
        part = read_recording(part_path)
    assert part.truncated and part.truncated_at is not None and part.truncated_at <= cut
    assert any("truncated at byte offset" in r.message for r in caplog.records)
    complete = [c for c in chunks if c[1] <= cut]
    assert complete, "the cut should leave at least one complete chunk"
    # the messages read are exactly those of the complete chunks: a prefix in file order
    by_file_order = [(m.topic, m.log_time_ns) for m in full.messages]
    got = [(m.topic, m.log_time_ns) for m in part.messages]
    assert set(got) <= set(by_file_order)
    assert len(got) > 0
    t_last = max(m.log_time_ns for m in part.topic("/state"))
    states_full = [m.log_time_ns for m in full.topic("/state")]
    assert [m.log_time_ns for m in part.topic("/state")] == [t for t in states_full if t <= t_last]
    log = read_flight_log(part_path)
    assert log.t[-1] == pytest.approx(t_last / 1e9)
    with pytest.raises(McapReadError, match="truncated at byte offset"):
        read_flight_log(part_path, strict=True)


def test_file_cut_before_the_first_chunk_is_a_clear_error(tmp_path: Path) -> None:
    data, chunks = full_and_chunks(tmp_path)
    path = tmp_path / "cut.mcap"
    path.write_bytes(data[: chunks[0][0] + 10])
    rec = read_recording(path)
    assert rec.truncated and rec.messages == ()
    with pytest.raises(
        FlightLogError, match=r"cut\.mcap: no /state messages \(file truncated at byte offset"
    ):
        read_flight_log(path)


def test_corrupt_chunk_names_file_and_offset(tmp_path: Path) -> None:
    data, chunks = full_and_chunks(tmp_path)
    start = chunks[1][0]
    bad = bytearray(data)
    bad[start + 60] ^= 0xFF  # inside the compressed data of the second chunk
    path = tmp_path / "bad.mcap"
    path.write_bytes(bytes(bad))
    with pytest.raises(
        McapReadError, match=rf"bad\.mcap: corrupt chunk record at byte offset {start}"
    ):
        read_recording(path)


def test_not_an_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"t,x,y\n0,1,2\n")
    with pytest.raises(McapReadError, match=r"x\.mcap: byte offset 0: not an MCAP file"):
        read_recording(path)


@pytest.fixture(scope="module")
def small_file(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("small") / "s.mcap"
    record(path, seconds=0.3, chunk_size=1024)
    return path.read_bytes()


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_garbage_only_raises_mcapreaderror(small_file: bytes, data: st.DataObject) -> None:
    kind = data.draw(st.sampled_from(["random", "magic+random", "mutated", "cut"]))
    if kind == "random":
        blob = data.draw(st.binary(max_size=200))
    elif kind == "magic+random":
        blob = b"\x89MCAP0\r\n" + data.draw(st.binary(max_size=200))
    elif kind == "mutated":
        b = bytearray(small_file)
        for _ in range(data.draw(st.integers(1, 4))):
            b[data.draw(st.integers(0, len(b) - 1))] = data.draw(st.integers(0, 255))
        blob = bytes(b)
    else:
        blob = small_file[: data.draw(st.integers(0, len(small_file)))]
    try:
        rec = parse_recording(blob)
    except McapReadError:
        return
    with contextlib.suppress(FlightLogError):
        rec.flight_log()


# -- killed and interrupted recorders (real processes) --------------------------------------------

WRITER = textwrap.dedent(
    """
    import signal, sys
    import numpy as np
    from companion.state import VehicleState
    from companion.telemetry.mcap_recorder import McapRecorder

    rec = McapRecorder(sys.argv[1], chunk_size=2048, flush_period_s=0.2)
    signal.signal(signal.SIGINT, lambda *_: rec.close())
    print("ready", flush=True)
    k = 0
    while not rec.closed:
        t = k * 0.02
        rec.state(VehicleState(t, np.array([t, 0.0, 1.0]), np.zeros(3), np.zeros(3), 16.0))
        rec.setpoint(t, [0.0, 0.0, 0.0, 9.81], 0.5)
        k += 1
    print("closed", flush=True)
    """
)


def start_writer(path: Path) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env
    )
    assert p.stdout is not None
    assert p.stdout.readline().strip() == "ready"
    return p


def wait_for_size(path: Path, size: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while path.stat().st_size < size:
        assert time.monotonic() < deadline, f"{path} did not grow to {size} bytes"
        time.sleep(0.01)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_sigkill_leaves_a_file_readable_up_to_its_last_chunk(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    p = start_writer(path)
    try:
        wait_for_size(path, 40_000)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    rec = read_recording(path)
    assert rec.truncated
    states = [m.data["t"] for m in rec.topic("/state")]
    assert len(states) > 50
    np.testing.assert_allclose(np.diff(states), 0.02, atol=1e-9)  # no gap: a clean prefix
    log = read_flight_log(path)
    assert len(log) == len(states)


@pytest.mark.slow
@pytest.mark.timeout(60)
def test_sigint_handler_closing_the_recorder_finalises_the_file(tmp_path: Path) -> None:
    path = tmp_path / "interrupted.mcap"
    p = start_writer(path)
    wait_for_size(path, 20_000)
    p.send_signal(signal.SIGINT)
    out, _ = p.communicate(timeout=20)
    assert p.returncode == 0 and "closed" in out
    rec = read_recording(path)
    assert not rec.truncated
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == len(rec.messages)
