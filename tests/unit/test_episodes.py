"""Episode generation on a hand-built ground truth: deterministic, valid starts, subtasks from the scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.grid import GridGeometry
from sitl.eval.episodes import EpisodeError, RngTree, generate_episode, parse_seed_range
from sitl.eval.groundtruth import GroundTruth, footprint_mask


def _truth() -> GroundTruth:
    """A 6 m x 6 m room (0.1 m cells) with a chair and a table in it and a walled-off pocket with a bed."""
    geo = GridGeometry(60, 0.1, 0.0, 0.0)
    free = np.zeros((60, 60), dtype=bool)
    free[2:58, 2:40] = True
    chair = footprint_mask(geo, (1.0, 1.0, 0.0), (1.4, 1.4, 0.9))
    table = footprint_mask(geo, (-2.0, -2.0, 0.0), (-1.2, -1.5, 0.8))
    bed = footprint_mask(geo, (2.5, 2.5, 0.0), (2.8, 2.8, 0.5))  # beyond the wall at x = 1.0 m .. unreachable
    free &= ~(chair | table)
    truth = GroundTruth(geo, free, {"chair": chair, "table": table, "bed": bed})
    return truth


def test_viewpoints_and_success_zone() -> None:
    """Viewpoints are free cells within 1 m of the footprint; an unreachable category has none."""
    t = _truth()
    assert t.categories() == ["chair", "table"]
    vp = t.viewpoints("chair")
    assert vp.any() and not (vp & ~t.free).any()
    assert t.is_success("chair", 0.5, 1.2)  # 0.5 m from the chair: a viewpoint itself
    assert not t.is_success("chair", -2.5, -2.5)
    assert math.isfinite(t.shortest_m("chair", [(-2.5, 2.5)]))
    assert t.shortest_m("chair", [(0.5, 1.2)]) == 0.0


def test_episode_is_deterministic_and_valid() -> None:
    """Same (seed, index) -> same episode; starts are free, separated, near the start point."""
    t = _truth()
    kw = dict(n_subtasks=5, max_agents=8, start_radius_m=1.5, start_min_sep_m=0.6, start_z_m=1.31)
    a = generate_episode(t, (-1.0, 0.0), 7, 0, **kw)
    b = generate_episode(t, (-1.0, 0.0), 7, 0, **kw)
    c = generate_episode(t, (-1.0, 0.0), 7, 1, **kw)
    assert a == b
    assert a != c
    assert len(a.starts) == 8 and len(a.subtasks) == 5
    assert set(a.subtasks) <= {"chair", "table"}
    assert all(a.subtasks[i] != a.subtasks[i + 1] for i in range(4))
    for i, p in enumerate(a.starts):
        r, col = t.geometry.world_to_cell(p.x_m, p.y_m)
        assert t.free[int(r), int(col)]
        assert p.z_m == 1.31
        for q in a.starts[i + 1 :]:
            assert math.hypot(p.x_m - q.x_m, p.y_m - q.y_m) >= 0.6
    assert a.starts_for(2) == list(a.starts[:2])


def test_rng_tree_children_are_fixed() -> None:
    """A drone's generator depends only on (seed, index, id), not on the swarm size or call order."""
    t1, t2 = RngTree(3, 1), RngTree(3, 1)
    _ = t2.agent(5).random()
    assert t1.agent(2).random() == t2.agent(2).random()
    assert t1.agent(1).random() != t1.agent(2).random()
    assert RngTree(3, 2).world().random() != t1.world().random()


def test_episode_errors() -> None:
    """A scene without reachable goals, or too crowded to place the swarm, is a one-line EpisodeError."""
    t = _truth()
    empty = GroundTruth(t.geometry, t.free, {})
    with pytest.raises(EpisodeError, match="no category"):
        generate_episode(empty, (-1.0, 0.0), 0, 0, 5, 2, 1.5, 0.6, 1.3)
    with pytest.raises(EpisodeError, match="drones"):
        generate_episode(t, (-1.0, 0.0), 0, 0, 5, 16, 0.2, 3.0, 1.3)


def test_parse_seed_range() -> None:
    """'A-B' is inclusive; nonsense is refused."""
    assert parse_seed_range("3-5") == [3, 4, 5]
    assert parse_seed_range("10000") == [10000]
    for bad in ("5-3", "x", "1-y", "-2"):
        with pytest.raises(ValueError, match="seed range"):
            parse_seed_range(bad)


def test_first_goal_is_far_enough_from_every_start() -> None:
    """With a minimum (1.0 m in this 6 m room) the first goal is never nearer (geodesic) to any start; a
    near first goal is replaced, the rest of the sequence kept, and an episode that already qualifies is unchanged."""
    base = _truth()
    sofa = footprint_mask(base.geometry, (-2.6, 2.2, 0.0), (-2.0, 2.6, 0.8))  # the far corner
    t = GroundTruth(base.geometry, base.free & ~sofa, {**base.footprints, "sofa": sofa})
    kw = dict(n_subtasks=4, max_agents=4, start_radius_m=1.0, start_min_sep_m=0.5, start_z_m=1.31)
    replaced = 0
    for index in range(12):
        plain = generate_episode(t, (0.6, 0.6), 7, index, **kw)  # starts next to the chair
        far = generate_episode(t, (0.6, 0.6), 7, index, first_goal_min_geodesic_m=1.0, **kw)
        xy = [(p.x_m, p.y_m) for p in far.starts]
        assert far.starts == plain.starts
        assert t.shortest_m(far.subtasks[0], xy) >= 1.0
        swapped = far.subtasks[:2] == plain.subtasks[1::-1]
        assert far.subtasks[1:] == plain.subtasks[1:] or (swapped and far.subtasks[2:] == plain.subtasks[2:])
        assert all(a != b for a, b in zip(far.subtasks, far.subtasks[1:], strict=False))
        if far.subtasks != plain.subtasks:
            replaced += 1
            assert t.shortest_m(plain.subtasks[0], xy) < 1.0
    assert replaced > 0  # the starts are next to the chair: some episodes began with it
    with pytest.raises(EpisodeError, match="50.0 m"):
        generate_episode(t, (0.6, 0.6), 7, 0, first_goal_min_geodesic_m=50.0, **kw)


def test_starts_keep_their_clearance_from_walls_and_furniture() -> None:
    """With start_clearance_m every start lies that far (beyond the airframe, already taken off ``free``)
    from any non-free cell; without it some start of the same episodes is closer."""
    from scipy import ndimage

    t = _truth()
    kw = dict(n_subtasks=2, max_agents=8, start_radius_m=1.5, start_min_sep_m=0.6, start_z_m=1.31)
    dist_m = ndimage.distance_transform_edt(t.free) * t.geometry.cell_m
    near_any = False
    for index in range(6):
        clear = generate_episode(t, (-2.4, 0.0), 7, index, start_clearance_m=0.4, **kw)
        plain = generate_episode(t, (-2.4, 0.0), 7, index, **kw)
        for p in clear.starts:
            r, c = t.geometry.world_to_cell(p.x_m, p.y_m)
            assert dist_m[int(r), int(c)] >= 0.4
        for p in plain.starts:
            r, c = t.geometry.world_to_cell(p.x_m, p.y_m)
            near_any |= bool(dist_m[int(r), int(c)] < 0.4)
    assert near_any
