"""FMM planner: geodesic accuracy on a maze, inflation, start freeing, paths, viewpoints, STOP."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from companion.config import PlannerConfig
from companion.core.frontiers import extract_frontiers
from companion.core.grid import GridGeometry
from companion.core.planner import Planner

GEOM = GridGeometry(480, 0.05, 0.0, 0.0)  # 24 m map; planning grid 240 x 240 of 10 cm


def _segment_hits_box(p: np.ndarray, q: np.ndarray, box: tuple[float, float, float, float]) -> bool:
    """Liang-Barsky: does segment p->q pass through the open interior of box (r0, r1, c0, c1)?"""
    eps = 1e-7
    lo = np.array([box[0] + eps, box[2] + eps])
    hi = np.array([box[1] - eps, box[3] - eps])
    d = q - p
    t0, t1 = 0.0, 1.0
    for k in range(2):
        if abs(d[k]) < 1e-15:
            if p[k] <= lo[k] or p[k] >= hi[k]:
                return False
            continue
        ta, tb = (lo[k] - p[k]) / d[k], (hi[k] - p[k]) / d[k]
        ta, tb = min(ta, tb), max(ta, tb)
        t0, t1 = max(t0, ta), min(t1, tb)
        if t0 >= t1:
            return False
    return True


def _geodesic(start: np.ndarray, goal: np.ndarray, boxes: list[tuple[float, float, float, float]]) -> float:
    """Exact shortest path length among axis-aligned boxes: visibility graph over box corners + Dijkstra."""
    nodes = [start, goal] + [
        np.array([r, c]) for (r0, r1, c0, c1) in boxes for r in (r0, r1) for c in (c0, c1)
    ]
    n = len(nodes)
    dist = [math.inf] * n
    dist[0] = 0.0
    done = [False] * n
    for _ in range(n):
        u = min((i for i in range(n) if not done[i]), key=lambda i: dist[i])
        if u == 1:
            return dist[1]
        done[u] = True
        for v in range(n):
            if done[v]:
                continue
            if any(_segment_hits_box(nodes[u], nodes[v], b) for b in boxes):
                continue
            dist[v] = min(dist[v], dist[u] + float(np.linalg.norm(nodes[u] - nodes[v])))
    return dist[1]


@pytest.mark.parametrize("order", [1, 2])
def test_fmm_cost_on_maze_within_2_percent_of_geodesic(order: int) -> None:
    """The FMM cost from start to goal through a zig-zag maze is within 2 % of the exact geodesic length."""
    planner = Planner(PlannerConfig(fmm_order=order), GEOM)
    wc = planner.geometry.width_cells
    trav = np.zeros((wc, wc), dtype=bool)
    trav[20:220, 20:220] = True
    boxes: list[tuple[float, float, float, float]] = [
        (0, 20, 0, wc),
        (220, wc, 0, wc),
        (0, wc, 0, 20),
        (0, wc, 220, wc),
    ]
    for i, col in enumerate((60, 100, 140, 180)):
        r0, r1 = (20, 200) if i % 2 == 0 else (40, 220)
        trav[r0:r1, col : col + 2] = False
        boxes.append(
            (0 if r0 == 20 else r0, wc if r1 == 220 else r1, col, col + 2)
        )  # overlap the outer walls
    start_rc, goal_rc = (30, 30), (210, 210)
    sx, sy = planner.geometry.cell_to_world(*start_rc)
    gx, gy = planner.geometry.cell_to_world(*goal_rc)
    field = planner.cost_field(trav, (float(sx), float(sy)))
    fmm_m = planner.cost_at(field, (float(gx), float(gy)))
    exact_m = _geodesic(np.array(start_rc) + 0.5, np.array(goal_rc) + 0.5, boxes) * planner.cfg.plan_cell_m
    assert exact_m > 50.0  # the maze really zig-zags (straight line is 25 m)
    assert abs(fmm_m - exact_m) / exact_m < 0.02, (fmm_m, exact_m)
    print(f"maze: fmm {fmm_m:.3f} m, exact {exact_m:.3f} m")


def test_inflation_blocks_airframe_radius_and_unknown_policy() -> None:
    """Cells within airframe radius + margin of an obstacle are blocked; unknown is free only if configured,
    and then only within unknown_reach_m of explored cells."""
    obstacle = np.zeros((480, 480), dtype=bool)
    obstacle[240, 240] = True
    explored = np.zeros_like(obstacle)
    explored[200:280, 200:280] = True
    planner = Planner(PlannerConfig(), GEOM)
    trav = planner.traversable(obstacle, explored)
    r = planner.cfg.airframe_radius_m + planner.cfg.inflate_margin_m
    for dx_m in (0.0, 0.1, 0.2):
        assert not trav[planner.geometry.world_to_cell(0.0 + 0.025 + dx_m, 0.025)]
    assert trav[planner.geometry.world_to_cell(0.025 + r + 0.15, 0.025)]
    assert trav[planner.geometry.world_to_cell(2.5, 0.0)]  # unknown 0.5 m past explored: optimistic
    assert not trav[0, 0]  # unknown but farther than unknown_reach_m from anything explored
    everywhere = Planner(PlannerConfig(unknown_reach_m=None), GEOM).traversable(obstacle, explored)
    assert everywhere[0, 0]
    strict = Planner(PlannerConfig(unknown_is_free=False), GEOM).traversable(obstacle, explored)
    assert not strict[0, 0] and strict[110, 110] and not strict[planner.geometry.world_to_cell(2.5, 0.0)]


def test_start_inside_inflation_is_freed_without_crossing_walls() -> None:
    """A drone hugging a wall still gets a field on its own side; the far side stays unreachable."""
    planner = Planner(PlannerConfig(), GEOM)
    obstacle = np.zeros((480, 480), dtype=bool)
    obstacle[:, 242:246] = True  # wall 20 cm thick at x = 0.1 .. 0.3 m
    explored = np.ones_like(obstacle)
    trav = planner.traversable(obstacle, explored)
    start = (0.02, 0.0)  # 8 cm from the wall face: inside the inflated zone
    assert not trav[planner.geometry.world_to_cell(*start)]
    field = planner.cost_field(trav, start)
    assert planner.cost_at(field, (-2.0, 0.0)) < 2.5
    assert math.isinf(planner.cost_at(field, (2.0, 0.0)))


def test_a_drone_boxed_in_by_mapped_obstacles_can_fly_out() -> None:
    """A drone over a 1.2 m block of mapped obstacles (a counter among cupboards below it): no free
    cell within the inflation radius + 2 cells, so the field would hold its own cell only; with
    ``start_escape_m`` 1.5 it is connected to the free space round the block, and its cost to a
    goal (read from the nearest reachable cell) is finite; with 0 it stays boxed in."""
    obstacle = np.zeros((480, 480), dtype=bool)
    obstacle[228:252, 228:252] = True  # x, y -0.6 .. 0.6 m
    explored = np.ones_like(obstacle)
    for escape_m, out in ((1.5, True), (0.0, False)):
        planner = Planner(PlannerConfig(start_escape_m=escape_m), GEOM)
        trav = planner.traversable(obstacle, explored)
        field = planner.cost_field(trav, (0.0, 0.0))
        assert (planner.cost_at(field, (2.0, 0.0)) < 3.5) is out
        assert (int(np.isfinite(field).sum()) > 1) is out
        costs = planner.goal_costs(trav, (2.0, 0.0), {1: (0.0, 0.0)})
        assert math.isfinite(costs[1]) is out


def test_path_descends_to_goal_and_waypoint_at_lookahead() -> None:
    """The path starts at the drone, ends at the goal, never enters blocked cells; the waypoint is 0.75 m along."""
    planner = Planner(PlannerConfig(), GEOM)
    obstacle = np.zeros((480, 480), dtype=bool)
    obstacle[200:280, 238:242] = True  # a wall segment between start and goal
    trav = planner.traversable(obstacle, np.ones_like(obstacle))
    start, goal = (-3.0, 0.0), (3.0, 0.0)
    field = planner.cost_field(trav, start)
    pts = planner.path(field, goal)
    assert np.hypot(*(pts[0] - start)) < 0.1 and np.allclose(pts[-1], goal)
    r, c = planner.geometry.world_to_cell(pts[:-1, 0], pts[:-1, 1])
    assert trav[r, c].all()
    length = float(np.hypot(*np.diff(pts, axis=0).T).sum())
    assert length == pytest.approx(planner.cost_at(field, goal), rel=0.1)
    wp = planner.waypoint(field, start, goal)
    assert wp is not None
    assert math.hypot(wp[0] - start[0], wp[1] - start[1]) == pytest.approx(0.75, abs=0.1)
    assert planner.waypoint(field, start, (0.1, 10.0)) is not None
    assert planner.path(field, (0.0, 0.0)).shape == (0, 2)  # inside the wall


def test_viewpoint_is_reachable_free_and_near_object() -> None:
    """The viewpoint is a reachable cell within 1 m of the object, at the standoff distance (or the
    nearest reachable cell with no standoff), never one of the object's cells."""
    planner = Planner(PlannerConfig(), GEOM)
    obstacle = np.zeros((480, 480), dtype=bool)
    obj = np.array(list(itertools.product(range(236, 244), range(300, 308))))  # 40 cm box at x ~ 3.2 m
    obstacle[obj[:, 0], obj[:, 1]] = True
    trav = planner.traversable(obstacle, np.ones_like(obstacle))
    field = planner.cost_field(trav, (0.0, 0.0))
    vp = planner.viewpoint(field, obj)
    assert vp is not None
    assert np.isfinite(planner.cost_at(field, vp))
    oxy = planner.map_cells_to_xy(obj)
    d = np.hypot(oxy[:, 0] - vp[0], oxy[:, 1] - vp[1]).min()
    assert planner.cfg.viewpoint_standoff_m - 0.1 <= d <= 1.0
    assert vp[0] < 3.0  # on the drone's side: cheapest among the cells at the standoff
    nearest = Planner(PlannerConfig(viewpoint_standoff_m=0.0), GEOM).viewpoint(field, obj)
    assert nearest is not None
    d0 = np.hypot(oxy[:, 0] - nearest[0], oxy[:, 1] - nearest[1]).min()
    assert d0 < d and d0 <= planner.cfg.airframe_radius_m + planner.cfg.inflate_margin_m + 0.1
    walled = np.zeros((planner.geometry.width_cells,) * 2, dtype=bool)
    assert planner.viewpoint(planner.cost_field(walled, (-5.0, -5.0)), obj) is None


