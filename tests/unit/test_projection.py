"""Depth projection (paper eqs. 1-3) on analytic scenes, at every altitude phase and camera pitch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import CameraConfig, MapConfig, ValueMapConfig
from companion.core.grid import GridGeometry
from companion.core.projection import band_limits_m, camera_rotation, project_depth, project_mask
from companion.core.types import Pose
from tests.unit.projection_scenes import Box, render_depth

CAM = CameraConfig()
MAP = MapConfig()
GEOM = GridGeometry(MAP.width_cells, MAP.cell_m, 0.0, 0.0)
WALL = Box((2.0, -3.0, 0.0), (2.1, 3.0, 3.5))
# camera 1 cm off the cell boundaries so that no hit sits exactly on one
X0, Y0 = 0.01, 0.012
PHASES = [(1.31, 0.0), (1.5, 0.0), (2.0, 0.0), (2.0, -30.0), (3.0, -30.0), (3.0, -60.0)]


def _project(boxes: list[Box], pose: Pose, map_cfg: MapConfig = MAP):
    return project_depth(render_depth(boxes, pose, CAM), pose, CAM, map_cfg, GEOM)


def _xy(rc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y = GEOM.cell_to_world(rc[:, 0], rc[:, 1])
    return x - X0, y - Y0


@pytest.mark.parametrize(("height_m", "pitch_deg"), PHASES)
def test_wall_two_metres_ahead(height_m: float, pitch_deg: float) -> None:
    """A wall 2.0 m ahead maps to obstacle cells at 2.0 m +- 1 cell across the view, explored in front, nothing behind."""
    pose = Pose(X0, Y0, height_m, cam_pitch_rad=math.radians(pitch_deg))
    obs = _project([WALL], pose)
    ox, oy = _xy(obs.obstacle_rc)
    assert ox.size > 0
    assert np.all(np.abs(ox - 2.0) <= MAP.cell_m + 0.5 * MAP.cell_m + 1e-9)
    # every 5 cm strip of the wall within +-0.5 m of the optical axis holds an obstacle cell
    strips = np.unique(np.floor(oy[np.abs(oy) <= 0.5] / MAP.cell_m))
    assert strips.size >= 20
    ex, ey = _xy(obs.explored_rc)
    assert np.all(ex <= 2.0 + 1.5 * MAP.cell_m)
    # the cells on the axis are explored from where the lowest ray drops below the band top to the wall
    _, top = band_limits_m(MAP)
    lowest = math.radians(-pitch_deg) + math.radians(CAM.vfov_deg) / 2.0
    near = max(0.0, height_m - top) / math.tan(lowest) + 0.15
    on_axis = np.abs(ey) < 0.5 * MAP.cell_m
    seen = ex[on_axis]
    for x in np.arange(near, 1.9, MAP.cell_m):
        assert np.any(np.abs(seen - x) <= 0.5 * MAP.cell_m + 1e-9), f"cell at {x:.2f} m not explored"


def test_same_wall_at_each_altitude_phase() -> None:
    """Survey 3.0 m / room 2.0 m (camera -30 deg) and inspect 1.5 m (level) map the same wall cells."""
    sets = []
    for height_m, pitch_deg in [(3.0, -30.0), (2.0, -30.0), (1.5, 0.0)]:
        pose = Pose(X0, Y0, height_m, cam_pitch_rad=math.radians(pitch_deg))
        ox, oy = _xy(_project([WALL], pose).obstacle_rc)
        sets.append({round(float(y) / MAP.cell_m) for x, y in zip(ox, oy, strict=True) if abs(y) <= 0.6})
        assert np.all(np.abs(ox - 2.0) <= 1.5 * MAP.cell_m)
    assert sets[0] == sets[1] == sets[2]


@pytest.mark.parametrize("height_m", [1.31, 1.5, 2.0, 3.0])
@pytest.mark.parametrize("pitch_deg", [0.0, -30.0, -60.0, -90.0])
def test_floor_is_never_an_obstacle(height_m: float, pitch_deg: float) -> None:
    """An empty floor seen from any phase height and pitch is explored where visible but never an obstacle."""
    pose = Pose(X0, Y0, height_m, yaw_rad=0.4, cam_pitch_rad=math.radians(pitch_deg))
    depth = render_depth([], pose, CAM)
    obs = project_depth(depth, pose, CAM, MAP, GEOM)
    assert obs.obstacle_rc.shape[0] == 0
    if np.count_nonzero(depth) > 1000:
        assert obs.explored_rc.shape[0] > 50
        ex, ey = _xy(obs.explored_rc)
        reach = CAM.depth_max_m * math.hypot(1.0, math.tan(math.radians(CAM.hfov_deg) / 2)) / 1.0
        assert np.all(np.hypot(ex, ey) <= reach)


@pytest.mark.parametrize(("height_m", "pitch_deg"), [(1.5, 0.0), (2.0, 0.0), (3.0, -30.0), (3.0, 0.0)])
def test_points_above_the_band_are_ignored(height_m: float, pitch_deg: float) -> None:
    """A shelf from 1.96 m to 2.8 m (above the 1.95 m band top) is never an obstacle, nor are its cells explored from its own hits."""
    shelf = Box((1.5, -1.0, 1.96), (2.5, 1.0, 2.8))
    pose = Pose(X0, Y0, height_m, cam_pitch_rad=math.radians(pitch_deg))
    depth = render_depth([shelf], pose, CAM, floor=False)
    assert np.count_nonzero(depth) > 0
    obs = project_depth(depth, pose, CAM, MAP, GEOM)
    assert obs.obstacle_rc.shape[0] == 0
    if height_m >= band_limits_m(MAP)[1]:
        assert obs.explored_rc.shape[0] == 0


def test_band_edges() -> None:
    """The band is [0.25, 1.95) m: a 0.2 m floor mat is explored but no obstacle, a box from 1.8 m up is one."""
    mat = Box((1.0, -0.5, 0.0), (1.6, 0.5, 0.2))
    hanging = Box((1.0, -0.5, 1.8), (1.6, 0.5, 2.6))
    pose = Pose(X0, Y0, 3.0, cam_pitch_rad=math.radians(-60.0))
    assert band_limits_m(MAP) == pytest.approx((0.25, 1.95))
    obs = _project([mat], pose)
    assert obs.obstacle_rc.shape[0] == 0 and obs.explored_rc.shape[0] > 0
    ox, _ = _xy(_project([hanging], pose).obstacle_rc)
    assert ox.size > 0 and np.all((ox > 0.9) & (ox < 1.7))


def test_yaw_ninety_rotates_the_map() -> None:
    """Rotating the scene and the heading by 90 deg about the camera rotates obstacle and explored cells by 90 deg."""
    r_cam, c_cam = 240, 240
    cx, cy = (float(v) for v in GEOM.cell_to_world(r_cam, c_cam))
    boxes = [
        Box((cx + 2.03, cy - 1.52, 0.0), (cx + 2.13, cy + 1.03, 3.0)),
        Box((cx + 1.02, cy + 0.23, 0.0), (cx + 1.37, cy + 0.61, 0.9)),
    ]

    def rot(b: Box) -> Box:
        # (x, y) -> (cx - (y - cy), cy + (x - cx))
        xs = [cx - (b.hi[1] - cy), cx - (b.lo[1] - cy)]
        ys = [cy + (b.lo[0] - cx), cy + (b.hi[0] - cx)]
        return Box((xs[0], ys[0], b.lo[2]), (xs[1], ys[1], b.hi[2]))

    pitch = math.radians(-30.0)
    a = _project(boxes, Pose(cx, cy, 1.5, yaw_rad=0.0, cam_pitch_rad=pitch))
    b = _project([rot(x) for x in boxes], Pose(cx, cy, 1.5, yaw_rad=math.pi / 2, cam_pitch_rad=pitch))
    for rc_a, rc_b in [(a.obstacle_rc, b.obstacle_rc), (a.explored_rc, b.explored_rc)]:
        dr, dc = rc_a[:, 0] - r_cam, rc_a[:, 1] - c_cam
        rotated = {(r_cam + int(c), c_cam - int(r)) for r, c in zip(dr, dc, strict=True)}
        got = {(int(r), int(c)) for r, c in rc_b}
        assert len(rotated) > 20
        assert len(rotated ^ got) <= 0.03 * len(rotated)


def test_subsampling_keeps_the_map() -> None:
    """Projecting every 2nd pixel (free space from every 4th) gives the same map as every pixel, within a few edge cells."""
    boxes = [WALL, Box((1.0, 0.2, 0.0), (1.4, 0.6, 0.9))]
    pose = Pose(X0, Y0, 2.0, yaw_rad=0.2, cam_pitch_rad=math.radians(-30.0))
    fast = _project(boxes, pose)
    full = _project(boxes, pose, MapConfig(pixel_stride=1, ray_stride=1))

    def iou(p: np.ndarray, q: np.ndarray) -> float:
        sp, sq = {tuple(x) for x in p.tolist()}, {tuple(x) for x in q.tolist()}
        return len(sp & sq) / len(sp | sq)

    assert iou(fast.obstacle_rc, full.obstacle_rc) >= 0.9
    assert iou(fast.explored_rc, full.explored_rc) >= 0.95


def test_vehicle_pitch_adds_to_camera_pitch() -> None:
    """Vehicle pitch -10 deg with camera pitch -20 deg maps like a level vehicle with the camera at -30 deg."""
    depth = render_depth([WALL], Pose(X0, Y0, 2.0, cam_pitch_rad=math.radians(-30.0)), CAM)
    a = project_depth(
        depth,
        Pose(X0, Y0, 2.0, pitch_rad=math.radians(-10.0), cam_pitch_rad=math.radians(-20.0)),
        CAM,
        MAP,
        GEOM,
    )
    b = project_depth(depth, Pose(X0, Y0, 2.0, cam_pitch_rad=math.radians(-30.0)), CAM, MAP, GEOM)
    assert np.array_equal(a.obstacle_rc, b.obstacle_rc)
    assert np.array_equal(a.explored_rc, b.explored_rc)


def test_camera_rotation_conventions() -> None:
    """Optical axis: yaw 0 looks east, yaw 90 deg north, camera pitch up tilts it up; roll right lowers the image's right side."""
    assert np.allclose(camera_rotation(Pose(0, 0, 0)) @ [0, 0, 1], [1, 0, 0])
    assert np.allclose(camera_rotation(Pose(0, 0, 0, yaw_rad=math.pi / 2)) @ [0, 0, 1], [0, 1, 0])
    up = camera_rotation(Pose(0, 0, 0, cam_pitch_rad=math.radians(30))) @ [0, 0, 1]
    assert np.allclose(up, [math.cos(math.radians(30)), 0, math.sin(math.radians(30))])
    right = camera_rotation(Pose(0, 0, 0, roll_rad=math.radians(20))) @ [1, 0, 0]
    assert right[2] < 0 and right[1] < 0
    assert np.allclose(camera_rotation(Pose(0, 0, 0)) @ [0, 1, 0], [0, 0, -1])


