"""Obstacle avoidance of the emulated autopilots from OBSTACLE_DISTANCE (issue 17).

What the real autopilots document, rendered on the emulation's velocity control (world ENU):

* **PX4 Collision Prevention** (``CP_DIST`` > 0 enables it; -1, the default, is off). Obstacle data
  comes as OBSTACLE_DISTANCE bins; data older than 0.5 s is dropped (PX4's range-stream timeout),
  so every bin is then "no data". For a horizontal velocity setpoint of speed ``s`` along ``u``,
  every bin within 90 deg of ``u`` that holds an obstacle at ``d`` limits the speed so that its
  component toward the bin can still stop ``CP_DIST`` before it after the delay ``CP_DELAY`` at
  ``MPC_ACC_HOR``, and approaches no faster than the position controller would (gain ``kP``):
  ``s cos(theta) <= min(a (sqrt(t^2 + 2 e / a) - t), kP e)``, ``e = d - CP_DIST``; the direction
  is kept. The bin the setpoint points into must hold data: a "no data" bin there stops the motion
  unless ``CP_GO_NO_DATA`` = 1 (PX4: "prevents motion in directions where no sensor data is
  available"). PX4 documents Collision Prevention for Position mode only; the emulation has no
  sticks, so by default it never applies it (a real PX4 does not limit OFFBOARD setpoints);
  ``autopilot.px4_cp_offboard: true`` applies it to OFFBOARD velocity setpoints as an experiment.
* **ArduPilot simple avoidance** (``PRX1_TYPE`` = 2 MAVLink and ``AVOID_ENABLE`` bit 1 = proximity,
  value 2). Proximity data older than 0.5 s is not used (AP_Proximity_MAV's timeout), nor sectors
  reported as UINT16_MAX or outside [min, max]: ArduPilot then does not limit. In GUIDED velocity
  control every obstacle sector limits the velocity component toward it to ArduPilot's sqrt
  controller of the remaining distance ``e = d - AVOID_MARGIN`` with the position gain ``kP`` and
  ``AVOID_ACCEL_MAX`` (:func:`sqrt_controller`: ``kP e`` near, ``sqrt(2 a (e - a / 2 kP^2))`` far); ``AVOID_BEHAVE`` 0 (slide) removes only the
  excess of that component (the vehicle slides along a wall), 1 (stop) scales the whole velocity
  down so that every component holds (the vehicle stops, direction kept).

Pure: a :class:`Proximity` (parsed from the message) and a velocity in, a velocity out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "AP_PROXIMITY_TIMEOUT_S",
    "PX4_RANGE_TIMEOUT_S",
    "Proximity",
    "ardupilot_limit",
    "parse_obstacle_distance",
    "px4_limit",
    "sqrt_controller",
    "stop_speed_m_s",
]

PX4_RANGE_TIMEOUT_S = 0.5  # CollisionPrevention: obstacle data older than this is "no data"
AP_PROXIMITY_TIMEOUT_S = 0.5  # AP_Proximity_MAV: no OBSTACLE_DISTANCE for this long = no data
_UNKNOWN = 65535
_NORTH_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_LOCAL_NED}


@dataclass(frozen=True, eq=False)
class Proximity:
    """One OBSTACLE_DISTANCE as the autopilot keeps it.

    ``distance_m``: per sector, m; ``inf`` = no obstacle within range, ``nan`` = no data (unknown or
    invalid). ``angle_rad``: sector centres, clockwise; from the nose (``body``) or from north.
    ``half_width_rad``: half a sector. ``received_s``: autopilot time of arrival."""

    distance_m: NDArray[np.float64]
    angle_rad: NDArray[np.float64]
    half_width_rad: float
    body: bool
    received_s: float

    def directions_enu(self, yaw_enu_rad: float) -> NDArray[np.float64]:
        """(n, 2) world-ENU unit vectors of the sector centres for a vehicle heading ``yaw_enu_rad``."""
        bearing = (yaw_enu_rad - self.angle_rad) if self.body else (math.pi / 2 - self.angle_rad)
        return np.stack([np.cos(bearing), np.sin(bearing)], axis=1)


def parse_obstacle_distance(msg: mavlink.MAVLink_message, now_s: float) -> Proximity | None:
    """A :class:`Proximity` from an OBSTACLE_DISTANCE, or None when it is unusable (no increment,
    an unsupported frame, max <= min)."""
    inc = float(msg.increment_f) if float(msg.increment_f or 0.0) > 0 else float(msg.increment)
    frame = int(getattr(msg, "frame", mavlink.MAV_FRAME_GLOBAL))
    lo, hi = int(msg.min_distance), int(msg.max_distance)
    if not (inc > 0 and math.isfinite(inc)) or hi <= lo:
        return None
    if frame != mavlink.MAV_FRAME_BODY_FRD and frame not in _NORTH_FRAMES:
        return None
    raw = np.asarray(msg.distances, dtype=np.float64)
    n = min(raw.size, int(math.floor(360.0 / inc + 1e-9)))  # sectors beyond one turn are not used
    raw = raw[:n]
    d = raw / 100.0
    d[raw > hi] = math.inf  # max + 1: no obstacle
    d[(raw == _UNKNOWN) | (raw < lo)] = math.nan
    offset = float(getattr(msg, "angle_offset", 0.0) or 0.0)
    angles = np.radians(offset + inc * np.arange(n))
    return Proximity(d, angles, math.radians(inc) / 2.0, frame == mavlink.MAV_FRAME_BODY_FRD, now_s)


def stop_speed_m_s(distance_m: float, accel_m_s2: float, delay_s: float) -> float:
    """Largest speed that stops within ``distance_m`` after ``delay_s`` at ``accel_m_s2`` (0 if <= 0)."""
    if distance_m <= 0.0:
        return 0.0
    return accel_m_s2 * (math.sqrt(delay_s * delay_s + 2.0 * distance_m / accel_m_s2) - delay_s)


def sqrt_controller(error_m: float, kp_1_s: float, accel_m_s2: float) -> float:
    """ArduPilot's sqrt controller as a speed limit: linear ``kP e`` up to ``a / kP^2``, then the
    square root of the braking distance (continuous at the joint); 0 for ``e <= 0``."""
    if error_m <= 0.0:
        return 0.0
    linear_m = accel_m_s2 / (kp_1_s * kp_1_s)
    if error_m > linear_m:
        return math.sqrt(2.0 * accel_m_s2 * (error_m - linear_m / 2.0))
    return error_m * kp_1_s


def px4_limit(
    v_xy: tuple[float, float],
    yaw_enu_rad: float,
    prox: Proximity | None,
    now_s: float,
    cp_dist_m: float,
    delay_s: float,
    accel_m_s2: float,
    go_no_data: bool,
    kp_1_s: float,
) -> tuple[tuple[float, float], bool]:
    """PX4 Collision Prevention on a horizontal velocity setpoint (module doc); (velocity, limited).

    ``cp_dist_m`` <= 0: off, the setpoint is returned unchanged."""
    speed = math.hypot(*v_xy)
    if cp_dist_m <= 0.0 or speed < 1e-6:
        return v_xy, False
    u = np.array(v_xy) / speed
    if prox is None or now_s - prox.received_s > PX4_RANGE_TIMEOUT_S:
        return (v_xy, False) if go_no_data else ((0.0, 0.0), True)
    dirs = prox.directions_enu(yaw_enu_rad)
    cos = dirs @ u
    limit = speed
    sp_bin = int(np.argmax(cos))  # the bin the setpoint points into
    if not go_no_data and (
        math.isnan(prox.distance_m[sp_bin]) or cos[sp_bin] < math.cos(prox.half_width_rad)
    ):
        limit = 0.0  # no data (or no bin at all) in the direction of motion
    ahead = (cos > 1e-6) & np.isfinite(prox.distance_m)
    for d, c in zip(prox.distance_m[ahead], cos[ahead], strict=True):
        e = float(d) - cp_dist_m
        v_bin = min(stop_speed_m_s(e, accel_m_s2, delay_s), kp_1_s * max(e, 0.0))
        limit = min(limit, v_bin / float(c))
    if limit >= speed:
        return v_xy, False
    k = max(limit, 0.0) / speed
    return (v_xy[0] * k, v_xy[1] * k), True


def ardupilot_limit(
    v_xy: tuple[float, float],
    yaw_enu_rad: float,
    prox: Proximity | None,
    now_s: float,
    margin_m: float,
    accel_m_s2: float,
    stop: bool,
    kp_1_s: float,
) -> tuple[tuple[float, float], bool]:
    """ArduPilot simple avoidance (proximity) on a GUIDED velocity (module doc); (velocity, limited)."""
    if prox is None or now_s - prox.received_s > AP_PROXIMITY_TIMEOUT_S or math.hypot(*v_xy) < 1e-6:
        return v_xy, False
    dirs = prox.directions_enu(yaw_enu_rad)
    ok = np.isfinite(prox.distance_m)
    v = np.array(v_xy, dtype=float)
    scale = 1.0
    limited = False
    for d, w in zip(prox.distance_m[ok], dirs[ok], strict=True):
        toward = float(v @ w) if not stop else float(np.array(v_xy) @ w)
        if toward <= 0.0:
            continue
        vmax = sqrt_controller(float(d) - margin_m, kp_1_s, accel_m_s2)
        if toward > vmax:
            limited = True
            if stop:
                scale = min(scale, vmax / toward)
            else:
                v -= (toward - vmax) * w  # slide: only the excess toward the obstacle goes
    if stop:
        v = np.array(v_xy, dtype=float) * scale
    return (float(v[0]), float(v[1])), limited
