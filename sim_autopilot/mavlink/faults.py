"""Link-fault injection for the emulator's UDP transport: loss, duplication, reordering, delay.

Faults act on whole datagrams, inside the emulator, in both directions: ``RX`` (a client to
the emulator, applied after ``recvfrom``) and ``TX`` (the emulator to a client, applied before
``sendto``). Per datagram, in this order:

1. loss: dropped with probability ``loss``;
2. duplication: delivered twice with probability ``duplicate`` (the copy right after it);
3. reordering: with probability ``reorder`` held back until the next datagram of the same
   direction has passed (it is then delivered right after that one), or at most ``hold_s``;
   one datagram is held at a time;
4. delay: delivered ``delay_s`` later (a constant latency; first in, first out).

Times are the emulator's clock [s]: simulated time, which follows the wall clock in real-time
mode. Steps 3 and 4 apply only to datagrams the caller calls ``deferrable``; the others may be
lost or duplicated but go out at once. In real time every datagram is deferrable. In lockstep,
simulated time stands still while a step is open (the emulator waits for the answer), so what
is exchanged in that instant (the TIMESYNC handshake, commands and their acknowledgements,
parameters) is not deferrable, or it would wait for a clock that waits for it; deferrable are
the data that flow while time runs: the telemetry the emulator sends between steps and the
setpoints, which then act ``delay_s`` of simulated time after they were sent, as a real link's
latency would make them (see ``sim_autopilot.runtime``).

Randomness is counter-based, so that a run is reproducible: the draws for a datagram are a
keyed hash (BLAKE2b, key from the injected generator) of its direction, its message id, its
instance and how many datagrams of that id and instance went that way before. The instance
is the step a TIMESYNC belongs to (its ``ts1``) and the ``confirmation`` count of a
COMMAND_LONG; 0 for everything else. Datagrams sent because of wall-clock timeouts (re-sent
lockstep requests, the streams repeated while a lockstep run has not started, the
acknowledgement of a re-transmitted command) draw from a separate domain (``resend=True``).
So extra heartbeats, re-sent requests, a second answer to a step (a slow client answering a
re-sent request it crossed) or a command retry shift no other message's fault pattern: with the
same seed a lockstep run with faults is repeatable unless a wall-clock timeout changes what
happens in simulated time (a command retried after its acknowledgement was lost lands at a
simulated time that depends on the machine's speed).
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sim_autopilot.errors import SimAutopilotError

RX = 0  # client -> emulator
TX = 1  # emulator -> client
DIRECTIONS = {RX: "rx", TX: "tx"}
MSG_ID_TIMESYNC = 111
MSG_ID_SET_ATTITUDE_TARGET = 82
MSG_ID_COMMAND_LONG = 76
_MAX_FAMILIES = 4096  # instance counters kept (a late answer to an older step is drawn anew)
_MAX_PROBABILITY = 0.9  # above this nothing gets through and lockstep cannot progress

Address = tuple[str, int]
Datagram = tuple[bytes, Address]


class FaultConfigError(SimAutopilotError, ValueError):
    """A link-fault parameter is out of range; the message names it, its value and the range."""


@dataclass(frozen=True, slots=True)
class LinkFaults:
    """What the link does to datagrams (probabilities per datagram, times in seconds)."""

    loss: float = 0.0  # probability a datagram is dropped, [0, 0.9]
    duplicate: float = 0.0  # probability it is delivered twice, [0, 0.9]
    reorder: float = 0.0  # probability it is held back behind the next one, [0, 0.9]
    delay_s: float = 0.0  # constant latency [s of emulator time], [0, 10]
    hold_s: float = 0.1  # longest a reordered datagram waits for a successor [s], (0, 10]

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= _MAX_PROBABILITY):
                raise FaultConfigError(
                    f"link fault {name} = {value!r}: allowed range is [0, {_MAX_PROBABILITY}]"
                )
        if not (math.isfinite(self.delay_s) and 0.0 <= self.delay_s <= 10.0):
            raise FaultConfigError(f"link delay = {self.delay_s!r} s: allowed range is [0, 10] s")
        if not (math.isfinite(self.hold_s) and 0.0 < self.hold_s <= 10.0):
            raise FaultConfigError(f"link hold = {self.hold_s!r} s: allowed range is (0, 10] s")

    @property
    def active(self) -> bool:
        """True when any fault is switched on."""
        return bool(self.loss or self.duplicate or self.reorder or self.delay_s)


def _frame(data: bytes) -> tuple[int, bytes]:
    """The message id and payload of a datagram starting with a v2 or v1 frame (v2's truncated
    trailing zeros not restored), or (-1, b"") for anything else. Only a peek at the header:
    the frame is not checked."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | (data[8] << 8) | (data[9] << 16), data[10 : 10 + data[1]]
    if len(data) >= 6 and data[0] == 0xFE:
        return data[5], data[6 : 6 + data[1]]
    return -1, b""


def message_id(data: bytes) -> int:
    """The MAVLink message id a datagram starts with (v2 or v1 frame), or -1 for anything else.

    Only a peek at the header: the frame is not checked.
    """
    return _frame(data)[0]


def instance(data: bytes, msg_id: int) -> int:
    """Which occurrence family a datagram belongs to for the fault draws: a TIMESYNC's ``ts1``
    (the lockstep step it requests or answers), a COMMAND_LONG's ``confirmation`` (0 on the
    first transmission, counting the retries), 0 for anything else."""
    if msg_id == MSG_ID_TIMESYNC:
        payload = _frame(data)[1].ljust(16, b"\x00")
        return int(struct.unpack_from("<q", payload, 8)[0])  # fields: tc1, ts1 (int64)
    if msg_id == MSG_ID_COMMAND_LONG:
        payload = _frame(data)[1].ljust(33, b"\x00")
        return payload[32]  # after param1..7, command, target_system, target_component
    return 0


