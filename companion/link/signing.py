"""MAVLink 2 message signing: key files, timestamps and the signature check both ends run.

Spec: https://mavlink.io/en/guide/message_signing.html. A signed MAVLink 2 frame has bit 0x01 of
``incompat_flags`` set and 13 bytes after its CRC: link id (1 byte), timestamp (6 bytes, little
endian, 10 µs ticks since 2015-01-01 00:00 GMT) and the signature (6 bytes): the first 48 bits of
SHA-256(secret key + every frame byte before the signature).

:func:`check_frame` applies the spec's acceptance rules in the order of the MAVLink C library
(which ArduPilot and PX4 run): the signature first; then the frame's timestamp must be newer than
the last one accepted on its stream (link id, system id, component id), and a stream not seen
before is accepted only when its timestamp is at most one minute behind the receiver's own.
pymavlink's own check records a stream's timestamp *before* it checks the signature, so one forged
frame with a far-future timestamp would block that stream for good; the ends here use this check
instead.

Key files hold exactly 32 raw bytes, or 64 hexadecimal characters (whitespace around them is
ignored); :func:`write_key` writes the hex form, mode 0600.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import os
import secrets
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

__all__ = [
    "KEY_BYTES",
    "NEW_STREAM_WINDOW_TICKS",
    "RADIO_MSG_IDS",
    "SIGNING_EPOCH_UNIX_S",
    "TICKS_PER_S",
    "SigningKeyError",
    "Verdict",
    "check_frame",
    "generate_key",
    "key_from_passphrase",
    "load_key",
    "parse_key",
    "signing_timestamp",
    "write_key",
]

KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01 00:00:00 GMT
TICKS_PER_S = 100_000  # timestamp unit: 10 µs
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S  # spec: a new stream may be at most one minute old
RADIO_MSG_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS, mavlink2.MAVLINK_MSG_ID_RADIO})
"""Accepted unsigned by ArduPilot (GCS_Signing.cpp): telemetry radios do not sign what they inject."""

_MAGIC_V2 = 253
_SIGNATURE_BLOCK = 13  # link id + timestamp + signature
_MIN_SIGNED_FRAME = 10 + 2 + _SIGNATURE_BLOCK  # header, CRC, signature block (empty payload)


class SigningKeyError(ValueError):
    """A missing or malformed signing key file; ``str()`` is one line."""


class Verdict(enum.Enum):
    """Outcome of :func:`check_frame`."""

    OK = "ok"
    UNSIGNED = "unsigned"  # no signature (MAVLink 1, or MAVLink 2 without the signed flag)
    BAD_SIGNATURE = "bad_signature"  # signed, but not with this key (or altered)
    REPLAY = "replay"  # timestamp not newer than the stream's last accepted one
    OLD_TIMESTAMP = "old_timestamp"  # a new stream more than a minute behind the receiver


def signing_timestamp(unix_s: float) -> int:
    """The signing timestamp (10 µs ticks since 2015-01-01 GMT) of a Unix time in seconds."""
    return int(max(0.0, unix_s - SIGNING_EPOCH_UNIX_S) * TICKS_PER_S)


def parse_key(data: bytes, source: str) -> bytes:
    """A 32-byte key from a file's content (32 raw bytes or 64 hex characters)."""
    key: bytes | None = bytes(data) if len(data) == KEY_BYTES else None
    text = data.strip()
    if key is None and len(text) == 2 * KEY_BYTES:
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            key = None
    if key is None:
        raise SigningKeyError(
            f"{source}: not a MAVLink signing key (want 32 raw bytes or 64 hex characters, got {len(data)} bytes)"
        )
    if not any(key):
        raise SigningKeyError(
            f"{source}: the all-zero key is not a key (SETUP_SIGNING uses it to turn signing off)"
        )
    return key


def load_key(path: Path) -> bytes:
    """Read a key file; raises :class:`SigningKeyError` with a one-line reason."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise SigningKeyError(f"cannot read signing key {path}: {err.strerror or err}") from None
    return parse_key(data, str(path))


def key_from_passphrase(passphrase: str) -> bytes:
    """SHA-256 of the passphrase: the key MAVProxy's ``signing setup|key PASSPHRASE`` uses."""
    if not passphrase:
        raise SigningKeyError("empty signing passphrase")
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def generate_key(token: Callable[[int], bytes] = secrets.token_bytes) -> bytes:
    """A fresh random key from the operating system's CSPRNG (a secret, not a simulation draw)."""
    key = token(KEY_BYTES)
    if len(key) != KEY_BYTES or not any(key):
        raise SigningKeyError("key generator returned an unusable key")
    return key


def write_key(path: Path, key: bytes, overwrite: bool = False) -> None:
    """Write ``key`` as 64 hex characters and a newline, readable by the owner only."""
    if len(key) != KEY_BYTES:
        raise SigningKeyError(f"a signing key has {KEY_BYTES} bytes, not {len(key)}")
    if path.exists() and not overwrite:
        raise SigningKeyError(f"{path} already exists (use --force to replace it)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(key.hex() + "\n")
        path.chmod(0o600)
    except OSError as err:
        raise SigningKeyError(f"cannot write signing key {path}: {err.strerror or err}") from None


def check_frame(
    key: bytes,
    frame: bytes | bytearray,
    src_system: int,
    src_component: int,
    streams: dict[tuple[int, int, int], int],
    local_timestamp: int,
) -> tuple[Verdict, int]:
    """Check one received frame against ``key``; returns the verdict and the frame's timestamp.

    ``streams`` maps (link id, system id, component id) to the last accepted timestamp and is
    updated only for an accepted frame; ``local_timestamp`` is the receiver's own signing
    timestamp (ticks). The caller raises its own timestamp to an accepted frame's.
    """
    if (
        len(frame) < _MIN_SIGNED_FRAME
        or frame[0] != _MAGIC_V2
        or not frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED
    ):
        return Verdict.UNSIGNED, 0
    link_id = frame[-_SIGNATURE_BLOCK]
    stamp = int.from_bytes(frame[-12:-6], "little")
    expected = hashlib.sha256(key + bytes(frame[:-6])).digest()[:6]
    if not hmac.compare_digest(expected, bytes(frame[-6:])):
        return Verdict.BAD_SIGNATURE, stamp
    stream = (link_id, src_system, src_component)
    last = streams.get(stream)
    if last is None:
        if stamp + NEW_STREAM_WINDOW_TICKS < local_timestamp:
            return Verdict.OLD_TIMESTAMP, stamp
    elif stamp <= last:
        return Verdict.REPLAY, stamp
    streams[stream] = stamp
    return Verdict.OK, stamp
