"""UDP transport of the emulator: one socket, many clients, a MAVLink parser per client.

Replies go to the address each client spoke from; streams go to every client that has sent an
accepted frame, however long ago (PX4 keeps streaming to a silent ground station); only when
``MAX_CLIENTS`` are known are those silent for ``CLIENT_EXPIRY_S`` forgotten. Each client has
its own MAVLink sequence counter, so that none of them counts the others' packets as lost.
Each datagram is parsed on its own: a truncated frame at its end is dropped, never joined to
the next one. Nothing that arrives raises: a frame that fails (garbage, bad CRC, wrong length,
unknown message id, bad incompat flags, and with signing on: unsigned, badly signed, replayed
or stale, see :mod:`.signing`) is dropped and counted by reason, per client and in total
(:data:`REJECT_REASONS` plus the server's value checks).

Optional link faults (:mod:`.faults`) act on datagrams in both directions, on the emulator's
clock (``set_clock``): received datagrams pass through them before parsing, sent ones before
``sendto``; delayed ones come out of :meth:`UdpTransport.poll` / :meth:`poll_due` (received)
and :meth:`flush_due` (sent) once their time has come.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from urllib.parse import urlparse

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.errors import SimAutopilotError
from sim_autopilot.mavlink.faults import RX, TX, FaultInjector
from sim_autopilot.mavlink.signing import Signing

log = logging.getLogger(__name__)

CLIENT_EXPIRY_S = 10.0
MAX_CLIENTS = 64  # beyond this, clients silent for CLIENT_EXPIRY_S are forgotten
Address = tuple[str, int]

# Rejection reasons of the parser (the server adds value checks, signing adds its own)
GARBAGE = "bad prefix (garbage)"
BAD_CRC = "bad CRC"
BAD_LENGTH = "bad length"
BAD_FLAGS = "bad incompat flags"
UNDECODABLE = "undecodable payload"
TRUNCATED = "truncated frame"
UNKNOWN_ID = "unknown message id"
MALFORMED = "malformed"
REJECT_REASONS = (GARBAGE, BAD_CRC, BAD_LENGTH, BAD_FLAGS, UNDECODABLE, TRUNCATED, UNKNOWN_ID)
_BAD_DATA_REASONS = (
    ("Bad prefix", GARBAGE),
    ("invalid MAVLink prefix", GARBAGE),
    ("invalid MAVLink CRC", BAD_CRC),
    ("invalid MAVLink message length", BAD_LENGTH),
    ("invalid incompat_flags", BAD_FLAGS),
    ("Unable to unpack", UNDECODABLE),
    ("Bad message of type", UNDECODABLE),
    ("Unable to instantiate", UNDECODABLE),
)


def classify_bad_data(reason: str) -> str:
    """One of a few fixed rejection reasons for pymavlink's free-text BAD_DATA reason."""
    for prefix, name in _BAD_DATA_REASONS:
        if reason.startswith(prefix):
            return name
    return MALFORMED


class EndpointError(SimAutopilotError, ValueError):
    """A malformed endpoint URL."""


def parse_endpoint(url: str) -> tuple[str, str, int]:
    """Split ``udpin://host:port`` / ``udpout://host:port`` into (scheme, host, port)."""
    parsed = urlparse(url)
    if parsed.scheme not in ("udpin", "udpout") or parsed.hostname is None:
        raise EndpointError(f"endpoint {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT")
    try:
        port = parsed.port
    except ValueError:
        raise EndpointError(f"endpoint {url!r}: port must be 0..65535") from None
    if port is None:
        raise EndpointError(f"endpoint {url!r}: missing port")
    return parsed.scheme, parsed.hostname, port


@dataclass
class Client:
    """A peer we have heard from: its parser, identity and counters (frames, datagrams)."""

    address: Address
    parser: mavlink.MAVLink
    last_seen: float
    system: int = 0
    component: int = 0
    rejected: int = 0
    received: int = 0
    datagrams: int = 0
    seq: int = 0  # the next MAVLink sequence number sent to it
    by_reason: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict[str, object]:
        """The counters as plain data (for ``--stats-json``)."""
        return {
            "address": f"{self.address[0]}:{self.address[1]}",
            "system": self.system,
            "component": self.component,
            "datagrams": self.datagrams,
            "received": self.received,
            "rejected": self.rejected,
            "by_reason": dict(sorted(self.by_reason.items())),
        }


@dataclass
class TransportStats:
    """Counters over the life of the transport: datagrams read, frames accepted (received)
    and rejected (by reason), datagrams sent."""

    datagrams: int = 0
    received: int = 0
    rejected: int = 0
    sent: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)


def _new_parser(system_id: int) -> mavlink.MAVLink:
    parser = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
    parser.robust_parsing = True
    return parser


