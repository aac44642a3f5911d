"""``goalswarm sitl --lockstep``: simulated time advances one tick per setpoint round, not with the wall clock."""

from __future__ import annotations

import time

import pytest
from mav_helpers import M, command, connect, local_position, send_velocity, wait_for
from sitl_proc import sitl_process

from tests.conftest import free_port


@pytest.mark.slow
def test_lockstep_ticks_per_setpoint() -> None:
    """Under offboard control, each setpoint advances the clock by --lockstep-dt (0.25 s) however slowly they come."""
    port = free_port()
    with sitl_process(
        "--base-port",
        str(port),
        "--gcs-port",
        "0",
        "--lockstep",
        "--lockstep-dt",
        "0.25",
        "--lockstep-timeout",
        "30",
    ):
        conn = connect("ardupilot", port)
        wait_for(
            conn,
            lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
            10,
            "armable",
            ["SYS_STATUS"],
        )
        assert command(conn, 1, M.MAV_CMD_DO_SET_MODE, 1, 4) == 0
        assert command(conn, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert command(conn, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == 0
        # no setpoint yet: the clock runs freely, so the takeoff completes
        wait_for(conn, lambda m: -m.z > 1.0, 15, "takeoff", ["LOCAL_POSITION_NED"])
        send_velocity(conn, 1, 0, 0, 0)  # from now on the vehicle gates the clock
        time.sleep(0.5)
        t0 = local_position(conn).time_boot_ms
        time.sleep(1.0)
        assert local_position(conn).time_boot_ms == t0  # frozen without setpoints
        for _ in range(6):
            send_velocity(conn, 1, 0.4, 0, 0)
            time.sleep(0.5)
        t1 = local_position(conn).time_boot_ms
        # 6 setpoints over >= 3 s of wall time = 6 ticks = 1.5 s simulated
        assert t1 - t0 == pytest.approx(1500, abs=60)
        conn.close()
