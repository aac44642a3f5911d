"""Vehicles in a generated house: the voxel collider stops them outside walls, ceiling and
furniture; the world steps all vehicles in lockstep and renders their cameras."""

from __future__ import annotations

import math

import numpy as np
import pytest
from embreex import mesh_construction, rtcore_scene

from companion.core.types import Pose
from sitl.config import SitlConfig
from sitl.scene.generate import generate_house
from sitl.world.collision import VoxelCollider
from sitl.world.lockstep import World, start_poses

CFG = SitlConfig()
R = CFG.vehicle.radius_m
HH = CFG.vehicle.height_m / 2


@pytest.fixture(scope="module")
def house():
    return generate_house(4)


@pytest.fixture(scope="module")
def collider(house):
    return VoxelCollider(house, CFG.vehicle.collision_voxel_m)


@pytest.fixture(scope="module")
def probe(house):
    """An Embree scene of the house for an independent intersection check."""
    es = rtcore_scene.EmbreeScene()
    mesh = mesh_construction.TriangleMesh(
        es, np.ascontiguousarray(house.vertices[house.faces], dtype=np.float32)
    )
    return es, mesh


_ANG = np.linspace(0, 2 * np.pi, 96, endpoint=False)
_DISC = np.array(
    [
        (x, y)
        for x in np.arange(-R, R + 1e-9, 0.015)
        for y in np.arange(-R, R + 1e-9, 0.015)
        if x * x + y * y <= R * R
    ]
)


def _inside_geometry(probe, x: float, y: float, z: float) -> bool:
    """Whether any surface crosses the airframe cylinder at (x, y, z): 96 horizontal rays from the axis
    at 5 heights shorter than R, or vertical rays on a 1.5 cm lattice of the disc shorter than its height."""
    es, _ = probe
    hs = np.linspace(z - HH + 1e-4, z + HH - 1e-4, 5)
    o_h = np.array([(x, y, h) for h in hs for _ in _ANG], dtype=np.float32)
    d_h = np.array([(math.cos(a), math.sin(a), 0.0) for _ in hs for a in _ANG], dtype=np.float32)
    o_v = np.column_stack([x + _DISC[:, 0], y + _DISC[:, 1], np.full(len(_DISC), z - HH + 1e-4)]).astype(
        np.float32
    )
    d_v = np.tile(np.array([[0.0, 0.0, 1.0]], dtype=np.float32), (len(_DISC), 1))
    res = es.run(np.concatenate([o_h, o_v]), np.concatenate([d_h, d_v]), output=1)
    hit = res["primID"] >= 0
    t = res["tfar"]
    n_h = len(o_h)
    return bool((hit[:n_h] & (t[:n_h] < R)).any() or (hit[n_h:] & (t[n_h:] < 2 * HH - 2e-4)).any())


def test_full_speed_into_wall_stops_outside(house, collider) -> None:
    """From the start, flying east at full speed for 30 s ends at the wall east of the start room,
    outside it (clearance >= radius), with the collision counted and no speed into the wall."""
    world = World(
        house,
        CFG,
        [Pose(house.start_xy[0], house.start_xy[1], 1.3)],
        np.random.default_rng(0),
        collider=collider,
    )
    v = world.vehicle(1)
    room = house.room_at(*house.start_xy)
    t = CFG.scene.wall_thickness_m
    for _ in range(120):
        v.command(CFG.vehicle.max_speed_m_s, 0.0, 0.0, 0.0)
        world.step(0.25)
        assert world.pose(1).x_m + R <= room.max_xy[0] - t / 2 + 1e-9
    s = v.state
    # stopped at an obstacle, not inside it: within a few cm of the first thing in the way
    assert s.collisions >= 1 and abs(s.vx_m_s) < 1e-9
    assert s.x_m > house.start_xy[0] + 0.3
    world.close()


def test_random_flight_never_enters_geometry(house, collider, probe) -> None:
    """Eight vehicles flying seeded random full-speed setpoints (climbing into the ceiling too) never
    have a surface point inside their airframe, and stay below the ceiling."""
    rng = np.random.default_rng(1)
    starts = start_poses(house, 8, z_m=0.0)
    world = World(house, CFG, starts, rng, collider=collider)
    ceiling = house.rooms[0].ceiling_m
    heading = rng.uniform(-math.pi, math.pi, 9)
    for tick in range(100):
        for i in range(1, 9):
            if tick % 12 == 0:
                heading[i] = rng.uniform(-math.pi, math.pi)
            ang = heading[i]
            vz = 1.0 if tick < 20 else float(rng.uniform(-1.0, 1.0))
            world.vehicle(i).command(math.cos(ang), math.sin(ang), vz, float(rng.uniform(-2, 2)))
        world.step(0.25)
        for i in range(1, 9):
            p = world.pose(i)
            assert p.z_m + HH <= ceiling + 1e-9
            assert not _inside_geometry(probe, p.x_m, p.y_m, p.z_m), (tick, i, p)
    assert world.time_s == pytest.approx(25.0)
    assert sum(world.collisions()) > 0
    world.close()


