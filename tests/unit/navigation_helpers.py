"""The sector-navigation tests' world: a small camera, a 10 m grid, a depth renderer of the grid,
collision and wall helpers. A helper module."""

from __future__ import annotations

import numpy as np

from companion.config import CameraConfig
from companion.core.grid import GridGeometry
from companion.core.types import Pose

CAM = CameraConfig(height_px=18, width_px=64)  # small image, same 42 deg HFOV
GEOM = GridGeometry(200, 0.05, 0.0, 0.0)  # 10 m x 10 m around the origin
DT = 0.25


def _render(grid: np.ndarray, pose: Pose) -> np.ndarray:
    """Synthetic z-depth of a 2-D world with floor-to-ceiling walls: one 2-D ray per image column."""
    f = CAM.focal_px
    u = np.arange(CAM.width_px)
    off = np.arctan((u - (CAM.width_px - 1) / 2.0) / f)  # right of the optical axis
    angles = pose.yaw_rad - off
    steps = np.arange(1, 601) * 0.01
    xs = pose.x_m + np.cos(angles)[:, None] * steps
    ys = pose.y_m + np.sin(angles)[:, None] * steps
    r, c = GEOM.world_to_cell(xs, ys)
    inb = GEOM.in_bounds(r, c)
    hit = ~inb
    hit[inb] = grid[r[inb], c[inb]]
    rng_m = np.where(hit.any(axis=1), steps[np.argmax(hit, axis=1)], np.inf)
    z = rng_m * np.cos(off)
    z = np.where((z >= CAM.depth_min_m) & (z <= CAM.depth_max_m), z, 0.0)
    return np.tile(z.astype(np.float32), (CAM.height_px, 1))


def _collides(grid: np.ndarray, x: float, y: float, radius_m: float = 0.17) -> bool:
    rr, cc = np.nonzero(grid)
    wx, wy = GEOM.cell_to_world(rr, cc)
    return bool((np.hypot(wx - x, wy - y) < radius_m + 0.025).any())


def _wall(grid: np.ndarray, x0: float, y0: float, x1: float, y1: float) -> None:
    r0, c0 = GEOM.world_to_cell(min(x0, x1), min(y0, y1))
    r1, c1 = GEOM.world_to_cell(max(x0, x1), max(y0, y1))
    grid[int(r0) : int(r1) + 1, int(c0) : int(c1) + 1] = True


def _pocket() -> np.ndarray:
    """A dead end 0.8 m wide, closed 0.45 m ahead of the origin (+x), open toward -x beyond x = -1.5 m."""
    grid = np.zeros((200, 200), dtype=bool)
    _wall(grid, -1.5, 0.4, 0.45, 0.45)
    _wall(grid, -1.5, -0.45, 0.45, -0.4)
    _wall(grid, 0.45, -0.45, 0.5, 0.45)
    return grid
