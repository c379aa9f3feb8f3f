"""The controller ↔ robot UDP protocol (version 1), byte for byte as in hardware/PROTOCOL.md.

Every datagram is a fixed little-endian layout followed by a 16-byte tag, the first 16
bytes of HMAC-SHA256(key, everything before the tag). A receiver drops, and counts by
reason, any datagram that is short, oversized, of an unknown magic/version/type, whose
tag does not verify, or whose sequence number the replay window has seen or left behind.

Command (controller → robot), 48 bytes:
    magic "VHC1" | seq u64 | time_us u64 | v f32 | omega f32 | flags u32 | tag[16]
Telemetry (robot → controller), 68 bytes:
    magic "VHT1" | seq u64 | time_us u64 | x f32 | y f32 | theta f32 | v f32 | omega f32
    | status u32 | cmd_seq u64 (last command applied) | tag[16]

Sequence numbers only grow: a sender starts from its wall clock in microseconds and
counts up, so a restarted sender is still ahead of the receiver's window.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from vhmpc_jax.config import ConfigError

TAG_BYTES = 16
KEY_BYTES = 32
KEY_ENV = "VHMPC_LINK_KEY"
WINDOW = 64

CMD_MAGIC = b"VHC1"
TEL_MAGIC = b"VHT1"
_CMD = struct.Struct("<4sQQffI")
_TEL = struct.Struct("<4sQQfffffIQ")
CMD_BYTES = _CMD.size + TAG_BYTES
TEL_BYTES = _TEL.size + TAG_BYTES


class Flag(enum.IntFlag):
    """Command flags."""

    ESTOP = 1  # stop at once and stay stopped (latched until the robot restarts)
    HOLD = 2  # zero command on purpose (stale pose, goal reached, shutting down)


class Status(enum.IntFlag):
    """Telemetry status bits."""

    WATCHDOG = 1  # no valid command within the watchdog: motors zeroed
    ESTOP = 2  # e-stop latched
    CLAMPED = 4  # the last command exceeded the limits and was clamped


class Drop(enum.Enum):
    """Why a datagram was dropped (the counters' keys)."""

    SHORT = "short"
    OVERSIZED = "oversized"
    MALFORMED = "malformed"  # wrong magic or version, non-finite numbers
    FORGED = "forged"  # the tag does not verify
    REPLAYED = "replayed"  # sequence number seen before or older than the window


class Rejected(Exception):
    def __init__(self, reason: Drop):
        super().__init__(reason.value)
        self.reason = reason


@dataclass(frozen=True)
class Command:
    seq: int
    time_us: int
    v: float
    omega: float
    flags: int = 0


@dataclass(frozen=True)
class Telemetry:
    seq: int
    time_us: int
    x: float
    y: float
    theta: float
    v: float
    omega: float
    status: int
    cmd_seq: int


def tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]


def encode_command(key: bytes, c: Command) -> bytes:
    body = _CMD.pack(CMD_MAGIC, c.seq, c.time_us, c.v, c.omega, c.flags)
    return body + tag(key, body)


def encode_telemetry(key: bytes, t: Telemetry) -> bytes:
    body = _TEL.pack(TEL_MAGIC, t.seq, t.time_us, t.x, t.y, t.theta, t.v, t.omega, t.status, t.cmd_seq)
    return body + tag(key, body)


def _check(key: bytes, data: bytes, size: int, magic: bytes) -> bytes:
    if len(data) < size:
        raise Rejected(Drop.SHORT)
    if len(data) > size:
        raise Rejected(Drop.OVERSIZED)
    if data[:4] != magic:
        raise Rejected(Drop.MALFORMED)
    body, got = data[:-TAG_BYTES], data[-TAG_BYTES:]
    if not hmac.compare_digest(tag(key, body), got):
        raise Rejected(Drop.FORGED)
    return body


def _finite(*values: float) -> None:
    if not all(v == v and abs(v) != float("inf") for v in values):
        raise Rejected(Drop.MALFORMED)


def decode_command(key: bytes, data: bytes) -> Command:
    _, seq, t_us, v, w, flags = _CMD.unpack(_check(key, data, CMD_BYTES, CMD_MAGIC))
    _finite(v, w)
    return Command(seq, t_us, v, w, flags)


def decode_telemetry(key: bytes, data: bytes) -> Telemetry:
    fields = _TEL.unpack(_check(key, data, TEL_BYTES, TEL_MAGIC))
    t = Telemetry(*fields[1:])
    _finite(t.x, t.y, t.theta, t.v, t.omega)
    return t


class ReplayWindow:
    """Accept each sequence number once: newer than the highest, or unseen within 64 of it."""

    def __init__(self) -> None:
        self.highest = -1
        self.bits = 0  # bit i: highest − i was seen

    def accept(self, seq: int) -> bool:
        if seq > self.highest:
            shift = seq - self.highest
            self.bits = ((self.bits << shift) | 1) & ((1 << WINDOW) - 1) if shift < WINDOW else 1
            self.highest = seq
            return True
        offset = self.highest - seq
        if offset >= WINDOW or self.bits >> offset & 1:
            return False
        self.bits |= 1 << offset
        return True


class Receiver:
    """Decode, verify and de-duplicate one direction's datagrams, counting every drop."""

    def __init__(self, key: bytes, decode):
        self.key, self.decode, self.window = key, decode, ReplayWindow()
        self.dropped = {d.value: 0 for d in Drop}
        self.accepted = 0

    def __call__(self, data: bytes):
        try:
            msg = self.decode(self.key, data)
        except Rejected as exc:
            self.dropped[exc.reason.value] += 1
            return None
        except struct.error:
            self.dropped[Drop.MALFORMED.value] += 1
            return None
        if not self.window.accept(msg.seq):
            self.dropped[Drop.REPLAYED.value] += 1
            return None
        self.accepted += 1
        return msg


class Sequence:
    """A sender's sequence numbers: its wall clock in µs at start, then +1 per packet."""

    def __init__(self) -> None:
        self.next = time.time_ns() // 1000

    def __call__(self) -> int:
        self.next += 1
        return self.next


def load_key(key_file: str | None, insecure: bool) -> bytes:
    """The pre-shared key: 64 hex characters from ``key_file`` or $VHMPC_LINK_KEY.

    Never from the repository. ``insecure`` runs with an all-zero key (both sides must);
    the caller prints a warning.
    """
    if key_file is not None:
        path = Path(key_file)
        try:
            text = path.read_text().strip()
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read the key file ({exc.strerror})") from None
        where = str(path)
    elif os.environ.get(KEY_ENV):
        text, where = os.environ[KEY_ENV].strip(), f"${KEY_ENV}"
    elif insecure:
        return bytes(KEY_BYTES)
    else:
        raise ConfigError(f"no link key: pass --key-file FILE, set ${KEY_ENV}, or run with --insecure")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(text) != 2 * KEY_BYTES or len(key) != KEY_BYTES:
        raise ConfigError(
            f"{where}: expected 64 hexadecimal characters (a 32-byte key), got {len(text)} characters"
        )
    return key
