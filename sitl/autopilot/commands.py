"""COMMAND_LONG / COMMAND_INT handling of the emulated autopilot, each answered with COMMAND_ACK.

Supported: COMPONENT_ARM_DISARM (force = 21196), DO_SET_MODE, NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH, NAV_LOITER_UNLIM, DO_CHANGE_SPEED, DO_SET_HOME, REQUEST_MESSAGE,
REQUEST_AUTOPILOT_CAPABILITIES, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, DO_MOUNT_CONTROL
(ArduPilot gimbal) and DO_GIMBAL_MANAGER_PITCHYAW (PX4 gimbal). Anything else is
MAV_RESULT_UNSUPPORTED. A refusal comes with a STATUSTEXT saying why, as the real autopilots do.
Each handler returns the effects (:mod:`sitl.autopilot.effects`) for the autopilot to apply, the
COMMAND_ACK among them; it only calls the autopilot's own operations that answer (arm, takeoff,
set_mode).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.effects import (
    Effect,
    Send,
    SendBuilt,
    SetGimbalPitch,
    SetHome,
    SetSpeedLimit,
    SetStreamInterval,
    Status,
)
from sitl.autopilot.telemetry import BUILDERS
from sitl.autopilot.view import AutopilotView

__all__ = ["ack", "handle_command_int", "handle_command_long", "set_gimbal_pitch_deg", "set_mode_from"]

M = mavlink
_GIMBAL_COMPONENTS = (0, 1, M.MAV_COMP_ID_GIMBAL)
_MAX_INTERVAL_US = 2**31 - 1  # MESSAGE_INTERVAL.interval_us is an int32


def ack(ap: AutopilotView, msg: mavlink.MAVLink_message, command: int, result: int) -> Send:
    """COMMAND_ACK for ``command`` back to the sender of ``msg``."""
    return Send(ap.mav.command_ack_encode(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))


def set_gimbal_pitch_deg(ap: AutopilotView, pitch_deg: float) -> SetGimbalPitch:
    """Point the emulated gimbal: pitch in degrees (positive up), clipped to the camera's range."""
    c = ap.ccfg
    pitch = float(np.clip(pitch_deg, c.pitch_min_deg, c.pitch_max_deg))
    return SetGimbalPitch(math.radians(pitch))


def set_mode_from(
    ap: AutopilotView, base_mode: float, custom_mode: float, sub_mode: float | None, fx: list[Effect]
) -> int:
    """Apply DO_SET_MODE / SET_MODE values; returns the MAV_RESULT (a refusal's STATUSTEXT goes to ``fx``)."""
    if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
        return M.MAV_RESULT_DENIED
    if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return M.MAV_RESULT_UNSUPPORTED
    sub = (
        int(sub_mode)
        if sub_mode is not None and math.isfinite(sub_mode)
        else (0 if sub_mode is not None else None)
    )
    spec = ap.flavor.decode_custom_mode(int(custom_mode) & 0xFFFFFFFF, sub)
    if spec is None:
        fx.append(Status(M.MAV_SEVERITY_WARNING, f"Unknown mode {int(custom_mode)}"))
        return M.MAV_RESULT_DENIED
    ok, why = ap.set_mode(spec, "(command)")
    if not ok:
        fx.append(Status(M.MAV_SEVERITY_CRITICAL, why))
        return M.MAV_RESULT_DENIED if ap.flavor.name == "px4" else M.MAV_RESULT_FAILED
    return M.MAV_RESULT_ACCEPTED


def _refused(result: int, why: str, fx: list[Effect]) -> int:
    if why:
        fx.append(Status(M.MAV_SEVERITY_CRITICAL, why))
    return result


def _takeoff_alt_m(ap: AutopilotView, p7: float) -> float:
    """NAV_TAKEOFF param7 as height above home: ArduPilot relative, PX4 AMSL (NaN = MIS_TAKEOFF_ALT)."""
    if ap.flavor.name == "ardupilot":
        if not math.isfinite(p7) or p7 <= 0:
            return ap.param("PILOT_TKOFF_ALT") / 100.0
        return p7
    default = ap.param("MIS_TAKEOFF_ALT")
    if not math.isfinite(p7):
        return default
    rel = p7 - (ap.geo.alt_m + float(ap.home_m[2]))
    return rel if rel > 0.1 else default


def _request_message(ap: AutopilotView, msg_id: float) -> int:
    if not math.isfinite(msg_id) or int(msg_id) not in BUILDERS:
        return M.MAV_RESULT_DENIED
    return -int(msg_id) - 1  # sent after the ACK (encoded as a negative "send this" marker)


def _message_interval(msg_id: float, interval_us: float, fx: list[Effect]) -> int:
    if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
        return M.MAV_RESULT_DENIED
    mid = int(msg_id)
    if mid not in BUILDERS:
        return M.MAV_RESULT_DENIED
    iv = int(interval_us)
    if iv > _MAX_INTERVAL_US:
        return M.MAV_RESULT_DENIED  # MESSAGE_INTERVAL could not report it
    fx.append(SetStreamInterval(mid, None if iv == 0 else (-1.0 if iv < 0 else iv / 1e6)))
    return M.MAV_RESULT_ACCEPTED


