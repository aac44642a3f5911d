"""Which goal-channel blob is the goal (companion/core/goal.py): the nearest by viewpoint cost, or the largest."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import PlannerConfig
from companion.core.goal import blobs_by_size, localize_goal
from companion.core.grid import GridGeometry
from companion.core.planner import Planner

GEOM = GridGeometry(480, 0.05, 0.0, 0.0)  # 24 m map, centre (0, 0)


def _square(goal: np.ndarray, xy: tuple[float, float], side_cells: int) -> None:
    r, c = GEOM.world_to_cell(*xy)
    goal[int(r) : int(r) + side_cells, int(c) : int(c) + side_cells] = 200


def _localize(goal: np.ndarray, choice: str, min_cells: int = 3) -> tuple[float, float] | None:
    planner = Planner(PlannerConfig(), GEOM)
    free = np.zeros(goal.shape, dtype=bool)
    trav = planner.traversable(free, np.ones_like(free))
    my_xy = (0.0, 0.0)
    mean = np.zeros(goal.shape, np.float32)
    target = localize_goal(goal, mean, planner, trav, None, {1: my_xy}, my_xy, 10.0, min_cells, None, choice)
    return None if target is None else target.object_xy


def test_the_nearest_blob_is_the_goal_not_the_largest() -> None:
    """A 0.2 m blob 2 m from the drone and a 1 m blob 8 m away: "nearest" plans to the near one (its
    viewpoint costs ~1.2 m against ~7.2 m), "largest" to the far one; a 2-cell speck 1 m away is below
    goal_min_cells (3) and is passed over."""
    goal = np.zeros((480, 480), dtype=np.uint8)
    _square(goal, (2.0, 0.0), 4)
    _square(goal, (8.0, 0.0), 20)
    r, c = GEOM.world_to_cell(0.0, 1.0)
    goal[int(r), int(c) : int(c) + 2] = 200  # a 2-cell speck
    near = _localize(goal, "nearest")
    large = _localize(goal, "largest")
    assert near is not None and math.dist(near, (2.075, 0.075)) < 0.1
    assert large is not None and math.dist(large, (8.475, 0.475)) < 0.1
    speck_ok = _localize(goal, "nearest", min_cells=2)  # with the bar at 2 the speck is the goal
    assert speck_ok is not None and math.dist(speck_ok, (0.0, 1.0)) < 0.15


def test_only_specks_fall_back_to_the_largest() -> None:
    """Blobs all below goal_min_cells per blob (3 cells together): the largest of them is the goal."""
    goal = np.zeros((480, 480), dtype=np.uint8)
    r, c = GEOM.world_to_cell(1.0, 0.0)
    goal[int(r), int(c)] = 200
    r, c = GEOM.world_to_cell(5.0, 0.0)
    goal[int(r), int(c) : int(c) + 2] = 200
    got = _localize(goal, "nearest")
    assert got is not None and math.dist(got, (5.0, 0.0)) < 0.15


def test_blobs_by_size_lists_every_blob_largest_first() -> None:
    """Three blobs of 16, 4 and 1 cells: listed in that order, with exactly their cells."""
    goal = np.zeros((60, 60), dtype=np.uint8)
    goal[10:14, 10:14] = 9
    goal[40:42, 5:7] = 9
    goal[50, 50] = 9
    blobs = blobs_by_size(goal)
    assert [b[0].shape[0] for b in blobs] == [16, 4, 1]
    assert {tuple(x) for x in blobs[1][0]} == {(40, 5), (40, 6), (41, 5), (41, 6)}
    assert blobs[0][1] == pytest.approx((11.5, 11.5))
    assert blobs_by_size(np.zeros((8, 8), dtype=np.uint8)) == []


def test_an_unknown_choice_is_an_error() -> None:
    goal = np.zeros((480, 480), dtype=np.uint8)
    _square(goal, (2.0, 0.0), 4)
    with pytest.raises(ValueError, match="choice"):
        _localize(goal, "biggest")


def test_a_goal_held_from_where_the_drone_is_says_so() -> None:
    """A blob 1.2 m from the drone (within planner.hold_view_m 1.5, beyond the 0.8 m standoff): the
    goal point is the drone's own position and the target is marked ``held``; with ``hold`` off, or
    the blob 3 m away, the goal point is a viewpoint next to the blob and ``held`` is False."""
    planner = Planner(PlannerConfig(), GEOM)
    free = np.zeros((480, 480), dtype=bool)
    trav = planner.traversable(free, np.ones_like(free))
    my_xy = (0.0, 0.0)
    mean = np.zeros((480, 480), np.float32)
    for where, hold, held in (
        ((1.2, 0.0), True, True),
        ((1.2, 0.0), False, False),
        ((3.0, 0.0), True, False),
    ):
        goal = np.zeros((480, 480), dtype=np.uint8)
        _square(goal, where, 4)
        t = localize_goal(goal, mean, planner, trav, None, {1: my_xy}, my_xy, 10.0, 3, None, "nearest", hold)
        assert t is not None and t.held is held, (where, hold, t)
        assert (t.xy == my_xy) is held, (where, hold, t.xy)
