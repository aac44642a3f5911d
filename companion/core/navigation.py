"""Reactive depth-sector controller (paper §III-E).

The depth image is cut into ``n_sectors`` column ranges (left ... right). In the central band of
rows each sector's distance is the mean horizontal forward distance of its valid pixels. Depth 0
means "no return" (nothing within range *or* closer than the minimum range), so a sector with too
few valid pixels is *unknown*, never free: it is resolved from the occupancy map around the drone
when one is given (a short 2-D ray cast), else from the sector's last valid reading minus the
distance flown since, else treated as blocked. A sector with valid pixels but fewer than half
takes the nearer of its depth mean and the map's ray cast.

Priority cascade per tick: stuck (moved < ``stuck_eps_m`` over ``stuck_ticks`` ticks) -> seeded
escape (back off and turn for ``escape_ticks`` ticks); centre blocked -> turn toward the clearest
sector; goal mode -> fly straight at the goal; otherwise turn toward the waypoint and move forward
once roughly aligned. Commands are world-frame ENU velocities limited so one tick moves at most
``max_step_m`` and turns at most ``max_turn_deg``.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import CameraConfig, NavigationConfig
from companion.core.grid import GridGeometry
from companion.core.types import Pose, VelocityCommand, wrap_angle

__all__ = ["DepthSectorController", "OccupancyView", "SectorReading"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class OccupancyView:
    """The drone's map for resolving unknown sectors: bool (W, W) obstacle cells on ``geometry``."""

    obstacle: NDArray[np.bool_]
    geometry: GridGeometry


@dataclass(frozen=True, slots=True)
class SectorReading:
    """Per sector (left to right): distance in m, valid pixel fraction, unknown and blocked flags, and
    bearing of the sector centre relative to the heading (rad, positive = left)."""

    distance_m: NDArray[np.float64]
    valid_fraction: NDArray[np.float64]
    unknown: NDArray[np.bool_]
    blocked: NDArray[np.bool_]
    bearing_rad: NDArray[np.float64]


