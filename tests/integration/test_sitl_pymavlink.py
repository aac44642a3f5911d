"""``goalswarm sitl`` flown by plain pymavlink with explicit messages, both flavours, plus tlogs and fuzzing."""

from __future__ import annotations

import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mav_helpers import M, command, connect, fly_once, wait_for
from pymavlink import mavutil
from sitl_proc import sitl_process

from tests.conftest import free_port


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["ardupilot", "px4"])
def test_pymavlink_flight_and_tlog(flavor: str, tmp_path: Path) -> None:
    """Arm, takeoff, velocity setpoint and land with explicit messages; position follows the command; the tlog reads back."""
    port = free_port(socket.SOCK_DGRAM if flavor == "px4" else socket.SOCK_STREAM)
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
        args += ["--px4-local-base", str(free_port(socket.SOCK_DGRAM))]
    with sitl_process(*args):
        conn = connect(flavor, port)
        assert conn.messages["HEARTBEAT"].autopilot == (
            M.MAV_AUTOPILOT_PX4 if flavor == "px4" else M.MAV_AUTOPILOT_ARDUPILOTMEGA
        )
        moved, peak = fly_once(conn, 1, flavor, 0.5)
        # 2 s wall at 0.5 m/s with speed-up 2 = 2 m simulated, minus the velocity lag
        assert 1.2 < moved < 2.6, moved
        assert peak > 1.1
        conn.close()
    tlog = tmp_path / "vehicle1.tlog"
    # pymavlink's own log tool reads it back: both directions, in order
    out = subprocess.run(
        [sys.executable, "-m", "pymavlink.tools.mavlogdump", "--types", "HEARTBEAT,COMMAND_ACK,COMMAND_LONG", str(tlog)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-300:]
    assert "COMMAND_LONG" in out.stdout, "client-to-vehicle messages missing from the tlog"
    assert "HEARTBEAT" in out.stdout and "COMMAND_ACK" in out.stdout, out.stderr[-300:]


def test_fuzz_then_commands(tmp_path: Path) -> None:
    """Random bytes, truncated and CRC-corrupted frames and absurd setpoints are survived; commands still work."""
    port = free_port()
    with sitl_process("--base-port", str(port), "--gcs-port", "0") as proc:
        conn = connect("ardupilot", port)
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
        pv = wait_for(conn, lambda m: m.param_id == "RTL_ALT", 5, "PARAM_VALUE", ["PARAM_VALUE"])
        assert pv.param_value == 200.0
        assert (
            command(conn, 1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            == M.MAV_RESULT_ACCEPTED
        )
        assert command(conn, 1, 31999) == M.MAV_RESULT_UNSUPPORTED
        assert proc.poll() is None
        conn.close()
