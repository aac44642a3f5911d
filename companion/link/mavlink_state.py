"""Telemetry state of one autopilot as the MAVLink reader thread sees it (ENU, SI units).

:class:`TelemetryState` is mutated only by the link's reader thread under the link's lock;
:class:`LinkState` is the immutable snapshot handed to everyone else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pymavlink.dialects.v20 import development as _development

from companion.core.types import Pose
from companion.link.mavlink_modes import Flavor, mode_name, ned_to_enu_position, ned_to_enu_yaw

__all__ = ["CURRENT_MODE_ID", "EKF_LOCAL_OK_FLAGS", "LinkState", "TelemetryState"]

# CURRENT_MODE (id 436, common.xml's standard modes) is not in this pymavlink's ardupilotmega
# dialect, which every link here decodes with: register the development dialect's definition so
# that it decodes instead of arriving as UNKNOWN_436. PX4 sends it whenever its vehicle status
# changes (at most at the rate asked for); its HEARTBEAT, the other carrier of the mode, comes at
# a fixed 1 Hz (PX4 refuses MAV_CMD_SET_MESSAGE_INTERVAL for it).
CURRENT_MODE_ID = 436
mavlink2.mavlink_map.setdefault(CURRENT_MODE_ID, _development.MAVLink_current_mode_message)

# EKF_STATUS_REPORT flags that together mean "attitude, horizontal velocity and a relative
# horizontal position are good" - what GUIDED flight needs indoors, without GPS.
EKF_LOCAL_OK_FLAGS = mavlink2.EKF_ATTITUDE | mavlink2.EKF_VELOCITY_HORIZ | mavlink2.EKF_POS_HORIZ_REL

# Messages stamped with the autopilot's time since boot (ms) that it streams in flight.
_BOOT_STAMPED = frozenset({"LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "SYSTEM_TIME"})


@dataclass(frozen=True, slots=True)
class LinkState:
    """Snapshot of the autopilot: what the companion needs to decide, in ENU / SI units.

    ``connected`` is False when no autopilot heartbeat arrived for ``LinkConfig.link_lost_s``.
    ``reboots`` counts autopilot restarts seen on this link (its ``time_boot_ms`` went back).
    ``landed`` is None until EXTENDED_SYS_STATE reports a landed state. ``ekf_ok`` is None when
    the autopilot sends no EKF_STATUS_REPORT (PX4). ``position_age_s`` is inf before the first
    LOCAL_POSITION_NED.
    """

    connected: bool
    flavor: Flavor | None
    system_id: int
    mode: str
    armed: bool
    landed: bool | None
    pose: Pose | None
    velocity_enu_m_s: tuple[float, float, float]
    position_age_s: float
    ekf_ok: bool | None
    home_set: bool
    gps_fix_type: int
    battery_pct: float | None
    heartbeat_age_s: float
    reconnects: int
    bad_messages: int
    status_text: str
    reboots: int = 0
    origin_set: bool = False


# a time_boot_ms this far below the last one is a restart of the autopilot, not reordering
_REBOOT_BACKSTEP_MS = 1000
# ... unless the last one was this close to the uint32 wrap (49.7 days of uptime)
_WRAP_MARGIN_MS = 60_000
_UINT32 = 1 << 32


@dataclass
class TelemetryState:
    """Mutable latest-value store filled from autopilot messages (reader thread only).

    ``bad_messages`` counts BAD_DATA frames and messages dropped for unusable values (a non-finite
    LOCAL_POSITION_NED or ATTITUDE, a SYS_STATUS battery above 100 %).
    """

    flavor: Flavor | None = None
    system_id: int = 0
    component_id: int = 1
    custom_mode: int = 0
    armed: bool = False
    landed_state: int = 0
    x_ned_m: float = 0.0
    y_ned_m: float = 0.0
    z_ned_m: float = 0.0
    vx_ned_m_s: float = 0.0
    vy_ned_m_s: float = 0.0
    vz_ned_m_s: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_ned_rad: float = 0.0
    cam_pitch_rad: float = 0.0
    mount_reported: bool = False  # MOUNT_STATUS / GIMBAL_DEVICE_ATTITUDE_STATUS heard
    origin_set: bool = False  # GPS_GLOBAL_ORIGIN heard: the vehicle has an EKF origin
    have_position: bool = False
    have_attitude: bool = False
    position_time_s: float = -math.inf
    heartbeat_time_s: float = -math.inf
    ekf_flags: int | None = None
    home_set: bool = False
    gps_fix_type: int = 0
    battery_pct: float | None = None
    reconnects: int = 0
    bad_messages: int = 0
    status_text: str = ""
    offset_enu_m: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))
    boot_ms: int | None = None
    reboots: int = 0

    def note_boot_time(self, time_boot_ms: int) -> bool:
        """Track the autopilot's ``time_boot_ms``; True when it went back by more than a second
        (the autopilot restarted: MAVLink's time since boot only grows while it runs)."""
        t = int(time_boot_ms)
        last, self.boot_ms = self.boot_ms, t
        if last is None or t >= last - _REBOOT_BACKSTEP_MS:
            return False
        if last > _UINT32 - _WRAP_MARGIN_MS and t < _WRAP_MARGIN_MS:
            return False  # the counter wrapped
        self.reboots += 1
        return True

    def apply(self, msg: object, now_s: float) -> None:
        """Update from one message of the autopilot (unknown types are ignored)."""
        kind = msg.get_type()  # type: ignore[attr-defined]
        if kind in _BOOT_STAMPED:
            self.note_boot_time(msg.time_boot_ms)  # type: ignore[attr-defined]
        if kind == "HEARTBEAT":
            self.custom_mode = int(msg.custom_mode)  # type: ignore[attr-defined]
            self.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)  # type: ignore[attr-defined]
            self.heartbeat_time_s = now_s
        elif kind == "CURRENT_MODE":
            if int(msg.custom_mode):  # type: ignore[attr-defined]  # 0: the autopilot has no custom modes
                self.custom_mode = int(msg.custom_mode)  # type: ignore[attr-defined]
        elif kind == "LOCAL_POSITION_NED":
            pv = tuple(float(v) for v in (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz))  # type: ignore[attr-defined]
            if not all(math.isfinite(v) for v in pv):
                self.bad_messages += 1  # NaN / inf would poison the pose the whole loop plans with
                return
            self.x_ned_m, self.y_ned_m, self.z_ned_m, self.vx_ned_m_s, self.vy_ned_m_s, self.vz_ned_m_s = pv
            self.have_position = True
            self.position_time_s = now_s
        elif kind == "ATTITUDE":
            rpy = (float(msg.roll), float(msg.pitch), float(msg.yaw))  # type: ignore[attr-defined]
            if not all(math.isfinite(v) for v in rpy):
                self.bad_messages += 1
                return
            self.roll_rad, self.pitch_rad, self.yaw_ned_rad = rpy
            self.have_attitude = True
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)  # type: ignore[attr-defined]
        elif kind == "EKF_STATUS_REPORT":
            self.ekf_flags = int(msg.flags)  # type: ignore[attr-defined]
        elif kind == "HOME_POSITION":
            self.home_set = True
        elif kind == "GPS_GLOBAL_ORIGIN":
            self.origin_set = True
        elif kind == "GPS_RAW_INT":
            self.gps_fix_type = int(msg.fix_type)  # type: ignore[attr-defined]
        elif kind == "SYS_STATUS":
            remaining = int(msg.battery_remaining)  # type: ignore[attr-defined]
            if remaining > 100:
                self.bad_messages += 1  # battery_remaining is 0..100 %, or -1 when not sent
                return
            self.battery_pct = float(remaining) if remaining >= 0 else None
        elif kind == "MOUNT_STATUS":
            self.cam_pitch_rad = math.radians(float(msg.pointing_a) / 100.0)  # type: ignore[attr-defined]
            self.mount_reported = True
        elif kind == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            w, x, y, z = (float(v) for v in msg.q)  # type: ignore[attr-defined]
            if all(math.isfinite(v) for v in (w, x, y, z)):
                self.cam_pitch_rad = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
                self.mount_reported = True
        elif kind == "STATUSTEXT":
            self.status_text = str(msg.text)  # type: ignore[attr-defined]

    def snapshot(self, now_s: float, link_lost_s: float) -> LinkState:
        """Immutable ENU view of the current values."""
        pose = None
        if self.have_position:
            x, y, z = ned_to_enu_position(self.x_ned_m, self.y_ned_m, self.z_ned_m)
            ox, oy, oz = self.offset_enu_m
            pose = Pose(
                x_m=x + ox,
                y_m=y + oy,
                z_m=z + oz,
                yaw_rad=ned_to_enu_yaw(self.yaw_ned_rad),
                roll_rad=self.roll_rad,
                pitch_rad=self.pitch_rad,
                cam_pitch_rad=self.cam_pitch_rad,
            )
        vel = ned_to_enu_position(self.vx_ned_m_s, self.vy_ned_m_s, self.vz_ned_m_s)
        landed: bool | None = None
        if self.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND:
            landed = True
        elif self.landed_state in (
            mavlink2.MAV_LANDED_STATE_IN_AIR,
            mavlink2.MAV_LANDED_STATE_TAKEOFF,
            mavlink2.MAV_LANDED_STATE_LANDING,
        ):
            landed = False
        ekf_ok = None
        if self.ekf_flags is not None:
            ekf_ok = (self.ekf_flags & EKF_LOCAL_OK_FLAGS) == EKF_LOCAL_OK_FLAGS and not (
                self.ekf_flags & mavlink2.EKF_UNINITIALIZED
            )
        hb_age = now_s - self.heartbeat_time_s
        return LinkState(
            connected=hb_age <= link_lost_s,
            flavor=self.flavor,
            system_id=self.system_id,
            mode=mode_name(self.flavor, self.custom_mode) if self.flavor else "UNKNOWN",
            armed=self.armed,
            landed=landed,
            pose=pose,
            velocity_enu_m_s=vel,
            position_age_s=now_s - self.position_time_s,
            ekf_ok=ekf_ok,
            home_set=self.home_set,
            origin_set=self.origin_set,
            gps_fix_type=self.gps_fix_type,
            battery_pct=self.battery_pct,
            heartbeat_age_s=hb_age,
            reconnects=self.reconnects,
            bad_messages=self.bad_messages,
            status_text=self.status_text,
            reboots=self.reboots,
        )
