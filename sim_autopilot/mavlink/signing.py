"""MAVLink 2 message signing on the emulator's side: the key file, the checks, the policy.

The rules (mavlink.io, "Message Signing"): a signed frame has incompat flag 0x01 and 13 more
bytes, ``link id`` (1 byte), ``timestamp`` (48 bits, 10 us units since 2015-01-01 GMT) and
``signature`` = the first 6 bytes of SHA-256(secret key + the frame up to and including the
timestamp). Timestamps are monotonic per stream ``(system, component, link id)``.

What the emulator does with a key (``--signing-key FILE``):

- It signs every frame it sends (link id :data:`EMULATOR_LINK_ID`). Its own timestamp starts at
  the wall clock, goes up by one per frame sent, never falls behind the wall clock and is raised
  to the timestamp of every accepted frame (the spec's rules for a system with a clock).
- It accepts a frame that arrives only if it is correctly signed and its timestamp is strictly
  newer than the last accepted one of the same stream, or, for a stream it has not seen yet,
  not more than one minute (6,000,000 units) behind the emulator's own timestamp. Otherwise
  the frame is rejected and counted by reason (:data:`UNSIGNED`, :data:`BAD_SIGNATURE`,
  :data:`REPLAYED`, :data:`TOO_OLD`). A badly signed frame never moves a stream's timestamp
  (so a forged frame with a far-future timestamp cannot lock out the real sender).
- The one-minute rule is the spec's rule for a new stream, as the MAVLink C library and
  pymavlink apply it: a sender's timestamp starts near the wall clock and then only counts its
  frames (one per frame, 10 us), so after a minute of flight a conforming sender is that far
  behind the clock; once a stream is known, strictly increasing is what protects it (a replay
  of an old frame is never newer than the last one accepted).
- Unsigned frames are accepted only from clients named in an :class:`UnsignedPolicy`
  (``--allow-unsigned HOST:PORT``, ``--allow-unsigned-sysid N``), e.g. MAVSDK, which cannot
  sign, and RADIO_STATUS from anyone (the spec's suggestion for telemetry radios). An allowed
  client that sends a signed frame must sign it correctly. Note that a system id is claimed by
  the sender itself: allowing a system id trusts everyone who can reach the port; allowing an
  address trusts that UDP source (loopback or a trusted network only).

The key is a secret: it is never logged, never part of a ``repr`` and never sent (SETUP_SIGNING
is not handled: the key comes only from the file).
"""

from __future__ import annotations

import hashlib
import hmac
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from sim_autopilot.errors import SimAutopilotError

EPOCH_2015_S = 1_420_070_400  # 2015-01-01 00:00:00 UTC in Unix time [s]
TICKS_PER_S = 100_000  # signing timestamps count 10 us
ONE_MINUTE = 60 * TICKS_PER_S
EMULATOR_LINK_ID = 0
SIGNATURE_LEN = 13  # link id (1) + timestamp (6) + signature (6)

UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad signature"
REPLAYED = "replayed timestamp"
TOO_OLD = "timestamp more than 1 min old"
REASONS = (UNSIGNED, BAD_SIGNATURE, REPLAYED, TOO_OLD)
ALWAYS_UNSIGNED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})

Address = tuple[str, int]
Stream = tuple[int, int, int]  # (system, component, link id)


class SigningKeyError(SimAutopilotError, ValueError):
    """A signing key file is malformed or readable by others (the message never shows the key)."""


def load_signing_key(path: Path) -> bytes:
    """Read a 32-byte signing key stored as 64 hex characters (surrounding whitespace allowed).

    Refuses a file that its group or others may read or write (the key is a secret, ``chmod
    600``), a missing file and anything but 64 hex characters.
    """
    try:
        mode = path.stat().st_mode
    except OSError as exc:
        raise SigningKeyError(f"{path}: cannot read the signing key ({exc.strerror})") from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(f"{path}: readable by others (mode {oct(mode & 0o777)}); chmod 600")
    try:
        text = path.read_text(encoding="ascii").strip()
        key = bytes.fromhex(text) if len(text) == 64 else b""
    except (OSError, UnicodeDecodeError, ValueError):
        key = b""
    if len(key) != 32:
        raise SigningKeyError(f"{path}: expected 64 hex characters (a 32-byte key)")
    return key


def timestamp_from_unix(unix_s: float) -> int:
    """A signing timestamp [10 us since 2015-01-01] from Unix time [s]."""
    return max(0, int((unix_s - EPOCH_2015_S) * TICKS_PER_S))


