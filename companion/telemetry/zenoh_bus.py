"""Live telemetry on zenoh: ``windnav/<vehicle>/{state,setpoint,plan,gp,events}``, JSON payloads.

Payloads are the windnav messages of :mod:`.schemas` (the same as in the MCAP file), published
with encoding ``application/json;<schema name>``. A :class:`TelemetryBus` opens no socket
until :meth:`TelemetryBus.open` (or ``with``); :class:`companion.telemetry.sink.MemorySink`
is the networking-free stand-in with the same methods.

Default: peer mode with zenoh's discovery (multicast scouting, listening on an ephemeral TCP
port). In containers and CI multicast often does not work: give explicit endpoints, e.g. the
publisher ``listen=("tcp/127.0.0.1:0",)`` and each subscriber ``connect=`` to the locator that
:meth:`TelemetryBus.locators` reports, with ``multicast_scouting=False``; or ``mode="client"``
and ``connect=("tcp/<router>:7447",)`` to go through a zenoh router.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import time
from collections.abc import Mapping
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, Self

import zenoh
from numpy.typing import ArrayLike

from companion.errors import CompanionError, UsageError
from companion.state import VehicleState
from companion.telemetry import schemas

logger = logging.getLogger(__name__)

KEY_PREFIX = "windnav"
_VEHICLE_RE = re.compile(r"^[A-Za-z0-9_.-]+$")


class BusError(CompanionError, RuntimeError):
    """The zenoh session could not be opened or used (bad endpoint, closed, not open)."""


@dataclass(frozen=True, slots=True)
class BusConfig:
    """Where the bus publishes.

    ``vehicle`` names the key space ``windnav/<vehicle>/...``; ``mode`` "peer" (default) or
    "client" (through a router); ``connect`` / ``listen`` zenoh endpoints such as
    ``tcp/127.0.0.1:7447`` (``listen`` empty: zenoh's default, ``tcp/[::]:0`` for a peer);
    ``multicast_scouting`` off for explicit endpoints only; ``admin_space`` on (read-only) lets
    :meth:`TelemetryBus.locators` report the ports actually bound.
    """

    vehicle: str = "uav0"
    mode: Literal["peer", "client"] = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = True
    admin_space: bool = True

    def __post_init__(self) -> None:
        if not _VEHICLE_RE.match(self.vehicle):
            raise UsageError(
                f"vehicle name {self.vehicle!r}: use letters, digits, '_', '-', '.' only"
            )
        if self.mode not in ("peer", "client"):
            raise UsageError(f"zenoh mode {self.mode!r}: use 'peer' or 'client'")
        for name in ("connect", "listen"):
            eps = getattr(self, name)
            if isinstance(eps, str) or not all(isinstance(e, str) and "/" in e for e in eps):
                raise UsageError(
                    f"{name}: expected a tuple of endpoints like tcp/host:port: {eps!r}"
                )

    def key(self, channel: str) -> str:
        """The key expression of a channel, ``windnav/<vehicle>/<channel>``."""
        return f"{KEY_PREFIX}/{self.vehicle}/{channel}"


def zenoh_config(cfg: BusConfig) -> zenoh.Config:
    """The zenoh session configuration for ``cfg``."""
    z = zenoh.Config()
    z.insert_json5("mode", json.dumps(cfg.mode))
    if cfg.connect:
        z.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    if cfg.listen:
        z.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    z.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    z.insert_json5("adminspace/enabled", json.dumps(cfg.admin_space))
    return z


def open_session(cfg: BusConfig) -> Any:
    """Open a zenoh session for ``cfg`` (a :class:`BusError` naming the endpoints if it fails)."""
    try:
        return zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as e:
        raise BusError(
            f"cannot open a zenoh {cfg.mode} session (connect={list(cfg.connect)}, "
            f"listen={list(cfg.listen)}): {e}"
        ) from e


class TelemetryBus:
    """Publishes the companion's telemetry on zenoh (a :class:`~.sink.TelemetrySink`).

    Construct (no I/O), then :meth:`open` or use ``with``. :meth:`close` is idempotent;
    messages after it are dropped with one warning, before :meth:`open` they are an error.
    Publishers use congestion control DROP (a slow subscriber never blocks the control loop),
    except ``events``, which BLOCK (rare and important).
    """

    def __init__(self, config: BusConfig | None = None) -> None:
        self.config = config if config is not None else BusConfig()
        self._session: Any = None
        self._publishers: dict[str, Any] = {}
        self._closed = False
        self._warned_closed = False

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        """Whether the session is open."""
        return self._session is not None

    def open(self) -> Self:
        """Open the zenoh session and declare one publisher per channel."""
        if self._session is not None:
            return self
        if self._closed:
            raise BusError("this TelemetryBus was closed; make a new one")
        session = open_session(self.config)
        try:
            for channel, schema in schemas.BUS_CHANNELS.items():
                cc = (
                    zenoh.CongestionControl.BLOCK
                    if channel == "events"
                    else zenoh.CongestionControl.DROP
                )
                self._publishers[channel] = session.declare_publisher(
                    self.config.key(channel),
                    encoding=zenoh.Encoding.APPLICATION_JSON.with_schema(schema.name),
                    congestion_control=cc,
                )
        except BaseException:
            session.close()
            self._publishers.clear()
            raise
        self._session = session
        logger.info(
            "zenoh %s session %s publishing %s",
            self.config.mode,
            session.zid(),
            self.config.key("*"),
        )
        return self

    def close(self) -> None:
        """Undeclare the publishers and close the session. Idempotent."""
        self._closed = True
        session, self._session = self._session, None
        publishers = list(self._publishers.values())
        self._publishers.clear()
        if session is None:
            return
        for p in publishers:
            with contextlib.suppress(zenoh.ZError):  # already gone with the session
                p.undeclare()
        session.close()

    def locators(self, timeout_s: float = 2.0) -> list[str]:
        """The endpoints this session listens on, ports resolved (e.g. after ``tcp/...:0``).

        Needs ``admin_space``; empty for a client.
        """
        session = self._require_open()
        if not self.config.admin_space:
            raise BusError("locators() needs BusConfig(admin_space=True)")
        key = f"@/{session.zid()}/{self.config.mode}"
        for reply in session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                info = json.loads(reply.ok.payload.to_bytes())
                return [str(x) for x in info.get("locators", [])]
        return []

    def wait_for_subscribers(self, channel: str = "state", timeout_s: float = 5.0) -> bool:
        """Wait until some subscriber matches ``channel`` (True) or ``timeout_s`` passes (False)."""
        self._require_open()
        pub = self._publisher(channel)
        deadline = time.monotonic() + timeout_s
        while not pub.matching_status.matching:  # a MatchingStatus, whatever the stub says
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    # -- publishing -----------------------------------------------------------------------------

    def _require_open(self) -> Any:
        if self._session is None:
            if self._closed:
                raise BusError("TelemetryBus is closed")
            raise BusError("TelemetryBus is not open: call open() or use it in a with block")
        return self._session

    def _publisher(self, channel: str) -> Any:
        try:
            return self._publishers[channel]
        except KeyError:
            raise BusError(
                f"unknown channel {channel!r}; channels: {', '.join(schemas.BUS_CHANNELS)}"
            ) from None

    def publish(self, channel: str, message: Mapping[str, Any]) -> None:
        """Publish one JSON message on ``windnav/<vehicle>/<channel>``."""
        if self._session is None and self._closed:
            if not self._warned_closed:
                logger.warning("TelemetryBus is closed: telemetry after close is dropped")
                self._warned_closed = True
            return
        self._require_open()
        self._publisher(channel).put(schemas.encode(message))

    def state(self, s: VehicleState) -> None:
        """``.../state``: a :class:`VehicleState` as ``windnav.State``."""
        self.publish("state", schemas.state_message(s))

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        """``.../setpoint``: ``u = [phi_d, theta_d, psidot_d, T_d]``, thrust_cmd 0..1 (wire)."""
        self.publish("setpoint", schemas.setpoint_message(t, u, thrust_cmd))

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        """``.../plan``: predicted positions N x 3 [m], optional covariances N x d x d [m^2]."""
        self.publish("plan", schemas.plan_message(t, positions, covariances))

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        """``.../gp``: disturbance-map prediction at N points (x, y) [m]."""
        self.publish("gp", schemas.gp_message(t, points, mean, variance))

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        """``.../events``: a text event."""
        self.publish("events", schemas.event_message(t, text, level=level, kind=kind))
