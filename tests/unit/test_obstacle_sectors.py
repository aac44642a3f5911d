"""OBSTACLE_DISTANCE sectors (companion/core/obstacle.py): depth + pose + map -> 72 distances, cm."""

from __future__ import annotations

import math

import numpy as np

from companion.config import CameraConfig, MapConfig, ObstacleConfig
from companion.core.grid import GridGeometry
from companion.core.obstacle import (
    N_SECTORS,
    UNKNOWN_CM,
    age_sectors,
    obstacle_distances_cm,
    sector_limits_cm,
)
from companion.core.projection import camera_rotation, pixel_rays
from companion.core.types import Pose

CAM = CameraConfig()
MAP = MapConfig()
CFG = ObstacleConfig()
MIN_CM, MAX_CM = sector_limits_cm(CAM)


def wall_depth(pose: Pose, wall_x_m: float) -> np.ndarray:
    """z-depth image of an infinite wall x = wall_x_m seen from ``pose`` (every pixel)."""
    rays = pixel_rays(CAM.height_px, CAM.width_px, CAM.focal_px, 1).astype(np.float64)
    world = camera_rotation(pose) @ rays  # world offset per unit z-depth
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (wall_x_m - pose.x_m) / world[0]
    t[~np.isfinite(t) | (t <= 0)] = 0.0
    return t.reshape(CAM.height_px, CAM.width_px).astype(np.float32)


def geometry() -> GridGeometry:
    return GridGeometry(MAP.width_cells, MAP.cell_m)


def test_limits_are_the_camera_depth_range() -> None:
    assert (MIN_CM, MAX_CM) == (round(CAM.depth_min_m * 100), round(CAM.depth_max_m * 100))


def test_wall_ahead_in_sector_zero_unseen_sectors_unknown_without_map() -> None:
    pose = Pose(0.0, 0.0, 1.0, yaw_rad=0.0)
    d = obstacle_distances_cm(wall_depth(pose, 2.0), pose, CAM, MAP, CFG)
    assert d.shape == (N_SECTORS,) and d.dtype == np.uint16
    assert abs(int(d[0]) - 200) <= 3  # 2 m straight ahead
    # sector 4 (20 deg right) sees the wall at 2 / cos(20 deg)
    assert abs(int(d[4]) - 200 / math.cos(math.radians(20))) <= 4
    assert d[18] == UNKNOWN_CM and d[36] == UNKNOWN_CM and d[54] == UNKNOWN_CM  # right, behind, left


def test_yaw_moves_the_wall_to_the_right_sectors() -> None:
    # facing +y (yaw 90 deg) a wall at x = 2 m lies to the right: FRD 90 deg = sector 18, not in view
    pose = Pose(0.0, 0.0, 1.0, yaw_rad=math.pi / 2)
    g = geometry()
    obstacle = np.zeros((g.width_cells, g.width_cells), dtype=bool)
    explored = np.ones_like(obstacle)
    r, c = g.world_to_cell(np.full(81, 2.05), np.linspace(-4, 4, 81))
    obstacle[r, c] = True
    d = obstacle_distances_cm(None, pose, CAM, MAP, CFG, g, obstacle, explored)
    assert abs(int(d[18]) - 200) <= 10
    assert d[54] == MAX_CM + 1  # left: explored free to 5 m
    assert d[0] == MAX_CM + 1


def test_map_fills_sectors_outside_the_view_and_unexplored_is_unknown() -> None:
    pose = Pose(0.0, 0.0, 1.0, yaw_rad=0.0)
    g = geometry()
    obstacle = np.zeros((g.width_cells, g.width_cells), dtype=bool)
    explored = np.zeros_like(obstacle)
    # explored free disc of 6 m radius except behind (x < -0.5 m unexplored), a wall at y = -1.5 m (right)
    xs, ys = g.cell_to_world(*np.indices(obstacle.shape).reshape(2, -1))
    explored.ravel()[:] = (np.hypot(xs, ys) < 6.0) & (xs > -0.5)
    r, c = g.world_to_cell(np.linspace(-0.4, 4, 45), np.full(45, -1.55))
    obstacle[r, c] = True
    d = obstacle_distances_cm(wall_depth(pose, 3.0), pose, CAM, MAP, CFG, g, obstacle, explored)
    assert abs(int(d[0]) - 300) <= 3  # depth ahead wins
    assert abs(int(d[18]) - 150) <= 10  # wall to the right from the map
    assert d[36] == UNKNOWN_CM  # behind: unexplored, nothing known
    assert d[54] == MAX_CM + 1  # left: free to max range


def test_near_obstacle_clamped_to_min_distance_and_band_ignores_floor() -> None:
    pose = Pose(0.0, 0.0, 0.3, yaw_rad=0.0, cam_pitch_rad=math.radians(-60))
    floor = np.zeros((CAM.height_px, CAM.width_px), dtype=np.float32)
    rays = pixel_rays(CAM.height_px, CAM.width_px, CAM.focal_px, 1).astype(np.float64)
    world = camera_rotation(pose) @ rays
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (MAP.floor_z_m - pose.z_m) / world[2]
    t[~np.isfinite(t) | (t <= 0)] = 0.0
    floor[:] = t.reshape(floor.shape)
    d = obstacle_distances_cm(floor, pose, CAM, MAP, CFG)
    assert d[0] == MAX_CM + 1  # only floor in view: no obstacle
    g = geometry()
    obstacle = np.zeros((g.width_cells, g.width_cells), dtype=bool)
    r, c = g.world_to_cell(np.array([0.25]), np.array([0.0]))
    obstacle[r, c] = True
    d = obstacle_distances_cm(None, pose, CAM, MAP, CFG, g, obstacle, np.ones_like(obstacle))
    assert d[0] == MIN_CM


def test_age_rotates_and_shrinks_conservatively() -> None:
    d = np.full(N_SECTORS, MAX_CM + 1, dtype=np.uint16)
    d[0] = 200
    d[36] = UNKNOWN_CM
    # yawed 10 deg left: the obstacle ahead is now 10 deg to the right (sector 2); moved 0.3 m
    a = age_sectors(d, math.radians(10), 0.3, MIN_CM, MAX_CM)
    assert a[2] == 170 and a[0] == MAX_CM + 1
    assert a[38] == UNKNOWN_CM
    # half a sector: both overlapped sectors keep the obstacle
    b = age_sectors(d, math.radians(2.5), 0.0, MIN_CM, MAX_CM)
    assert b[0] == 200 and b[1] == 200
    assert age_sectors(d, 0.0, 5.0, MIN_CM, MAX_CM)[0] == MIN_CM