def test_viewpoint_sees_the_object_past_a_wall_beside_it() -> None:
    """A box against a wall, the drone on the wall's far side: the cheapest cell at the standoff lies
    behind the wall, 0.2 m from the box but blind to it. With the coarse obstacles given, the viewpoint
    is on the box's side (its line to the box crosses no wall cell); without them, or with the rule
    off, the cheap blind cell is taken."""
    obstacle = np.zeros((480, 480), dtype=bool)
    obj = np.array(list(itertools.product(range(236, 244), range(304, 312))))  # 40 cm box, x 3.2-3.6 m
    obstacle[obj[:, 0], obj[:, 1]] = True
    obstacle[200:280, 298:300] = True  # a 10 cm wall at x ~ 2.9-3.0 m, 0.2 m in front of the box
    explored = np.ones_like(obstacle)
    planner = Planner(PlannerConfig(), GEOM)
    trav = planner.traversable(obstacle, explored)
    field = planner.cost_field(trav, (0.0, 0.0))  # start west of the wall
    blind = planner.viewpoint(field, obj)
    sees = planner.viewpoint(field, obj, planner.coarse_obstacle(obstacle))
    off = Planner(PlannerConfig(viewpoint_line_of_sight=False), GEOM)
    assert blind is not None and sees is not None
    assert blind[0] < 2.9  # behind the wall, the drone's side
    assert sees[0] > 3.0 and np.isfinite(planner.cost_at(field, sees))  # round the wall's end, the box's side
    assert off.viewpoint(field, obj, planner.coarse_obstacle(obstacle)) == blind
    oxy = planner.map_cells_to_xy(obj)
    assert np.hypot(oxy[:, 0] - sees[0], oxy[:, 1] - sees[1]).min() <= 1.0


