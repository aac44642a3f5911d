"""The emulated autopilots honour OBSTACLE_DISTANCE as PX4 Collision Prevention and ArduPilot simple
avoidance document it: a real ``goalswarm sitl`` process on loopback, pymavlink as the client.

A virtual wall 2 m north of where the vehicle starts is reported as a depth sensor would see it
(72 body-FRD sectors of 5 deg, cm), a 1 m/s velocity setpoint flies toward it: with the feature on
the vehicle stops the margin short of it, with it off it flies through. Stale data (the sender
stops): PX4 treats every sector as "no data" and does not move (CP_GO_NO_DATA 0), ArduPilot stops
using the proximity data and flies on. PX4 documents Collision Prevention for Position mode only,
so with CP_DIST set an OFFBOARD flight is not limited (the default), unless the SITL's experiment
switch ``autopilot.px4_cp_offboard`` applies it there too.
"""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path

import pytest
from mav_helpers import M, command, connect, local_position, send_velocity, set_mode, wait_for
from pymavlink import mavutil
from sitl_proc import sitl_process

from tests.conftest import free_port

WALL_AHEAD_M = 2.0
MARGIN_M = 0.5
TOL_M = 0.12  # velocity lag and the 0.05 s physics step


def set_param(conn: mavutil.mavfile, name: str, value: float) -> None:
    conn.mav.param_set_send(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    got = wait_for(conn, lambda m: m.param_id == name, 5.0, f"PARAM_VALUE {name}", ["PARAM_VALUE"])
    assert got.param_value == pytest.approx(value), (name, got.param_value)


def wall_sectors(x_north_m: float, wall_north_m: float, yaw_ned_rad: float) -> list[int]:
    """72 body-FRD distances (cm) to the plane north = wall_north_m; 501 = none within 5 m."""
    out = []
    for i in range(72):
        heading = yaw_ned_rad + math.radians(5.0 * i)
        c = math.cos(heading)
        d = (wall_north_m - x_north_m) / c if c > 1e-3 else math.inf
        out.append(int(max(0.0, d) * 100) if d <= 5.0 else 501)
    return out


def send_obstacles(conn: mavutil.mavfile, distances: list[int]) -> None:
    conn.mav.obstacle_distance_send(
        int(time.monotonic() * 1e6), M.MAV_DISTANCE_SENSOR_UNKNOWN, distances, 5, 20, 500, 5.0, 0.0,
        M.MAV_FRAME_BODY_FRD,
    )  # fmt: skip


def take_off(conn: mavutil.mavfile, flavor: str) -> None:
    wait_for(
        conn, lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK, 10, "pre-arm ok",
        ["SYS_STATUS"],
    )  # fmt: skip
    if flavor == "ardupilot":
        assert set_mode(conn, 1, flavor, "GUIDED") == M.MAV_RESULT_ACCEPTED
    assert command(conn, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    alt = 1.5 if flavor == "ardupilot" else float("nan")
    nan = float("nan")
    assert command(conn, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, alt) == M.MAV_RESULT_ACCEPTED
    target = (1.5 if flavor == "ardupilot" else 1.31) - 0.15
    wait_for(conn, lambda m: -m.z > target, 20, "takeoff altitude", ["LOCAL_POSITION_NED"])
    if flavor == "px4":
        for _ in range(5):  # PX4 wants a setpoint stream before OFFBOARD
            send_velocity(conn, 1, 0, 0, 0)
            time.sleep(0.05)
        assert set_mode(conn, 1, flavor, "OFFBOARD") == M.MAV_RESULT_ACCEPTED


def fly_north(conn: mavutil.mavfile, wall_north_m: float | None, seconds: float) -> float:
    """1 m/s north for ``seconds`` (wall time), OBSTACLE_DISTANCE of the wall every 0.05 s unless
    ``wall_north_m`` is None; the north position at the end."""
    t_end = time.monotonic() + seconds
    x = local_position(conn).x
    while time.monotonic() < t_end:
        pos = conn.messages.get("LOCAL_POSITION_NED")
        att = conn.messages.get("ATTITUDE")
        if wall_north_m is not None and pos is not None and att is not None:
            send_obstacles(conn, wall_sectors(pos.x, wall_north_m, att.yaw))
        send_velocity(conn, 1, 1.0, 0, 0)
        while conn.recv_match(blocking=False) is not None:
            pass
        time.sleep(0.05)
    send_velocity(conn, 1, 0, 0, 0)
    time.sleep(0.3)
    x = local_position(conn).x
    return x


@pytest.mark.slow
@pytest.mark.parametrize(
    ("flavor", "enabled", "px4_cp_offboard"),
    [
        ("ardupilot", True, False),
        ("ardupilot", False, False),
        ("px4", True, True),  # the experiment switch: CP applied to OFFBOARD setpoints
        ("px4", True, False),  # as PX4 documents: CP_DIST set, but OFFBOARD is not limited
    ],
    ids=["ardupilot-on", "ardupilot-off", "px4-offboard-cp-on", "px4-documented"],
)
def test_wall_reported_by_obstacle_distance(
    flavor: str, enabled: bool, px4_cp_offboard: bool, tmp_path: Path
) -> None:
    port = free_port(socket.SOCK_DGRAM if flavor == "px4" else socket.SOCK_STREAM)
    args = ["--flavor", flavor, "--base-port", str(port), "--gcs-port", "0", "--speedup", "1"]
    if flavor == "px4":
        args += ["--px4-local-base", str(free_port(socket.SOCK_DGRAM))]
    if px4_cp_offboard:
        cfg = tmp_path / "sitl.yaml"
        cfg.write_text("autopilot:\n  px4_cp_offboard: true\n")
        args += ["--config", str(cfg)]
    limited = enabled and (flavor == "ardupilot" or px4_cp_offboard)
    with sitl_process(*args):
        conn = connect(flavor, port)
        if not conn.mavlink20():
            conn.auto_mavlink_version(bytes([253]))  # OBSTACLE_DISTANCE (id 330) is MAVLink 2 only
        if flavor == "px4":
            set_param(conn, "CP_DIST", MARGIN_M if enabled else -1.0)
        else:
            set_param(conn, "PRX1_TYPE", 2.0 if enabled else 0.0)
            set_param(conn, "AVOID_MARGIN", MARGIN_M)
            set_param(conn, "AVOID_BEHAVE", 1.0)  # stop
        take_off(conn, flavor)
        start = local_position(conn).x
        wall = start + WALL_AHEAD_M
        end = fly_north(conn, wall, 5.0)  # 5 m of travel unhindered
        if not limited:
            assert end > wall, (
                start,
                end,
            )  # the feature off (or PX4 OFFBOARD): straight through the reported wall
            conn.close()
            return
        assert wall - MARGIN_M - 0.3 < end <= wall - MARGIN_M + TOL_M, (start, end, wall)
        # stale: no OBSTACLE_DISTANCE any more
        after = fly_north(conn, None, 2.0)
        if flavor == "px4":  # every bin "no data", CP_GO_NO_DATA 0: no motion into it
            assert after <= wall - MARGIN_M + TOL_M, (end, after)
        else:  # ArduPilot stops using the stale proximity data
            assert after > end + 0.5, (end, after)
        conn.close()