def is_setpoint(data: bytes) -> bool:
    """True for a datagram starting with a SET_ATTITUDE_TARGET frame."""
    return message_id(data) == MSG_ID_SET_ATTITUDE_TARGET


@dataclass
class FaultStats:
    """What the injector did, per direction name (``rx``, ``tx``)."""

    passed: dict[str, int] = field(default_factory=lambda: {"rx": 0, "tx": 0})
    dropped: dict[str, int] = field(default_factory=lambda: {"rx": 0, "tx": 0})
    duplicated: dict[str, int] = field(default_factory=lambda: {"rx": 0, "tx": 0})
    reordered: dict[str, int] = field(default_factory=lambda: {"rx": 0, "tx": 0})
    delayed: dict[str, int] = field(default_factory=lambda: {"rx": 0, "tx": 0})

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {
            "passed": dict(self.passed),
            "dropped": dict(self.dropped),
            "duplicated": dict(self.duplicated),
            "reordered": dict(self.reordered),
            "delayed": dict(self.delayed),
        }


@dataclass
class _Held:
    datagram: Datagram
    copies: int
    release_at: float  # emulator time [s]


class FaultInjector:
    """Applies :class:`LinkFaults` to datagrams; see the module docstring for the rules.

    ``rng`` only seeds the counter-based draws (its first 32 bytes are the hash key).
    """

    def __init__(self, faults: LinkFaults, rng: np.random.Generator) -> None:
        self.faults = faults
        self._key = rng.bytes(32)
        self._counts: dict[tuple[int, bool, int, int], int] = {}
        self._families: deque[tuple[int, bool, int, int]] = deque()
        self._held: dict[int, _Held | None] = {RX: None, TX: None}
        self._delayed: dict[int, deque[tuple[float, Datagram]]] = {RX: deque(), TX: deque()}
        self.stats = FaultStats()

    def _draws(
        self, direction: int, resend: bool, msg_id: int, family: int
    ) -> tuple[float, float, float]:
        """Three uniforms in [0, 1) for the next datagram of (direction, domain, message id,
        instance ``family``)."""
        counter_key = (direction, resend, msg_id, family)
        n = self._counts.get(counter_key, 0)
        self._counts[counter_key] = n + 1
        if family and n == 0:  # one counter per step: forget the oldest ones
            self._families.append(counter_key)
            if len(self._families) > _MAX_FAMILIES:
                del self._counts[self._families.popleft()]
        digest = hashlib.blake2b(
            struct.pack("<B?qqQ", direction, resend, msg_id, family, n),
            key=self._key,
            digest_size=24,
        ).digest()
        a, b, c = struct.unpack("<QQQ", digest)
        scale = 2.0**-64
        return a * scale, b * scale, c * scale

    def process(
        self,
        direction: int,
        data: bytes,
        address: Address,
        now: float,
        resend: bool = False,
        deferrable: bool = True,
    ) -> list[Datagram]:
        """Pass one datagram through the link at emulator time ``now`` [s]; returns what is
        delivered at once, in order (possibly nothing, or a held datagram released by it).

        ``resend``: the datagram repeats an earlier one because of a wall-clock timeout (its
        draws come from a domain of their own). ``deferrable``: it may be held or delayed."""
        f = self.faults
        name = DIRECTIONS[direction]
        msg_id = message_id(data)
        u_loss, u_dup, u_reorder = self._draws(direction, resend, msg_id, instance(data, msg_id))
        if u_loss < f.loss:
            self.stats.dropped[name] += 1
            return []
        copies = 2 if u_dup < f.duplicate else 1
        if copies == 2:
            self.stats.duplicated[name] += 1
        exempt = not deferrable
        held = self._held[direction]
        if not exempt and held is None and u_reorder < f.reorder:
            self._held[direction] = _Held((data, address), copies, now + f.hold_s)
            self.stats.reordered[name] += 1
            return []
        now_out = self._delay(direction, [(data, address)] * copies, now, exempt)
        if held is not None:
            self._held[direction] = None
            now_out += self._delay(direction, [held.datagram] * held.copies, now, False)
        return now_out

    def _delay(
        self, direction: int, datagrams: list[Datagram], now: float, exempt: bool
    ) -> list[Datagram]:
        """What of ``datagrams`` goes out at once; the rest waits ``delay_s`` in the queue."""
        name = DIRECTIONS[direction]
        if exempt or self.faults.delay_s <= 0.0:
            self.stats.passed[name] += len(datagrams)
            return list(datagrams)
        queue = self._delayed[direction]
        for datagram in datagrams:
            queue.append((now + self.faults.delay_s, datagram))
        self.stats.delayed[name] += len(datagrams)
        return []

    def due(self, direction: int, now: float) -> list[Datagram]:
        """Datagrams whose delay or hold has run out by emulator time ``now`` [s], in order."""
        out: list[Datagram] = []
        held = self._held[direction]
        if held is not None and now >= held.release_at:
            self._held[direction] = None
            out += self._delay(direction, [held.datagram] * held.copies, now, False)
        queue = self._delayed[direction]
        released = 0
        while queue and queue[0][0] <= now:
            out.append(queue.popleft()[1])
            released += 1
        self.stats.passed[DIRECTIONS[direction]] += released
        return out

    def pending(self, direction: int) -> int:
        """How many datagrams wait (held or delayed) in ``direction``."""
        held = self._held[direction]
        return len(self._delayed[direction]) + (held.copies if held is not None else 0)