def test_a_drone_that_already_sees_the_object_holds_its_position() -> None:
    """With ``here_xy`` given: a drone 0.8-1.5 m from the object's nearest cell, on a reachable cell
    with a clear line to it, gets its own position back exactly (it checks and STOPs without moving);
    farther than ``hold_view_m``, nearer than the standoff, behind a wall, or with the rule off
    (``hold_view_m`` 0), it gets the usual viewpoint at the standoff."""
    obstacle = np.zeros((480, 480), dtype=bool)
    obj = np.array(list(itertools.product(range(236, 244), range(304, 312))))  # 40 cm box, x 3.2-3.6 m
    obstacle[obj[:, 0], obj[:, 1]] = True
    explored = np.ones_like(obstacle)
    planner = Planner(PlannerConfig(), GEOM)
    trav = planner.traversable(obstacle, explored)
    blocked = planner.coarse_obstacle(obstacle)
    oxy = planner.map_cells_to_xy(obj)

    def dist(xy: tuple[float, float]) -> float:
        return float(np.hypot(oxy[:, 0] - xy[0], oxy[:, 1] - xy[1]).min())

    here = (2.03, 0.04)  # 1.2 m west of the box
    field = planner.cost_field(trav, here)
    assert planner.holds_view(field, obj, here, blocked)
    assert planner.viewpoint(field, obj, blocked, here) == here
    usual = planner.viewpoint(field, obj, blocked)
    assert usual is not None and usual != here and dist(usual) < 0.95
    off = Planner(PlannerConfig(hold_view_m=0.0), GEOM)
    assert off.viewpoint(field, obj, blocked, here) == usual
    for xy in ((1.5, 0.0), (2.6, 0.0)):  # 1.7 m away: too far; 0.6 m: nearer than the standoff
        f = planner.cost_field(trav, xy)
        assert not planner.holds_view(f, obj, xy, blocked)
        vp = planner.viewpoint(f, obj, blocked, xy)
        assert vp is not None and vp != xy
    walled = obstacle.copy()
    walled[200:280, 284:286] = True  # a wall at x ~ 2.2-2.3 m, between the drone and the box
    trav_w = planner.traversable(walled, explored)
    here_w = (1.9, 0.0)  # 1.3 m from the box
    field_w = planner.cost_field(trav_w, here_w)
    assert not planner.holds_view(field_w, obj, here_w, planner.coarse_obstacle(walled))
    assert planner.holds_view(field_w, obj, here_w)  # blind to the wall without the obstacle grid
    vp_w = planner.viewpoint(field_w, obj, planner.coarse_obstacle(walled), here_w)
    assert vp_w is not None and vp_w != here_w


