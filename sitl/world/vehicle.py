"""Multirotor dynamics: first-order tracking of world-frame velocity setpoints, with limits and collision.

The vehicle position is the centre of its airframe, a vertical cylinder of ``VehicleConfig.radius_m``
and ``height_m``. The floor is at z = 0, so a landed vehicle sits at z = height_m / 2. Velocities are
ENU (m/s), yaw counter-clockwise from +x (rad). Collision with the scene mesh goes through a
:class:`Collider`; motion is resolved one axis at a time so the airframe slides along a wall
instead of sticking, and it never ends a step inside geometry.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from companion.core.types import wrap_angle
from sitl.config import VehicleConfig

__all__ = ["Collider", "Multirotor", "VehicleState"]

logger = logging.getLogger(__name__)

_EPS = 1e-9


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Kinematic state of one vehicle: position (m), velocity (m/s), yaw (rad), yaw rate (rad/s),
    camera gimbal pitch (rad, positive up), ``landed`` (resting on the floor) and the number of
    collisions so far (a collision = a step in which contact starts)."""

    x_m: float
    y_m: float
    z_m: float
    vx_m_s: float = 0.0
    vy_m_s: float = 0.0
    vz_m_s: float = 0.0
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    cam_pitch_rad: float = 0.0
    landed: bool = False
    collisions: int = 0

    @property
    def position(self) -> NDArray[np.float64]:
        return np.array([self.x_m, self.y_m, self.z_m], dtype=np.float64)


class Collider(Protocol):
    """Something that knows where the geometry is."""

    def limit_motion(
        self, p0: NDArray[np.float64], p1: NDArray[np.float64], radius_m: float, half_height_m: float
    ) -> tuple[NDArray[np.float64], bool]:
        """Furthest collision-free position on the segment p0 -> p1 for a vertical cylinder of the
        given radius and half height centred on the position, and whether contact happened."""
        ...

    def gap_m(self, p: NDArray[np.float64], radius_m: float, half_height_m: float) -> float:
        """Estimated gap (m) between that cylinder at p and the nearest geometry; inf if none near."""
        ...


def _clip_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.hypot(x, y)
    if n > limit > 0:
        s = limit / n
        return x * s, y * s
    return x, y


