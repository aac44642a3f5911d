"""``goalswarm sitl`` flown by plain pymavlink with explicit messages, both flavours, plus tlogs and fuzzing."""

from __future__ import annotations

import random
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from sitl_proc import sitl_process

from tests.conftest import free_port

M = mavutil.mavlink
IGNORE_POS_ACC_YAW = 0b0000_1101_1100_0111  # use velocity + yaw rate only


def _wait(conn: mavutil.mavfile, pred, timeout_s: float, what: str, types: list[str] | None = None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = conn.recv_match(type=types, blocking=True, timeout=0.5)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"timed out waiting for {what}")


def _command(conn: mavutil.mavfile, sysid: int, cmd: int, *params: float) -> int:
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    ack = _wait(conn, lambda m: m.command == cmd, 5.0, f"ACK of {cmd}", ["COMMAND_ACK"])
    return ack.result


def _set_mode(conn: mavutil.mavfile, sysid: int, flavor: str, name: str) -> int:
    if flavor == "px4":
        main, sub = {"OFFBOARD": (6, 0), "AUTO_LAND": (4, 6), "POSCTL": (3, 0), "AUTO_LOITER": (4, 3)}[name]
        return _command(conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
    return _command(
        conn, sysid, M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, conn.mode_mapping()[name]
    )


def _local(conn: mavutil.mavfile):
    """The newest LOCAL_POSITION_NED: drain what is queued, then take the next one."""
    while conn.recv_match(blocking=False) is not None:
        pass
    return _wait(conn, lambda m: True, 5.0, "LOCAL_POSITION_NED", ["LOCAL_POSITION_NED"])


def _velocity(conn: mavutil.mavfile, sysid: int, vn: float, ve: float, vd: float) -> None:
    conn.mav.set_position_target_local_ned_send(
        0, sysid, 1, M.MAV_FRAME_LOCAL_NED, IGNORE_POS_ACC_YAW, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
    )


def _connect(flavor: str, port: int) -> mavutil.mavfile:
    url = f"udpin:127.0.0.1:{port}" if flavor == "px4" else f"tcp:127.0.0.1:{port}"
    conn = mavutil.mavlink_connection(url, source_system=250, source_component=190)
    if flavor == "px4":
        conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert conn.wait_heartbeat(timeout=10) is not None
    return conn


def fly_once(conn: mavutil.mavfile, sysid: int, flavor: str, north_m_s: float) -> tuple[float, float]:
    """Arm, take off, fly north for 2 s by velocity setpoints, land; returns (north moved, peak altitude)."""
    _wait(
        conn,
        lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
        10,
        "pre-arm ok",
        ["SYS_STATUS"],
    )
    if flavor == "ardupilot":
        assert _set_mode(conn, sysid, flavor, "GUIDED") == M.MAV_RESULT_ACCEPTED
    assert _command(conn, sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    takeoff_alt = 1.5 if flavor == "ardupilot" else float("nan")
    assert (
        _command(
            conn, sysid, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), takeoff_alt
        )
        == 0
    )
    target_up = 1.5 - 0.1 if flavor == "ardupilot" else 1.31 - 0.1
    # the floor is at z = 0 and the airframe centre rests 0.1 m above it
    up = _wait(conn, lambda m: -m.z > target_up, 15, "takeoff altitude", ["LOCAL_POSITION_NED"])
    if flavor == "px4":
        for _ in range(5):  # PX4 wants a setpoint stream before OFFBOARD
            _velocity(conn, sysid, 0, 0, 0)
            time.sleep(0.05)
        assert _set_mode(conn, sysid, flavor, "OFFBOARD") == M.MAV_RESULT_ACCEPTED
    start = _local(conn)
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        _velocity(conn, sysid, north_m_s, 0, 0)
        time.sleep(0.1)
    _velocity(conn, sysid, 0, 0, 0)
    time.sleep(0.5)
    moved = _local(conn).x - start.x
    if flavor == "px4":
        assert _set_mode(conn, sysid, flavor, "AUTO_LAND") == M.MAV_RESULT_ACCEPTED
    else:
        assert _command(conn, sysid, M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    _wait(
        conn, lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 15, "landed", ["EXTENDED_SYS_STATE"]
    )
    _wait(conn, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 10, "auto disarm", ["HEARTBEAT"])
    return moved, -up.z


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_pymavlink_flight_and_tlog(flavor: str, tmp_path: Path) -> None:
    """Arm, takeoff, velocity setpoint and land with explicit messages; position follows the command; the tlog reads back."""
    port = free_port(2 if flavor == "px4" else 1)
    args = [
        "--flavor",
        flavor,
        "--base-port",
        str(port),
        "--gcs-port",
        "0",
        "--tlog-dir",
        str(tmp_path),
        "--speedup",
        "2",
    ]
    if flavor == "px4":
        args += ["--px4-local-base", str(free_port(2))]
    with sitl_process(*args):
        conn = _connect(flavor, port)
        assert conn.messages["HEARTBEAT"].autopilot == (
            M.MAV_AUTOPILOT_PX4 if flavor == "px4" else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        moved, peak = fly_once(conn, 1, flavor, 0.5)
        # 2 s wall at 0.5 m/s with speed-up 2 = 2 m simulated, minus the velocity lag
        assert 1.2 < moved < 2.6, moved
        assert peak > 1.1
        conn.close()
    tlog = tmp_path / "vehicle1.tlog"
    out = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT,COMMAND_ACK", str(tlog)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    if out.returncode != 0 or "HEARTBEAT" not in out.stdout:
        mavlogdump = Path(sys.executable).parent / "mavlogdump.py"
        out = subprocess.run(
            [sys.executable, str(mavlogdump), "--types", "HEARTBEAT,COMMAND_ACK", str(tlog)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert "HEARTBEAT" in out.stdout and "COMMAND_ACK" in out.stdout, out.stderr[-300:]


def test_fuzz_then_commands(tmp_path: Path) -> None:
    """Random bytes, truncated and CRC-corrupted frames and absurd setpoints are survived; commands still work."""
    port = free_port()
    with sitl_process("--base-port", str(port), "--gcs-port", "0") as proc:
        conn = _connect("ardupilot", port)
        rng = random.Random(7)
        enc = mavutil.mavlink.MAVLink(None, srcSystem=250, srcComponent=190)
        good = [
            enc.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc),
            enc.set_position_target_local_ned_encode(
                0, 1, 1, 1, 0, float("nan"), 1e30, -1e30, 1e9, 0, 0, 0, 0, 0, 0, 0
            ).pack(enc),
            enc.param_set_encode(1, 1, b"RTL_ALT", float("inf"), 6).pack(enc),
            enc.command_long_encode(1, 1, 400, 0, float("nan"), float("nan"), 0, 0, 0, 0, 0).pack(enc),
        ]
        for _ in range(400):
            kind = rng.randrange(4)
            if kind == 0:
                blob = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
            else:
                frame = bytearray(rng.choice(good))
                if kind == 1:
                    frame = frame[: rng.randrange(1, len(frame))]
                elif kind == 2:
                    i = rng.randrange(len(frame))
                    frame[i] ^= 1 << rng.randrange(8)
                blob = bytes(frame)
            conn.write(blob)
        time.sleep(0.5)
        # the vehicle still answers a normal command and the parameter survived the inf
        conn.mav.param_request_read_send(1, 1, b"RTL_ALT", -1)
        pv = _wait(conn, lambda m: m.param_id == "RTL_ALT", 5, "PARAM_VALUE", ["PARAM_VALUE"])
        assert pv.param_value == 200.0
        assert (
            _command(conn, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            == M.MAV_RESULT_ACCEPTED
        )
        assert _command(conn, 1, 31999) == M.MAV_RESULT_UNSUPPORTED
        assert proc.poll() is None
        conn.close()