def test_stop_within_three_map_cells() -> None:
    """STOP rule: within 3 cells (15 cm) of the goal point, not beyond."""
    planner = Planner(PlannerConfig(), GEOM)
    assert planner.at_goal((1.0, 1.0), (1.14, 1.0))
    assert not planner.at_goal((1.0, 1.0), (1.16, 1.0))


def test_window_field_matches_full_field_near_explored_area() -> None:
    """A field computed in the explored window equals the full field at frontier targets inside it."""
    planner = Planner(PlannerConfig(), GEOM)
    obstacle = np.zeros((480, 480), dtype=bool)
    obstacle[200:300, 250:252] = True
    explored = np.zeros_like(obstacle)
    explored[180:320, 180:320] = True
    explored &= ~obstacle | explored
    trav = planner.traversable(obstacle, explored)
    start = (-1.0, 0.0)
    full = planner.cost_field(trav, start)
    win = planner.window(explored, [start])
    part = planner.cost_field(trav, start, win)
    fronts = extract_frontiers(explored, obstacle, 8)
    assert fronts
    _, c_full = planner.frontier_targets(full, fronts, trav)
    _, c_part = planner.frontier_targets(part, fronts, trav)
    np.testing.assert_allclose(c_part, c_full, rtol=0.02)


def test_bad_inputs_are_one_line_errors() -> None:
    """Wrong shapes, off-grid starts and an incompatible plan cell raise ValueError with one line."""
    planner = Planner(PlannerConfig(), GEOM)
    with pytest.raises(ValueError, match="must be"):
        planner.traversable(np.zeros((10, 10), bool), np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="outside the planning grid"):
        planner.cost_field(np.ones((240, 240), bool), (100.0, 0.0))
    with pytest.raises(ValueError, match="whole multiple"):
        Planner(PlannerConfig(plan_cell_m=0.07), GEOM)


def test_goal_costs_are_symmetric_geodesics() -> None:
    """Costs from a field seeded at the goal equal each drone's own field value at the goal."""
    planner = Planner(PlannerConfig(), GEOM)
    obstacle = np.zeros((480, 480), dtype=bool)
    obstacle[150:330, 250:254] = True
    trav = planner.traversable(obstacle, np.ones_like(obstacle))
    goal = (3.0, 0.5)
    drones = {1: (-3.0, 0.0), 2: (1.0, -6.0)}
    costs = planner.goal_costs(trav, goal, drones)
    for i, xy in drones.items():
        assert costs[i] == pytest.approx(planner.cost_at(planner.cost_field(trav, xy), goal), rel=0.02)
    assert costs[1] > costs[2]
