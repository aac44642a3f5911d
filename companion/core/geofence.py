"""The companion's own geofence: the last filter on every velocity setpoint it issues.

Horizontally the drone stays inside the mission map (its square shrunk by a margin): a setpoint
that would carry it out within one tick is cut to reach the boundary at most, and a drone already
outside is sent back in. Vertically it never climbs above ``max_alt_m`` (a drone above it is sent
down) and never descends below ``min_alt_m`` by its own setpoint (a drone below it, e.g. on the
floor before takeoff, is not forced up). Non-finite values become 0; speeds and yaw rate are
clipped to the limits. Pure: numbers in, a new command out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.core.types import Pose, VelocityCommand

__all__ = ["Fence", "fence_velocity"]


@dataclass(frozen=True, slots=True)
class Fence:
    """Limits, world ENU metres: horizontal box, altitude band above the floor, speed limits."""

    min_x_m: float
    max_x_m: float
    min_y_m: float
    max_y_m: float
    min_alt_m: float
    max_alt_m: float
    max_speed_m_s: float
    max_vz_m_s: float
    max_yaw_rate_rad_s: float


def _finite(v: float) -> float:
    return v if math.isfinite(v) else 0.0


def _axis(p: float, v: float, lo: float, hi: float, dt: float) -> float:
    """Velocity on one axis so that ``p + v*dt`` stays in [lo, hi] (or moves back toward it)."""
    if p + v * dt > hi:
        v = (hi - p) / dt
    if p + v * dt < lo:
        v = (lo - p) / dt
    return v


def fence_velocity(
    cmd: VelocityCommand, pose: Pose, alt_m: float, fence: Fence, dt_s: float
) -> VelocityCommand:
    """``cmd`` made safe for one tick of ``dt_s`` s at ``pose`` (camera height ``alt_m`` above the floor)."""
    vx, vy = _finite(cmd.vx_m_s), _finite(cmd.vy_m_s)
    vz, wz = _finite(cmd.vz_m_s), _finite(cmd.yaw_rate_rad_s)
    if math.isfinite(pose.x_m) and math.isfinite(pose.y_m):
        vx = _axis(pose.x_m, vx, fence.min_x_m, fence.max_x_m, dt_s)
        vy = _axis(pose.y_m, vy, fence.min_y_m, fence.max_y_m, dt_s)
    else:
        vx = vy = 0.0
    speed = math.hypot(vx, vy)
    if speed > fence.max_speed_m_s:
        vx, vy = vx * fence.max_speed_m_s / speed, vy * fence.max_speed_m_s / speed
    if math.isfinite(alt_m):
        if alt_m + vz * dt_s > fence.max_alt_m:
            vz = (fence.max_alt_m - alt_m) / dt_s
        if vz < 0.0 and alt_m + vz * dt_s < fence.min_alt_m:
            vz = min(0.0, (fence.min_alt_m - alt_m) / dt_s)
    else:
        vz = 0.0
    vz = max(-fence.max_vz_m_s, min(fence.max_vz_m_s, vz))
    wz = max(-fence.max_yaw_rate_rad_s, min(fence.max_yaw_rate_rad_s, wz))
    pitch = _finite(cmd.cam_pitch_rad)
    return VelocityCommand(vx, vy, vz, wz, pitch, cmd.stop)
