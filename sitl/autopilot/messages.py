"""Incoming MAVLink messages of the emulated autopilot, except commands (see :mod:`sitl.autopilot.commands`).

Parameter protocol, mission protocol (no missions: count 0), TIMESYNC, PING, SET_MODE,
REQUEST_DATA_STREAM, gimbal pitch, SETUP_SIGNING, and the position-target setpoints with their
type_mask and frame semantics. A message addressed to another system is ignored; a malformed one (non-finite or
absurd values, unknown frame) is dropped and counted in ``Autopilot.counters``. Every handler returns
its effects (:mod:`sitl.autopilot.effects`); :func:`dispatch` has the autopilot apply them.
"""

from __future__ import annotations

import logging
import math
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.avoidance import parse_obstacle_distance
from sitl.autopilot.commands import (
    ack,
    handle_command_int,
    handle_command_long,
    set_gimbal_pitch_deg,
    set_mode_from,
)
from sitl.autopilot.control import Target
from sitl.autopilot.effects import Count, Effect, Send, SendBuilt, SetProximity, SetStreamInterval, Status
from sitl.autopilot.frames import body_to_enu, ned_to_enu, yaw_ned_to_enu
from sitl.autopilot.signing import SigningStoreError
from sitl.autopilot.streams import DATA_STREAMS
from sitl.autopilot.view import AutopilotView

__all__ = ["dispatch", "parse_local_target"]

logger = logging.getLogger(__name__)
M = mavlink

# POSITION_TARGET_TYPEMASK bits
_IGN_X, _IGN_Y, _IGN_Z = 1, 2, 4
_IGN_VX, _IGN_VY, _IGN_VZ = 8, 16, 32
_IGN_ACC = 64 | 128 | 256
_IGN_YAW, _IGN_YAW_RATE = 1024, 2048

_LOCAL_FRAMES = {
    M.MAV_FRAME_LOCAL_NED,
    M.MAV_FRAME_LOCAL_OFFSET_NED,
    M.MAV_FRAME_BODY_NED,
    M.MAV_FRAME_BODY_OFFSET_NED,
    M.MAV_FRAME_BODY_FRD,
}
_GLOBAL_FRAMES = {
    M.MAV_FRAME_GLOBAL_INT,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    M.MAV_FRAME_GLOBAL,
    M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
}
_MAX_ABS_POS_M = 10_000.0
_MAX_ABS_VEL_M_S = 100.0


def _for_me(ap: AutopilotView, msg: mavlink.MAVLink_message, any_component: bool = False) -> bool:
    ts = getattr(msg, "target_system", 0)
    tc = getattr(msg, "target_component", 0)
    return ts in (0, ap.sysid) and (any_component or tc in (0, 1))


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def parse_local_target(
    ap: AutopilotView, frame: int, mask: int, pos_ned: tuple[float, float, float], vel_ned: tuple[float, float, float],
    yaw_ned: float, yaw_rate_ned: float,
) -> Target | None:  # fmt: skip
    """A SET_POSITION_TARGET_LOCAL_NED as a world-ENU :class:`Target`, or None if unusable."""
    if frame not in _LOCAL_FRAMES:
        return None
    use_p = [not (mask & b) for b in (_IGN_X, _IGN_Y, _IGN_Z)]
    use_v = [not (mask & b) for b in (_IGN_VX, _IGN_VY, _IGN_VZ)]
    use_yaw, use_rate = not (mask & _IGN_YAW), not (mask & _IGN_YAW_RATE)
    if not (any(use_p) or any(use_v) or use_yaw or use_rate):
        return None  # acceleration-only or empty: not supported
    used = [x for x, u in zip(pos_ned, use_p, strict=True) if u] + [
        x for x, u in zip(vel_ned, use_v, strict=True) if u
    ]
    used += [yaw_ned] if use_yaw else []
    used += [yaw_rate_ned] if use_rate else []
    if not _finite(*used):
        return None
    if any(abs(x) > _MAX_ABS_POS_M for x, u in zip(pos_ned, use_p, strict=True) if u):
        return None
    if any(abs(x) > _MAX_ABS_VEL_M_S for x, u in zip(vel_ned, use_v, strict=True) if u):
        return None
    s = ap.state
    here = (s.x_m, s.y_m, s.z_m)
    body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD)
    p = [0.0 if not u else x for x, u in zip(pos_ned, use_p, strict=True)]
    v = [0.0 if not u else x for x, u in zip(vel_ned, use_v, strict=True)]
    if body:
        pe = body_to_enu(p[0], p[1], p[2], s.yaw_rad)
        ve = body_to_enu(v[0], v[1], v[2], s.yaw_rad)
    else:
        pe = ned_to_enu(*p)
        ve = ned_to_enu(*v)
    if frame != M.MAV_FRAME_LOCAL_NED:
        pe = tuple(a + b for a, b in zip(pe, here, strict=True))
    # ENU axis k takes NED component: x <- east (1), y <- north (0), z <- down (2)
    ned_axis = (1, 0, 2)
    pos = tuple(
        pe[k] if use_p[ned_axis[k]] or (body and any(use_p[:2]) and k < 2) else None for k in range(3)
    )
    vel = tuple(
        ve[k] if use_v[ned_axis[k]] or (body and any(use_v[:2]) and k < 2) else None for k in range(3)
    )
    yaw = None
    if use_yaw:
        yaw = yaw_ned_to_enu(yaw_ned)
        if frame == M.MAV_FRAME_BODY_OFFSET_NED:
            yaw = s.yaw_rad - yaw_ned
    rate = -yaw_rate_ned if use_rate else None
    return Target(pos, vel, yaw, rate, ap.time_boot_s)  # type: ignore[arg-type]


