"""Record one flight to one MCAP file (JSON messages, JSON schemas; opens in Foxglove).

Why the ``mcap`` library's writer and not foxglove-sdk's: we need every byte to follow from the
content (log time = autopilot time, so a lockstep replay with the same seed gives the same
file), chunks that reach the OS as soon as they are complete (so a SIGKILL leaves a file
readable up to its last chunk), and a close that is safe to call from a signal handler. The
pure-Python writer gives that control over the output stream and the chunk boundaries;
foxglove-sdk's writer logs through a global context with wall-clock defaults and protobuf
encodings of the Foxglove types. The file is still Foxglove's: the Foxglove message types are
written JSON-encoded under their well-known schema names (:mod:`.schemas`).

Topics (see docs/telemetry.md): ``/state``, ``/setpoint``, ``/plan``, ``/gp``, ``/events``,
``/truth`` (windnav messages) and ``/tf``, ``/track``, ``/path``, ``/plan/poses``, ``/log``
(Foxglove messages for the 3-D and log panels).
"""

from __future__ import annotations

import io
import logging
import signal
import threading
from collections.abc import Callable, Mapping
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any, Literal, Self

import numpy as np
from mcap.writer import CompressionType, Writer
from numpy.typing import ArrayLike

from companion.errors import CompanionError
from companion.state import VehicleState
from companion.telemetry import schemas
from companion.telemetry.schemas import MessageSchema, t_to_ns

logger = logging.getLogger(__name__)

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION: dict[str, Any] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

DEFAULT_CHUNK_SIZE = 32 * 1024
"""Uncompressed chunk size [bytes]: about one second of telemetry at 50 Hz."""


class RecordExistsError(CompanionError, FileExistsError):
    """The flight log to write exists already and ``force`` was not given."""


class _UnbufferedFile:
    """A write-only file with no user-space buffer: a finished chunk is in the OS at once."""

    def __init__(self, raw: io.FileIO) -> None:
        self._raw = raw

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        done = 0
        while done < len(view):
            done += self._raw.write(view[done:])
        return done

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        self._raw.close()


_SHIELDED_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _SignalShield:
    """Holds SIGINT and SIGTERM handlers while the writer's state is in flux, then runs them.

    A KeyboardInterrupt raised inside the mcap writer (between the start and the end of a
    record) would leave a half-written record that the final close turns into a corrupt file.
    In the main thread (the only one where Python runs signal handlers) the Python-level
    handlers are swapped for one that only notes the signal, and restored on exit; a noted
    signal is then handed to the original handler (or re-raised if that was SIG_DFL).
    """

    def __init__(self) -> None:
        self._depth = 0
        self._saved: dict[int, Any] = {}
        self._pending: list[tuple[int, FrameType | None]] = []

    def _hold(self, signum: int, frame: FrameType | None) -> None:
        self._pending.append((signum, frame))

    def __enter__(self) -> None:
        self._depth += 1
        if self._depth > 1 or threading.current_thread() is not threading.main_thread():
            return
        for sig in _SHIELDED_SIGNALS:
            old = signal.getsignal(sig)
            if old is not None:  # None: a handler not installed from Python, left alone
                signal.signal(sig, self._hold)
                self._saved[sig] = old

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth > 0 or not self._saved:
            return
        saved, self._saved = self._saved, {}
        for sig, old in saved.items():
            signal.signal(sig, old)
        pending, self._pending = self._pending, []
        for signum, frame in pending:
            handler = saved[signum]
            if callable(handler):
                handler(signum, frame)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(signum)