def frame_signature(key: bytes, frame: bytes) -> bytes:
    """The 6 signature bytes of a signed ``frame`` (everything before them, hashed with key)."""
    return hashlib.sha256(key + frame[:-6]).digest()[:6]


def parse_endpoint_address(text: str) -> Address:
    """``HOST:PORT`` (for ``--allow-unsigned``) -> (host, port); SigningKeyError if malformed."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SigningKeyError(f"{text!r}: expected HOST:PORT with a port in 1..65535")
    return host, int(port)


@dataclass(frozen=True, slots=True)
class UnsignedPolicy:
    """Who may send unsigned frames while signing is on: UDP source addresses and system ids."""

    addresses: frozenset[Address] = frozenset()
    system_ids: frozenset[int] = frozenset()

    def allows(self, address: Address, system: int) -> bool:
        return address in self.addresses or system in self.system_ids


@dataclass
class SigningStats:
    """Counts of the signature checks."""

    accepted_signed: int = 0
    accepted_unsigned: int = 0
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REASONS, 0))


class Signing:
    """The emulator's signing state: the key, its own timestamp, the streams it has seen.

    ``attach(encoder)`` makes an encoder sign what it packs; call :meth:`before_send` before
    each frame is packed and :meth:`check` for each frame received.
    """

    def __init__(
        self,
        key: bytes,
        policy: UnsignedPolicy | None = None,
        link_id: int = EMULATOR_LINK_ID,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        if len(key) != 32:
            raise ValueError("a signing key has 32 bytes")
        self._key = key
        self.policy = policy if policy is not None else UnsignedPolicy()
        self.link_id = link_id
        self._wall = wall_clock
        self._streams: dict[Stream, int] = {}
        self._encoder: mavlink.MAVLink | None = None
        self._timestamp = timestamp_from_unix(self._wall())
        self.stats = SigningStats()

    def __repr__(self) -> str:  # never the key
        return f"Signing(link_id={self.link_id}, policy={self.policy!r})"

    @property
    def timestamp(self) -> int:
        """The emulator's own signing timestamp [10 us since 2015-01-01]: the largest of the
        wall clock, the last frame it signed and the newest frame it accepted."""
        ts = max(self._timestamp, timestamp_from_unix(self._wall()))
        if self._encoder is not None:
            ts = max(ts, int(self._encoder.signing.timestamp))
        self._timestamp = ts
        return ts

    def attach(self, encoder: mavlink.MAVLink) -> None:
        """Make ``encoder`` sign every frame it packs from now on."""
        encoder.signing.secret_key = self._key
        encoder.signing.sign_outgoing = True
        encoder.signing.link_id = self.link_id
        encoder.signing.timestamp = self.timestamp
        self._encoder = encoder

    def before_send(self) -> None:
        """Keep the outgoing timestamp at or ahead of the wall clock (pymavlink only adds 1
        per frame, which falls behind the wall clock on a slow stream)."""
        if self._encoder is not None:
            self._encoder.signing.timestamp = self.timestamp

    def check(self, msg: mavlink.MAVLink_message, address: Address) -> str | None:
        """None if ``msg`` (a parsed frame from ``address``) is acceptable, else the reason."""
        header = msg.get_header()
        if not int(getattr(header, "incompat_flags", 0)) & mavlink.MAVLINK_IFLAG_SIGNED:
            if header.msgId in ALWAYS_UNSIGNED or self.policy.allows(address, header.srcSystem):
                self.stats.accepted_unsigned += 1
                return None
            return self._reject(UNSIGNED)
        frame = bytes(msg.get_msgbuf())
        if len(frame) < SIGNATURE_LEN + 12 or not hmac.compare_digest(
            frame[-6:], frame_signature(self._key, frame)
        ):
            return self._reject(BAD_SIGNATURE)
        link_id = frame[-SIGNATURE_LEN]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (int(header.srcSystem), int(header.srcComponent), int(link_id))
        last = self._streams.get(stream)
        if last is not None and ts <= last:
            return self._reject(REPLAYED)
        if last is None and ts + ONE_MINUTE < self.timestamp:
            return self._reject(TOO_OLD)
        self._streams[stream] = ts
        if ts > self.timestamp:
            self._timestamp = ts
            if self._encoder is not None:
                self._encoder.signing.timestamp = max(int(self._encoder.signing.timestamp), ts)
        self.stats.accepted_signed += 1
        return None

    def _reject(self, reason: str) -> str:
        self.stats.rejected[reason] += 1
        return reason