def _setpoint_local(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    t = parse_local_target(
        ap,
        msg.coordinate_frame,
        msg.type_mask,
        (msg.x, msg.y, msg.z),
        (msg.vx, msg.vy, msg.vz),
        msg.yaw,
        msg.yaw_rate,
    )
    if t is None:
        return [Count("bad_setpoint")]
    ap.accept_setpoint(t)
    return []


def _setpoint_global(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    if msg.coordinate_frame not in _GLOBAL_FRAMES:
        return [Count("bad_setpoint")]
    mask = msg.type_mask
    pos_ned = (0.0, 0.0, 0.0)
    if (mask & (_IGN_X | _IGN_Y | _IGN_Z)) != (_IGN_X | _IGN_Y | _IGN_Z):
        lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
        alt = msg.alt
        if msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT):
            alt += ap.geo.alt_m + float(ap.home_m[2])
        elif msg.coordinate_frame == M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT:
            alt += ap.geo.alt_m
        if not (_finite(lat, lon, alt) and abs(lat) <= 90 and abs(lon) <= 180):
            return [Count("bad_setpoint")]
        x, y, z = ap.geo.to_enu(lat, lon, alt)
        pos_ned = (y, x, -z)
    t = parse_local_target(
        ap, M.MAV_FRAME_LOCAL_NED, mask, pos_ned, (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate
    )
    if t is None:
        return [Count("bad_setpoint")]
    ap.accept_setpoint(t)
    return []


def _param_value(ap: AutopilotView, index: int) -> list[Effect]:
    p = ap.params.by_index(index)
    if p is None:
        return []
    return [
        Send(
            ap.mav.param_value_encode(
                p.name.encode(), ap.params.wire_value(p), p.mav_type, len(ap.params), index
            )
        )
    ]


def _param_request_list(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    return [fx for i in range(len(ap.params)) for fx in _param_value(ap, i)]


def _param_request_read(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    if msg.param_index >= 0:
        return _param_value(ap, msg.param_index)
    i = ap.params.index_of(_param_name(msg.param_id))
    return _param_value(ap, i) if i >= 0 else []


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0].strip()


def _param_set(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    name = _param_name(msg.param_id)
    p = ap.params.set_from_wire(name, msg.param_value, msg.param_type)  # the store's own update
    if p is None:
        logger.debug("vehicle %d: PARAM_SET of unknown %r ignored", ap.sysid, name)
        return []
    return _param_value(ap, ap.params.index_of(name))


def _mission(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    mtype = getattr(msg, "mission_type", 0)
    name = msg.get_type()
    if name == "MISSION_REQUEST_LIST":
        return [Send(ap.mav.mission_count_encode(msg.get_srcSystem(), msg.get_srcComponent(), 0, mtype))]
    if name == "MISSION_CLEAR_ALL" or (name == "MISSION_COUNT" and msg.count == 0):
        result = M.MAV_MISSION_ACCEPTED
    elif name == "MISSION_COUNT":
        result = M.MAV_MISSION_UNSUPPORTED
    else:  # MISSION_REQUEST(_INT) for an item that does not exist
        result = M.MAV_MISSION_INVALID_SEQUENCE
    return [Send(ap.mav.mission_ack_encode(msg.get_srcSystem(), msg.get_srcComponent(), result, mtype))]


def _timesync(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    if msg.tc1 == 0:
        return [Send(ap.mav.timesync_encode(time.monotonic_ns(), msg.ts1))]
    return []


def _ping(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    if msg.target_system == 0:
        return [Send(ap.mav.ping_encode(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))]
    return []


def _set_mode(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    fx: list[Effect] = []
    result = set_mode_from(ap, msg.base_mode, msg.custom_mode, None, fx)
    return [*fx, ack(ap, msg, M.MAV_CMD_DO_SET_MODE, result)]


def _request_data_stream(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    streams = list(DATA_STREAMS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
    rate = msg.req_message_rate
    fx: list[Effect] = []
    for sid in streams:
        for mid in DATA_STREAMS.get(sid, ()):
            if not (msg.start_stop and rate > 0):
                fx.append(SetStreamInterval(mid, 0.0))
                continue
            # one scheduler serves every client: a GCS asking 4 Hz must not slow a companion's 20 Hz
            # (the groups do not share a message, so each mid's current interval is still the one in force)
            current = ap.streams.interval(mid)
            fx.append(SetStreamInterval(mid, min(current, 1.0 / rate) if current > 0 else 1.0 / rate))
    return fx


def _set_origin(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    # the EKF origin is already set (world (0, 0, 0)); like ArduPilot, report the one in use
    return [SendBuilt(M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN)]


def _gimbal_pitchyaw(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    if _finite(msg.pitch):
        return [set_gimbal_pitch_deg(ap, math.degrees(msg.pitch))]
    return []


def _setup_signing(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    """Install (or, all zero, clear) the signing key. It only gets here past the link's signature
    check, so with a key installed it must be signed with that key (docs/protocol.md)."""
    if ap.signing is None:
        return []
    if ap.armed and ap.flavor.setup_signing_disarmed_only:
        return [Status(M.MAV_SEVERITY_WARNING, "ERROR: Won't setup signing when armed")]
    key = bytes(msg.secret_key)  # ValueError on out-of-range values: dropped and counted
    try:
        ap.signing.install(key, int(msg.initial_timestamp))  # the link's signing store
    except SigningStoreError as err:
        logger.warning("vehicle %d: %s", ap.sysid, err)
        return [Status(M.MAV_SEVERITY_WARNING, "ERROR: Failed to save signing key")]
    logger.info(
        "vehicle %d: signing %s by SETUP_SIGNING from %d/%d",
        ap.sysid, "on" if ap.signing.enabled else "off", msg.get_srcSystem(), msg.get_srcComponent(),
    )  # fmt: skip
    return []


def _obstacle_distance(ap: AutopilotView, msg: mavlink.MAVLink_message) -> list[Effect]:
    """OBSTACLE_DISTANCE from a companion (PX4 Collision Prevention / ArduPilot proximity type 2)."""
    prox = parse_obstacle_distance(msg, ap.time_boot_s)
    if prox is None:
        return [Count("bad_obstacle_distance")]
    return [SetProximity(prox)]


def dispatch(ap: AutopilotView, msg: mavlink.MAVLink_message) -> None:
    """Route one incoming message and have the autopilot apply the handler's effects; exceptions
    from bad field values are caught and counted."""
    name = msg.get_type()
    handlers = {
        "COMMAND_LONG": (handle_command_long, True),
        "COMMAND_INT": (handle_command_int, True),
        "SET_POSITION_TARGET_LOCAL_NED": (_setpoint_local, False),
        "SET_POSITION_TARGET_GLOBAL_INT": (_setpoint_global, False),
        "PARAM_REQUEST_LIST": (_param_request_list, False),
        "PARAM_REQUEST_READ": (_param_request_read, False),
        "PARAM_SET": (_param_set, False),
        "MISSION_REQUEST_LIST": (_mission, False),
        "MISSION_COUNT": (_mission, False),
        "MISSION_CLEAR_ALL": (_mission, False),
        "MISSION_REQUEST_INT": (_mission, False),
        "MISSION_REQUEST": (_mission, False),
        "TIMESYNC": (_timesync, True),
        "PING": (_ping, True),
        "SET_MODE": (_set_mode, True),
        "REQUEST_DATA_STREAM": (_request_data_stream, False),
        "GIMBAL_MANAGER_SET_PITCHYAW": (_gimbal_pitchyaw, True),
        "SET_GPS_GLOBAL_ORIGIN": (_set_origin, True),
        "SETUP_SIGNING": (_setup_signing, False),
        "OBSTACLE_DISTANCE": (_obstacle_distance, True),
    }
    entry = handlers.get(name)
    if entry is None:
        return
    fn, any_component = entry
    if not _for_me(ap, msg, any_component):
        return
    try:
        ap.apply(fn(ap, msg))
    except (ValueError, TypeError, OverflowError, AttributeError, KeyError) as err:
        ap.apply([Count("bad_message")])
        logger.debug("vehicle %d: dropped %s: %s", ap.sysid, name, err)
