"""The link's transport layer: one UDP socket chosen by a URL, and the MAVLink 2 codec on it.

Endpoints use MAVSDK's syntax: ``udpin://HOST:PORT`` listens (PX4 SITL sends to 14540),
``udpout://HOST:PORT`` sends to an autopilot that listens. The socket is made by ``open()``,
never by the constructor.

Robustness: each datagram is parsed on its own (a truncated frame at its end is dropped, not
joined to the next datagram); every frame dropped is counted in ``stats.by_reason`` (garbage,
bad CRC, wrong length, unknown id, a signature problem); nothing that arrives raises.

Signing (``signing_key``): every frame sent is signed (link id 1, the timestamp never behind
the wall clock) and only correctly signed frames are accepted, checked in the order of the
MAVLink spec: the signature first, then the timestamp (strictly newer than the last of the same
(system, component, link id) stream; a new stream at most one minute behind our own, as the C
library and pymavlink check it); a badly signed frame never moves a stream's timestamp
(pymavlink 2.4.50 records the timestamp before it checks the signature, so one forged frame
with a far-future timestamp would lock the autopilot out).

Speed (the receive path is a fifth of a lockstep flight's CPU time): a datagram that holds
exactly one MAVLink 2 frame (what PX4 and the emulator send) is framed here and handed to the
decoder directly, without pymavlink's byte-stream state machine; any other datagram takes that
state machine. With ``decode_ids`` given (the link's: the messages it digests), a valid frame
of any other message is checked (known id, flags, CRC) and counted in ``stats.skipped``, not
decoded: about half of PX4's onboard streams (ODOMETRY, ATTITUDE, GLOBAL_POSITION_INT, ...)
are of no use to the link. On a signed link every frame is decoded (its signature checked).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import select
import socket
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import urlparse

from pymavlink.dialects.v20 import common as mavlink

from companion.errors import CompanionError, UsageError

log = logging.getLogger(__name__)
M = mavlink

COMPANION_SYSTEM = 1
COMPANION_COMPONENT = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
EPOCH_2015_S = 1420070400  # signing timestamps count 10 us from 2015-01-01 UTC
SIGNING_LINK_ID = 1
ONE_MINUTE_TICKS = 6_000_000
_BAD_DATA_REASONS = (
    ("Bad prefix", "bad prefix (garbage)"),
    ("invalid MAVLink prefix", "bad prefix (garbage)"),
    ("invalid MAVLink CRC", "bad CRC"),
    ("invalid MAVLink message length", "bad length"),
    ("invalid incompat_flags", "bad incompat flags"),
    ("Unable to unpack", "undecodable payload"),
    ("Bad message of type", "undecodable payload"),
    ("Unable to instantiate", "undecodable payload"),
)


class LinkError(CompanionError, RuntimeError):
    """The autopilot could not be reached or stopped answering."""


class SigningKeyError(CompanionError, ValueError):
    """A signing key file is malformed or readable by others."""


def parse_url(url: str) -> tuple[str, str, int]:
    """``udpin://HOST:PORT`` or ``udpout://HOST:PORT`` -> (scheme, host, port)."""
    parsed = urlparse(url)
    try:
        port = parsed.port
    except ValueError:
        port = None
    if parsed.scheme not in ("udpin", "udpout") or not parsed.hostname or port is None:
        raise UsageError(
            f"connection URL {url!r}: expected udpin://HOST:PORT or udpout://HOST:PORT"
        )
    return parsed.scheme, parsed.hostname, port


