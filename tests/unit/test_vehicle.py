"""Multirotor dynamics: lag, limits, ground contact, gimbal slew, collision through a Collider."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.config import VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState


class WallX:
    """Analytic collider: a wall filling x >= wall_x_m (the cylinder must keep its radius from it)."""

    def __init__(self, wall_x_m: float) -> None:
        self.wall_x_m = wall_x_m

    def limit_motion(self, p0, p1, radius_m, half_height_m):
        p0 = np.asarray(p0, float)
        p1 = np.asarray(p1, float)
        lim = self.wall_x_m - radius_m
        if p1[0] <= lim:
            return p1.copy(), False
        if p0[0] >= lim:
            return p0.copy(), True
        t = (lim - p0[0]) / (p1[0] - p0[0])
        return p0 + t * (p1 - p0), True

    def gap_m(self, p, radius_m, half_height_m):
        return self.wall_x_m - radius_m - float(p[0])


def _flying(**kw) -> VehicleState:
    return VehicleState(x_m=0.0, y_m=0.0, z_m=1.3, **kw)


def test_first_order_lag_reaches_63_percent_after_tau() -> None:
    """After one time constant the velocity is ~63% of the setpoint (accel limit not binding)."""
    cfg = VehicleConfig(tau_s=0.5, max_accel_m_s2=100.0, physics_dt_s=0.01)
    v = Multirotor(cfg, None, _flying())
    v.command(0.5, 0.0, 0.0, 0.0)
    s = v.step(0.5)
    assert s.vx_m_s == pytest.approx(0.5 * (1 - math.exp(-1)), rel=1e-6)


def test_speed_vz_and_yaw_rate_are_clipped() -> None:
    """Setpoints beyond the limits are clipped: horizontal norm, vertical speed and yaw rate."""
    cfg = VehicleConfig()
    v = Multirotor(cfg, None, _flying())
    v.command(10.0, 10.0, 10.0, 10.0)
    for _ in range(40):
        s = v.step(0.25)
    assert math.hypot(s.vx_m_s, s.vy_m_s) <= cfg.max_speed_m_s + 1e-9
    assert math.hypot(s.vx_m_s, s.vy_m_s) == pytest.approx(cfg.max_speed_m_s, rel=1e-3)
    assert s.vz_m_s <= cfg.max_vz_m_s + 1e-9
    assert abs(s.yaw_rate_rad_s) <= cfg.max_yaw_rate_rad_s + 1e-9
    assert abs(s.yaw_rate_rad_s) == pytest.approx(cfg.max_yaw_rate_rad_s, rel=1e-3)


def test_acceleration_limit() -> None:
    """With a fast lag the velocity change per second is bounded by max_accel_m_s2."""
    cfg = VehicleConfig(tau_s=0.01, max_accel_m_s2=2.0, physics_dt_s=0.01)
    v = Multirotor(cfg, None, _flying())
    v.command(1.0, 0.0, 0.0, 0.0)
    s = v.step(0.2)
    assert s.vx_m_s == pytest.approx(0.4, abs=1e-6)


def test_non_finite_command_is_ignored_as_zero() -> None:
    """A NaN setpoint is treated as zero and counted, never propagated into the state."""
    v = Multirotor(VehicleConfig(), None, _flying())
    v.command(float("nan"), 0.0, float("inf"), 0.0)
    s = v.step(1.0)
    assert all(math.isfinite(x) for x in (s.x_m, s.y_m, s.z_m, s.vx_m_s, s.vz_m_s))
    assert v.bad_commands == 1


def test_ground_contact_landed_and_takeoff() -> None:
    """Descending ends landed on the floor (z = height/2) with no horizontal drift; climbing takes off."""
    cfg = VehicleConfig()
    v = Multirotor(cfg, None, _flying())
    v.command(0.0, 0.0, -1.0, 0.0)
    for _ in range(20):
        s = v.step(0.25)
    assert s.landed
    assert s.z_m == pytest.approx(cfg.height_m / 2)
    v.command(1.0, 0.0, -0.5, 0.0)
    s = v.step(1.0)
    assert s.landed and s.x_m == pytest.approx(0.0)
    v.command(0.0, 0.0, 1.0, 0.0)
    s = v.step(1.0)
    assert not s.landed and s.z_m > cfg.height_m / 2 + 0.2


def test_initial_state_on_floor_is_landed() -> None:
    """A vehicle created at z = 0 is placed on the floor and reported landed."""
    cfg = VehicleConfig()
    v = Multirotor(cfg, None, VehicleState(1.0, 2.0, 0.0))
    assert v.state.landed and v.state.z_m == pytest.approx(cfg.height_m / 2)


def test_gimbal_slews_at_rate() -> None:
    """The camera pitch moves towards its target at gimbal_rate_rad_s and stops there."""
    cfg = VehicleConfig(gimbal_rate_rad_s=1.0)
    v = Multirotor(cfg, None, _flying())
    v.set_gimbal_pitch(-0.5)
    assert v.step(0.25).cam_pitch_rad == pytest.approx(-0.25)
    assert v.step(1.0).cam_pitch_rad == pytest.approx(-0.5)


def test_yaw_wraps() -> None:
    """Yaw stays in [-pi, pi)."""
    v = Multirotor(VehicleConfig(), None, _flying())
    v.command(0.0, 0.0, 0.0, 2.0)
    for _ in range(40):
        s = v.step(0.25)
        assert -math.pi <= s.yaw_rad < math.pi


def test_collision_stops_at_contact_and_counts_once() -> None:
    """Flown at a wall at full speed the airframe stops at radius from it, is never beyond, and
    pressing on counts as one collision; the velocity into the wall is zeroed."""
    cfg = VehicleConfig()
    wall = WallX(2.0)
    v = Multirotor(cfg, wall, _flying())
    v.command(cfg.max_speed_m_s, 0.0, 0.0, 0.0)
    for _ in range(40):
        s = v.step(0.25)
        assert s.x_m <= 2.0 - cfg.radius_m + 1e-9
    assert s.x_m == pytest.approx(2.0 - cfg.radius_m, abs=1e-6)
    assert s.collisions == 1
    assert s.vx_m_s == 0.0
    # back off and hit again: a second collision
    v.command(-1.0, 0.0, 0.0, 0.0)
    v.step(1.0)
    v.command(1.0, 0.0, 0.0, 0.0)
    s = v.step(3.0)
    assert s.collisions == 2


def test_slides_along_wall() -> None:
    """A diagonal command into a wall keeps the component along it."""
    cfg = VehicleConfig()
    v = Multirotor(cfg, WallX(0.5), _flying())
    v.command(0.7, 0.7, 0.0, 0.0)
    s = v.step(4.0)
    assert s.x_m == pytest.approx(0.5 - cfg.radius_m, abs=1e-6)
    assert s.y_m > 1.5


def test_path_length_and_teleport() -> None:
    """path_length_m sums the travelled distance; teleport moves without adding to it."""
    cfg = VehicleConfig(tau_s=0.01, max_accel_m_s2=1000.0, physics_dt_s=0.01)
    v = Multirotor(cfg, None, _flying())
    v.command(1.0, 0.0, 0.0, 0.0)
    v.step(2.0)
    assert v.path_length_m == pytest.approx(2.0, abs=0.02)
    v.teleport(VehicleState(5.0, 5.0, 1.0))
    assert v.state.x_m == 5.0 and v.path_length_m == pytest.approx(2.0, abs=0.02)