def _drop_partial_frame(parser: mavlink.MAVLink) -> bool:
    """Forget bytes a datagram left unparsed; True when there were any.

    Over UDP every datagram carries whole frames, so a tail that does not complete a frame is a
    truncated or garbage frame. Kept, it would swallow the start of the client's next datagram
    (e.g. its lockstep TIMESYNC answer).
    """
    if parser.buf_len() == 0:
        return False
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    return True


class UdpTransport:
    """The emulator's socket. ``open()`` binds it; nothing happens in the constructor.

    ``faults`` (optional) injects link faults, ``signing`` (optional) signs what is sent and
    checks what arrives; ``system_id`` is the MAVLink system everything is sent from (PX4
    instance N is system N + 1).
    """

    def __init__(
        self,
        url: str,
        faults: FaultInjector | None = None,
        signing: Signing | None = None,
        system_id: int = 1,
    ) -> None:
        if not 1 <= system_id <= 254:
            raise EndpointError(f"system id {system_id}: allowed range is 1..254")
        self.scheme, self.host, self.port = parse_endpoint(url)
        self.system_id = system_id
        self._sock: socket.socket | None = None
        self.clients: dict[Address, Client] = {}
        self.stats = TransportStats()
        self.faults = faults
        self.signing = signing
        self._fixed_peer: Address | None = None
        self.encoder = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=1)
        if signing is not None:
            signing.attach(self.encoder)
        self._clock: Callable[[], float] = time.monotonic
        self._deferrable: Callable[[int, bytes], bool] = lambda direction, data: True
        self._rx: deque[tuple[bytes, Address]] = deque()  # arrived, not parsed yet
        self._warned: set[tuple[Address, str]] = set()

    def set_clock(
        self,
        clock: Callable[[], float],
        deferrable: Callable[[int, bytes], bool] | None = None,
    ) -> None:
        """The clock [s] link faults run on (the emulator's simulated time) and which datagrams
        they may hold or delay (``deferrable(direction, data)``; default: all)."""
        self._clock = clock
        if deferrable is not None:
            self._deferrable = deferrable

    def open(self) -> int:
        """Bind (udpin) or aim at the peer (udpout); returns the local port."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            if self.scheme == "udpin":
                sock.bind((self.host, self.port))
            else:
                sock.bind(("0.0.0.0", 0))
                self._fixed_peer = (socket.gethostbyname(self.host), self.port)
                self._client(self._fixed_peer)
        except OSError as exc:  # port in use, unknown host
            sock.close()
            raise EndpointError(f"{self.scheme}://{self.host}:{self.port}: {exc}") from None
        sock.setblocking(False)
        self._sock = sock
        port: int = sock.getsockname()[1]
        return port

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _client(self, address: Address) -> Client:
        client = self.clients.get(address)
        if client is None:
            if len(self.clients) >= MAX_CLIENTS:
                self._forget_silent_clients()
            client = Client(address, _new_parser(self.system_id), time.monotonic())
            self.clients[address] = client
            log.info("client %s:%d connected", *address)
        return client

    def _forget_silent_clients(self) -> None:
        now = time.monotonic()
        for address, c in list(self.clients.items()):
            if address != self._fixed_peer and now - c.last_seen >= CLIENT_EXPIRY_S:
                del self.clients[address]

    # --- receiving ----------------------------------------------------------------------

    def poll(
        self, timeout: float, stop: Callable[[], bool] | None = None
    ) -> Iterator[tuple[Client, mavlink.MAVLink_message]]:
        """Wait up to ``timeout`` [s wall] for datagrams; yield the messages they carry.

        ``stop`` is asked before each further datagram: once true, the rest stays queued (in
        the socket or behind the link faults) for the next poll (lockstep: what a client sent
        after its step answer belongs to the next step, whatever the wall-clock race).
        """
        sock = self._sock
        if sock is None:
            return
        self._release_due()
        if not self._rx:
            ready, _, _ = select.select([sock], [], [], max(0.0, timeout))
            if not ready:
                return
        while stop is None or not stop():
            if self._rx:
                data, address = self._rx.popleft()
                yield from self._datagram(data, address)
                continue
            try:
                data, raw_address = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:  # e.g. ICMP port unreachable surfaced on Linux
                log.debug("recv error: %s", exc)
                continue
            address = (raw_address[0], raw_address[1])
            if self.faults is None:
                self._rx.append((data, address))
            else:
                self._rx.extend(
                    self.faults.process(
                        RX, data, address, self._clock(), deferrable=self._deferrable(RX, data)
                    )
                )

    def poll_due(
        self, stop: Callable[[], bool] | None = None
    ) -> Iterator[tuple[Client, mavlink.MAVLink_message]]:
        """The messages of datagrams that have arrived by now behind the link faults (delayed
        or held ones whose time has come), without reading the socket."""
        self._release_due()
        while self._rx and (stop is None or not stop()):
            data, address = self._rx.popleft()
            yield from self._datagram(data, address)

    def _release_due(self) -> None:
        if self.faults is not None:
            self._rx.extend(self.faults.due(RX, self._clock()))

    def _datagram(
        self, data: bytes, address: Address
    ) -> Iterator[tuple[Client, mavlink.MAVLink_message]]:
        client = self._client(address)
        client.last_seen = time.monotonic()
        client.datagrams += 1
        self.stats.datagrams += 1
        yield from self._parse(client, data)

    def _parse(
        self, client: Client, data: bytes
    ) -> Iterator[tuple[Client, mavlink.MAVLink_message]]:
        try:
            messages = client.parser.parse_buffer(data) or []
        except Exception as exc:  # robust parsing returns BAD_DATA; anything else lands here
            self.reject(client, f"parser error: {type(exc).__name__}")
            client.parser = _new_parser(self.system_id)
            return
        if _drop_partial_frame(client.parser):
            self.reject(client, TRUNCATED)
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.reject(client, classify_bad_data(str(getattr(msg, "reason", ""))))
                continue
            if kind.startswith("UNKNOWN_"):  # not in the dialect: its CRC cannot be checked
                self.reject(client, UNKNOWN_ID)
                continue
            if self.signing is not None:
                reason = self.signing.check(msg, client.address)
                if reason is not None:
                    self.reject(client, reason, kind)
                    continue
            client.received += 1
            self.stats.received += 1
            client.system, client.component = msg.get_srcSystem(), msg.get_srcComponent()
            yield client, msg

    def reject(self, client: Client, reason: str, what: str = "") -> None:
        """Count a frame from ``client`` dropped for ``reason`` (also the server's checks)."""
        client.rejected += 1
        client.by_reason[reason] = client.by_reason.get(reason, 0) + 1
        self.stats.rejected += 1
        self.stats.by_reason[reason] = self.stats.by_reason.get(reason, 0) + 1
        key = (client.address, reason)
        if key not in self._warned and len(self._warned) < 1000:
            self._warned.add(key)
            log.warning(
                "rejected %s from %s:%d: %s (further ones are only counted)",
                what or "a frame",
                *client.address,
                reason,
            )

    # --- sending ------------------------------------------------------------------------

    def active_clients(self) -> list[Client]:
        """Clients that have sent an accepted frame (and a fixed udpout peer, always): a sender
        of garbage or of unsigned frames only gets no streams."""
        return [c for a, c in self.clients.items() if a == self._fixed_peer or c.received > 0]

    def send(
        self, msg: mavlink.MAVLink_message, to: Address | None = None, resend: bool = False
    ) -> None:
        """Encode ``msg`` (signed when signing is on) with each target's sequence number and
        send it to ``to``, or to every active client. ``resend``: a repetition caused by a
        wall-clock timeout (link faults draw its fate from a separate domain, see
        :mod:`.faults`)."""
        if self._sock is None:
            return
        targets = [to] if to is not None else [c.address for c in self.active_clients()]
        for address in targets:
            client = self.clients.get(address)
            self.encoder.seq = client.seq if client is not None else 0
            if self.signing is not None:
                self.signing.before_send()
            data = msg.pack(self.encoder)
            if client is not None:
                client.seq = (client.seq + 1) % 256
            if self.faults is None:
                self._sendto(data, address)
            else:
                deferrable = self._deferrable(TX, data)
                for datagram, target in self.faults.process(
                    TX, data, address, self._clock(), resend, deferrable
                ):
                    self._sendto(datagram, target)

    def flush_due(self) -> None:
        """Send the datagrams the link faults held or delayed whose time has come."""
        if self.faults is not None:
            for datagram, target in self.faults.due(TX, self._clock()):
                self._sendto(datagram, target)

    def _sendto(self, data: bytes, address: Address) -> None:
        if self._sock is None:
            return
        try:
            self._sock.sendto(data, address)
            self.stats.sent += 1
        except OSError as exc:
            log.debug("send to %s failed: %s", address, exc)

    def on_each_client(self, fn: Callable[[Client], None]) -> None:
        """Call ``fn`` for every active client."""
        for client in self.active_clients():
            fn(client)

    def summary(self) -> dict[str, object]:
        """Every counter as plain data (for ``--stats-json``; never the signing key)."""
        out: dict[str, object] = {
            "datagrams_received": self.stats.datagrams,
            "frames_accepted": self.stats.received,
            "frames_rejected": self.stats.rejected,
            "rejected_by_reason": dict(sorted(self.stats.by_reason.items())),
            "datagrams_sent": self.stats.sent,
            "clients": [c.summary() for c in self.clients.values()],
        }
        if self.faults is not None:
            out["link_faults"] = self.faults.stats.as_dict()
        if self.signing is not None:
            st = self.signing.stats
            out["signing"] = {
                "accepted_signed": st.accepted_signed,
                "accepted_unsigned": st.accepted_unsigned,
                "rejected": dict(st.rejected),
            }
        return out
