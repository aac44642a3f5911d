"""Analytic depth scenes (axis-aligned boxes over a floor) for the mapping tests and benchmark.

The renderer builds its rays from the camera's forward/right/down vectors written out directly
(yaw and total pitch, no roll), independently of ``projection.camera_rotation``, so the mapping
tests check the projection against geometry rather than against itself. A helper module (not a
test module): tests/unit/test_projection_scenes.py checks the renderer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.config import CameraConfig
from companion.core.types import Pose


@dataclass(frozen=True)
class Box:
    """Solid axis-aligned box, world metres (z above the floor)."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def camera_axes(pose: Pose) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Forward, right and down unit vectors of a camera with yaw and pitch (vehicle + gimbal), no roll."""
    p = pose.cam_pitch_rad + pose.pitch_rad
    y = pose.yaw_rad
    fwd = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    right = np.array([math.sin(y), -math.cos(y), 0.0])
    up = np.array([-math.sin(p) * math.cos(y), -math.sin(p) * math.sin(y), math.cos(p)])
    return fwd, right, -up


def render_depth(
    boxes: list[Box], pose: Pose, camera: CameraConfig, floor: bool = True
) -> NDArray[np.float32]:
    """z-depth image (H, W) float32 of the boxes and the floor z = 0; 0 outside the valid range."""
    if abs(pose.roll_rad) > 0:
        raise ValueError("the analytic renderer has no roll")
    f = camera.focal_px
    u = (np.arange(camera.width_px) - (camera.width_px - 1) / 2.0) / f
    v = (np.arange(camera.height_px) - (camera.height_px - 1) / 2.0) / f
    fwd, right, down = camera_axes(pose)
    uu, vv = np.meshgrid(u, v)
    d = fwd[None, None, :] + uu[..., None] * right[None, None, :] + vv[..., None] * down[None, None, :]
    c = np.array([pose.x_m, pose.y_m, pose.z_m + camera.mount_offset_m])
    best = np.full(uu.shape, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        if floor:
            t = -c[2] / d[..., 2]
            best = np.where((d[..., 2] < 0) & (t > 0), np.minimum(best, t), best)
        for b in boxes:
            lo = (np.asarray(b.lo) - c) / d
            hi = (np.asarray(b.hi) - c) / d
            t_near = np.nanmax(np.minimum(lo, hi), axis=-1)
            t_far = np.nanmin(np.maximum(lo, hi), axis=-1)
            hit = (t_near <= t_far) & (t_near > 0)
            best = np.where(hit, np.minimum(best, t_near), best)
    # the ray is (forward + ...) so its parameter is already the z-depth
    ok = (best >= camera.depth_min_m) & (best <= camera.depth_max_m)
    return np.where(ok, best, 0.0).astype(np.float32)


def room_boxes(half_x_m: float = 3.0, half_y_m: float = 2.5, ceiling_m: float = 2.8) -> list[Box]:
    """A room around the origin: four 10 cm walls, a ceiling slab, a table and a cabinet."""
    t = 0.1
    return [
        Box((-half_x_m - t, -half_y_m - t, 0.0), (-half_x_m, half_y_m + t, ceiling_m)),
        Box((half_x_m, -half_y_m - t, 0.0), (half_x_m + t, half_y_m + t, ceiling_m)),
        Box((-half_x_m, -half_y_m - t, 0.0), (half_x_m, -half_y_m, ceiling_m)),
        Box((-half_x_m, half_y_m, 0.0), (half_x_m, half_y_m + t, ceiling_m)),
        Box((-half_x_m, -half_y_m, ceiling_m), (half_x_m, half_y_m, ceiling_m + t)),
        Box((0.8, -0.6, 0.70), (1.6, 0.4, 0.76)),
        Box((1.9, 1.2, 0.0), (2.5, 2.0, 1.2)),
    ]
