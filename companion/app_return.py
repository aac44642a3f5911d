"""Abort flight of the companion (DESIGN §6b): fly back along the way it came and land at the start.

The drone keeps breadcrumbs of its own flown path (a point every ``spacing_m``); the way back is
those points in reverse, flown at the current altitude, so it only crosses space the drone has
already flown through. :func:`follow_velocity` turns "go to this waypoint" into an ENU velocity and
yaw-rate command (pure; no I/O, no clock).
"""

from __future__ import annotations

import math

from companion.core.types import Pose, VelocityCommand, wrap_angle

__all__ = ["Breadcrumbs", "follow_velocity"]


class Breadcrumbs:
    """Flown path, thinned to one point per ``spacing_m`` of travel (ENU metres)."""

    def __init__(self, spacing_m: float) -> None:
        if spacing_m <= 0:
            raise ValueError(f"breadcrumb spacing must be > 0, got {spacing_m}")
        self.spacing_m = spacing_m
        self.points: list[tuple[float, float]] = []
        self.length_m = 0.0
        self._last: tuple[float, float] | None = None

    def add(self, x_m: float, y_m: float) -> None:
        """Record a position; keeps it when it is ``spacing_m`` from the last kept point."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            return
        if self._last is not None:
            self.length_m += math.hypot(x_m - self._last[0], y_m - self._last[1])
        self._last = (x_m, y_m)
        if (
            not self.points
            or math.hypot(x_m - self.points[-1][0], y_m - self.points[-1][1]) >= self.spacing_m
        ):
            self.points.append((x_m, y_m))

    @property
    def start(self) -> tuple[float, float] | None:
        """The first recorded point (the start), None before any."""
        return self.points[0] if self.points else None

    def way_back(self) -> list[tuple[float, float]]:
        """The path back to the start: kept points in reverse, ending at the start."""
        return list(reversed(self.points))


def follow_velocity(
    pose: Pose,
    waypoint_xy: tuple[float, float],
    hold_z_m: float,
    speed_m_s: float,
    max_yaw_rate_rad_s: float,
    z_gain_per_s: float,
    vz_max_m_s: float,
) -> VelocityCommand:
    """Velocity towards ``waypoint_xy`` (slowing within 1 s of it), holding ``hold_z_m``, facing it."""
    dx, dy = waypoint_xy[0] - pose.x_m, waypoint_xy[1] - pose.y_m
    dist = math.hypot(dx, dy)
    speed = min(speed_m_s, dist)  # arrive in about a second without overshoot
    vx, vy = (dx / dist * speed, dy / dist * speed) if dist > 1e-6 else (0.0, 0.0)
    heading_err = wrap_angle(math.atan2(dy, dx) - pose.yaw_rad) if dist > 0.2 else 0.0
    yaw_rate = max(-max_yaw_rate_rad_s, min(max_yaw_rate_rad_s, 2.0 * heading_err))
    vz = max(-vz_max_m_s, min(vz_max_m_s, z_gain_per_s * (hold_z_m - pose.z_m)))
    return VelocityCommand(vx_m_s=vx, vy_m_s=vy, vz_m_s=vz, yaw_rate_rad_s=yaw_rate)
