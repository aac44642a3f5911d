"""Planner waypoints + depth-sector controller in a closed loop with a kinematic drone."""

from __future__ import annotations

import math

import numpy as np

from companion.config import NavigationConfig, PlannerConfig
from companion.core.navigation import DepthSectorController, OccupancyView
from companion.core.planner import Planner
from companion.core.types import Pose
from tests.unit.navigation_helpers import CAM, DT, GEOM, _collides, _render, _wall


def test_drone_follows_fmm_path_through_a_door() -> None:
    """Two rooms joined by a 0.9 m door: replanning every tick, the drone reaches a goal in the other
    room within 120 ticks (each <= 0.25 m) without touching a wall."""
    grid = np.zeros((200, 200), dtype=bool)
    _wall(grid, -4.0, -4.0, 4.0, -3.95)
    _wall(grid, -4.0, 3.95, 4.0, 4.0)
    _wall(grid, -4.0, -4.0, -3.95, 4.0)
    _wall(grid, 3.95, -4.0, 4.0, 4.0)
    _wall(grid, -0.05, -4.0, 0.05, -0.45)  # dividing wall with a door at y in [-0.45, 0.45]
    _wall(grid, -0.05, 0.45, 0.05, 4.0)
    planner = Planner(PlannerConfig(), GEOM)
    trav = planner.traversable(grid, np.ones_like(grid))
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    occ = OccupancyView(grid, GEOM)
    x, y, yaw = -2.5, 2.0, 0.0
    goal = (2.5, -2.0)
    for _ in range(120):
        field = planner.cost_field(trav, (x, y))
        wp = planner.waypoint(field, (x, y), goal)
        assert wp is not None
        pose = Pose(x, y, 1.5, yaw)
        cmd = ctl.step(_render(grid, pose), pose, wp, False, occ)
        nx, ny = x + cmd.vx_m_s * DT, y + cmd.vy_m_s * DT
        assert math.hypot(nx - x, ny - y) <= 0.25 + 1e-9
        assert not _collides(grid, nx, ny)
        x, y, yaw = nx, ny, yaw + cmd.yaw_rate_rad_s * DT
        if math.hypot(x - goal[0], y - goal[1]) < 0.3:
            break
    assert math.hypot(x - goal[0], y - goal[1]) < 0.3, (x, y)


def test_exploit_reaches_viewpoint_and_stops() -> None:
    """Goal mode: the drone flies to the object's viewpoint and gets within the STOP radius (15 cm)
    without the object itself blocking it, never touching anything."""
    grid = np.zeros((200, 200), dtype=bool)
    _wall(grid, -4.0, -4.0, 4.0, -3.95)
    _wall(grid, -4.0, 3.95, 4.0, 4.0)
    _wall(grid, -4.0, -4.0, -3.95, 4.0)
    _wall(grid, 3.95, -4.0, 4.0, 4.0)
    obj = np.zeros_like(grid)
    _wall(obj, 1.8, -0.3, 2.4, 0.3)  # the object: a 60 cm box
    grid |= obj
    obj_rc = np.argwhere(obj)
    planner = Planner(PlannerConfig(), GEOM)
    trav = planner.traversable(grid, np.ones_like(grid))
    ctl = DepthSectorController(NavigationConfig(), DT, np.random.default_rng(0), CAM)
    occ = OccupancyView(grid, GEOM)
    x, y, yaw = -2.0, -1.5, 1.0
    vp = planner.viewpoint(planner.cost_field(trav, (x, y)), obj_rc)
    assert vp is not None
    stopped = False
    for _ in range(80):
        if planner.at_goal((x, y), vp):
            stopped = True
            break
        wp = planner.waypoint(planner.cost_field(trav, (x, y)), (x, y), vp)
        assert wp is not None
        pose = Pose(x, y, 1.5, yaw)
        cmd = ctl.step(_render(grid, pose), pose, wp, True, occ)
        nx, ny = x + cmd.vx_m_s * DT, y + cmd.vy_m_s * DT
        assert not _collides(grid, nx, ny)
        x, y, yaw = nx, ny, yaw + cmd.yaw_rate_rad_s * DT
    assert stopped, (x, y, vp)
