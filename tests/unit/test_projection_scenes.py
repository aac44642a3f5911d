"""The analytic depth renderer of tests/unit/projection_scenes.py: z-depth, invalid range, floor."""

from __future__ import annotations

import math

import numpy as np

from companion.config import CameraConfig
from companion.core.types import Pose
from tests.unit.projection_scenes import Box, render_depth

CAM = CameraConfig()


def test_wall_depth_is_z_depth() -> None:
    """A wall 2 m ahead of a level camera reads 2.0 m z-depth at every pixel (not the slant range)."""
    wall = Box((2.0, -5.0, 0.0), (2.1, 5.0, 4.0))
    depth = render_depth([wall], Pose(0.0, 0.0, 1.5), CAM, floor=False)
    assert np.allclose(depth, 2.0, atol=1e-5)


def test_invalid_range_is_zero() -> None:
    """Nothing within 5 m (a level camera over an empty floor) gives 0 everywhere."""
    depth = render_depth([], Pose(0.0, 0.0, 1.5), CAM)
    assert not depth.any()


def test_floor_seen_below_center_when_pitched() -> None:
    """Pitched 45 deg down at 2 m, the centre ray meets the floor at 2*sqrt(2) m z-depth."""
    depth = render_depth([], Pose(0.0, 0.0, 2.0, cam_pitch_rad=-math.pi / 4), CAM)
    h, w = depth.shape
    centre = depth[h // 2 - 1 : h // 2 + 1, w // 2 - 1 : w // 2 + 1].mean()
    assert abs(centre - 2.0 * math.sqrt(2.0)) < 0.02
    assert depth[-1].mean() < depth[0].mean()
