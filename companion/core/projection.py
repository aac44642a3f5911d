"""Depth image -> one frame's top-down observation (paper eqs. 1-3 and the cone of eq. 8).

Frames and conventions (ENU world, metres, radians):

* Depth is z-depth along the optical axis; 0 (or anything outside ``[depth_min_m, depth_max_m]``,
  or not finite) is *invalid*: a real depth camera does not say whether nothing was within range
  or something was too close, so an invalid pixel contributes nothing, not even free space.
* Pixel (v, u): u grows right, v grows down, principal point ((W-1)/2, (H-1)/2),
  f = W / (2 tan(hfov/2)) (eq. 1). Optical frame: x right, y down, z forward.
* The camera sits at the vehicle position plus ``mount_offset_m`` up. Its orientation is
  ``Rz(yaw) Ry(-pitch) Rx(roll) Ry(-cam_pitch)`` applied to the forward-left-up body frame:
  yaw counter-clockwise from +x, vehicle pitch and camera pitch positive nose/camera *up*,
  roll positive right side *down*.
* Heights are measured from the floor (world z = ``MapConfig.floor_z_m``), so the obstacle band
  is the same at every altitude phase.

What one frame produces (all inside the bounding ``window`` of the view, clipped to the map):

* obstacle: cells whose band column holds more than ``tau_map`` projected points (eq. 3; the
  voxel count is the number of points per voxel, as in the SemExp splat, summed over the band
  voxels ``k_min..k_max``, so the band is ``[k_min r_z, (k_max + 1) r_z)`` = 0.25 .. 1.95 m);
* explored: cells of every hit below the top of the band (floor and obstacle hits) plus every
  cell a valid ray crosses *while it is below the top of the band* (between the camera and its
  hit). A ray over a cell at 2.5 m says nothing about a table at 0.8 m there, so only the
  low part of each ray frees space; points above the band are ignored. The ray segments are
  rasterised per frame in a polar grid around the camera (``azimuth_bins`` x half-cell radial
  steps, filled with a difference array and a cumulative sum), then looked up for each cell;
* view confidence c(x) of eq. 8 for every explored cell (see :func:`_cone_confidence`).

Only every ``MapConfig.pixel_stride``-th pixel in u and v is projected (speed); masks are
projected at full resolution.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from companion.config import CameraConfig, MapConfig, ValueMapConfig
from companion.core.grid import GridGeometry
from companion.core.types import Pose

__all__ = [
    "LocalObservation",
    "band_limits_m",
    "camera_rotation",
    "pixel_rays",
    "points_to_cells",
    "project_depth",
    "mask_points_world",
    "project_mask",
]

log = logging.getLogger(__name__)

Window = tuple[int, int, int, int]

# optical (x right, y down, z forward) -> body forward-left-up
_OPT_TO_FLU = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rot_x(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a: float) -> NDArray[np.float64]:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_rotation(pose: Pose) -> NDArray[np.float64]:
    """3x3 rotation taking optical-frame vectors (x right, y down, z forward) to world ENU (eq. 2)."""
    return (
        _rot_z(pose.yaw_rad)
        @ _rot_y(-pose.pitch_rad)
        @ _rot_x(pose.roll_rad)
        @ _rot_y(-pose.cam_pitch_rad)
        @ _OPT_TO_FLU
    )


def band_limits_m(map_cfg: MapConfig) -> tuple[float, float]:
    """Obstacle band ``[lo, hi)`` above the floor, m: voxels k_min..k_max of eq. 3 at ``z_res_m``."""
    k_min = math.floor(map_cfg.band_min_m / map_cfg.z_res_m + 1e-9)
    k_max = math.floor(map_cfg.band_max_m / map_cfg.z_res_m + 1e-9)
    return k_min * map_cfg.z_res_m, (k_max + 1) * map_cfg.z_res_m


@lru_cache(maxsize=8)
def pixel_rays(height_px: int, width_px: int, focal_px: float, stride: int) -> NDArray[np.float32]:
    """(3, n) optical-frame rays (x/f, y/f, 1) of every ``stride``-th pixel; z-depth scales them to points."""
    u = np.arange(stride // 2, width_px, stride, dtype=np.float64)
    v = np.arange(stride // 2, height_px, stride, dtype=np.float64)
    xn = (u - (width_px - 1) / 2.0) / focal_px
    yn = (v - (height_px - 1) / 2.0) / focal_px
    xx, yy = np.meshgrid(xn, yn)
    rays = np.stack([xx.ravel(), yy.ravel(), np.ones(xx.size)])
    rays.flags.writeable = False
    return rays.astype(np.float32)


@dataclass(frozen=True, slots=True)
class LocalObservation:
    """One frame projected onto the map grid, as dense masks over ``window = (r0, r1, c0, c1)``.

    ``obstacle_win`` / ``explored_win``: bool (r1 - r0, c1 - c0); ``conf_win``: float32, the cone
    confidence c(x) in [c_min, 1] on explored cells and 0 elsewhere. ``n_points`` valid depth
    pixels projected, ``n_invalid`` pixels dropped as invalid depth, ``n_outside`` points that
    fell outside the map.
    """

    window: Window
    obstacle_win: NDArray[np.bool_]
    explored_win: NDArray[np.bool_]
    conf_win: NDArray[np.float32]
    n_points: int = 0
    n_invalid: int = 0
    n_outside: int = 0

    def _rc(self, mask: NDArray[np.bool_]) -> NDArray[np.int64]:
        rc = np.argwhere(mask).astype(np.int64)
        rc[:, 0] += self.window[0]
        rc[:, 1] += self.window[2]
        return rc

    @property
    def obstacle_rc(self) -> NDArray[np.int64]:
        """int (N, 2) map cells (row, col) seen as obstacles."""
        return self._rc(self.obstacle_win)

    @property
    def explored_rc(self) -> NDArray[np.int64]:
        """int (M, 2) map cells seen free or hit."""
        return self._rc(self.explored_win)

    @property
    def view_rc(self) -> NDArray[np.int64]:
        """int (K, 2) cells in the view (the explored cells of this frame)."""
        return self._rc(self.explored_win)

    @property
    def view_conf(self) -> NDArray[np.float32]:
        """float32 (K,) cone confidence of ``view_rc`` (same order)."""
        return self.conf_win[self.explored_win]


def _empty_observation(n_invalid: int, n_points: int = 0, n_outside: int = 0) -> LocalObservation:
    z = np.zeros((0, 0), dtype=bool)
    return LocalObservation(
        (0, 0, 0, 0), z, z.copy(), np.zeros((0, 0), np.float32), n_points, n_invalid, n_outside
    )


def _check_pose(pose: Pose) -> None:
    vals = (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.roll_rad, pose.pitch_rad, pose.cam_pitch_rad)
    if not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"pose has a non-finite value: {pose}")


def _check_depth(depth_m: NDArray[np.floating], camera: CameraConfig) -> NDArray[np.floating]:
    d = np.asarray(depth_m)
    if d.shape != (camera.height_px, camera.width_px):
        raise ValueError(f"depth image is {d.shape}, camera is ({camera.height_px}, {camera.width_px})")
    if not np.issubdtype(d.dtype, np.floating):
        raise ValueError(f"depth image must be float metres, got dtype {d.dtype}")
    return d


def _cone_confidence(
    dx_m: NDArray[np.float32],
    dy_m: NDArray[np.float32],
    axis: NDArray[np.float64],
    cam_h_m: float,
    top_m: float,
    half_fov_rad: float,
    value_cfg: ValueMapConfig,
) -> NDArray[np.float32]:
    """c(x) of eq. 8 for cells at horizontal offsets (dx, dy) from the camera.

    A map cell is a vertical column; c is evaluated at the point of its column between the floor
    and the top of the band that is closest in angle to the optical axis (the best view the
    camera has of anything standing there). theta = angle from the axis, d = its z-depth:
    c = remap(cos^2(min(theta / (hfov/2), 1) * pi/2)) to [c_min, 1], times (1 - d / depth_falloff_m),
    clipped to [c_min, 1].
    """
    ax, ay, az = (float(a) for a in axis)
    p = dx_m * ax + dy_m * ay
    s2 = dx_m * dx_m + dy_m * dy_m
    if abs(az) > 1e-9:
        dz = az * s2 / np.maximum(p, np.float32(1e-6))
        dz = np.clip(dz, -cam_h_m, top_m - cam_h_m)
    else:
        dz = np.clip(np.zeros_like(p), -cam_h_m, top_m - cam_h_m)
    depth = p + dz * az
    norm = np.sqrt(s2 + dz * dz)
    cos_t = np.clip(depth / np.maximum(norm, np.float32(1e-6)), -1.0, 1.0)
    ratio = np.minimum(np.arccos(cos_t) / half_fov_rad, 1.0)
    c_min = value_cfg.c_min
    c = c_min + (1.0 - c_min) * np.cos(ratio * (np.pi / 2.0)) ** 2
    c = np.clip(c * (1.0 - depth / value_cfg.depth_falloff_m), c_min, 1.0)
    return c.astype(np.float32)


def project_depth(
    depth_m: NDArray[np.floating],
    pose: Pose,
    camera: CameraConfig,
    map_cfg: MapConfig,
    geometry: GridGeometry,
    value_cfg: ValueMapConfig | None = None,
) -> LocalObservation:
    """Project one depth image taken at ``pose`` into obstacle / explored / view masks (module doc).

    ``depth_m``: float (H, W) z-depth in metres, H x W as in ``camera``. ``value_cfg`` supplies
    c_min and the depth falloff of the cone confidence (defaults: ``ValueMapConfig()``).
    Raises ValueError (one line) for a wrongly shaped depth image or a non-finite pose.
    """
    _check_pose(pose)
    d_full = _check_depth(depth_m, camera)
    vcfg = value_cfg if value_cfg is not None else ValueMapConfig()
    rot = camera_rotation(pose)
    rot32 = rot.astype(np.float32)
    cam_h = pose.z_m + camera.mount_offset_m - map_cfg.floor_z_m
    lo_m, top_m = band_limits_m(map_cfg)
    dmin, dmax = camera.depth_min_m, camera.depth_max_m

    # hits (every pixel_stride-th pixel): explored below the top of the band, obstacle counts in it
    stride = map_cfg.pixel_stride
    ds = d_full[stride // 2 :: stride, stride // 2 :: stride].ravel()
    valid = (ds >= dmin) & (ds <= dmax)
    n_valid = int(np.count_nonzero(valid))
    n_invalid = int(ds.size - n_valid)
    if n_valid == 0:
        return _empty_observation(n_invalid)
    off = (rot32 @ pixel_rays(camera.height_px, camera.width_px, camera.focal_px, stride)) * ds
    h = off[2] + np.float32(cam_h)
    low = valid & (h < top_m)
    rows, cols = geometry.world_to_cell(
        off[0][low] + np.float32(pose.x_m), off[1][low] + np.float32(pose.y_m)
    )
    h_low = h[low]

    # free space (every ray_stride-th pixel): t in [t0, t1] of cam + t * off is below the band top
    rs = map_cfg.ray_stride
    dr_ = d_full[rs // 2 :: rs, rs // 2 :: rs].ravel()
    roff = (rot32 @ pixel_rays(camera.height_px, camera.width_px, camera.focal_px, rs)) * dr_
    rh = roff[2] + np.float32(cam_h)
    rvalid = (dr_ >= dmin) & (dr_ <= dmax)
    if cam_h < top_m:
        sel = np.flatnonzero(rvalid)
        rh_s = rh[sel]
        t0 = np.zeros_like(rh_s)
        t1 = np.ones_like(rh_s)
        above = rh_s >= top_m
        t1[above] = (top_m - cam_h) / (rh_s[above] - cam_h)
    else:
        sel = np.flatnonzero(rvalid & (rh < top_m))
        t0 = (cam_h - top_m) / (cam_h - rh[sel])
        t1 = np.ones_like(t0)
    sx, sy = roff[0][sel], roff[1][sel]
    if rows.size == 0 and sel.size == 0:
        return _empty_observation(n_invalid, n_valid)

    # window: bounding box of the hits and the segment ends, clipped to the map
    r_parts, c_parts = [rows], [cols]
    if sel.size:
        ex = np.concatenate([t0 * sx, t1 * sx]) + np.float32(pose.x_m)
        ey = np.concatenate([t0 * sy, t1 * sy]) + np.float32(pose.y_m)
        er, ec = geometry.world_to_cell([ex.min(), ex.max()], [ey.min(), ey.max()])
        r_parts.append(er)
        c_parts.append(ec)
    all_r, all_c = np.concatenate(r_parts), np.concatenate(c_parts)
    w = geometry.width_cells
    r0, r1 = max(int(all_r.min()) - 1, 0), min(int(all_r.max()) + 2, w)
    c0, c1 = max(int(all_c.min()) - 1, 0), min(int(all_c.max()) + 2, w)
    if r0 >= r1 or c0 >= c1:
        return _empty_observation(n_invalid, n_valid, int(rows.size))
    win_h, win_w = r1 - r0, c1 - c0

    inside = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
    n_outside = int(rows.size - np.count_nonzero(inside))
    flat = (rows - r0) * win_w + (cols - c0)
    explored = np.zeros(win_h * win_w, dtype=bool)
    explored[flat[inside]] = True
    counts = np.bincount(flat[inside & (h_low >= lo_m)], minlength=win_h * win_w)
    obstacle = (counts > map_cfg.tau_map).reshape(win_h, win_w)
    explored = explored.reshape(win_h, win_w)

    axis = rot[:, 2]
    xs, _ = geometry.cell_to_world(np.zeros(win_w), np.arange(c0, c1))
    _, ys = geometry.cell_to_world(np.arange(r0, r1), np.zeros(win_h))
    dx = np.broadcast_to((xs - pose.x_m).astype(np.float32)[None, :], (win_h, win_w))
    dy = np.broadcast_to((ys - pose.y_m).astype(np.float32)[:, None], (win_h, win_w))
    if sel.size:
        _raster_segments(
            explored, dx, dy, sx, sy, t0, t1, axis, pose.yaw_rad, map_cfg.azimuth_bins, geometry.cell_m
        )

    conf = np.zeros((win_h, win_w), dtype=np.float32)
    conf[explored] = _cone_confidence(
        dx[explored], dy[explored], axis, cam_h, top_m, math.radians(camera.hfov_deg) / 2.0, vcfg
    )
    return LocalObservation((r0, r1, c0, c1), obstacle, explored, conf, n_valid, n_invalid, n_outside)


def _raster_segments(
    explored: NDArray[np.bool_],
    dx: NDArray[np.float32],
    dy: NDArray[np.float32],
    sx: NDArray[np.float32],
    sy: NDArray[np.float32],
    t0: NDArray[np.float32],
    t1: NDArray[np.float32],
    axis: NDArray[np.float64],
    yaw_rad: float,
    azimuth_bins: int,
    cell_m: float,
) -> None:
    """OR into ``explored`` the cells (offsets dx, dy from the camera, m) under the ray segments.

    Segment i runs horizontally from t0 * (sx, sy) to t1 * (sx, sy). A polar grid around the
    camera (rows: azimuth bins relative to the optical axis heading, columns: half-cell range
    steps) gets +1 where a segment starts and -1 after it ends; the cumulative sum along range is
    positive exactly on the covered polar cells, which each window cell then looks up.
    """
    heading = math.atan2(axis[1], axis[0]) if math.hypot(axis[0], axis[1]) > 1e-6 else yaw_rad
    da = 2.0 * math.pi / azimuth_bins
    dr = cell_m / 2.0
    s_ray = np.sqrt(sx * sx + sy * sy)
    a_rel = np.remainder(np.arctan2(sy, sx) - heading + math.pi, 2.0 * math.pi) - math.pi
    ab = np.rint(a_rel / da).astype(np.int64)
    ab_min = int(ab.min())
    n_rows = int(ab.max()) - ab_min + 1
    rb0 = np.rint(t0 * s_ray / dr).astype(np.int64)
    rb1 = np.rint(t1 * s_ray / dr).astype(np.int64)
    n_r = int(rb1.max()) + 2
    base = (ab - ab_min) * n_r
    size = n_rows * n_r
    diff = np.bincount(base + rb0, minlength=size) - np.bincount(base + rb1 + 1, minlength=size)
    cover = np.cumsum(diff.reshape(n_rows, n_r), axis=1) > 0
    s_cell = np.sqrt(dx * dx + dy * dy)
    a_cell = np.remainder(np.arctan2(dy, dx) - heading + math.pi, 2.0 * math.pi) - math.pi
    pr = np.rint(a_cell / da).astype(np.int64) - ab_min
    pc = np.rint(s_cell / dr).astype(np.int64)
    ok = (pr >= 0) & (pr < n_rows) & (pc < n_r)
    explored[ok] |= cover[pr[ok], pc[ok]]


def mask_points_world(
    mask: NDArray[np.bool_],
    depth_m: NDArray[np.floating],
    pose: Pose,
    camera: CameraConfig,
) -> NDArray[np.float64]:
    """World ENU points (3, N), m, of the valid-depth pixels of a detection mask (full resolution)."""
    _check_pose(pose)
    d = _check_depth(depth_m, camera)
    m = np.asarray(mask)
    if m.shape != d.shape:
        raise ValueError(f"mask is {m.shape}, depth image is {d.shape}")
    v, u = np.nonzero(m.astype(bool) & (d >= camera.depth_min_m) & (d <= camera.depth_max_m))
    if v.size == 0:
        return np.zeros((3, 0), dtype=np.float64)
    f = camera.focal_px
    dv = d[v, u].astype(np.float64)
    pts = np.stack(
        [(u - (camera.width_px - 1) / 2.0) / f * dv, (v - (camera.height_px - 1) / 2.0) / f * dv, dv]
    )
    off = camera_rotation(pose) @ pts
    off[0] += pose.x_m
    off[1] += pose.y_m
    off[2] += pose.z_m
    return off


def project_mask(
    mask: NDArray[np.bool_],
    depth_m: NDArray[np.floating],
    pose: Pose,
    camera: CameraConfig,
    map_cfg: MapConfig,
    geometry: GridGeometry,
) -> NDArray[np.int64]:
    """Map cells (row, col), int (N, 2), unique, of the valid-depth pixels of a detection mask.

    Every mask pixel with valid depth is projected (full resolution, any height: the mask already
    says it is the object, :func:`mask_points_world`); points outside the map are dropped.
    """
    return points_to_cells(mask_points_world(mask, depth_m, pose, camera), geometry)


def points_to_cells(pts: NDArray[np.float64], geometry: GridGeometry) -> NDArray[np.int64]:
    """Map cells (row, col), int (N, 2), unique, of world points (3, N) m; points outside the map are dropped."""
    if pts.shape[1] == 0:
        return np.zeros((0, 2), dtype=np.int64)
    rows, cols = geometry.world_to_cell(pts[0], pts[1])
    keep = geometry.in_bounds(rows, cols)
    w = geometry.width_cells
    flat = np.unique(rows[keep] * w + cols[keep])
    return np.stack([flat // w, flat % w], axis=1).astype(np.int64)
