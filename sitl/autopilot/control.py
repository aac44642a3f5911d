"""The emulated autopilot's guidance: setpoint targets, the position controller and the geofence.

Everything here is in the world ENU frame and pure (no I/O, no clock): the autopilot passes the
simulated time in. A :class:`Target` is what a SET_POSITION_TARGET_* message asked for, per axis:
position (with optional velocity feed-forward), velocity only, or nothing (hold that axis).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.types import wrap_angle

__all__ = ["Fence", "Target", "track", "track_point"]


@dataclass(slots=True)
class Target:
    """A setpoint in world ENU; None = that component is ignored (type_mask bit set)."""

    pos_m: tuple[float | None, float | None, float | None]
    vel_m_s: tuple[float | None, float | None, float | None]
    yaw_rad: float | None
    yaw_rate_rad_s: float | None
    received_s: float

    @property
    def has_position(self) -> bool:
        """Any position component given."""
        return any(p is not None for p in self.pos_m)

    @property
    def has_velocity_only(self) -> bool:
        """Some axis is velocity-controlled without a position (subject to the velocity timeout)."""
        return any(p is None and v is not None for p, v in zip(self.pos_m, self.vel_m_s, strict=True))

    def without_velocity(self, hold_xyz: tuple[float, float, float]) -> Target:
        """The same target with velocity-only axes stopped: they hold ``hold_xyz``."""
        pos = tuple(
            h if (p is None and v is not None) else p
            for p, v, h in zip(self.pos_m, self.vel_m_s, hold_xyz, strict=True)
        )
        vel = tuple(v if p is not None else None for p, v in zip(self.pos_m, self.vel_m_s, strict=True))
        return Target(pos, vel, self.yaw_rad, None, self.received_s)  # type: ignore[arg-type]


def _yaw_rate(yaw_now_rad: float, yaw_rad: float | None, yaw_rate_rad_s: float | None, gain: float) -> float:
    if yaw_rad is not None:
        return gain * wrap_angle(yaw_rad - yaw_now_rad)
    return yaw_rate_rad_s if yaw_rate_rad_s is not None else 0.0


def track(
    target: Target,
    pos_m: np.ndarray,
    yaw_rad: float,
    hold_m: np.ndarray,
    pos_gain_1_s: float,
    yaw_gain_1_s: float,
) -> tuple[float, float, float, float]:
    """Velocity command (vx, vy, vz, yaw_rate) in ENU that follows ``target``.

    Per axis: position given -> P control on the error plus the velocity feed-forward; velocity
    only -> that velocity; neither -> hold the axis at ``hold_m`` (where control began).
    """
    out = [0.0, 0.0, 0.0]
    for k in range(3):
        p, v = target.pos_m[k], target.vel_m_s[k]
        if p is not None:
            out[k] = pos_gain_1_s * (p - float(pos_m[k])) + (v or 0.0)
        elif v is not None:
            out[k] = v
        else:
            out[k] = pos_gain_1_s * (float(hold_m[k]) - float(pos_m[k]))
    yr = _yaw_rate(yaw_rad, target.yaw_rad, target.yaw_rate_rad_s, yaw_gain_1_s)
    return out[0], out[1], out[2], yr


def track_point(
    goal_m: np.ndarray,
    pos_m: np.ndarray,
    speed_m_s: float,
    vz_max_m_s: float,
    pos_gain_1_s: float,
) -> tuple[float, float, float]:
    """Velocity towards ``goal_m``: P control, horizontal speed capped at ``speed_m_s``, vertical at ``vz_max_m_s``."""
    err = goal_m - pos_m
    v = pos_gain_1_s * err
    h = math.hypot(float(v[0]), float(v[1]))
    if h > speed_m_s > 0:
        v[:2] *= speed_m_s / h
    v[2] = float(np.clip(v[2], -vz_max_m_s, vz_max_m_s))
    return float(v[0]), float(v[1]), float(v[2])


class Fence:
    """Axis-aligned inclusion fence: the scene bounds (grown by a margin) and a ceiling.

    :meth:`limit` slows every outward velocity component so that the vehicle approaches the
    boundary exponentially (never crosses it) and pushes it back in if it is outside.
    """

    def __init__(self, min_xyz_m: np.ndarray, max_xyz_m: np.ndarray, gain_1_s: float) -> None:
        self.min_m = np.asarray(min_xyz_m, dtype=float)
        self.max_m = np.asarray(max_xyz_m, dtype=float)
        self.gain_1_s = gain_1_s

    def clamp(self, p_m: np.ndarray) -> tuple[np.ndarray, bool]:
        """``p_m`` clipped into the fence, and whether it had to be."""
        q = np.clip(p_m, self.min_m, self.max_m)
        return q, bool(np.any(np.abs(q - p_m) > 1e-6))

    def limit(self, pos_m: np.ndarray, vel_m_s: np.ndarray) -> tuple[np.ndarray, bool]:
        """Velocity limited so the fence holds, and whether an outward component was cut by > 5 cm/s."""
        hi = self.gain_1_s * (self.max_m - pos_m)
        lo = self.gain_1_s * (self.min_m - pos_m)
        v = np.minimum(np.maximum(vel_m_s, lo), hi)
        return v, bool(np.any(np.abs(v - vel_m_s) > 0.05))
