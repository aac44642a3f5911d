"""MAVSDK (native ``mavsdk`` 4.x binding) flies ``goalswarm sitl``: PX4 via offboard, ArduPilot via GUIDED."""

from __future__ import annotations

import math
import socket
import time

import pytest
from sitl_proc import sitl_process

from tests.conftest import free_port

mavsdk = pytest.importorskip("mavsdk")
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402


def _until(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.slow
@pytest.mark.parametrize("flavor", ["px4", "ardupilot"])
def test_mavsdk_arm_takeoff_velocity_land(flavor: str) -> None:
    """MAVSDK sees the autopilot type, arms, takes off, flies 0.5 m/s north by offboard velocity and lands."""
    port = free_port(socket.SOCK_DGRAM if flavor == "px4" else socket.SOCK_STREAM)
    args = ["--flavor", flavor, "--base-port", str(port), "--gcs-port", "0", "--speedup", "2"]
    if flavor == "px4":
        args += ["--px4-local-base", str(free_port(socket.SOCK_DGRAM))]
        url = f"udpin://127.0.0.1:{port}"
    else:
        url = f"tcpout://127.0.0.1:{port}"
    with sitl_process(*args):
        sdk = mavsdk.Mavsdk(
            mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        )
        try:
            sdk.add_any_connection(url)
            system = sdk.first_autopilot(15.0)
            assert system is not None
            assert system.get_system_id() == 1
            expected = mavsdk.Autopilot.PX4 if flavor == "px4" else mavsdk.Autopilot.ARDUPILOT
            assert system.autopilot_type() == expected
            tel, act, off = Telemetry(system), Action(system), Offboard(system)
            _until(lambda: tel.health().is_armable, 15, "armable")
            assert tel.health().is_local_position_ok
            act.arm()
            _until(tel.armed, 5, "armed")
            takeoff_alt = act.get_takeoff_altitude()
            act.takeoff()
            # airframe centre rests 0.1 m above the floor (home); takeoff altitude is above home
            _until(lambda: tel.position().relative_altitude_m > takeoff_alt - 0.15, 20, "takeoff altitude")
            _until(lambda: tel.landed_state() == LandedState.IN_AIR, 10, "in air")
            start = tel.position_velocity_ned().position
            off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            off.start()
            _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5, "offboard mode")
            off.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
            time.sleep(2.5)
            off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            time.sleep(0.8)
            end = tel.position_velocity_ned().position
            north, east = end.north_m - start.north_m, end.east_m - start.east_m
            assert 1.6 < north < 3.0, north  # 2.5 s wall x speed-up 2 at 0.5 m/s, minus the velocity lag
            assert abs(east) < 0.15 and abs(end.down_m - start.down_m) < 0.2
            off.stop()
            act.land()
            _until(lambda: tel.landed_state() == LandedState.ON_GROUND, 20, "landed")
            _until(lambda: not tel.armed(), 10, "disarmed after landing")
            assert math.isfinite(tel.battery().remaining_percent)
        finally:
            sdk.destroy()
