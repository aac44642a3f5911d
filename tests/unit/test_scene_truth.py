"""Ground-truth grid: occupancy, free space, reachability; every instance of seeds 0-49 reachable."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from companion.core.grid import GridGeometry
from sitl.config import SceneConfig
from sitl.scene.generate import check_geometry, generate_house
from sitl.scene.mesh import MeshBuilder
from sitl.scene.model import Room, Scene
from sitl.scene.truth import (
    free_space,
    instance_cells,
    instance_min_over_cells,
    occupancy,
    reachable,
)


def _box_scene() -> Scene:
    mb = MeshBuilder()
    mb.add_box((-0.07, -1.0, 0.0), (0.07, 1.0, 2.0), (1, 1, 1), 0)  # a wall 2 m long at x = 0
    mb.add_box((2.0, 2.0, 1.5), (2.4, 2.4, 1.6), (1, 1, 1), 0)  # a shelf high up
    v, f, fi, fc = mb.arrays()
    return Scene(v, f, fi, fc, [], [Room("r", "office", (-3, -3), (3, 3), 2.5)], (0.0, 0.0), None, [])


def test_occupancy_marks_the_band_only() -> None:
    """The wall's faces show in a low band, the high shelf only in a band that includes 1.5-1.6 m
    (occupancy marks the cells that surfaces pass through)."""
    geo = GridGeometry(120, 0.05, 0.0, 0.0)
    s = _box_scene()
    low = occupancy(s, geo, 0.1, 1.0)
    assert low[geo.world_to_cell(-0.07, 0.0)] and low[geo.world_to_cell(0.07, 0.0)]
    rs, cs = geo.world_to_cell(2.2, 2.2)
    assert not low[rs, cs]
    assert occupancy(s, geo, 1.4, 1.7)[rs, cs]
    # the wall covers ~ 2 m x 0.1 m -> about 40 x 2-3 cells
    assert 70 <= int(low.sum()) <= 130


def test_free_space_keeps_radius_and_reachable_floods() -> None:
    """Free cells keep the airframe radius from the wall; the flood fill goes around the wall's end."""
    geo = GridGeometry(160, 0.05, 0.0, 0.0)
    s = _box_scene()
    free = free_space(s, geo, 0.17, 1.0)
    rr, cc = np.nonzero(free)
    x, y = geo.cell_to_world(rr, cc)
    near_wall = (np.abs(x) < 0.07 + 0.17) & (np.abs(y) < 1.0)
    assert not near_wall.any()
    assert free[geo.world_to_cell(-2.0, 2.0)]
    assert not free[geo.world_to_cell(-3.5, 0.0)]  # outside every room
    start = geo.world_to_cell(-1.0, 0.0)
    reach = reachable(free, (int(start[0]), int(start[1])))
    goal = geo.world_to_cell(1.0, 0.0)
    assert reach[goal]
    assert not reachable(free, (0, 0)).any()  # outside the room: not free, nothing reachable


def test_instance_cells_and_min_over_cells_agree() -> None:
    """The one-pass per-instance minimum equals the minimum over each instance's own cells."""
    cfg = SceneConfig()
    s = generate_house(2, cfg)
    geo = check_geometry(cfg)
    values = np.random.default_rng(0).random((geo.width_cells, geo.width_cells))
    fast = instance_min_over_cells(s, values, geo, 0.05, 2.2)
    for inst in s.instances[:8]:
        cells = instance_cells(s, inst.id, geo, 0.05, 2.2)
        assert fast[inst.id] == pytest.approx(float(values[cells].min()))


def _reach_check(seed: int, cfg: SceneConfig) -> list[int]:
    """Ids of instances that a 0.5 m wide path from the start cannot get within reach_m of (BFS on
    the ground-truth grid: occupancy in the check band, 4-connected flood fill)."""
    s = generate_house(seed, cfg)
    geo = check_geometry(cfg, s.center_xy())
    occ = occupancy(s, geo, cfg.truth_z_min_m, cfg.truth_z_max_m)
    dist_m = ndimage.distance_transform_edt(~occ) * geo.cell_m
    free = dist_m >= cfg.min_passage_m / 2 + geo.cell_m / 2
    r, c = geo.world_to_cell(*s.start_xy)
    reach = reachable(free, (int(r), int(c)))
    assert reach.any(), f"seed {seed}: start not free"
    to_reach = ndimage.distance_transform_edt(~reach) * geo.cell_m
    nearest = instance_min_over_cells(s, to_reach, geo, cfg.truth_z_min_m, cfg.truth_z_max_m)
    return [iid for iid, d in nearest.items() if d > cfg.reach_m + geo.cell_m]


@pytest.mark.slow
def test_every_instance_reachable_seeds_0_to_49() -> None:
    """For seeds 0-49 every generated instance can be approached within reach_m by a disc of
    diameter min_passage_m (0.5 m) moving through free space from the start area."""
    cfg = SceneConfig()
    failures = {seed: bad for seed in range(50) if (bad := _reach_check(seed, cfg))}
    assert not failures, f"unreachable instances: {failures}"
