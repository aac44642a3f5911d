"""Plain value types shared by the core: poses and commands, ENU world frame, SI units."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Pose", "VelocityCommand", "wrap_angle"]


def wrap_angle(a_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Pose:
    """Vehicle pose in the mission ENU frame.

    Position in metres (z up, measured in the world frame; the floor is at ``MapConfig.floor_z_m``),
    attitude in radians (yaw counter-clockwise from +x east), camera gimbal pitch in radians
    (positive = looking up).
    """

    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    cam_pitch_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    """World-frame ENU velocity setpoint plus yaw rate and gimbal pitch; ``stop`` = hover and declare."""

    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0
    yaw_rate_rad_s: float = 0.0
    cam_pitch_rad: float = 0.0
    stop: bool = False
