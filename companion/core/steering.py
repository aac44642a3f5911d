"""Small pure steering laws the Agent uses besides the sector controller (world ENU, m, rad, s)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.core.types import Pose, VelocityCommand, wrap_angle

__all__ = ["approach", "face", "path_waypoint"]

XY = tuple[float, float]


def path_waypoint(path_xy: NDArray[np.float64], xy: XY, lookahead_m: float) -> XY | None:
    """The point ``lookahead_m`` ahead along ``path_xy`` (N, 2) from its point nearest ``xy``; None if empty."""
    if path_xy.shape[0] == 0:
        return None
    i = int(np.argmin(np.hypot(path_xy[:, 0] - xy[0], path_xy[:, 1] - xy[1])))
    rest = np.vstack([np.asarray([xy]), path_xy[i:]])
    acc = np.cumsum(np.hypot(np.diff(rest[:, 0]), np.diff(rest[:, 1])))
    j = int(np.searchsorted(acc, lookahead_m))
    p = rest[min(j + 1, rest.shape[0] - 1)]
    return (float(p[0]), float(p[1]))


def face(pose: Pose, xy: XY, max_turn_rad: float, dt_s: float) -> VelocityCommand:
    """Hover and turn toward ``xy``, at most ``max_turn_rad`` per tick of ``dt_s``."""
    err = wrap_angle(math.atan2(xy[1] - pose.y_m, xy[0] - pose.x_m) - pose.yaw_rad)
    return VelocityCommand(
        0.0, 0.0, 0.0, max(-max_turn_rad, min(max_turn_rad, err)) / dt_s, pose.cam_pitch_rad
    )


def approach(pose: Pose, target: XY, max_step_m: float, dt_s: float, gain: float = 0.7) -> VelocityCommand:
    """Straight at ``target``, covering ``gain`` of the remaining distance per tick (at most ``max_step_m``),
    so the final ticks converge inside a small STOP radius instead of overshooting it."""
    dx, dy = target[0] - pose.x_m, target[1] - pose.y_m
    d = math.hypot(dx, dy)
    speed = min(max_step_m, gain * d) / dt_s
    k = speed / max(d, 1e-9)
    return VelocityCommand(k * dx, k * dy, 0.0, 0.0, pose.cam_pitch_rad)
