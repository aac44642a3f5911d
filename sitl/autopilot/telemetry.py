"""Telemetry of the emulated autopilot: the message builders.

Builders read an autopilot (:class:`~sitl.autopilot.view.AutopilotView`) and return pymavlink messages
in MAVLink's NED/FRD conventions (the ENU -> NED conversion is done here and in
:mod:`sitl.autopilot.frames` only). When each stream is sent is :mod:`sitl.autopilot.streams`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.frames import enu_to_ned, yaw_enu_to_ned
from sitl.autopilot.view import AutopilotView

__all__ = ["BUILDERS", "build"]

M = mavlink

# every sensor the emulated autopilot reports in SYS_STATUS (present = enabled = healthy when ready)
_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_GEOFENCE
)
# MAVSDK reads local/global position health from the GPS bit; it stands for "position estimate ok"
_POSITION = M.MAV_SYS_STATUS_SENSOR_GPS
_PREARM = M.MAV_SYS_STATUS_PREARM_CHECK

CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_COMPASS_CALIBRATION
)


def _ms(ap: AutopilotView) -> int:
    return int(ap.time_boot_s * 1000.0) & 0xFFFFFFFF


def heartbeat(ap: AutopilotView) -> mavlink.MAVLink_message:
    """HEARTBEAT: quadrotor, flavour autopilot, custom mode, armed flag, STANDBY/ACTIVE."""
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if ap.mode.behavior.value != "hold" or ap.mode.name in ("AUTO_LOITER", "BRAKE", "LOITER"):
        base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
    if ap.mode.behavior.value != "hold" and ap.mode.name != "GUIDED":
        base |= M.MAV_MODE_FLAG_AUTO_ENABLED
    if ap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
    return ap.mav.heartbeat_encode(
        M.MAV_TYPE_QUADROTOR, ap.flavor.mav_autopilot, base, ap.mode.custom_mode, status, 3
    )


def sys_status(ap: AutopilotView) -> mavlink.MAVLink_message:
    """SYS_STATUS: sensor bits (position and pre-arm healthy once the estimate is ready), battery."""
    present = _SENSORS | _POSITION | _PREARM
    health = _SENSORS | (_POSITION if ap.position_ok else 0) | (_PREARM if ap.armable else 0)
    volt_mv, remaining = ap.battery_voltage_mv, ap.battery_remaining_pct
    return ap.mav.sys_status_encode(present, present, health, 150, volt_mv, 800, remaining, 0, 0, 0, 0, 0, 0)


def autopilot_version(ap: AutopilotView) -> mavlink.MAVLink_message:
    """AUTOPILOT_VERSION with the capability bits MAVSDK and QGroundControl check."""
    custom = [0] * 8
    uid = 0x47534D000000 + ap.sysid  # "GSM" + system id
    return ap.mav.autopilot_version_encode(
        CAPABILITIES, ap.flavor.flight_sw_version, 0, 0, 0, custom, custom, custom, 0x1209, 0x5741, uid
    )


def local_position_ned(ap: AutopilotView) -> mavlink.MAVLink_message:
    """LOCAL_POSITION_NED: world ENU (the shared EKF origin is world (0, 0, 0)) as NED."""
    s = ap.state
    n, e, d = enu_to_ned(s.x_m, s.y_m, s.z_m)
    vn, ve, vd = enu_to_ned(s.vx_m_s, s.vy_m_s, s.vz_m_s)
    return ap.mav.local_position_ned_encode(_ms(ap), n, e, d, vn, ve, vd)


def attitude(ap: AutopilotView) -> mavlink.MAVLink_message:
    """ATTITUDE: roll/pitch from the vehicle model (0 if it has none), NED yaw, yaw rate."""
    s = ap.state
    roll, pitch = ap.roll_pitch_rad
    return ap.mav.attitude_encode(
        _ms(ap), roll, pitch, yaw_enu_to_ned(s.yaw_rad), 0.0, 0.0, -s.yaw_rate_rad_s
    )


def attitude_quaternion(ap: AutopilotView) -> mavlink.MAVLink_message:
    """ATTITUDE_QUATERNION (w, x, y, z) of the NED attitude (yaw only plus small roll/pitch)."""
    s = ap.state
    roll, pitch = ap.roll_pitch_rad
    yaw = yaw_enu_to_ned(s.yaw_rad)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
    return ap.mav.attitude_quaternion_encode(_ms(ap), *q, 0.0, 0.0, -s.yaw_rate_rad_s, [0.0] * 4)


def global_position_int(ap: AutopilotView) -> mavlink.MAVLink_message:
    """GLOBAL_POSITION_INT from the geodetic origin; relative_alt above home."""
    s = ap.state
    lat, lon, alt = ap.geo.to_geodetic(s.x_m, s.y_m, s.z_m)
    vn, ve, vd = enu_to_ned(s.vx_m_s, s.vy_m_s, s.vz_m_s)
    hdg = int(round(math.degrees(yaw_enu_to_ned(s.yaw_rad)) % 360.0 * 100)) % 36000
    rel = s.z_m - float(ap.home_m[2])
    return ap.mav.global_position_int_encode(
        _ms(ap), int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(rel * 1000),
        int(vn * 100), int(ve * 100), int(vd * 100), hdg,
    )  # fmt: skip


def gps_raw_int(ap: AutopilotView) -> mavlink.MAVLink_message:
    """GPS_RAW_INT: a 3D fix with 12 satellites when GPS is emulated, NO_GPS otherwise."""
    s = ap.state
    lat, lon, alt = ap.geo.to_geodetic(s.x_m, s.y_m, s.z_m)
    usec = int(ap.time_boot_s * 1e6)
    if not ap.cfg.gps_enabled:
        return ap.mav.gps_raw_int_encode(usec, M.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    vel = int(math.hypot(s.vx_m_s, s.vy_m_s) * 100)
    return ap.mav.gps_raw_int_encode(
        usec, M.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), 80, 120, vel, 65535, 12
    )


def home_position(ap: AutopilotView) -> mavlink.MAVLink_message:
    """HOME_POSITION: geodetic and local (NED) home."""
    h = ap.home_m
    lat, lon, alt = ap.geo.to_geodetic(float(h[0]), float(h[1]), float(h[2]))
    n, e, d = enu_to_ned(float(h[0]), float(h[1]), float(h[2]))
    q = [1.0, 0.0, 0.0, 0.0]
    return ap.mav.home_position_encode(
        int(lat * 1e7), int(lon * 1e7), int(alt * 1000), n, e, d, q, 0.0, 0.0, 0.0, int(ap.time_boot_s * 1e6)
    )


def gps_global_origin(ap: AutopilotView) -> mavlink.MAVLink_message:
    """GPS_GLOBAL_ORIGIN: the geodetic position of LOCAL_NED (0, 0, 0)."""
    g = ap.geo
    return ap.mav.gps_global_origin_encode(
        int(g.lat_deg * 1e7), int(g.lon_deg * 1e7), int(g.alt_m * 1000), int(ap.time_boot_s * 1e6)
    )


def extended_sys_state(ap: AutopilotView) -> mavlink.MAVLink_message:
    """EXTENDED_SYS_STATE: multicopter, landed state."""
    return ap.mav.extended_sys_state_encode(M.MAV_VTOL_STATE_UNDEFINED, ap.landed_state)


def battery_status(ap: AutopilotView) -> mavlink.MAVLink_message:
    """BATTERY_STATUS: a 4S pack discharged by flight time."""
    cell = ap.battery_voltage_mv // 4
    volts = [cell] * 4 + [65535] * 6
    return ap.mav.battery_status_encode(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, volts, 800, -1, -1,
        ap.battery_remaining_pct, int(ap.battery_time_left_s), M.MAV_BATTERY_CHARGE_STATE_OK, [0] * 4, 0, 0,
    )  # fmt: skip


def vfr_hud(ap: AutopilotView) -> mavlink.MAVLink_message:
    """VFR_HUD: speeds, heading (deg), relative altitude, climb rate."""
    s = ap.state
    gs = math.hypot(s.vx_m_s, s.vy_m_s)
    hdg = int(round(math.degrees(yaw_enu_to_ned(s.yaw_rad)))) % 360
    alt = s.z_m - float(ap.home_m[2])
    return ap.mav.vfr_hud_encode(gs, gs, hdg, 40 if ap.armed else 0, alt, s.vz_m_s)


def system_time(ap: AutopilotView) -> mavlink.MAVLink_message:
    """SYSTEM_TIME: wall-clock Unix time and simulated boot time."""
    return ap.mav.system_time_encode(int(time.time() * 1e6), _ms(ap))


def ekf_status_report(ap: AutopilotView) -> mavlink.MAVLink_message:
    """EKF_STATUS_REPORT (ArduPilot): all solution flags once the estimate is ready."""
    flags = 0x3FF if ap.position_ok else M.EKF_ATTITUDE
    return ap.mav.ekf_status_report_encode(flags, 0.01, 0.01, 0.01, 0.01, 0.0)


def mount_status(ap: AutopilotView) -> mavlink.MAVLink_message:
    """MOUNT_STATUS: the emulated gimbal's pitch in centidegrees (ArduPilot's mount report)."""
    pitch_cdeg = int(round(math.degrees(ap.state.cam_pitch_rad) * 100))
    return ap.mav.mount_status_encode(0, 0, pitch_cdeg, 0, 0, M.MAV_MOUNT_MODE_MAVLINK_TARGETING)


BUILDERS: dict[int, Callable[[AutopilotView], mavlink.MAVLink_message]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: ekf_status_report,
    M.MAVLINK_MSG_ID_MOUNT_STATUS: mount_status,
}


def build(ap: AutopilotView, msg_id: int) -> mavlink.MAVLink_message | None:
    """One message of id ``msg_id`` now, or None if the emulation has no builder for it."""
    fn = BUILDERS.get(msg_id)
    return fn(ap) if fn is not None else None