def test_rolled_camera_still_maps_the_wall() -> None:
    """With 10 deg of roll the wall is still at 2.0 m +- 1 cell."""
    pose = Pose(X0, Y0, 1.5, roll_rad=math.radians(10.0))
    level = Pose(X0, Y0, 1.5)
    depth = render_depth([WALL], level, CAM, floor=False)  # a wall plane: z-depth does not change with roll
    ox, _ = _xy(project_depth(depth, pose, CAM, MAP, GEOM).obstacle_rc)
    assert ox.size > 0 and np.all(np.abs(ox - 2.0) <= 1.5 * MAP.cell_m)


def test_cone_confidence() -> None:
    """c(x) lies in [c_min, 1], is largest near the optical axis and falls off towards the edges of the view."""
    vcfg = ValueMapConfig()
    pose = Pose(X0, Y0, 1.5)
    obs = project_depth(render_depth([WALL], pose, CAM), pose, CAM, MAP, GEOM, vcfg)
    conf = obs.view_conf
    assert conf.min() >= vcfg.c_min - 1e-6 and conf.max() <= 1.0
    ex, ey = _xy(obs.view_rc)
    ang = np.abs(np.arctan2(ey, ex))
    centre = conf[(ang < math.radians(3)) & (np.abs(ex - 1.0) < 0.1)]
    edge = conf[(ang > math.radians(17)) & (np.abs(ex - 1.0) < 0.1)]
    assert centre.size and edge.size and centre.min() > edge.max()
    near = conf[(ang < math.radians(3)) & (np.abs(ex - 0.8) < 0.05)].mean()
    far = conf[(ang < math.radians(3)) & (np.abs(ex - 1.8) < 0.05)].mean()
    assert near > far