def _set_home(ap: AutopilotView, p1: float, lat: float, lon: float, alt: float, fx: list[Effect]) -> int:
    if p1 == 1:
        s = ap.state
        fx.append(SetHome(np.array([s.x_m, s.y_m, s.z_m])))
    else:
        if (
            not (math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt))
            or abs(lat) > 90
            or abs(lon) > 180
        ):
            return M.MAV_RESULT_DENIED
        if abs(alt - ap.geo.alt_m) > ap.cfg.home_max_alt_diff_m:
            return M.MAV_RESULT_FAILED  # ArduCopter's set_home: too far from the EKF origin vertically
        fx.append(SetHome(np.array(ap.geo.to_enu(lat, lon, alt))))
    fx.append(SendBuilt(M.MAVLINK_MSG_ID_HOME_POSITION))
    return M.MAV_RESULT_ACCEPTED


def _run(
    ap: AutopilotView, cmd: int, p: tuple[float, ...], lat: float, lon: float, alt: float, fx: list[Effect]
) -> int:
    """Execute one command, its effects into ``fx``; returns MAV_RESULT (or a negative marker: ACK
    then send message -r-1)."""
    if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        result, why = ap.arm(p[0] >= 0.5, int(p[1]) == 21196 if math.isfinite(p[1]) else False)
        return _refused(result, why, fx) if result != M.MAV_RESULT_ACCEPTED else result
    if cmd == M.MAV_CMD_DO_SET_MODE:
        return set_mode_from(ap, p[0], p[1], p[2], fx)
    if cmd == M.MAV_CMD_NAV_TAKEOFF:
        result, why = ap.takeoff(_takeoff_alt_m(ap, alt))
        return _refused(result, why, fx) if result != M.MAV_RESULT_ACCEPTED else result
    if cmd in (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_UNLIM):
        name = {
            M.MAV_CMD_NAV_LAND: ap.flavor.land_mode,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: ap.flavor.rtl_mode,
            M.MAV_CMD_NAV_LOITER_UNLIM: ap.flavor.hold_mode,
        }[cmd]
        ok, why = ap.set_mode(ap.flavor.mode(name), "(command)")
        return M.MAV_RESULT_ACCEPTED if ok else _refused(M.MAV_RESULT_DENIED, why, fx)
    if cmd == M.MAV_CMD_DO_CHANGE_SPEED:
        if not (math.isfinite(p[1]) and 0 < p[1] <= 100):
            return M.MAV_RESULT_DENIED
        fx.append(SetSpeedLimit(min(float(p[1]), ap.vcfg.max_speed_m_s)))
        return M.MAV_RESULT_ACCEPTED
    if cmd == M.MAV_CMD_DO_SET_HOME:
        return _set_home(ap, p[0], lat, lon, alt, fx)
    if cmd == M.MAV_CMD_REQUEST_MESSAGE:
        return _request_message(ap, p[0])
    if cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
        return -M.MAVLINK_MSG_ID_AUTOPILOT_VERSION - 1
    if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
        return _message_interval(p[0], p[1], fx)
    if cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        iv = ap.streams.interval(int(p[0]))
        fx.append(Send(ap.mav.message_interval_encode(int(p[0]) & 0xFFFF, int(iv * 1e6) if iv > 0 else -1)))
        return M.MAV_RESULT_ACCEPTED
    if cmd == M.MAV_CMD_DO_MOUNT_CONTROL or cmd == M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
        if ap.flavor.name == "ardupilot" and "MNT1_TYPE" in ap.params and int(ap.param("MNT1_TYPE")) == 0:
            return M.MAV_RESULT_FAILED  # no mount configured: ArduPilot answers FAILED (issue 17)
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED
        fx.append(set_gimbal_pitch_deg(ap, p[0]))
        return M.MAV_RESULT_ACCEPTED
    return M.MAV_RESULT_UNSUPPORTED


def _finish(
    ap: AutopilotView, msg: mavlink.MAVLink_message, cmd: int, result: int, fx: list[Effect]
) -> list[Effect]:
    if result < 0:
        return [*fx, ack(ap, msg, cmd, M.MAV_RESULT_ACCEPTED), SendBuilt(-result - 1)]
    return [*fx, ack(ap, msg, cmd, result)]


def _targets_me(ap: AutopilotView, msg: mavlink.MAVLink_message) -> bool:
    if msg.target_system not in (0, ap.sysid):
        return False
    gimbal = msg.command in (M.MAV_CMD_DO_MOUNT_CONTROL, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW)
    return msg.target_component in (_GIMBAL_COMPONENTS if gimbal else (0, 1))


def handle_command_long(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    """COMMAND_LONG: params 1-7 as floats (param5-7 = lat, lon, alt where a command has them)."""
    if not _targets_me(ap, msg):
        return []
    p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
    fx: list[Effect] = []
    return _finish(ap, msg, msg.command, _run(ap, msg.command, p, p[4], p[5], p[6], fx), fx)


def handle_command_int(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    """COMMAND_INT: x / y are degE7 (or local units for local frames), z is the altitude."""
    if not _targets_me(ap, msg):
        return []
    p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
    alt = msg.z
    if msg.frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
        alt = msg.z + ap.geo.alt_m + float(ap.home_m[2])
    fx: list[Effect] = []
    return _finish(ap, msg, msg.command, _run(ap, msg.command, p, msg.x / 1e7, msg.y / 1e7, alt, fx), fx)
