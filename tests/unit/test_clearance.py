"""The SITL's clearance figure: the collider's gap estimate against an independent Embree measurement,
and the vehicle reporting the least gap of each step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.config import SitlConfig, VehicleConfig
from sitl.scene.generate import generate_house
from sitl.scene.truth import iter_triangle_samples
from sitl.world.collision import VoxelCollider
from sitl.world.vehicle import Multirotor, VehicleState

CFG = SitlConfig()
R = CFG.vehicle.radius_m
HH = CFG.vehicle.height_m / 2
VOXEL = CFG.vehicle.collision_voxel_m


@pytest.fixture(scope="module")
def house():
    return generate_house(4)


@pytest.fixture(scope="module")
def collider(house):
    return VoxelCollider(house, VOXEL)


def _true_gap_m(house, p: np.ndarray, z_lo: float, z_hi: float) -> float:
    """Horizontal distance (m) from the airframe's side to the nearest mesh surface between heights
    z_lo and z_hi: triangles within 1.5 m of p sampled every 5 mm (independent of the voxel grid)."""
    tris = house.vertices.astype(np.float64)[house.faces]
    lo, hi = tris.min(axis=1), tris.max(axis=1)
    near = (
        (lo[:, 0] < p[0] + 1.5)
        & (hi[:, 0] > p[0] - 1.5)
        & (lo[:, 1] < p[1] + 1.5)
        & (hi[:, 1] > p[1] - 1.5)
        & (lo[:, 2] <= z_hi)
        & (hi[:, 2] >= z_lo)
        & (hi[:, 2] > 1e-3)
    )
    best = math.inf
    for pts in iter_triangle_samples(tris[near], 0.005):
        pts = pts[(pts[:, 2] >= z_lo) & (pts[:, 2] <= z_hi)]
        if len(pts):
            best = min(best, float(np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1]).min()))
    return best - R


def test_gap_estimate_is_a_tight_lower_bound(house, collider) -> None:
    """At 30 free positions within 0.6 m of geometry, the gap estimate never exceeds the gap to the
    mesh sampled every 5 mm in the same height band (up to the 5 mm sampling and the collider's v/3
    surface sampling), and is at most sqrt(2) voxels (+1 cm for the distance field's cm) below it."""
    rng = np.random.default_rng(3)
    lo, hi = house.bounds()
    errs = []
    tries = 0
    while len(errs) < 30 and tries < 4000:
        tries += 1
        p = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), rng.uniform(0.6, 1.8)])
        if collider.collides(p, R, HH):
            continue
        est = collider.gap_m(p, R, HH)
        if not est < 0.6:
            continue
        z_lo = math.floor((p[2] - HH) / VOXEL) * VOXEL
        z_hi = (math.floor((p[2] + HH) / VOXEL) + 1) * VOXEL
        errs.append(est - _true_gap_m(house, p, z_lo, z_hi))
    assert len(errs) == 30
    errs = np.array(errs)
    assert errs.max() <= 0.005 + VOXEL / 6, errs.max()
    assert errs.min() >= -math.sqrt(2) * VOXEL - 0.01, errs.min()


def test_contact_starts_at_a_small_positive_gap(house, collider) -> None:
    """Flying into a wall, the vehicle's reported clearance shrinks to the collider's stopping gap
    (between 0 and its margin plus a voxel) and never goes negative."""
    cfg = VehicleConfig()
    start = VehicleState(x_m=house.start_xy[0], y_m=house.start_xy[1], z_m=1.3)
    v = Multirotor(cfg, collider, start)
    v.command(1.0, 0.0, 0.0, 0.0)
    gaps = []
    for _ in range(160):
        v.step(0.25)
        gaps.append(v.clearance_m)
    assert v.state.collisions >= 1
    assert min(gaps) >= 0.0
    assert min(gaps) <= collider.margin_m + VOXEL


def test_no_collider_means_infinite_clearance() -> None:
    """Without a collider there is nothing to be near."""
    v = Multirotor(VehicleConfig(), None, VehicleState(0.0, 0.0, 1.3))
    v.step(0.25)
    assert v.clearance_m == math.inf