def test_invalid_depth_gives_nothing() -> None:
    """All-invalid depth (0, NaN, beyond range) projects to an empty observation; a wrong shape is one clear error."""
    pose = Pose(X0, Y0, 1.5)
    depth = np.zeros((CAM.height_px, CAM.width_px), np.float32)
    depth[:10] = np.nan
    depth[10:20] = 7.0
    obs = project_depth(depth, pose, CAM, MAP, GEOM)
    assert obs.explored_rc.shape[0] == 0 and obs.n_points == 0 and obs.n_invalid > 0
    with pytest.raises(ValueError, match="depth image is"):
        project_depth(np.zeros((10, 10), np.float32), pose, CAM, MAP, GEOM)
    with pytest.raises(ValueError, match="non-finite"):
        project_depth(depth, Pose(math.nan, 0, 1), CAM, MAP, GEOM)


def test_camera_outside_the_map_is_clipped() -> None:
    """Looking into the map from outside it keeps only in-map cells and counts the rest."""
    x_edge = GEOM.min_x_m
    pose = Pose(x_edge - 1.0, Y0, 1.5)
    wall = Box((x_edge + 1.0, -3.0, 0.0), (x_edge + 1.1, 3.0, 3.0))
    obs = _project([wall], pose)
    rc = obs.explored_rc
    assert rc.shape[0] > 0 and np.all(GEOM.in_bounds(rc[:, 0], rc[:, 1]))


