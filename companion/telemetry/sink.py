"""The telemetry sink protocol shared by the MCAP recorder, the zenoh bus and test fakes.

The flight loop holds one :class:`TelemetrySink`; the CLI composes the real ones with
:class:`TeeSink`. :class:`MemorySink` keeps the messages in a list (a small fake for tests);
:class:`NullSink` drops them unencoded (a flight that neither records nor publishes, such as a
campaign lap: encoding every message costs about a tenth of a lap's CPU time).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from numpy.typing import ArrayLike

from companion.state import VehicleState
from companion.telemetry import schemas


@runtime_checkable
class TelemetrySink(Protocol):
    """Where the companion's telemetry goes. Times ``t`` are autopilot time [s]."""

    def state(self, s: VehicleState) -> None:
        """A vehicle state (``windnav.State``)."""

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        """A setpoint ``u = [phi_d, theta_d, psidot_d, T_d]`` and its wire thrust 0..1."""

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        """Predicted positions N x 3 ENU [m], optional covariances N x d x d [m^2]."""

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        """Disturbance-map prediction at N points (x, y) [m]: mean, variance of (d_vx, d_vy)."""

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        """A text event (mode change, failsafe, fallback, ...)."""

    def close(self) -> None:
        """Finish; idempotent. Later messages are dropped."""


class MemorySink:
    """A :class:`TelemetrySink` that appends ``(channel, message)`` to :attr:`messages`.

    Channels are the zenoh ones (``state``, ``setpoint``, ``plan``, ``gp``, ``events``);
    messages are the JSON objects of :mod:`companion.telemetry.schemas`, round-tripped through
    the JSON encoding so that what a test sees is what a subscriber would see.
    """

    def __init__(self) -> None:
        self.messages: list[tuple[str, dict[str, Any]]] = []
        self.closed = False

    def _put(self, channel: str, message: dict[str, Any]) -> None:
        if not self.closed:
            self.messages.append((channel, schemas.decode(schemas.encode(message))))

    def of(self, channel: str) -> list[dict[str, Any]]:
        """The messages of one channel, in order."""
        return [m for c, m in self.messages if c == channel]

    def state(self, s: VehicleState) -> None:
        self._put("state", schemas.state_message(s))

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        self._put("setpoint", schemas.setpoint_message(t, u, thrust_cmd))

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        self._put("plan", schemas.plan_message(t, positions, covariances))

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        self._put("gp", schemas.gp_message(t, points, mean, variance))

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        self._put("events", schemas.event_message(t, text, level=level, kind=kind))

    def close(self) -> None:
        self.closed = True


class NullSink:
    """A :class:`TelemetrySink` that drops every message without encoding it."""

    def state(self, s: VehicleState) -> None:
        del s

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        del t, u, thrust_cmd

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        del t, positions, covariances

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        del t, points, mean, variance

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        del t, text, level, kind

    def close(self) -> None:
        """Nothing to finish."""


class TeeSink:
    """Sends every message to each of ``sinks`` in order (e.g. the recorder and the bus)."""

    def __init__(self, *sinks: TelemetrySink) -> None:
        self.sinks = sinks

    def state(self, s: VehicleState) -> None:
        for k in self.sinks:
            k.state(s)

    def setpoint(self, t: float, u: ArrayLike, thrust_cmd: float) -> None:
        for k in self.sinks:
            k.setpoint(t, u, thrust_cmd)

    def plan(self, t: float, positions: ArrayLike, covariances: ArrayLike | None = None) -> None:
        for k in self.sinks:
            k.plan(t, positions, covariances)

    def gp(self, t: float, points: ArrayLike, mean: ArrayLike, variance: ArrayLike) -> None:
        for k in self.sinks:
            k.gp(t, points, mean, variance)

    def event(self, t: float, text: str, *, level: str = "info", kind: str = "") -> None:
        for k in self.sinks:
            k.event(t, text, level=level, kind=kind)

    def close(self) -> None:
        """Close every sink, even if one fails (the first error is re-raised)."""
        error: BaseException | None = None
        for k in self.sinks:
            try:
                k.close()
            except Exception as e:
                error = error or e
        if error is not None:
            raise error