class Multirotor:
    """A velocity-controlled multirotor.

    ``command`` sets the setpoint (clipped to the limits); ``step(dt_s)`` integrates in substeps of
    ``cfg.physics_dt_s``: velocity follows the setpoint with first-order lags (``tau_s`` horizontal,
    ``tau_z_s`` vertical, ``tau_yaw_s`` yaw rate), horizontal acceleration is limited to
    ``max_accel_m_s2``, the gimbal pitch slews at ``gimbal_rate_rad_s``. On the floor with a
    non-positive climb command the vehicle is landed and does not move horizontally.
    """

    def __init__(self, cfg: VehicleConfig, collider: Collider | None, initial: VehicleState) -> None:
        self.cfg = cfg
        self.collider = collider
        self._half_h = 0.5 * cfg.height_m
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._gimbal_target = float(initial.cam_pitch_rad)
        self._in_contact = False
        self._path_m = 0.0
        self._gap_step_m = math.inf
        self.bad_commands = 0
        self._state = self._grounded(initial)

    # -- inputs -------------------------------------------------------------------------------
    def command(self, vx_m_s: float, vy_m_s: float, vz_m_s: float, yaw_rate_rad_s: float) -> None:
        """Set the world-frame ENU velocity setpoint (m/s) and yaw rate (rad/s); clipped to the limits.

        Non-finite values are treated as zero and counted in ``bad_commands`` (a bad setpoint must
        not crash the simulation)."""
        raw = (vx_m_s, vy_m_s, vz_m_s, yaw_rate_rad_s)
        vals = [float(v) if math.isfinite(v) else 0.0 for v in raw]
        if not all(math.isfinite(v) for v in raw):
            self.bad_commands += 1
        vx, vy = _clip_norm(vals[0], vals[1], self.cfg.max_speed_m_s)
        vz = float(np.clip(vals[2], -self.cfg.max_vz_m_s, self.cfg.max_vz_m_s))
        wz = float(np.clip(vals[3], -self.cfg.max_yaw_rate_rad_s, self.cfg.max_yaw_rate_rad_s))
        self._cmd = (vx, vy, vz, wz)

    def set_gimbal_pitch(self, rad: float) -> None:
        """Target camera pitch (rad, positive up); the gimbal slews there at ``gimbal_rate_rad_s``."""
        if math.isfinite(rad):
            self._gimbal_target = float(rad)

    # -- state --------------------------------------------------------------------------------
    @property
    def state(self) -> VehicleState:
        return self._state

    @property
    def path_length_m(self) -> float:
        """Distance actually travelled (3D), m."""
        return self._path_m

    @property
    def clearance_m(self) -> float:
        """Least estimated gap (m) between the airframe and the scene over the last ``step``'s
        substeps (:meth:`Collider.gap_m`); inf without a collider or with nothing near."""
        return self._gap_step_m

    @property
    def in_contact(self) -> bool:
        """Whether the last substep ended touching geometry."""
        return self._in_contact

    def teleport(self, state: VehicleState) -> None:
        """Put the vehicle somewhere (no collision check, path length kept); the setpoint is cleared."""
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._gimbal_target = float(state.cam_pitch_rad)
        self._in_contact = False
        self._state = self._grounded(state)

    def _grounded(self, s: VehicleState) -> VehicleState:
        if s.z_m <= self._half_h + 1e-6:
            return replace(s, z_m=self._half_h, vz_m_s=max(0.0, s.vz_m_s), landed=s.vz_m_s <= 0.0)
        return replace(s, landed=False)

    # -- dynamics -----------------------------------------------------------------------------
    def step(self, dt_s: float) -> VehicleState:
        """Advance by ``dt_s`` seconds (in substeps of ``physics_dt_s``); returns the new state."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            return self._state
        n = max(1, math.ceil(dt_s / self.cfg.physics_dt_s - 1e-9))
        h = dt_s / n
        gap = math.inf
        for _ in range(n):
            self._substep(h)
            if self.collider is not None:
                gap = min(gap, self.collider.gap_m(self._state.position, self.cfg.radius_m, self._half_h))
        self._gap_step_m = gap
        return self._state

    def _substep(self, h: float) -> None:
        c = self.cfg
        s = self._state
        vx_c, vy_c, vz_c, wz_c = self._cmd
        landed = s.landed and vz_c <= 0.0
        if landed:
            vx_c = vy_c = 0.0
        # first-order lag with an acceleration limit (exact discretisation of the lag)
        a_h = 1.0 - math.exp(-h / c.tau_s)
        dvx, dvy = _clip_norm((vx_c - s.vx_m_s) * a_h, (vy_c - s.vy_m_s) * a_h, c.max_accel_m_s2 * h)
        dvz = (vz_c - s.vz_m_s) * (1.0 - math.exp(-h / c.tau_z_s))
        dvz = float(np.clip(dvz, -c.max_accel_m_s2 * h, c.max_accel_m_s2 * h))
        vx, vy, vz = s.vx_m_s + dvx, s.vy_m_s + dvy, s.vz_m_s + dvz
        wz = s.yaw_rate_rad_s + (wz_c - s.yaw_rate_rad_s) * (1.0 - math.exp(-h / c.tau_yaw_s))
        if landed:
            vx = vy = 0.0
            wz = 0.0
        p0 = np.array([s.x_m, s.y_m, s.z_m], dtype=np.float64)
        target = p0 + h * np.array([vx, vy, vz])
        # the floor
        if target[2] < self._half_h:
            target[2] = self._half_h
        p, contact, blocked = self._move(p0, target)
        if blocked[0]:
            vx = 0.0
        if blocked[1]:
            vy = 0.0
        on_floor = p[2] <= self._half_h + 1e-6
        if blocked[2] or (on_floor and vz < 0.0):
            vz = 0.0
        collisions = s.collisions + (1 if contact and not self._in_contact else 0)
        if contact and not self._in_contact:
            logger.debug("collision at (%.2f, %.2f, %.2f)", p[0], p[1], p[2])
        self._in_contact = contact
        self._path_m += float(np.linalg.norm(p - p0))
        # gimbal slew
        dp = self._gimbal_target - s.cam_pitch_rad
        step_max = c.gimbal_rate_rad_s * h
        cam = s.cam_pitch_rad + float(np.clip(dp, -step_max, step_max))
        self._state = VehicleState(
            x_m=float(p[0]),
            y_m=float(p[1]),
            z_m=float(p[2]),
            vx_m_s=vx,
            vy_m_s=vy,
            vz_m_s=vz,
            yaw_rad=wrap_angle(s.yaw_rad + wz * h),
            yaw_rate_rad_s=wz,
            cam_pitch_rad=cam,
            landed=on_floor and vz_c <= 0.0,
            collisions=collisions,
        )

    def _move(
        self, p0: NDArray[np.float64], target: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool, tuple[bool, bool, bool]]:
        """Move towards ``target`` one axis at a time through the collider (slides along walls)."""
        if self.collider is None:
            return target, False, (False, False, False)
        p = p0.copy()
        contact = False
        blocked = [False, False, False]
        for axis in (2, 0, 1):
            if abs(target[axis] - p[axis]) <= _EPS:
                continue
            q = p.copy()
            q[axis] = target[axis]
            reached, hit = self.collider.limit_motion(p, q, self.cfg.radius_m, self._half_h)
            if hit:
                contact = True
                blocked[axis] = True
            p = np.asarray(reached, dtype=np.float64).copy()
        return p, contact, (blocked[0], blocked[1], blocked[2])