def test_project_mask_lands_on_the_object() -> None:
    """A detection mask over a box projects to cells inside the box's footprint (+- 1 cell)."""
    box = Box((1.5, -0.3, 0.0), (1.9, 0.3, 1.0))
    pose = Pose(X0, Y0, 1.5, cam_pitch_rad=math.radians(-30.0))
    depth = render_depth([box], pose, CAM)
    only_box = render_depth([box], pose, CAM, floor=False)
    mask = only_box > 0
    rc = project_mask(mask, depth, pose, CAM, MAP, GEOM)
    x, y = GEOM.cell_to_world(rc[:, 0], rc[:, 1])
    assert rc.shape[0] > 10
    tol = 1.5 * MAP.cell_m
    assert np.all((x >= 1.5 - tol) & (x <= 1.9 + tol) & (y >= -0.3 - tol) & (y <= 0.3 + tol))
    assert len({tuple(v) for v in rc.tolist()}) == rc.shape[0]


@pytest.mark.parametrize("height_m", [1.31, 1.5, 2.0, 3.0])
@pytest.mark.parametrize("pitch_deg", [0.0, -30.0, -60.0, -90.0])
def test_wall_at_every_height_and_pitch(height_m: float, pitch_deg: float) -> None:
    """Wall 2 m ahead over a floor, every phase height x pitch: obstacles exactly when the renderer shows wall inside the band, always at 2.0 m +- 1 cell; nothing explored beyond the wall or where the view cannot reach below the band top."""
    from tests.unit.projection_scenes import camera_axes

    pose = Pose(X0, Y0, height_m, cam_pitch_rad=math.radians(pitch_deg))
    depth = render_depth([WALL], pose, CAM)
    fwd, right, down = camera_axes(pose)
    f = CAM.focal_px
    u = (np.arange(CAM.width_px) - (CAM.width_px - 1) / 2.0) / f
    v = (np.arange(CAM.height_px) - (CAM.height_px - 1) / 2.0) / f
    uu, vv = np.meshgrid(u, v)
    z = height_m + depth * (fwd[2] + uu * right[2] + vv * down[2])
    x = X0 + depth * (fwd[0] + uu * right[0] + vv * down[0])
    lo, top = band_limits_m(MAP)
    wall_in_band = np.count_nonzero(
        (depth > 0) & (np.abs(x - 2.0) < 0.01) & (z >= lo + 0.05) & (z < top - 0.05)
    )
    obs = project_depth(depth, pose, CAM, MAP, GEOM)
    ox, _ = _xy(obs.obstacle_rc)
    if wall_in_band >= 200:
        assert ox.size >= 10
    elif wall_in_band == 0:
        assert ox.size == 0
    assert np.all(np.abs(ox - 2.0) <= 1.5 * MAP.cell_m)
    if obs.explored_rc.shape[0]:
        ex, ey = _xy(obs.explored_rc)
        assert np.all(ex <= 2.0 + 1.5 * MAP.cell_m)
        lowest = min(math.radians(-pitch_deg) + math.radians(CAM.vfov_deg) / 2.0, math.pi / 2)
        if height_m > top and lowest < math.pi / 2 - 1e-6:
            blind = (height_m - top) / math.tan(lowest) - 2 * MAP.cell_m
            assert np.all(np.hypot(ex, ey) >= blind)
