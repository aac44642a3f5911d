"""pymavlink helpers of the SITL integration tests: connect, wait for messages, command, fly a pattern."""

from __future__ import annotations

import time

from pymavlink import mavutil

M = mavutil.mavlink
IGNORE_POS_ACC_YAW = 0b0000_1101_1100_0111  # use velocity + yaw rate only


def wait_for(conn: mavutil.mavfile, pred, timeout_s: float, what: str, types: list[str] | None = None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=types, blocking=True, timeout=0.5)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"timed out waiting for {what}")


def command(conn: mavutil.mavfile, sysid: int, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = wait_for(conn, lambda m: m.command == cmd, 5.0, f"ACK of {cmd}", ["COMMAND_ACK"])
    return ack.result


def set_mode(conn: mavutil.mavfile, sysid: int, flavor: str, name: str) -> int:
    if flavor == "px4":
        main, sub = {"OFFBOARD": (6, 0), "AUTO_LAND": (4, 6), "POSCTL": (3, 0), "AUTO_LOITER": (4, 3)}[name]
        return command(conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
    return command(
        conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, conn.mode_mapping()[name]
    )


def local_position(conn: mavutil.mavfile):
    """The newest LOCAL_POSITION_NED: drain what is queued, then take the next one."""
    while conn.recv_match(blocking=False) is not None:
        pass
    return wait_for(conn, lambda m: True, 5.0, "LOCAL_POSITION_NED", ["LOCAL_POSITION_NED"])


def send_velocity(conn: mavutil.mavfile, sysid: int, vn: float, ve: float, vd: float) -> None:
    conn.mav.set_position_target_local_ned_send(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, IGNORE_POS_ACC_YAW, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
    )


def connect(flavor: str, port: int) -> mavutil.mavfile:
    url = f"udpin:127.0.0.1:{port}" if flavor == "px4" else f"tcp:127.0.0.1:{port}"
    conn = mavutil.mavlink_connection(url, source_system=250, source_component=190)
    if flavor == "px4":
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert conn.wait_heartbeat(timeout=10) is not None
    return conn


def fly_once(conn: mavutil.mavfile, sysid: int, flavor: str, north_m_s: float) -> tuple[float, float]:
    """Arm, take off, fly north for 2 s by velocity setpoints, land; returns (north moved, peak altitude)."""
    wait_for(
        conn,
        lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
        10,
        "pre-arm ok",
        ["SYS_STATUS"],
    )
    if flavor == "ardupilot":
        assert set_mode(conn, sysid, flavor, "GUIDED") == M.MAV_RESULT_ACCEPTED
    assert command(conn, sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    takeoff_alt = 1.5 if flavor == "ardupilot" else float("nan")
    assert (
        command(
            conn, sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), takeoff_alt
        )
        == 0
    )
    target_up = 1.5 - 0.1 if flavor == "ardupilot" else 1.31 - 0.1
    # the floor is at z = 0 and the airframe centre rests 0.1 m above it
    up = wait_for(conn, lambda m: -m.z > target_up, 15, "takeoff altitude", ["LOCAL_POSITION_NED"])
    if flavor == "px4":
        for _ in range(5):  # PX4 wants a setpoint stream before OFFBOARD
            send_velocity(conn, sysid, 0, 0, 0)
            time.sleep(0.05)
        assert set_mode(conn, sysid, flavor, "OFFBOARD") == M.MAV_RESULT_ACCEPTED
    start = local_position(conn)
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        send_velocity(conn, sysid, north_m_s, 0, 0)
        time.sleep(0.1)
    send_velocity(conn, sysid, 0, 0, 0)
    time.sleep(0.5)
    moved = local_position(conn).x - start.x
    if flavor == "px4":
        assert set_mode(conn, sysid, flavor, "AUTO_LAND") == M.MAV_RESULT_ACCEPTED
    else:
        assert command(conn, sysid, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    wait_for(
        conn, lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 15, "landed", ["EXTENDED_SYS_STATE"]
    )
    wait_for(conn, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10, "auto disarm", ["HEARTBEAT"])
    return moved, -up.z
