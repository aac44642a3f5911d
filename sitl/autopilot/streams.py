"""When the emulated autopilot sends each telemetry stream: the per-message scheduler.

The scheduler keeps one interval per message id: the autopilot's defaults, changed by
SET_MESSAGE_INTERVAL (MAVSDK, PX4 style) or REQUEST_DATA_STREAM (MAVProxy, ArduPilot style, by the
groups of :data:`DATA_STREAMS`).
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["DATA_STREAMS", "StreamScheduler"]

M = mavlink

# ArduPilot REQUEST_DATA_STREAM groups (as in GCS_MAVLink: SRx_* parameters)
DATA_STREAMS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (
        M.MAVLINK_MSG_ID_BATTERY_STATUS,
        M.MAVLINK_MSG_ID_SYSTEM_TIME,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        M.MAVLINK_MSG_ID_MOUNT_STATUS,  # Copter sends its gimbal attitude in EXTRA3
    ),  # fmt: skip
}


class StreamScheduler:
    """Intervals per message id and when each is next due (wall-clock seconds)."""

    def __init__(self, defaults_s: dict[int, float]) -> None:
        self._defaults = dict(defaults_s)
        self._interval: dict[int, float] = dict(defaults_s)
        self._next: dict[int, float] = {}

    def set_interval(self, msg_id: int, interval_s: float | None) -> None:
        """Set a stream's interval; None = back to the default, <= 0 = off (HEARTBEAT cannot be turned off)."""
        if interval_s is None:
            if msg_id in self._defaults:
                self._interval[msg_id] = self._defaults[msg_id]
            else:
                self._interval.pop(msg_id, None)
        elif interval_s <= 0 and msg_id != M.MAVLINK_MSG_ID_HEARTBEAT:
            self._interval.pop(msg_id, None)
        elif interval_s > 0:
            self._interval[msg_id] = interval_s
        self._next.pop(msg_id, None)

    def interval(self, msg_id: int) -> float:
        """Current interval in seconds, 0 if the stream is off."""
        return self._interval.get(msg_id, 0.0)

    def due(self, now_s: float) -> list[int]:
        """Message ids whose time has come; schedules their next emission."""
        out = []
        for mid, iv in self._interval.items():
            t = self._next.get(mid, now_s)
            if now_s >= t:
                out.append(mid)
                # no burst catch-up after a stall
                self._next[mid] = max(t + iv, now_s + 0.5 * iv)
        return out