class DepthSectorController:
    """Stateful controller of one drone; ``step`` once per tick of ``dt_s`` seconds."""

    def __init__(
        self,
        cfg: NavigationConfig,
        dt_s: float,
        rng: np.random.Generator,
        camera: CameraConfig | None = None,
    ) -> None:
        if dt_s <= 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        self.cfg = cfg
        self.dt_s = dt_s
        self.rng = rng
        self.camera = camera if camera is not None else CameraConfig()
        self.max_speed_m_s = cfg.max_step_m / dt_s
        self.max_yaw_rate_rad_s = math.radians(cfg.max_turn_deg) / dt_s
        self.last_action = "none"
        self.last_reading: SectorReading | None = None
        self._history: deque[tuple[float, float]] = deque(
            maxlen=cfg.stuck_ticks + 2
        )  # > stuck_ticks intervals
        self._escape_left = 0
        self._escape_yaw_rate = 0.0
        self._turn_dir = 0.0
        self._memory_m = np.full(cfg.n_sectors, np.nan)
        self._last_xy: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the stuck history, an escape in progress and the sector memory."""
        self._history.clear()
        self._escape_left = 0
        self._turn_dir = 0.0
        self._memory_m[:] = np.nan
        self._last_xy = None

    # --------------------------------------------------------------- sectors
    def _bearings(self, width_px: int) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        n = self.cfg.n_sectors
        edges = np.linspace(0, width_px, n + 1).round().astype(np.int64)
        f = self.camera.width_px / (2.0 * math.tan(math.radians(self.camera.hfov_deg) / 2.0))
        f *= width_px / self.camera.width_px
        centres = 0.5 * (edges[:-1] + edges[1:] - 1)
        bearing = -np.arctan((centres - (width_px - 1) / 2.0) / f)
        return edges, bearing

    def sectors(
        self,
        depth_m: NDArray[np.floating],
        pose: Pose,
        d_safe_m: float,
        occupancy: OccupancyView | None = None,
    ) -> SectorReading:
        """Sector distances of one depth image (float (H, W) z-depth in m, 0 = no return)."""
        depth = np.asarray(depth_m, dtype=np.float64)
        if depth.ndim != 2 or depth.shape[1] < self.cfg.n_sectors:
            raise ValueError(
                f"depth_m must be a 2-D image at least {self.cfg.n_sectors} wide, got {depth.shape}"
            )
        h, w = depth.shape
        band = max(1, int(round(h * self.cfg.band_fraction)))
        r0 = (h - band) // 2
        sub = depth[r0 : r0 + band]
        f = (
            self.camera.width_px
            / (2.0 * math.tan(math.radians(self.camera.hfov_deg) / 2.0))
            * w
            / self.camera.width_px
        )
        pitch = pose.cam_pitch_rad + pose.pitch_rad
        v = np.arange(r0, r0 + band, dtype=np.float64)[:, None]
        # horizontal forward distance of each pixel: Z cos(p) + Y sin(p), Y = (v - cy) / f * Z (image y
        # down); the image-down axis is (sin p, -cos p) in (forward, up) for a camera pitched up by p
        horiz = sub * (math.cos(pitch) + (v - (h - 1) / 2.0) / f * math.sin(pitch))
        valid = np.isfinite(sub) & (sub > 0.0)
        edges, bearing = self._bearings(w)
        n = self.cfg.n_sectors
        dist = np.zeros(n)
        frac = np.zeros(n)
        for s in range(n):
            vs = valid[:, edges[s] : edges[s + 1]]
            frac[s] = vs.mean() if vs.size else 0.0
            if vs.any():
                dist[s] = float(horiz[:, edges[s] : edges[s + 1]][vs].mean())
        unknown = frac < self.cfg.min_valid_fraction
        moved = 0.0
        if self._last_xy is not None:
            moved = math.hypot(pose.x_m - self._last_xy[0], pose.y_m - self._last_xy[1])
        self._memory_m = self._memory_m - moved
        self._memory_m[~unknown] = dist[~unknown]
        if occupancy is not None:
            # mostly-invalid sectors may hide something closer than the depth minimum: ask the map too
            partial = ~unknown & (frac < 0.5)
            if partial.any():
                dist[partial] = np.minimum(
                    dist[partial], self._raycast(occupancy, pose, bearing[partial], d_safe_m, w, f)
                )
        if unknown.any():
            if occupancy is not None:
                dist[unknown] = self._raycast(occupancy, pose, bearing[unknown], d_safe_m, w, f)
            else:
                mem = self._memory_m[unknown]
                dist[unknown] = np.where(np.isfinite(mem), np.maximum(mem, 0.0), 0.0)
        return SectorReading(dist, frac, unknown, dist < d_safe_m, bearing)

    def _raycast(
        self, occ: OccupancyView, pose: Pose, bearings: NDArray[np.float64], d_safe_m: float, w: int, f: float
    ) -> NDArray[np.float64]:
        """Distance to the first map obstacle over each sector's span, up to 2 * d_safe (clear = that)."""
        half = 0.5 * (w / self.cfg.n_sectors) / f  # approx. half angular width of a sector
        reach = 2.0 * d_safe_m
        steps = (
            np.arange(1, int(math.ceil(reach / (0.5 * occ.geometry.cell_m))) + 1) * 0.5 * occ.geometry.cell_m
        )
        out = np.empty(bearings.shape[0])
        for i, b in enumerate(bearings):
            angles = pose.yaw_rad + b + np.linspace(-half, half, 5)
            xs = pose.x_m + np.cos(angles)[:, None] * steps[None, :]
            ys = pose.y_m + np.sin(angles)[:, None] * steps[None, :]
            r, c = occ.geometry.world_to_cell(xs, ys)
            inb = occ.geometry.in_bounds(r, c)
            hit = np.zeros(r.shape, dtype=bool)
            hit[inb] = occ.obstacle[r[inb], c[inb]]
            hit |= ~inb
            first = np.where(hit.any(axis=1), steps[np.argmax(hit, axis=1)], reach)
            out[i] = float(first.min())
        return out

    # ------------------------------------------------------------------ step
    def step(
        self,
        depth_m: NDArray[np.floating],
        pose: Pose,
        waypoint_xy: tuple[float, float] | None,
        goal_mode: bool,
        occupancy: OccupancyView | None = None,
    ) -> VelocityCommand:
        """One tick: a world-frame ENU velocity (vx, vy) and yaw rate; vz = 0, camera pitch unchanged.

        ``waypoint_xy`` is the next path point (in goal mode: the goal point); None = hover.
        """
        if not all(
            math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.yaw_rad, pose.cam_pitch_rad, pose.pitch_rad)
        ):
            raise ValueError(f"pose must be finite, got {pose}")
        if waypoint_xy is not None and not (math.isfinite(waypoint_xy[0]) and math.isfinite(waypoint_xy[1])):
            raise ValueError(f"waypoint must be finite, got {waypoint_xy}")
        d_safe = self.cfg.d_safe_exploit_m if goal_mode else self.cfg.d_safe_m
        reading = self.sectors(depth_m, pose, d_safe, occupancy)
        self.last_reading = reading
        self._last_xy = (pose.x_m, pose.y_m)
        vx, vy, yaw_rate = self._decide(reading, pose, waypoint_xy, goal_mode)
        speed = math.hypot(vx, vy)
        if speed > self.max_speed_m_s:
            vx, vy = vx * self.max_speed_m_s / speed, vy * self.max_speed_m_s / speed
        yaw_rate = float(np.clip(yaw_rate, -self.max_yaw_rate_rad_s, self.max_yaw_rate_rad_s))
        return VelocityCommand(vx, vy, 0.0, yaw_rate, pose.cam_pitch_rad, False)

    def _stuck(self, pose: Pose) -> bool:
        self._history.append((pose.x_m, pose.y_m))
        if len(self._history) < self._history.maxlen:  # type: ignore[operator]
            return False
        x0, y0 = self._history[0]
        return all(math.hypot(x - x0, y - y0) < self.cfg.stuck_eps_m for x, y in self._history)

    def _decide(
        self, rd: SectorReading, pose: Pose, waypoint_xy: tuple[float, float] | None, goal_mode: bool
    ) -> tuple[float, float, float]:
        cos_y, sin_y = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        if self._escape_left > 0:
            return self._escape(cos_y, sin_y)
        if waypoint_xy is None:
            self._history.clear()
            self.last_action = "hover"
            return 0.0, 0.0, 0.0
        if self._stuck(pose):
            sign = 1.0 if self.rng.random() < 0.5 else -1.0
            self._escape_yaw_rate = sign * self.rng.uniform(0.5, 1.0) * self.max_yaw_rate_rad_s
            self._escape_left = self.cfg.escape_ticks
            self._history.clear()
            logger.debug("stuck at (%.2f, %.2f): escaping", pose.x_m, pose.y_m)
            return self._escape(cos_y, sin_y)
        centre = self.cfg.n_sectors // 2
        if rd.blocked[centre]:
            return self._avoid(rd, centre)
        self._turn_dir = 0.0
        dx, dy = waypoint_xy[0] - pose.x_m, waypoint_xy[1] - pose.y_m
        dist = math.hypot(dx, dy)
        err = wrap_angle(math.atan2(dy, dx) - pose.yaw_rad) if dist > 1e-9 else 0.0
        yaw_rate = self.cfg.heading_gain * err / self.dt_s
        aligned = abs(err) < math.radians(self.cfg.forward_cone_deg)
        speed = min(self.max_speed_m_s, dist / self.dt_s) if aligned else 0.0
        if self.cfg.turn_slowdown and self.max_yaw_rate_rad_s > 0.0:
            speed *= max(0.0, 1.0 - abs(yaw_rate) / self.max_yaw_rate_rad_s)
        if goal_mode:
            self.last_action = "goal"
            if dist < 1e-9:
                return 0.0, 0.0, 0.0
            return speed * dx / dist, speed * dy / dist, yaw_rate
        self.last_action = "waypoint"
        return speed * cos_y, speed * sin_y, yaw_rate

    def _escape(self, cos_y: float, sin_y: float) -> tuple[float, float, float]:
        self._escape_left -= 1
        self.last_action = "escape"
        back = -self.cfg.escape_speed_fraction * self.max_speed_m_s
        return back * cos_y, back * sin_y, self._escape_yaw_rate

    def _avoid(self, rd: SectorReading, centre: int) -> tuple[float, float, float]:
        """Centre blocked: turn toward the clearest sector, committing to one side while it stays blocked."""
        self.last_action = "avoid"
        if self._turn_dir == 0.0:
            best = int(np.argmax(rd.distance_m))
            if best != centre and rd.distance_m[best] > rd.distance_m[centre]:
                self._turn_dir = 1.0 if rd.bearing_rad[best] > 0 else -1.0
            else:
                left = float(rd.distance_m[:centre].sum())
                right = float(rd.distance_m[centre + 1 :].sum())
                self._turn_dir = 1.0 if left >= right else -1.0
        side = (rd.bearing_rad * self._turn_dir > 0) & ~rd.blocked
        if side.any():
            idx = np.flatnonzero(side)
            best = int(idx[np.argmax(rd.distance_m[idx])])
            return 0.0, 0.0, self.cfg.heading_gain * float(rd.bearing_rad[best]) / self.dt_s
        return 0.0, 0.0, self._turn_dir * self.max_yaw_rate_rad_s
