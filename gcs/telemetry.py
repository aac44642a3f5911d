"""Optional MAVLink telemetry for the monitor: the autopilots' ground-station stream (UDP 14550).

Both SITL flavours (and real autopilots configured so) send to UDP 127.0.0.1:14550 for a ground
station. :class:`MavlinkTelemetry` listens there with pymavlink in a daemon thread and keeps, per
vehicle (system id = drone id), the flight mode, armed flag and battery. :meth:`poll` hands the
updates to the runtime. Unparseable traffic is counted by pymavlink and skipped.
"""

from __future__ import annotations

import logging
import threading
from typing import Any

from pymavlink import mavutil

from companion.link.mavlink_signing import LinkSigner

__all__ = ["MavlinkTelemetry", "TelemetryError", "decode_telemetry"]

log = logging.getLogger(__name__)

_NOT_VEHICLES = {
    mavutil.mavlink.MAV_TYPE_GCS,
    mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
    mavutil.mavlink.MAV_TYPE_GIMBAL,
    mavutil.mavlink.MAV_TYPE_CAMERA,
}


class TelemetryError(RuntimeError):
    """The telemetry port could not be opened; ``str()`` is one line."""


def decode_telemetry(msg: Any) -> tuple[int, str | None, bool | None, float | None] | None:
    """(system id, mode, armed, battery fraction) from a HEARTBEAT or SYS_STATUS; None for others."""
    kind = msg.get_type()
    sysid = int(msg.get_srcSystem())
    if kind == "HEARTBEAT":
        if msg.autopilot == mavutil.mavlink.MAV_AUTOPILOT_INVALID or msg.type in _NOT_VEHICLES:
            return None
        armed = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        return sysid, str(mavutil.mode_string_v10(msg)), armed, None
    if kind == "SYS_STATUS":
        pct = int(msg.battery_remaining)
        return sysid, None, None, (pct / 100.0 if 0 <= pct <= 100 else None)
    return None


class MavlinkTelemetry:
    """Listen on ``url`` (pymavlink connection string, e.g. ``udpin:127.0.0.1:14550``).

    With ``signing_key`` (32 bytes, MAVLink 2 signing) only frames signed with it are used; an
    unsigned or forged one is dropped and counted in ``rejected`` (the first one logged), as on
    the companion's link (:class:`~companion.link.mavlink_signing.LinkSigner`). The listener sends
    nothing, so there is nothing of its own to sign.
    """

    def __init__(self, url: str, signing_key: bytes | None = None) -> None:
        try:
            self._conn = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        except Exception as err:
            raise TelemetryError(f"cannot open MAVLink telemetry {url}: {err}") from None
        self.signer: LinkSigner | None = None
        if signing_key is not None:
            self.signer = LinkSigner(signing_key, 0, threading.Lock())
            self.signer.attach(self._conn)
        self.url = url
        self._lock = threading.Lock()
        self._updates: list[tuple[int, str | None, bool | None, float | None]] = []
        self._stop = threading.Event()
        self.received = 0
        self._thread = threading.Thread(target=self._run, name="gcs-mavlink", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self._conn.recv_match(type=["HEARTBEAT", "SYS_STATUS"], blocking=True, timeout=0.2)
            except Exception as err:  # a socket error: note it and keep listening
                log.warning("telemetry receive failed: %s", err)
                self._stop.wait(0.5)
                continue
            if msg is None:
                continue
            if self.signer is not None and not self.signer.admit(msg, self._conn.mav):
                continue
            upd = decode_telemetry(msg)
            if upd is not None:
                with self._lock:
                    self._updates.append(upd)
                    self.received += 1

    @property
    def rejected(self) -> int:
        """Frames dropped for a missing or bad signature (0 without a key)."""
        return self.signer.rejected if self.signer is not None else 0

    def poll(self) -> list[tuple[int, str | None, bool | None, float | None]]:
        """Updates since the last call: (drone id, mode | None, armed | None, battery fraction | None)."""
        with self._lock:
            out, self._updates = self._updates, []
        return out

    def close(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._conn.close()