def load_signing_key(path: Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key stored as 64 hex characters.

    Refuses a file that group or others can read (the key is a secret).
    """
    mode = path.stat().st_mode
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise SigningKeyError(f"{path}: readable by others (mode {oct(mode & 0o777)}); chmod 600")
    text = path.read_text().strip()
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise SigningKeyError(f"{path}: expected 64 hex characters (a 32-byte key)")
    return key


@dataclass
class LinkStats:
    """Counters for the link's health: datagrams read (``foreign``: from an address other than
    the autopilot's), frames accepted (``received``), dropped (``rejected``, by reason) and
    valid but not from the autopilot (``ignored``); ``skipped``: accepted frames of messages
    the link does not use, not decoded (so never ``ignored``)."""

    received: int = 0
    rejected: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    steps: int = 0
    datagrams: int = 0
    foreign: int = 0
    ignored: int = 0
    answers_resent: int = 0
    skipped: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)

    def reject(self, reason: str) -> None:
        """Count one dropped frame under ``reason``."""
        self.rejected += 1
        self.by_reason[reason] = self.by_reason.get(reason, 0) + 1


def _wall_timestamp() -> int:
    """A signing timestamp [10 us since 2015-01-01] from the wall clock."""
    return int((time.time() - EPOCH_2015_S) * 1e5)


class _Parser(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's parser with the spec's order of signature checks (see the module docstring).

    ``failure`` names why the last signed frame was refused.
    """

    failure = ""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        frame = bytes(msgbuf)
        if key is None or len(frame) < 25:
            self.failure = "bad signature"
            return False
        if not hmac.compare_digest(hashlib.sha256(key + frame[:-6]).digest()[:6], frame[-6:]):
            self.failure = "bad signature"
            return False
        stream = (frame[-13], srcSystem, srcComponent)
        ts = int.from_bytes(frame[-12:-6], "little")
        last = self.signing.stream_timestamps.get(stream)
        if last is not None and ts <= last:
            self.failure = "replayed timestamp"
            return False
        if last is None and ts + ONE_MINUTE_TICKS < self.signing.timestamp:
            self.failure = "timestamp more than 1 min old"
            return False
        self.signing.stream_timestamps[stream] = ts
        self.signing.timestamp = max(self.signing.timestamp, ts)
        return True


def _new_parser() -> _Parser:
    mav = _Parser(None, COMPANION_SYSTEM, COMPANION_COMPONENT)
    mav.robust_parsing = True
    return mav


HEADER_AND_CRC: int = mavlink.HEADER_LEN_V2 + 2
SIGNATURE_LEN: int = mavlink.MAVLINK_SIGNATURE_BLOCK_LEN


def _single_frame(data: bytes) -> bool:
    """True when ``data`` is exactly one MAVLink 2 frame by its header's length fields."""
    n = len(data)
    if n < HEADER_AND_CRC or data[0] != mavlink.PROTOCOL_MARKER_V2:
        return False
    signature = SIGNATURE_LEN if data[2] & M.MAVLINK_IFLAG_SIGNED else 0
    return n == HEADER_AND_CRC + data[1] + signature


class MavCodec:
    """MAVLink 2 frames to and from bytes, with signing; counts what it drops in ``stats``.

    ``decode_ids``: the message ids to decode (None: all); see the module docstring.
    """

    def __init__(
        self,
        stats: LinkStats,
        signing_key: bytes | None = None,
        decode_ids: frozenset[int] | None = None,
    ) -> None:
        self.stats = stats
        self.decode_ids = decode_ids
        self.mav = _new_parser()
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = SIGNING_LINK_ID
            self.mav.signing.timestamp = _wall_timestamp()

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        """One frame, signed if a key is set; advances the sequence number."""
        mav = self.mav
        if mav.signing.sign_outgoing:  # never behind the wall clock (spec)
            mav.signing.timestamp = max(mav.signing.timestamp, _wall_timestamp())
        data: bytes = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return data

    def parse(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """The valid messages of one datagram; every frame dropped is counted by reason."""
        if _single_frame(data):
            return self._parse_frame(data)
        try:
            messages = self.mav.parse_buffer(data) or []
        except Exception as exc:  # robust parsing returns BAD_DATA; anything else lands here
            self.stats.reject(f"parser error: {type(exc).__name__}")
            self.mav = self._fresh_parser()
            return []
        mav = self.mav
        if mav.buf_len() > 0:  # a frame cut at the end of the datagram: never join the next
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            self.stats.reject("truncated frame")
        valid = []
        for msg in messages:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.stats.reject(self._bad_data_reason(str(msg.reason), bytes(msg.get_msgbuf())))
            elif kind.startswith("UNKNOWN_"):
                self.stats.reject("unknown message id")
            else:
                self.stats.received += 1
                valid.append(msg)
        return valid

    def _parse_frame(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """One whole MAVLink 2 frame: checked in pymavlink's order (flags, known id, CRC,
        signature), then decoded, or skipped when its id is not in ``decode_ids``."""
        stats = self.stats
        flags = data[2]
        if flags & ~M.MAVLINK_IFLAG_SIGNED:
            stats.reject("bad incompat flags")
            return []
        msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
        msg_type = mavlink.mavlink_map.get(msg_id)
        if msg_type is None:
            stats.reject("unknown message id")
            return []
        if (
            self.decode_ids is not None
            and msg_id not in self.decode_ids
            and self.mav.signing.secret_key is None
        ):
            end = len(data) - 2 - (SIGNATURE_LEN if flags else 0)
            crc = mavlink.x25crc(data[1:end] + bytes((msg_type.crc_extra,))).crc
            if crc != data[end] | (data[end + 1] << 8):
                stats.reject("bad CRC")
                return []
            stats.received += 1
            stats.skipped += 1
            return []
        try:
            msg = self.mav.decode(bytearray(data))
        except mavlink.MAVError as exc:
            stats.reject(self._bad_data_reason(exc.message, data))
            return []
        except Exception as exc:  # as in parse(): nothing that arrives raises
            stats.reject(f"parser error: {type(exc).__name__}")
            return []
        stats.received += 1
        return [msg]

    def pending_bytes(self) -> int:
        """Bytes the parser holds between datagrams (always 0: nothing is carried over)."""
        return int(self.mav.buf_len())

    def _bad_data_reason(self, reason: str, frame: bytes) -> str:
        """The ``by_reason`` name of a frame pymavlink refused with ``reason``."""
        if reason.startswith("Invalid signature"):
            signed = len(frame) > 2 and frame[0] == 0xFD and frame[2] & M.MAVLINK_IFLAG_SIGNED
            return (self.mav.failure or "bad signature") if signed else "unsigned"
        for prefix, name in _BAD_DATA_REASONS:
            if reason.startswith(prefix):
                return name
        return "malformed"

    def _fresh_parser(self) -> _Parser:
        mav = _new_parser()
        mav.seq = self.mav.seq
        mav.signing = self.mav.signing
        return mav


class UdpTransport:
    """One UDP socket: bound to listen (udpin) or sending to a fixed peer (udpout)."""

    def __init__(self, url: str, stats: LinkStats) -> None:
        self.scheme, self.host, self.port = parse_url(url)
        self.stats = stats
        self._sock: socket.socket | None = None
        self.peer: tuple[str, int] | None = None

    @property
    def url(self) -> str:
        return f"{self.scheme}://{self.host}:{self.port}"

    def open(self) -> None:
        """Create and bind the socket (udpin: to HOST:PORT; udpout: any port, peer set)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        if self.scheme == "udpin":
            sock.bind((self.host, self.port))
        else:
            sock.bind(("0.0.0.0", 0))
            self.peer = (socket.gethostbyname(self.host), self.port)
        sock.setblocking(False)
        self._sock = sock

    def close(self) -> None:
        """Close the socket (idempotent)."""
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) the socket is bound to, once open."""
        if self._sock is None:
            return None
        host, port = self._sock.getsockname()[:2]
        return str(host), int(port)

    def send(self, data: bytes) -> None:
        """Send one datagram to the peer (silently nothing before a udpin peer is known)."""
        if self._sock is None or self.peer is None:
            return
        try:
            self._sock.sendto(data, self.peer)
        except OSError as exc:
            log.debug("send failed: %s", exc)

    def receive(self, timeout_s: float) -> list[bytes]:
        """Every datagram that arrives within ``timeout_s`` [s wall] of the first one.

        A udpin socket takes the first sender as its peer; datagrams from other addresses
        are counted as ``foreign`` (and still returned: the protocol layer decides).
        """
        sock = self._sock
        if sock is None:
            raise LinkError("link is not open")
        ready, _, _ = select.select([sock], [], [], max(0.0, timeout_s))
        if not ready:
            return []
        out: list[bytes] = []
        while True:
            try:
                data, address = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                continue
            if self.peer is None:
                self.peer = (address[0], address[1])
            self.stats.datagrams += 1
            if (address[0], address[1]) != self.peer:
                self.stats.foreign += 1
            out.append(data)