def test_flying_into_furniture_stops_outside(house, collider, probe) -> None:
    """Aimed at the middle of tall furniture items from 1 m away at full speed, the airframe stops
    at contact without any surface inside it."""
    tall = [i for i in house.instances if i.bbox_max[2] > 0.8 and i.category not in ("lamp", "plant")]
    tested = 0
    for inst in tall[:12]:
        cx, cy, _ = inst.center_xyz
        z = 0.6
        half = max(inst.bbox_max[0] - inst.bbox_min[0], inst.bbox_max[1] - inst.bbox_min[1]) / 2
        for ang in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            sx, sy = cx + (half + 1.0) * math.cos(ang), cy + (half + 1.0) * math.sin(ang)
            if not collider.collides(np.array([sx, sy, z]), R, HH):
                break
        else:
            continue
        world = World(house, CFG, [Pose(sx, sy, z)], np.random.default_rng(0), collider=collider)
        d = np.array([cx - sx, cy - sy]) / math.hypot(cx - sx, cy - sy)
        for _ in range(24):
            world.vehicle(1).command(d[0], d[1], 0.0, 0.0)
            world.step(0.25)
            p = world.pose(1)
            assert not _inside_geometry(probe, p.x_m, p.y_m, p.z_m), (inst.category, p)
        assert world.vehicle(1).state.collisions >= 1, inst.category
        tested += 1
        world.close()
    assert tested >= 5


def test_probe_detects_intrusion(house, probe) -> None:
    """The independent check itself: a cylinder straddling a wall or cut by the ceiling is detected."""
    room = house.room_at(*house.start_xy)
    y = house.start_xy[1]
    assert _inside_geometry(probe, room.max_xy[0], y, 1.2)
    assert _inside_geometry(probe, house.start_xy[0], y, room.ceiling_m)
    assert not _inside_geometry(probe, house.start_xy[0], y, 1.2)


def test_climb_stops_under_ceiling(house, collider) -> None:
    """Climbing at full rate ends with the airframe top below the ceiling surface."""
    world = World(
        house,
        CFG,
        [Pose(house.start_xy[0], house.start_xy[1], 0.0)],
        np.random.default_rng(0),
        collider=collider,
    )
    assert world.vehicle(1).state.landed
    for _ in range(40):
        world.vehicle(1).command(0.0, 0.0, 1.0, 0.0)
        world.step(0.25)
    z = world.pose(1).z_m
    ceiling = house.ceiling_at(*house.start_xy)
    assert ceiling - 0.25 < z + HH <= ceiling
    assert world.vehicle(1).state.collisions == 1
    world.close()


def test_world_api_lockstep_and_render(house, collider) -> None:
    """1-based vehicle ids, ground-truth poses, lockstep time, frames rendered from the vehicle pose."""
    starts = start_poses(house, 3, z_m=1.2, yaw_rad=0.5)
    world = World(house, CFG, starts, np.random.default_rng(0), collider=collider)
    assert world.n_vehicles == 3
    with pytest.raises(ValueError, match="positive"):
        world.step(0.0)
    with pytest.raises(ValueError, match="non-finite"):
        world.camera.render(Pose(float("nan"), 0.0, 1.0))
    with pytest.raises(IndexError):
        world.vehicle(0)
    with pytest.raises(IndexError):
        world.pose(4)
    world.vehicle(2).command(0.0, 0.5, 0.0, 0.0)
    world.vehicle(2).set_gimbal_pitch(-0.5)
    for _ in range(4):
        world.step(0.25)
    assert world.time_s == pytest.approx(1.0)
    p1, p2 = world.pose(1), world.pose(2)
    assert p1.x_m == pytest.approx(starts[0].x_m) and p2.y_m > starts[1].y_m + 0.2
    assert p2.cam_pitch_rad == pytest.approx(-0.5)
    fr = world.render(2)
    assert fr.pose.x_m == pytest.approx(p2.x_m) and fr.depth_m.shape == (360, 640)
    assert (fr.depth_m > 0).any()
    world.close()


def test_start_poses_are_distinct_and_free(house, collider) -> None:
    """Up to 8 start poses fit the start area without touching geometry or each other."""
    poses = start_poses(house, 8, z_m=1.0)
    xy = np.array([(p.x_m, p.y_m) for p in poses])
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    assert d[np.triu_indices(8, 1)].min() >= 2 * R
    for p in poses:
        assert not collider.collides(np.array([p.x_m, p.y_m, p.z_m]), R, HH)
