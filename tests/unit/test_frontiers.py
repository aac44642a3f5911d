"""Frontier extraction and UCB scoring (paper §III-D, eq. 9)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.core.frontiers import extract_frontiers, frontier_mask, score_ucb


def _room() -> tuple[np.ndarray, np.ndarray]:
    """A 480^2 map: an explored 2 m x 2 m room with walls, open on its east side."""
    explored = np.zeros((480, 480), dtype=bool)
    obstacle = np.zeros_like(explored)
    explored[200:241, 200:241] = True
    obstacle[200, 200:241] = True
    obstacle[240, 200:241] = True
    obstacle[200:241, 200] = True
    return explored, obstacle


def test_frontier_cells_are_explored_free_next_to_unknown() -> None:
    """Frontier cells: explored, not obstacle, with an unexplored 4-neighbour; walls are never frontier."""
    explored, obstacle = _room()
    mask = frontier_mask(explored, obstacle)
    rows, cols = np.nonzero(mask)
    assert set(cols.tolist()) == {240}  # only the open east edge
    assert rows.min() == 201 and rows.max() == 239  # the wall cells at rows 200 / 240 are excluded


def test_clusters_min_size_centroid_and_target() -> None:
    """Clusters below the minimum size are dropped; centroid, size and target cell are right."""
    explored, obstacle = _room()
    explored[100:103, 100:103] = True  # a 3x3 speck: 8 frontier cells
    fronts = extract_frontiers(explored, obstacle, min_size_cells=9)
    assert len(fronts) == 1
    f = fronts[0]
    assert f.size == 39 == f.cells_rc.shape[0]
    assert f.centroid_rc == pytest.approx((220.0, 240.0))
    assert f.target_rc == (220, 240)
    assert len(extract_frontiers(explored, obstacle, min_size_cells=8)) == 2


def test_target_of_curved_frontier_lies_on_the_frontier() -> None:
    """For a ring-shaped frontier the centroid is off the frontier; the target is a frontier cell."""
    explored = np.zeros((480, 480), dtype=bool)
    yy, xx = np.mgrid[:480, :480]
    explored[(yy - 240) ** 2 + (xx - 240) ** 2 <= 40**2] = True
    obstacle = np.zeros_like(explored)
    obstacle[(yy - 240) ** 2 + (xx - 240) ** 2 <= 10**2] = True
    explored[:, :240] = False  # half disc: frontier is an arc plus the cut
    fronts = extract_frontiers(explored, obstacle, 8)
    assert fronts
    mask = frontier_mask(explored, obstacle)
    off = [f for f in fronts if not mask[int(round(f.centroid_rc[0])), int(round(f.centroid_rc[1]))]]
    assert off  # the arc's centroid is off the frontier
    for f in fronts:
        assert mask[f.target_rc]


def test_ucb_uses_medians_over_disc() -> None:
    """U = median(mean) + beta * sqrt(median(var)) over the disc; an outlier cell does not move the median."""
    explored, obstacle = _room()
    fronts = extract_frontiers(explored, obstacle, 8)
    mean = np.full((480, 480), 0.5, dtype=np.float32)
    var = np.full((480, 480), 0.25, dtype=np.float32)
    mean[220, 240] = 1.0  # one outlier at the centroid
    scored = score_ucb(fronts, mean, var, radius_cells=10, beta=1.7)
    assert scored[0].utility == pytest.approx(0.5 + 1.7 * 0.5)
    var[:] = -0.1  # negative variance is clipped to 0
    assert score_ucb(fronts, mean, var, 10, 1.7)[0].utility == pytest.approx(0.5)
    mean[200:241, 230:251] = 0.9
    assert score_ucb(fronts, mean, np.zeros_like(var), 10, 1.7)[0].mean == pytest.approx(0.9)


def test_deterministic_and_bad_shapes() -> None:
    """Same map, same frontiers; mismatched shapes are a one-line ValueError."""
    explored, obstacle = _room()
    a = extract_frontiers(explored, obstacle, 8)
    b = extract_frontiers(explored.copy(), obstacle.copy(), 8)
    assert [f.target_rc for f in a] == [f.target_rc for f in b]
    with pytest.raises(ValueError, match="same shape"):
        extract_frontiers(explored, obstacle[:10], 8)
    assert not math.isnan(score_ucb(a, np.zeros((480, 480)), np.zeros((480, 480)), 5, 1.7)[0].utility)


def test_ucb_disc_partly_off_the_map_uses_on_map_cells() -> None:
    """A frontier at the map edge: the medians come from the part of the disc on the map only."""
    explored = np.zeros((480, 480), dtype=bool)
    explored[:, :20] = True  # explored strip along the west edge; frontier at column 19
    obstacle = np.zeros_like(explored)
    fronts = extract_frontiers(explored, obstacle, 8)
    assert len(fronts) == 1
    mean = np.zeros((480, 480), np.float32)
    mean[:, :40] = 0.8  # every on-map cell of the disc
    scored = score_ucb(fronts, mean, np.zeros_like(mean), radius_cells=30, beta=1.7)
    assert scored[0].mean == pytest.approx(0.8)
    many = score_ucb(fronts * 50, mean, np.zeros_like(mean), radius_cells=30, beta=1.7)
    assert all(f.mean == pytest.approx(0.8) for f in many)


def test_search_targets_are_the_explored_space_not_yet_looked_at() -> None:
    """Free explored cells still at the prior variance, in 1 m blocks with enough of them, are targets;
    where the detector looked (variance lowered) and obstacle cells are not; ids do not collide with
    frontier ids; the same inputs give the same targets."""
    from companion.core.frontiers import SEARCH_ID_BASE, search_targets

    w = 100
    explored = np.zeros((w, w), dtype=bool)
    explored[10:50, 10:50] = True  # 2 m x 2 m explored at 5 cm
    obstacle = np.zeros_like(explored)
    obstacle[10:50, 30] = True
    var = np.full((w, w), 0.5, dtype=np.float32)
    var[10:30, 10:30] = 0.2  # looked at for this prompt
    t = search_targets(explored, obstacle, var, 0.45, 20, 40)
    blocks = {((f.id - SEARCH_ID_BASE) // 5, (f.id - SEARCH_ID_BASE) % 5) for f in t}
    assert blocks == {(br, bc) for br in range(3) for bc in range(3)} - {(0, 0)}  # (0, 0) fully looked at
    for f in t:
        assert f.id >= SEARCH_ID_BASE and f.size >= 40
        rr, cc = f.cells_rc[:, 0], f.cells_rc[:, 1]
        assert explored[rr, cc].all() and not obstacle[rr, cc].any() and (var[rr, cc] > 0.45).all()
        assert tuple(f.target_rc) in {tuple(x) for x in f.cells_rc.tolist()}
    assert not any((f.cells_rc < 30).all(axis=1).any() for f in t)  # the searched corner gives none
    again = search_targets(explored, obstacle, var, 0.45, 20, 40)
    assert [(f.id, f.size, f.target_rc) for f in again] == [(f.id, f.size, f.target_rc) for f in t]
    assert search_targets(explored, obstacle, np.full_like(var, 0.2), 0.45, 20, 40) == []


def test_relaxed_levels_end_at_any_explored_block() -> None:
    """Thresholds from the first down by the factor, then 0; at the level where a block looked at only
    once is above the threshold it is the one target, and at 0 every explored free block is one."""
    from companion.core.frontiers import relaxed_levels, search_targets

    levels = relaxed_levels(0.45, 0.5, 3)
    assert levels == pytest.approx([0.45, 0.225, 0.1125, 0.05625, 0.0])
    with pytest.raises(ValueError):
        relaxed_levels(0.45, 1.0, 3)
    w = 100
    explored = np.zeros((w, w), dtype=bool)
    explored[10:50, 10:50] = True
    obstacle = np.zeros_like(explored)
    var = np.full((w, w), 0.05, dtype=np.float32)
    var[20:40, 20:40] = 0.15  # one 1 m block (20 x 20 cells) looked at only once
    found = [len(search_targets(explored, obstacle, var, v, 20, 40)) for v in levels]
    assert found == [0, 0, 1, 1, 9]  # the 2 m square touches 3 x 3 blocks
