"""OBSTACLE_DISTANCE sectors from a depth frame and the map (issue 17): 72 body-frame distances.

MAVLink's OBSTACLE_DISTANCE (common.xml) carries 72 distances in cm; here every sector is
``increment`` = 5 deg wide, ``angle_offset`` = 0, frame ``MAV_FRAME_BODY_FRD``: sector ``i`` is
centred ``5 i`` deg clockwise from the vehicle's nose (so 0 = ahead, 18 = right, 54 = left).
Values follow the spec: the distance in cm (clamped to ``[min_distance, max_distance]``: an
obstacle nearer than the camera's minimum range is reported at the minimum, which both
autopilots accept, instead of being dropped), ``max_distance + 1`` = no obstacle within range,
``UINT16_MAX`` = unknown (PX4 Collision Prevention treats it as "no data", blocked unless
``CP_GO_NO_DATA``; ArduPilot ignores it).

Where a sector's distance comes from:

* **depth**: valid depth pixels whose world height lies in the airframe's band (vehicle height
  +- ``band_half_height_m``, never below ``floor_clear_m`` above the floor) give horizontal ranges
  from the vehicle; the least in each sector counts. A sector inside the camera's horizontal field
  of view without such a hit is "no obstacle" (the camera looked there);
* **map**: along ``rays_per_sector`` rays spread over each sector the occupancy map is walked
  from the vehicle in half-cell steps up to ``max_distance``: the first obstacle cell gives a
  distance; a ray that stays on explored free cells to the end says "no obstacle"; a ray that
  meets an unexplored cell first says nothing about what lies beyond;
* the sector's value is the least distance of both; with none, "no obstacle" if the camera or a
  map ray saw the sector free to the end, otherwise unknown.

:func:`age_sectors` makes a set of sectors usable a little later (the link sends at 10 Hz, frames
come at 4 Hz): rotated by the yaw change (each new sector takes the least of the old sectors it
overlaps) and shortened by the distance moved since - conservative, never farther than the truth.

Pure: arrays in, arrays out (metres, radians in; centimetres out).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.config import CameraConfig, MapConfig, ObstacleConfig
from companion.core.grid import GridGeometry
from companion.core.projection import camera_rotation, pixel_rays
from companion.core.types import Pose

__all__ = [
    "N_SECTORS",
    "SECTOR_DEG",
    "UNKNOWN_CM",
    "age_sectors",
    "depth_sector_ranges",
    "map_sector_ranges",
    "obstacle_distances_cm",
    "sector_limits_cm",
]

N_SECTORS = 72
SECTOR_DEG = 5.0
UNKNOWN_CM = 65535  # UINT16_MAX: unknown / not used


def sector_limits_cm(camera: CameraConfig) -> tuple[int, int]:
    """OBSTACLE_DISTANCE min_distance / max_distance, cm: the camera's depth range."""
    return int(round(camera.depth_min_m * 100.0)), int(round(camera.depth_max_m * 100.0))


def _frd_sector(dx_m: NDArray[np.floating], dy_m: NDArray[np.floating], yaw_rad: float) -> NDArray[np.int64]:
    """Sector index of world-ENU offsets seen from a vehicle heading ``yaw_rad`` (FRD, clockwise)."""
    frd_deg = np.degrees(yaw_rad - np.arctan2(dy_m, dx_m))
    return np.round(frd_deg / SECTOR_DEG).astype(np.int64) % N_SECTORS


def _fov_sectors(camera: CameraConfig, cam_yaw_offset_rad: float = 0.0) -> NDArray[np.bool_]:
    """Sectors whose centre is inside the camera's horizontal field of view (camera looks ahead)."""
    centres = np.arange(N_SECTORS) * SECTOR_DEG
    rel = (centres - math.degrees(-cam_yaw_offset_rad) + 180.0) % 360.0 - 180.0
    return np.abs(rel) <= camera.hfov_deg / 2.0