class McapRecorder:
    """Records one flight to ``path`` (a new file; an existing one only with ``force=True``).

    Log and publish times are the autopilot time ``t`` [s] as integer ns; nothing in the file
    depends on the wall clock. A chunk is closed when it exceeds ``chunk_size`` bytes or when
    ``flush_period_s`` of log time has passed since the last one, and is written straight to
    the OS. Use it as a context manager or call :meth:`close` (idempotent). Ctrl-C is safe
    both ways: a KeyboardInterrupt (or a SIGINT/SIGTERM handler calling :meth:`close`) that
    arrives during a write is held until the write is complete (see :class:`_SignalShield`),
    so the close that follows finalises a consistent file. Messages after close are dropped
    with one warning. ``metadata`` is stored as the MCAP metadata
    record ``windnav`` (e.g. seed and config names; keep wall-clock values out of it for
    byte-identical replays).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        force: bool = False,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_period_s: float = 1.0,
        track_period_s: float = 1.0,
        compression: Compression = "zstd",
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression {compression!r} unknown; use zstd, lz4 or none")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be a positive number of bytes: {chunk_size}")
        if not flush_period_s > 0.0 or not track_period_s > 0.0:
            raise ValueError(
                f"flush_period_s and track_period_s must be > 0 s: "
                f"{flush_period_s}, {track_period_s}"
            )
        self.file_path = Path(path)
        try:
            raw = io.FileIO(self.file_path, "w" if force else "x")
        except FileExistsError:
            raise RecordExistsError(
                f"{self.file_path} exists: refusing to overwrite a flight log "
                "(pass force=True to replace it)"
            ) from None
        self._file = _UnbufferedFile(raw)
        self._writer = Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._lock = threading.RLock()
        self._shield = _SignalShield()
        self._broken = False
        self._busy = False
        self._close_pending = False
        self._closed = False
        self._warned_closed = False
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, tuple[int, MessageSchema]] = {}
        self._sequence: dict[int, int] = {}
        self._flush_period_ns = t_to_ns(flush_period_s)
        self._track_period_ns = t_to_ns(track_period_s)
        self._last_flush_ns: int | None = None
        self._last_ns = 0
        self._track: list[list[float]] = []
        self._track_start_ns: int | None = None
        self._track_count = 0
        self.message_count = 0
        try:
            self._writer.start()
            if metadata is not None:
                self._writer.add_metadata("windnav", {str(k): str(v) for k, v in metadata.items()})
        except BaseException:
            self._file.close()
            raise

    # -- context manager ------------------------------------------------------------------------

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """Whether the file has been finalised (or a close is pending)."""
        return self._closed or self._close_pending

    def close(self) -> None:
        """Flush the last chunk, write the summary and footer, close the file. Idempotent."""
        with self._lock, self._shield:
            if self._closed:
                return
            if self._busy:  # a signal handler interrupted a write: finish after it
                self._close_pending = True
                return
            self._finish()

    def _finish(self) -> None:
        self._closed = True
        try:
            if not self._broken:
                self._emit_track_segment(self._last_ns)
                self._writing(self._writer.finish)
            else:
                logger.error(
                    "%s: a write failed part-way; the file is left without its summary and "
                    "reads up to its last complete chunk",
                    self.file_path,
                )
        finally:
            self._file.close()
            logger.debug("closed %s (%d messages)", self.file_path, self.message_count)

    # -- writing --------------------------------------------------------------------------------

    def write(
        self,
        topic: str,
        t: float,
        message: Mapping[str, Any],
        schema: MessageSchema | None = None,
    ) -> None:
        """Write one JSON message on ``topic`` at autopilot time ``t`` [s].

        Topics of :data:`schemas.MCAP_TOPICS` know their schema; any other topic needs one.
        """
        self._emit([(topic, t_to_ns(t), message, schema)])

    def _emit(
        self,
        items: list[tuple[str, int, Mapping[str, Any], MessageSchema | None]],
        after: Callable[[], None] | None = None,
    ) -> None:
        with self._lock, self._shield:
            if self._closed or self._close_pending:
                if not self._warned_closed:
                    logger.warning("%s is closed: telemetry after close is dropped", self.file_path)
                    self._warned_closed = True
                return
            self._busy = True
            try:
                for topic, t_ns, message, schema in items:
                    self._add(topic, t_ns, message, schema)
                if after is not None:
                    after()
                self._maybe_flush()
            finally:
                self._busy = False
            if self._close_pending:
                self._finish()

    def _add(
        self, topic: str, t_ns: int, message: Mapping[str, Any], schema: MessageSchema | None
    ) -> None:
        cid = self._channel(topic, schema)
        data = schemas.encode(message)
        seq = self._sequence.get(cid, 0)
        self._sequence[cid] = seq + 1
        self._writing(
            self._writer.add_message,
            channel_id=cid,
            log_time=t_ns,
            data=data,
            publish_time=t_ns,
            sequence=seq,
        )
        self.message_count += 1
        self._last_ns = max(self._last_ns, t_ns)
        if self._last_flush_ns is None:
            self._last_flush_ns = t_ns

    def _writing(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Call into the mcap writer; if that fails part-way, its state is not trusted again."""
        if self._broken:
            raise RuntimeError(f"{self.file_path}: an earlier write failed part-way")
        try:
            return fn(*args, **kwargs)
        except BaseException:
            self._broken = True
            raise

    def _channel(self, topic: str, schema: MessageSchema | None) -> int:
        known = schemas.MCAP_TOPICS.get(topic)
        if schema is None:
            if known is None:
                raise ValueError(f"topic {topic!r} has no built-in schema: pass schema=")
            schema = known
        elif known is not None and known.name != schema.name:
            raise ValueError(f"topic {topic!r} carries {known.name}, not {schema.name}")
        entry = self._channels.get(topic)
        if entry is not None:
            if entry[1].name != schema.name:
                raise ValueError(f"topic {topic!r} already carries {entry[1].name}")
            return entry[0]
        sid = self._schema_ids.get(schema.name)
        if sid is None:
            sid = self._writing(
                self._writer.register_schema,
                name=schema.name,
                encoding="jsonschema",
                data=schema.data(),
            )
            self._schema_ids[schema.name] = sid
        cid = int(
            self._writing(
                self._writer.register_channel, topic=topic, message_encoding="json", schema_id=sid
            )
        )
        self._channels[topic] = (cid, schema)
        return cid

    def _maybe_flush(self) -> None:
        if self._last_flush_ns is not None and (
            self._last_ns - self._last_flush_ns >= self._flush_period_ns
        ):
            self._writing(self._writer.flush)
            self._last_flush_ns = self._last_ns

    def _emit_track_segment(self, t_ns: int) -> None:
        """Write the flown track since the last segment as one more line-strip entity."""
        if len(self._track) >= 2:
            update = schemas.line_strip_update(
                t_ns, f"track/{self._track_count}", self._track, color=(1.0, 0.2, 0.2, 1.0)
            )
            self._add("/track", t_ns, update, None)
            self._track_count += 1
            self._track = self._track[-1:]
        self._track_start_ns = t_ns

    # -- the telemetry sink ---------------------------------------------------------------------

    def state(self, s: VehicleState) -> None:
        """``/state`` and ``/tf`` (world -> base_link); every ``track_period_s`` a ``/track``."""
        t_ns = t_to_ns(s.t)
        msg = schemas.state_message(s)
        items: list[tuple[str, int, Mapping[str, Any], MessageSchema | None]] = [
            ("/state", t_ns, msg, None),
            ("/tf", t_ns, schemas.frame_transform_message(t_ns, s), None),
        ]
        p = list(msg["p_enu"])

        def track() -> None:
            self._track.append(p)
            if self._track_start_ns is None:
                self._track_start_ns = t_ns
            elif t_ns - self._track_start_ns >= self._track_period_ns:
                self._emit_track_segment(t_ns)

        self._emit(items, track)

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        """``/setpoint``: ``u = [phi_d, theta_d, psidot_d, T_d]``, ``thrust_cmd`` 0..1 (wire)."""
        self._emit([("/setpoint", t_to_ns(t), schemas.setpoint_message(t, u, thrust_cmd), None)])

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        """``/plan`` (windnav.Plan) and ``/plan/poses`` (PosesInFrame for the 3-D panel)."""
        t_ns = t_to_ns(t)
        msg = schemas.plan_message(t, positions, covariances)
        self._emit(
            [
                ("/plan", t_ns, msg, None),
                ("/plan/poses", t_ns, schemas.poses_in_frame_message(t_ns, positions), None),
            ]
        )

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        """``/gp``: disturbance-map mean and variance at N points (x, y) [m]."""
        self._emit([("/gp", t_to_ns(t), schemas.gp_message(t, points, mean, variance), None)])

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        """``/events`` (windnav.Event) and its mirror on ``/log`` (foxglove.Log)."""
        t_ns = t_to_ns(t)
        msg = schemas.event_message(t, text, level=level, kind=kind)
        self._emit(
            [
                ("/events", t_ns, msg, None),
                ("/log", t_ns, schemas.foxglove_log_message(t_ns, msg), None),
            ]
        )

    def path(self, points: ArrayLike, *, t: float | None = None, entity_id: str = "path") -> None:
        """``/path``: the reference path, points N x 3 ENU [m], as a line strip in 3-D.

        Logged at ``t`` [s] or, by default, at the latest log time so far.
        """
        t_ns = self._last_ns if t is None else t_to_ns(t)
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim == 2 and pts.shape[1] == 2:  # a 2-D path: at z = 0
            pts = np.column_stack([pts, np.zeros(len(pts))])
        update = schemas.line_strip_update(t_ns, entity_id, pts, color=(1.0, 0.6, 0.0, 1.0))
        self._emit([("/path", t_ns, update, None)])

    def truth(
        self,
        t: float,
        *,
        a_enu: ArrayLike | None = None,
        mass_added: float | None = None,
        wind_xy: ArrayLike | None = None,
    ) -> None:
        """``/truth``: simulation ground truth, the optional flight-log columns.

        ``a_enu`` true acceleration [m/s^2], ``mass_added`` [kg], ``wind_xy`` wind disturbance
        acceleration on v_x, v_y [m/s^2].
        """
        msg = schemas.truth_message(t, a_enu=a_enu, mass_added=mass_added, wind_xy=wind_xy)
        self._emit([("/truth", t_to_ns(t), msg, None)])
