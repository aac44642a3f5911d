"""MAVLink 2 signing of one emulated autopilot: its key, its timestamp, its key store, what it admits.

What the autopilot does (ArduPilot ``GCS_Signing.cpp``, PX4 ``mavlink_sign_control.cpp``; details
and the deviations in docs/protocol.md, "MAVLink signing"):

- without a key nothing is checked and nothing is signed;
- with a key every frame the vehicle sends is signed (link id 0, timestamp never behind the wall
  clock), and a received frame is admitted only when :func:`companion.link.signing.check_frame`
  accepts it; otherwise it is dropped, except the flavour's unsigned-ok messages (radio status)
  and, on a *trusted* endpoint, everything (ArduPilot's channel 0, the USB port);
- SETUP_SIGNING installs a key (effective at once, persisted), an all-zero key turns signing off.

One stream table per vehicle, shared by all its endpoints (as ArduPilot shares it between its
channels), so a frame replayed on another port is still a replay. The key store is one file per
vehicle: the 32-byte key followed by the uint64 little-endian timestamp (PX4's layout; all zero =
signing off), mode 0600, written when a key is installed and when the SITL stops. At start the
timestamp is the larger of the stored one and the wall clock.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.link.signing import KEY_BYTES, Verdict, check_frame, signing_timestamp

__all__ = ["SigningStoreError", "VehicleSigning"]

logger = logging.getLogger(__name__)
_STORE_BYTES = KEY_BYTES + 8


class SigningStoreError(OSError):
    """The key store cannot be read or written; ``str()`` is one line."""


class VehicleSigning:
    """Signing state of one vehicle; ``encoder`` is the link's pymavlink encoder (its ``signing``
    holds the key, the timestamp and the sign-outgoing flag), ``unsigned_ok`` the message ids
    accepted unsigned, ``store`` the key store file (None = the key lives in memory only)."""

    def __init__(
        self,
        encoder: mavlink.MAVLink,
        unsigned_ok: frozenset[int],
        store: Path | None = None,
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self._sig = encoder.signing
        self.unsigned_ok = unsigned_ok
        self.store = store
        self._wall = wall_clock
        self.streams: dict[tuple[int, int, int], int] = {}

    @property
    def enabled(self) -> bool:
        """A key is installed: incoming frames are checked, outgoing ones signed."""
        return self._sig.secret_key is not None

    @property
    def timestamp(self) -> int:
        """The vehicle's signing timestamp (10 µs ticks since 2015-01-01 GMT)."""
        return int(self._sig.timestamp)

    def _now(self) -> int:
        return signing_timestamp(self._wall())

    def _apply(self, key: bytes | None, timestamp: int) -> None:
        s = self._sig
        if key is None:
            s.secret_key, s.sign_outgoing = None, False
        else:
            s.secret_key, s.sign_outgoing, s.link_id = key, True, 0
        s.timestamp = max(int(s.timestamp), timestamp, self._now())

    def load(self) -> bool:
        """Install the key of the store if it holds one; True when signing is then on."""
        if self.store is None or not self.store.exists():
            return False
        try:
            data = self.store.read_bytes()
        except OSError as err:
            raise SigningStoreError(
                f"cannot read signing store {self.store}: {err.strerror or err}"
            ) from None
        if len(data) != _STORE_BYTES:
            raise SigningStoreError(
                f"signing store {self.store}: {len(data)} bytes, expected {_STORE_BYTES} (key + timestamp)"
            )
        key, stamp = data[:KEY_BYTES], int.from_bytes(data[KEY_BYTES:], "little")
        self._apply(key if any(key) else None, stamp)
        return self.enabled

    def install(self, key: bytes, initial_timestamp: int = 0) -> None:
        """SETUP_SIGNING: ``key`` (32 bytes; all zero = signing off) from ``initial_timestamp`` on.

        Persisted first: if the store cannot be written, :class:`SigningStoreError` and nothing changes.
        """
        if len(key) != KEY_BYTES:
            raise ValueError(f"secret_key must have {KEY_BYTES} bytes, got {len(key)}")
        new = bytes(key) if any(key) else None
        stamp = max(int(self._sig.timestamp), int(initial_timestamp), self._now())
        self._write(new, stamp)
        self._apply(new, stamp)

    def stamp(self) -> None:
        """Before sending: keep the outgoing timestamp at or ahead of the wall clock."""
        if self._sig.sign_outgoing:
            self._sig.timestamp = max(int(self._sig.timestamp), self._now())

    def check(self, msg: mavlink.MAVLink_message, trusted: bool) -> Verdict:
        """Whether a received message is admitted (``Verdict.OK``) or why it is dropped.

        Admitted: anything while signing is off; a correctly signed frame with a fresh timestamp
        (which then raises the vehicle's timestamp to it); the unsigned-ok messages and anything on
        a ``trusted`` endpoint however they are signed.
        """
        key = self._sig.secret_key
        if key is None:
            return Verdict.OK
        verdict, stamp = check_frame(
            key, msg.get_msgbuf(), msg.get_srcSystem(), msg.get_srcComponent(), self.streams, self.timestamp
        )
        if verdict is Verdict.OK:
            self._sig.timestamp = max(int(self._sig.timestamp), stamp)
            return verdict
        if trusted or msg.get_msgId() in self.unsigned_ok:
            return Verdict.OK
        return verdict

    def save(self) -> None:
        """Persist the current key and timestamp (at shutdown); a failure is logged, not raised."""
        if self.store is None or (not self.enabled and not self.store.exists()):
            return
        try:
            self._write(self._sig.secret_key, self.timestamp)
        except SigningStoreError as err:
            logger.warning("%s", err)

    def _write(self, key: bytes | None, stamp: int) -> None:
        if self.store is None:
            return
        data = (key or bytes(KEY_BYTES)) + int(stamp).to_bytes(8, "little")
        tmp = self.store.with_name(self.store.name + ".tmp")
        try:
            self.store.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, self.store)
        except OSError as err:
            raise SigningStoreError(
                f"cannot write signing store {self.store}: {err.strerror or err}"
            ) from None