def depth_sector_ranges(
    depth_m: NDArray[np.floating],
    pose: Pose,
    camera: CameraConfig,
    map_cfg: MapConfig,
    cfg: ObstacleConfig,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per sector: least horizontal range (m, inf = none) of the depth hits in the airframe band,
    and whether the camera's view covers that sector. ``depth_m``: (H, W) z-depth as in ``camera``.

    Raises ValueError (one line) for a wrongly shaped depth image."""
    if depth_m.shape != (camera.height_px, camera.width_px):
        raise ValueError(f"depth image {depth_m.shape} is not {camera.height_px} x {camera.width_px}")
    stride = cfg.pixel_stride
    ds = np.asarray(depth_m[stride // 2 :: stride, stride // 2 :: stride], dtype=np.float32).ravel()
    ranges = np.full(N_SECTORS, np.inf)
    seen = _fov_sectors(camera)
    valid = np.isfinite(ds) & (ds >= camera.depth_min_m) & (ds <= camera.depth_max_m)
    if not np.any(valid):
        return ranges, seen
    rays = pixel_rays(camera.height_px, camera.width_px, camera.focal_px, stride)
    off = (camera_rotation(pose).astype(np.float32) @ rays[:, valid]) * ds[valid]
    z = off[2] + np.float32(pose.z_m + camera.mount_offset_m)
    lo = max(pose.z_m - cfg.band_half_height_m, map_cfg.floor_z_m + cfg.floor_clear_m)
    band = (z >= lo) & (z <= pose.z_m + cfg.band_half_height_m)
    if not np.any(band):
        return ranges, seen
    dx, dy = off[0][band].astype(np.float64), off[1][band].astype(np.float64)
    np.minimum.at(ranges, _frd_sector(dx, dy, pose.yaw_rad), np.hypot(dx, dy))
    return ranges, seen


def map_sector_ranges(
    pose: Pose,
    geometry: GridGeometry,
    obstacle: NDArray[np.bool_],
    explored: NDArray[np.bool_],
    max_range_m: float,
    rays_per_sector: int,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Per sector: distance (m, inf = none) to the first map obstacle cell along the sector's rays,
    and whether every ray ran over explored free cells to ``max_range_m``."""
    step_m = geometry.cell_m / 2.0
    t = np.arange(step_m, max_range_m + 1e-9, step_m)
    k = np.arange(rays_per_sector)
    spread = ((k + 0.5) / rays_per_sector - 0.5) * SECTOR_DEG  # deg inside the sector
    frd_deg = (np.arange(N_SECTORS)[:, None] * SECTOR_DEG + spread[None, :]).ravel()
    bearing = pose.yaw_rad - np.radians(frd_deg)  # ENU, counter-clockwise
    xs = pose.x_m + np.cos(bearing)[:, None] * t[None, :]
    ys = pose.y_m + np.sin(bearing)[:, None] * t[None, :]
    rows, cols = geometry.world_to_cell(xs, ys)
    inside = geometry.in_bounds(rows, cols)
    r, c = np.where(inside, rows, 0), np.where(inside, cols, 0)
    occ = inside & obstacle[r, c]
    known = inside & explored[r, c]
    first_occ = np.where(occ.any(axis=1), occ.argmax(axis=1), t.size)
    blind = ~known & ~occ
    first_blind = np.where(blind.any(axis=1), blind.argmax(axis=1), t.size)
    hit = first_occ < first_blind  # an obstacle before any unexplored cell
    dist = np.where(hit, t[np.minimum(first_occ, t.size - 1)] - step_m, np.inf)
    free = (first_occ == t.size) & (first_blind == t.size)
    per_ray = dist.reshape(N_SECTORS, rays_per_sector)
    return per_ray.min(axis=1), free.reshape(N_SECTORS, rays_per_sector).all(axis=1)


def obstacle_distances_cm(
    depth_m: NDArray[np.floating] | None,
    pose: Pose,
    camera: CameraConfig,
    map_cfg: MapConfig,
    cfg: ObstacleConfig,
    geometry: GridGeometry | None = None,
    obstacle: NDArray[np.bool_] | None = None,
    explored: NDArray[np.bool_] | None = None,
) -> NDArray[np.uint16]:
    """The 72 OBSTACLE_DISTANCE values (cm, spec encoding; module doc) at ``pose``.

    ``depth_m`` (None: no frame) was taken at ``pose``; the map (``geometry`` with its
    ``obstacle`` / ``explored`` masks, all or none) is in the same frame as ``pose``."""
    min_cm, max_cm = sector_limits_cm(camera)
    max_m = camera.depth_max_m
    best = np.full(N_SECTORS, np.inf)
    free = np.zeros(N_SECTORS, dtype=bool)
    if depth_m is not None:
        d_rng, d_seen = depth_sector_ranges(depth_m, pose, camera, map_cfg, cfg)
        best = np.minimum(best, d_rng)
        free |= d_seen
    if geometry is not None and obstacle is not None and explored is not None:
        m_rng, m_free = map_sector_ranges(pose, geometry, obstacle, explored, max_m, cfg.rays_per_sector)
        best = np.minimum(best, m_rng)
        free |= m_free
    out = np.full(N_SECTORS, UNKNOWN_CM, dtype=np.uint16)
    out[free] = max_cm + 1
    near = np.isfinite(best) & (best <= max_m)
    out[near] = np.clip(np.round(best[near] * 100.0), min_cm, max_cm).astype(np.uint16)
    return out


def age_sectors(
    distances_cm: NDArray[np.uint16],
    dyaw_rad: float,
    moved_m: float,
    min_cm: int,
    max_cm: int,
) -> NDArray[np.uint16]:
    """``distances_cm`` measured before the vehicle yawed by ``dyaw_rad`` (ENU, counter-clockwise)
    and moved ``moved_m``: the values now, conservatively (module doc). Unknown stays unknown,
    "no obstacle" stays so; an obstacle distance shrinks by the distance moved (not below min)."""
    d = np.asarray(distances_cm, dtype=np.int64)
    # an obstacle at FRD angle a before is at a + dyaw now (yawing left moves it to the right)
    shift = math.degrees(dyaw_rad) / SECTOR_DEG
    lo, hi = math.floor(shift), math.ceil(shift)
    idx = np.arange(N_SECTORS)
    cand = [d[(idx - lo) % N_SECTORS], d[(idx - hi) % N_SECTORS]]
    obstacle = [np.where(c <= max_cm, c, np.iinfo(np.int64).max) for c in cand]
    nearest = np.minimum(*obstacle)
    unknown = (cand[0] == UNKNOWN_CM) | (cand[1] == UNKNOWN_CM)
    out = np.where(unknown, UNKNOWN_CM, max_cm + 1)
    has = nearest != np.iinfo(np.int64).max
    out = np.where(has, np.clip(nearest - int(round(moved_m * 100.0)), min_cm, max_cm), out)
    return out.astype(np.uint16)
