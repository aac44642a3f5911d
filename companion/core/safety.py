"""Contact-free flight: the last check on a velocity setpoint before the geofence (issue 17).

The planner inflates obstacles and the depth-sector controller turns away from what is ahead, but
neither looks at the airframe's whole swept corridor: a door frame or a table corner beside the
centre sector, a back-off into space the camera never looked at, a descent onto a bookshelf. This
filter does, every tick, from the current depth frame and the map:

* **Corridor**: the airframe disc inflated by ``clearance_m`` (radius ``R``) moving along the
  commanded horizontal direction u. An obstacle point at (along, lateral) relative to the drone
  is touched after ``along - sqrt(R^2 - lateral^2)`` metres of travel; the free distance ``d`` is
  the least of that over the obstacle points within ``lookahead_m``.
* **What counts as an obstacle**: depth points in the airframe's height band (its half height
  plus ``band_margin_m`` above and below the vehicle position) of this frame and of the last
  ``memory_ticks`` frames (a local obstacle memory: what was ahead a moment ago is beside the drone
  now, and it was placed with nearly the same odometry, so drift does not move it), and, for motion
  outside the camera's horizontal field of view (less ``fov_margin_deg``), also the map's obstacle
  cells (the map is built over the whole flight: with odometry drift its old obstacles can sit
  tens of centimetres off, so it is not used where the camera sees). Depth 0 (no return) is not
  an obstacle here.
* **Unseen space**: when u is outside the view, the corridor must also be known free on the map
  (explored and not obstacle) for ``d``; the distance to the first unexplored cell on the corridor's
  centre line or edges bounds ``d``. Backing out of a stuck state into space the camera never saw
  is thus not possible; turning in place always is.
* **Speed**: the largest speed that stops within ``d`` after a reaction time ``reaction_s`` (one
  tick of a held setpoint plus the vehicle's lag) at ``brake_accel_m_s2``:
  ``v = a (sqrt(t^2 + 2 d / a) - t)``. The direction and the yaw rate are kept.
* **Guidance** (``guide_angle_deg`` > 0, as PX4's ``CP_GUIDE_ANG``): when the corridor limits the
  speed, directions up to that angle either side (15° steps) are tried and the one that makes most
  progress along the setpoint is flown (slide past a door jamb instead of stalling at it).
* **Map beside the view** (``map_side_m`` > 0; docs/notes/safety.md "Third round"):
  for motion in view, map obstacle cells within that distance which lie outside the camera's view
  count too (the corridor's sides near the drone are never in view: a wall corner beside the line).
* **Peers** (``peer_margin_m`` > 0): the other drones are discs of the airframe
  radius plus ``peer_margin_m`` in the corridor, at their last heartbeat position moved on by the
  velocity they commanded and along their path over the next ``peer_predict_s`` (the world's
  collider does not stop drones from flying into each other, and the camera is not relied on to
  see them). Motion away from a peer is never limited by it.
* **Momentum**: the vehicle still moves the way the last setpoint sent it (the velocity lags the
  command, most visibly in turns). If the free distance along that motion is less than its
  stopping distance the drone brakes: no horizontal speed this tick, whatever was asked.
* **Recovery** (``recover_speed_m_s`` > 0): a setpoint left with no horizontal
  speed while an obstacle lies inside the clearance disc backs away from it, slowly, where the way
  out is free (an overshoot into a wall, as a real jerk-limited autopilot makes, otherwise forbids
  every motion toward the goal and the drone stays against the wall).
* **Descent**: no downward speed while a map obstacle lies under the inflated disc and the vehicle
  is within ``descent_guard_m`` of the obstacle band's top (furniture stands in the band).

Pure: arrays in, a velocity out; the Agent calls it between its controller and the geofence.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import CameraConfig, MapConfig, SafetyConfig
from companion.core.grid import GridGeometry
from companion.core.projection import band_limits_m, camera_rotation, pixel_rays
from companion.core.types import Pose, VelocityCommand, wrap_angle

__all__ = ["SafetyFilter", "SafetyResult", "stopping_distance_m", "stopping_speed_m_s"]

logger = logging.getLogger(__name__)

_MIN_SPEED_M_S = 1e-3
_RECOVER_STEP_M = 0.05  # a way out is judged by where a step of this length puts the drone


@dataclass(frozen=True, slots=True)
class SafetyResult:
    """The filtered setpoint, what was done (``clear``, ``slowed``, ``guided``, ``stopped``, ``braked``,
    ``recovered``, ``no_descent``) and
    the free distance (m) found along the commanded direction (inf when not moving horizontally)."""

    velocity: VelocityCommand
    action: str
    free_m: float


def stopping_distance_m(
    speed_m_s: float, reaction_s: float, brake_accel_m_s2: float, jerk_m_s3: float | None = None
) -> float:
    """Distance (m) to rest from ``speed_m_s``: ``reaction_s`` at constant speed, then a deceleration
    that ramps up at ``jerk_m_s3`` (None: at once) to ``brake_accel_m_s2`` and holds it. A jerk-limited
    autopilot (ArduCopter's PSC_JERK_XY, PX4's MPC_JERK_*) needs the ramp: from 0.75 m/s at 2.5 m/s^2
    and 5 m/s^3 it is 0.57 m after a 0.4 s reaction, against 0.41 m without it."""
    v, a = max(0.0, speed_m_s), brake_accel_m_s2
    d = v * reaction_s
    if jerk_m_s3 is None or math.isinf(jerk_m_s3):
        return d + v * v / (2.0 * a)
    j = jerk_m_s3
    if v >= a * a / (2.0 * j):  # the ramp reaches a: ramp for a / j, then constant deceleration
        tau = a / j
        v_after = v - a * a / (2.0 * j)
        return d + v * tau - j * tau**3 / 6.0 + v_after * v_after / (2.0 * a)
    t = math.sqrt(2.0 * v / j)  # stopped before the ramp reaches a
    return d + v * t - j * t**3 / 6.0


def stopping_speed_m_s(
    free_m: float, reaction_s: float, brake_accel_m_s2: float, jerk_m_s3: float | None = None
) -> float:
    """Largest speed (m/s) that comes to rest within ``free_m`` metres (:func:`stopping_distance_m`)."""
    if not free_m > 0:
        return 0.0
    if math.isinf(free_m):
        return math.inf
    if jerk_m_s3 is None or math.isinf(jerk_m_s3):
        t, a = reaction_s, brake_accel_m_s2
        return a * (math.sqrt(t * t + 2.0 * free_m / a) - t)
    lo, hi = 0.0, stopping_speed_m_s(free_m, reaction_s, brake_accel_m_s2)  # the ramp only lowers it
    for _ in range(40):  # the distance grows with the speed: bisection to ~1e-12 of hi
        mid = 0.5 * (lo + hi)
        if stopping_distance_m(mid, reaction_s, brake_accel_m_s2, jerk_m_s3) <= free_m:
            lo = mid
        else:
            hi = mid
    return lo


def _corridor_distance(
    rel_x: NDArray[np.floating],
    rel_y: NDArray[np.floating],
    ux: float,
    uy: float,
    radius_m: float,
    skip_inside: bool = False,
) -> float:
    """Travel along (ux, uy) before a disc of ``radius_m`` at the origin touches one of the points
    (rel_x, rel_y) (m); points behind or beside the disc's path are ignored. 0 if one is already
    inside the disc ahead (``skip_inside``: points already inside are ignored, for a way out that
    :meth:`SafetyFilter._recover` checks against them itself); inf if none is in the way."""
    if rel_x.size == 0:
        return math.inf
    along = rel_x * ux + rel_y * uy
    lat = np.abs(rel_x * uy - rel_y * ux)
    ahead = (along > 0.0) & (lat < radius_m)
    if skip_inside:
        ahead &= rel_x * rel_x + rel_y * rel_y >= radius_m * radius_m
    if not ahead.any():
        return math.inf
    s = along[ahead] - np.sqrt(radius_m * radius_m - lat[ahead] ** 2)
    return max(0.0, float(s.min()))


class SafetyFilter:
    """Limits one drone's setpoints to what it can stop within (module docstring)."""

    def __init__(
        self,
        cfg: SafetyConfig,
        camera: CameraConfig,
        map_cfg: MapConfig,
        geometry: GridGeometry,
        airframe_radius_m: float,
    ) -> None:
        self.cfg = cfg
        self.camera = camera
        self.map_cfg = map_cfg
        self.geometry = geometry
        self.radius_m = float(airframe_radius_m) + cfg.clearance_m
        self._peer_radius_m = self.radius_m + float(airframe_radius_m) + cfg.peer_margin_m
        self._peers_xy = np.zeros((0, 2), dtype=np.float64)
        self._band_top_m = band_limits_m(map_cfg)[1]
        self.stats: dict[str, int] = {
            "slowed": 0, "stopped": 0, "no_descent": 0, "braked": 0, "guided": 0, "recovered": 0
        }  # fmt: skip
        self._last_xy_m_s = (0.0, 0.0)
        self._recent: deque[NDArray[np.float32]] = deque(maxlen=cfg.memory_ticks)
        self._recent_xy = np.zeros((0, 2), dtype=np.float32)
        self._valid_frac = 1.0
        self._map_rel: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._view_half_rad = math.radians(camera.hfov_deg / 2.0 - cfg.fov_margin_deg)

    def reset(self) -> None:
        """Forget the last setpoint and the local obstacle memory (a new flight)."""
        self._last_xy_m_s = (0.0, 0.0)
        self._recent.clear()
        self._recent_xy = np.zeros((0, 2), dtype=np.float32)

    def filter(
        self,
        cmd: VelocityCommand,
        pose: Pose,
        depth_m: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        explored: NDArray[np.bool_],
        peers_xy: NDArray[np.floating] | None = None,
    ) -> SafetyResult:
        """The setpoint ``cmd`` limited for the drone at ``pose`` with z-depth ``depth_m`` (H, W) m, the
        map's bool (W, W) ``obstacle`` and ``explored`` cells and the peers ``peers_xy`` (used with
        ``peer_margin_m`` > 0): rows (x, y) world m, or (x, y, vx, vy) with the peer's velocity m/s, when
        its path over the next ``peer_predict_s`` counts too."""
        if not self.cfg.enabled:
            return SafetyResult(cmd, "clear", math.inf)
        self._peers_xy = self._peer_points(peers_xy)
        self._recent.append(self._frame_points(pose, depth_m))
        self._recent_xy = np.concatenate(list(self._recent)) if self._recent else np.zeros((0, 2), np.float32)
        self._map_rel = None  # this tick's map obstacle cells near the drone, found on first use
        res = self._limit(cmd, pose, depth_m, obstacle, explored)
        if (
            self.cfg.recover_speed_m_s > 0.0
            and res.action != "braked"
            and math.hypot(res.velocity.vx_m_s, res.velocity.vy_m_s) < _MIN_SPEED_M_S
        ):
            out = self._recover(pose, depth_m, obstacle, explored)
            if out is not None:
                rx, ry, rfree = out
                self.stats["recovered"] += 1
                res = SafetyResult(self._with(res.velocity, rx, ry, res.velocity.vz_m_s), "recovered", rfree)
        self._map_rel = None
        self._last_xy_m_s = (res.velocity.vx_m_s, res.velocity.vy_m_s)
        return res

    def _peer_points(self, peers: NDArray[np.floating] | None) -> NDArray[np.float64]:
        """Peer obstacle points (N, 2) world m: each peer's position and, given its velocity, points
        every 0.1 s along its path over ``peer_predict_s``; none with ``peer_margin_m`` 0."""
        if peers is None or self.cfg.peer_margin_m <= 0.0:
            return np.zeros((0, 2), dtype=np.float64)
        arr = np.asarray(peers, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] not in (2, 4):
            raise ValueError(f"peers must be (P, 2) or (P, 4), got {arr.shape}")
        if arr.shape[1] == 2 or self.cfg.peer_predict_s <= 0.0:
            return arr[:, :2].copy()
        ts = np.linspace(0.0, self.cfg.peer_predict_s, int(math.ceil(self.cfg.peer_predict_s / 0.1)) + 1)
        return (arr[:, None, :2] + arr[:, None, 2:4] * ts[None, :, None]).reshape(-1, 2)

    def _free_along(
        self,
        pose: Pose,
        ux: float,
        uy: float,
        depth_m: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        explored: NDArray[np.bool_],
        skip_inside: bool = False,
    ) -> float:
        """Free distance (m, at most ``lookahead_m``) along the unit direction (ux, uy)
        (``skip_inside``: obstacles already inside the corridor's disc do not count, see
        :func:`_corridor_distance`)."""
        lookahead = self.cfg.lookahead_m
        in_view = abs(wrap_angle(math.atan2(uy, ux) - pose.yaw_rad)) <= self._view_half_rad
        pts = self._recent_xy
        free = _corridor_distance(
            pts[:, 0] - pose.x_m, pts[:, 1] - pose.y_m, ux, uy, self.radius_m, skip_inside
        )
        if not in_view or self._valid_frac < self.cfg.min_valid_fraction:
            # out of view, or a frame of mostly no-returns (something nearer than the depth minimum?)
            free = min(free, self._map_obstacle_distance(pose, ux, uy, obstacle, skip_inside=skip_inside))
        elif self.cfg.map_near_m > 0.0 or self.cfg.map_side_m > 0.0:
            within = self.radius_m + self.cfg.map_near_m if self.cfg.map_near_m > 0.0 else 0.0
            free = min(
                free,
                self._map_obstacle_distance(pose, ux, uy, obstacle, within, self.cfg.map_side_m, skip_inside),
            )
        if not in_view:
            free = min(free, self._known_free_distance(pose, ux, uy, obstacle, explored, skip_inside))
        if self._peers_xy.shape[0]:
            px, py = self._peers_xy[:, 0] - pose.x_m, self._peers_xy[:, 1] - pose.y_m
            free = min(free, _corridor_distance(px, py, ux, uy, self._peer_radius_m, skip_inside))
        return min(free, lookahead) if math.isfinite(free) else free

    def _limit(
        self,
        cmd: VelocityCommand,
        pose: Pose,
        depth_m: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        explored: NDArray[np.bool_],
    ) -> SafetyResult:
        vx, vy, vz = cmd.vx_m_s, cmd.vy_m_s, cmd.vz_m_s
        action = "clear"
        if vz < 0.0 and self._over_obstacle(pose, obstacle):
            vz = 0.0
            action = "no_descent"
            self.stats["no_descent"] += 1
        lx, ly = self._last_xy_m_s
        last = math.hypot(lx, ly)
        if last >= _MIN_SPEED_M_S:
            free_last = self._free_along(pose, lx / last, ly / last, depth_m, obstacle, explored)
            if (
                last
                > stopping_speed_m_s(
                    free_last, self.cfg.reaction_s, self.cfg.brake_accel_m_s2, self.cfg.jerk_m_s3
                )
                + 1e-6
            ):
                self.stats["braked"] += 1
                return SafetyResult(self._with(cmd, 0.0, 0.0, vz), "braked", free_last)
        speed = math.hypot(vx, vy)
        if speed < _MIN_SPEED_M_S:
            return SafetyResult(self._with(cmd, vx, vy, vz), action, math.inf)
        ux, uy = vx / speed, vy / speed
        free = self._free_along(pose, ux, uy, depth_m, obstacle, explored)
        allowed = stopping_speed_m_s(free, self.cfg.reaction_s, self.cfg.brake_accel_m_s2, self.cfg.jerk_m_s3)
        if allowed < speed and self.cfg.guide_angle_deg > 0.0:
            guided = self._guide(pose, ux, uy, speed, allowed, depth_m, obstacle, explored)
            if guided is not None:
                gx, gy, gfree = guided
                self.stats["guided"] += 1
                return SafetyResult(self._with(cmd, gx, gy, vz), "guided", gfree)
        if allowed < speed:
            scale = allowed / speed
            vx, vy = vx * scale, vy * scale
            if allowed < _MIN_SPEED_M_S:
                vx = vy = 0.0
                action = "stopped"
                self.stats["stopped"] += 1
            else:
                action = "slowed" if action == "clear" else action
                self.stats["slowed"] += 1
        return SafetyResult(self._with(cmd, vx, vy, vz), action, free)

    def _guide(
        self,
        pose: Pose,
        ux: float,
        uy: float,
        speed: float,
        allowed: float,
        depth_m: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        explored: NDArray[np.bool_],
    ) -> tuple[float, float, float] | None:
        """A direction within ``guide_angle_deg`` of (ux, uy), in 15 deg steps nearest first, whose
        allowed speed makes more progress along (ux, uy) than ``allowed`` straight on: its velocity
        (m/s) and free distance (m); None if none does."""
        best: tuple[float, float, float] | None = None
        best_progress = allowed
        n = int(self.cfg.guide_angle_deg // 15.0)
        for k in range(1, n + 1):
            ang = math.radians(15.0 * k)
            cos_a = math.cos(ang)
            if speed * cos_a <= best_progress:
                break  # farther turns cannot make more progress
            for sign in (1.0, -1.0):
                c, s_ = math.cos(sign * ang), math.sin(sign * ang)
                dx, dy = c * ux - s_ * uy, s_ * ux + c * uy
                free = self._free_along(pose, dx, dy, depth_m, obstacle, explored)
                v = min(
                    speed,
                    stopping_speed_m_s(
                        free, self.cfg.reaction_s, self.cfg.brake_accel_m_s2, self.cfg.jerk_m_s3
                    ),
                )
                if v * cos_a > best_progress + 1e-6:
                    best_progress = v * cos_a
                    best = (v * dx, v * dy, free)
        return best

    def _recover(
        self,
        pose: Pose,
        depth_m: NDArray[np.floating],
        obstacle: NDArray[np.bool_],
        explored: NDArray[np.bool_],
    ) -> tuple[float, float, float] | None:
        """A way out when obstacles lie inside the clearance disc (``radius_m`` of the centre; map cells
        within that plus half a cell): of 24 directions around the push away from them (per 15 deg of
        bearing, the deepest intruder pushes), those in which a ``_RECOVER_STEP_M`` step brings the drone
        nearer to none of them than the nearest is now, at up to ``recover_speed_m_s`` limited like any
        setpoint by the free distance that way (obstacles outside the disc; out of view, known free on
        the centre line on the map), the one that goes farthest along the push: its velocity (m/s) and
        free distance (m); None when nothing intrudes or there is no way out. Intruders are this and the
        last frames' depth points, and the map's obstacle cells outside the camera's view (where the
        camera looks its depth is authoritative)."""
        pts = self._recent_xy
        mx, my = self._map_cells(pose, obstacle)
        cell_r = self.radius_m + 0.5 * self.geometry.cell_m
        unseen = self._out_of_view(pose, mx, my) & (np.hypot(mx, my) < cell_r)
        xy = np.concatenate(
            [
                np.stack([pts[:, 0] - pose.x_m, pts[:, 1] - pose.y_m], axis=1).astype(np.float64),
                np.stack([mx[unseen], my[unseen]], axis=1),
            ]
        )
        dist = np.hypot(xy[:, 0], xy[:, 1])
        reach = np.concatenate([np.full(pts.shape[0], self.radius_m), np.full(int(unseen.sum()), cell_r)])
        inside = (dist < reach) & (dist > 1e-6)
        if not inside.any():
            return None
        xy, dist = xy[inside], dist[inside]
        nearest = float(dist.min())
        # the push away: per 15 deg sector of bearing the deepest intruder (a wall seen by 700 depth
        # points pushes no harder than one known from 40 map cells)
        depth_in = reach[inside] - dist
        sector = (
            np.floor((np.arctan2(xy[:, 1], xy[:, 0]) + math.pi) / math.radians(15.0)).astype(np.int64) % 24
        )
        deepest = np.zeros(24)
        np.maximum.at(deepest, sector, depth_in)
        centres = (np.arange(24) + 0.5) * math.radians(15.0) - math.pi
        px, py = -float((deepest * np.cos(centres)).sum()), -float((deepest * np.sin(centres)).sum())
        if math.hypot(px, py) < 1e-9:
            return None  # pushed equally from all sides
        push_ang = math.atan2(py, px)
        best: tuple[float, float, float] | None = None
        best_gain = 0.0
        for k in range(-11, 13):  # 24 directions around the push
            ang = push_ang + math.radians(15.0 * k)
            ux, uy = math.cos(ang), math.sin(ang)
            nearest_after = np.hypot(xy[:, 0] - _RECOVER_STEP_M * ux, xy[:, 1] - _RECOVER_STEP_M * uy).min()
            if nearest_after < nearest - 1e-9:
                continue  # deeper into one of the intruders
            free = self._free_along(pose, ux, uy, depth_m, obstacle, explored, skip_inside=True)
            v = min(
                self.cfg.recover_speed_m_s,
                stopping_speed_m_s(free, self.cfg.reaction_s, self.cfg.brake_accel_m_s2, self.cfg.jerk_m_s3),
            )
            gain = v * math.cos(math.radians(15.0 * k))
            if v >= _MIN_SPEED_M_S and gain > best_gain + 1e-9:
                best_gain, best = gain, (v * ux, v * uy, free)
        return best

    @staticmethod
    def _with(cmd: VelocityCommand, vx: float, vy: float, vz: float) -> VelocityCommand:
        return VelocityCommand(vx, vy, vz, cmd.yaw_rate_rad_s, cmd.cam_pitch_rad, cmd.stop)

    # -- evidence --------------------------------------------------------------------------
    def _map_box(self, pose: Pose, reach_m: float) -> tuple[int, int, int, int]:
        g = self.geometry
        r0, c0 = g.world_to_cell(pose.x_m - reach_m, pose.y_m - reach_m)
        r1, c1 = g.world_to_cell(pose.x_m + reach_m, pose.y_m + reach_m)
        w = g.width_cells
        return (
            max(0, int(min(r0, r1))),
            min(w, int(max(r0, r1)) + 1),
            max(0, int(min(c0, c1))),
            min(w, int(max(c0, c1)) + 1),
        )

    def _cells_rel(
        self, mask: NDArray[np.bool_], box: tuple[int, int, int, int], pose: Pose
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        r0, r1, c0, c1 = box
        rows, cols = np.nonzero(mask[r0:r1, c0:c1])
        xs, ys = self.geometry.cell_to_world(rows + r0, cols + c0)
        return np.asarray(xs, dtype=np.float64) - pose.x_m, np.asarray(ys, dtype=np.float64) - pose.y_m

    def _out_of_view(
        self, pose: Pose, rel_x: NDArray[np.float64], rel_y: NDArray[np.float64]
    ) -> NDArray[np.bool_]:
        """Which points (relative to the drone, m) lie outside the camera's horizontal view, less
        ``fov_margin_deg``."""
        off_axis = np.abs(np.angle(np.exp(1j * (np.arctan2(rel_y, rel_x) - pose.yaw_rad))))
        return off_axis > self._view_half_rad

    def _map_cells(
        self, pose: Pose, obstacle: NDArray[np.bool_]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """This tick's map obstacle cells in the lookahead square, relative to the drone (m), gathered
        once per :meth:`filter` call (every direction tried that tick reuses them)."""
        if self._map_rel is None:
            self._map_rel = self._cells_rel(
                obstacle, self._map_box(pose, self.cfg.lookahead_m + self.radius_m), pose
            )
        return self._map_rel

    def _map_obstacle_distance(
        self,
        pose: Pose,
        ux: float,
        uy: float,
        obstacle: NDArray[np.bool_],
        within_m: float = math.inf,
        side_m: float = 0.0,
        skip_inside: bool = False,
    ) -> float:
        """Free travel before the inflated disc touches a map obstacle cell (its centre, less half a
        cell) within the lookahead square around the drone; when ``within_m`` is finite only cells
        within ``within_m`` of the drone count, and (``side_m`` > 0) those within ``side_m`` that lie
        outside the camera's horizontal view (less ``fov_margin_deg``: the camera cannot see them now).
        The cells come from :meth:`_map_cells`."""
        rx, ry = self._map_cells(pose, obstacle)
        cell_r = self.radius_m + 0.5 * self.geometry.cell_m
        if not math.isfinite(within_m):
            return _corridor_distance(rx, ry, ux, uy, cell_r, skip_inside)
        dist = np.hypot(rx, ry)
        keep = dist <= within_m
        if side_m > 0.0:
            keep |= (dist <= side_m) & self._out_of_view(pose, rx, ry)
        return _corridor_distance(rx[keep], ry[keep], ux, uy, cell_r, skip_inside)

    def _frame_points(self, pose: Pose, depth_m: NDArray[np.floating]) -> NDArray[np.float32]:
        """World xy (N, 2) of this frame's depth points in the airframe's height band (at most
        ``max_points_per_frame``, evenly thinned); none for a frame of the wrong shape."""
        cam = self.camera
        depth = np.asarray(depth_m)
        if depth.shape != (cam.height_px, cam.width_px):
            self._valid_frac = 0.0
            return np.zeros((0, 2), dtype=np.float32)
        s = self.cfg.pixel_stride
        ds = depth[s // 2 :: s, s // 2 :: s].ravel().astype(np.float32)
        valid = (ds >= cam.depth_min_m) & (ds <= cam.depth_max_m)
        self._valid_frac = float(np.count_nonzero(valid)) / max(1, valid.size)
        if not valid.any():
            return np.zeros((0, 2), dtype=np.float32)
        rot = camera_rotation(pose).astype(np.float32)
        off = (rot @ pixel_rays(cam.height_px, cam.width_px, cam.focal_px, s)) * ds
        dz = off[2] + np.float32(cam.mount_offset_m)  # relative to the vehicle position
        half = self.cfg.airframe_half_height_m + self.cfg.band_margin_m
        keep = np.flatnonzero(valid & (np.abs(dz) <= half))
        step = max(1, -(-keep.size // self.cfg.max_points_per_frame))
        keep = keep[::step]
        return np.stack([off[0][keep] + np.float32(pose.x_m), off[1][keep] + np.float32(pose.y_m)], axis=1)

    def _known_free_distance(
        self,
        pose: Pose,
        ux: float,
        uy: float,
        obstacle: NDArray[np.bool_],
        explored: NDArray[np.bool_],
        centre_only: bool = False,
    ) -> float:
        """Distance along the corridor's centre line and edges (``centre_only``: the centre line, for a
        way out whose edges start inside the obstacle it leaves) to the first cell that is not known
        free (unexplored or obstacle) or off the map."""
        g = self.geometry
        step = 0.5 * g.cell_m
        steps = np.arange(1, int(math.ceil(self.cfg.lookahead_m / step)) + 1) * step
        px, py = -uy, ux
        best = math.inf
        for off in (0.0,) if centre_only else (-self.radius_m, 0.0, self.radius_m):
            xs = pose.x_m + off * px + ux * steps
            ys = pose.y_m + off * py + uy * steps
            r, c = g.world_to_cell(xs, ys)
            r, c = np.asarray(r), np.asarray(c)
            inb = np.asarray(g.in_bounds(r, c), dtype=bool)
            bad = ~inb
            rr, cc = r[inb], c[inb]
            bad[inb] = obstacle[rr, cc] | ~explored[rr, cc]
            if bad.any():
                best = min(best, float(steps[int(np.argmax(bad))]) - step)
        return max(0.0, best)

    def _over_obstacle(self, pose: Pose, obstacle: NDArray[np.bool_]) -> bool:
        """Whether a map obstacle lies under the inflated disc while the airframe is near the band top."""
        bottom_m = pose.z_m - self.cfg.airframe_half_height_m - self.map_cfg.floor_z_m
        if bottom_m > self._band_top_m + self.cfg.descent_guard_m:
            return False
        box = self._map_box(pose, self.radius_m)
        rx, ry = self._cells_rel(obstacle, box, pose)
        return bool(rx.size and (np.hypot(rx, ry) <= self.radius_m).any())
