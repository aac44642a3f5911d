"""Both camera backends (raycast, raster): depth to known walls, field-of-view edges, pitch/yaw, ids,
validity range, noise. The raster cases skip where no headless GL context can be made (never in CI)."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.config import CameraNoiseConfig
from sitl.scene.mesh import MeshBuilder
from sitl.scene.model import Instance, Scene
from sitl.world.camera import RaycastCamera
from sitl.world.raster import RasterCamera, gl_unavailable_reason


def _scene(boxes: list[tuple[tuple, tuple, int]]) -> Scene:
    """A scene of axis-aligned boxes (lo, hi, instance id) with instances for ids > 0."""
    mb = MeshBuilder()
    ranges: dict[int, tuple[int, int]] = {}
    for lo, hi, iid in boxes:
        start = mb.n_faces
        mb.add_box(lo, hi, (200, 40, 40) if iid else (200, 200, 200), iid)
        ranges.setdefault(iid, (start, 0))
        ranges[iid] = (ranges[iid][0], mb.n_faces - ranges[iid][0])
    v, f, fi, fc = mb.arrays()
    insts = [
        Instance(i, "chair", "red chair", (200, 40, 40), "wooden", (0, 0, 0), (1, 1, 1), s, n, "r")
        for i, (s, n) in sorted(ranges.items())
        if i > 0
    ]
    return Scene(v, f, fi, fc, insts, [], (0.0, 0.0), None, ["chair"])


CAM = CameraConfig()


@pytest.fixture(params=["raycast", "raster"])
def camera_cls(request: pytest.FixtureRequest) -> type:
    """The camera class under test; raster needs a GL context (required in CI)."""
    if request.param == "raycast":
        return RaycastCamera
    reason = gl_unavailable_reason()
    if reason is not None:
        if os.environ.get("CI"):
            pytest.fail(f"CI must be able to rasterize: {reason}")
        pytest.skip(reason)
    return RasterCamera


def _wall_x(x_m: float, y0: float = -20.0, y1: float = 20.0, z0: float = -20.0, z1: float = 20.0) -> tuple:
    return ((x_m, y0, z0), (x_m + 0.2, y1, z1), 0)


def test_depth_to_wall_within_1cm_everywhere(camera_cls: type) -> None:
    """A wall perpendicular to the optical axis at 3.0 m reads 3.0 m z-depth (+-1 cm) in every pixel."""
    cam = camera_cls(_scene([_wall_x(3.0)]), CAM, threads=2)
    fr = cam.render(Pose(0.0, 0.0, 1.3))
    assert fr.depth_m.shape == (360, 640) and fr.depth_m.dtype == np.float32
    assert np.abs(fr.depth_m - 3.0).max() < 0.01
    assert fr.rgb.dtype == np.uint8 and fr.rgb.shape == (360, 640, 3)
    assert fr.instance_id.dtype == np.int32 and (fr.instance_id == 0).all()


def test_depth_is_z_depth_for_oblique_wall_and_yaw(camera_cls: type) -> None:
    """Yawed 90 degrees towards a wall at y = 2.5 m, z-depth is 2.5 m everywhere; rotated by 30 degrees
    the centre pixel reads the distance along the optical axis, 2.5 / cos(30 deg)."""
    scene = _scene([((-20, 2.5, -20), (20, 2.7, 20), 0)])
    cam = camera_cls(scene, CAM, threads=1)
    fr = cam.render(Pose(0.0, 0.0, 1.0, yaw_rad=math.pi / 2))
    assert np.abs(fr.depth_m - 2.5).max() < 0.01
    fr = cam.render(Pose(0.0, 0.0, 1.0, yaw_rad=math.pi / 2 + math.radians(30)))
    c = fr.depth_m[179:181, 319:321].mean()
    assert c == pytest.approx(2.5 / math.cos(math.radians(30)), abs=0.01)


def test_fov_edges_where_the_pinhole_model_puts_them(camera_cls: type) -> None:
    """A wall edge placed at the ray between pixel columns 100 and 101 (rows 60/61) splits the image
    exactly there; an edge just inside the image border is seen only by the outermost column, one
    just outside it by none (HFOV 42 deg, f = W / (2 tan 21 deg), principal point at the centre)."""
    f = CAM.focal_px
    cx, cy = (CAM.width_px - 1) / 2, (CAM.height_px - 1) / 2
    x = 3.0
    y_edge = x * (cx - 100.5) / f  # u grows right = world -y at yaw 0
    z_edge = 1.0 + x * (cy - 60.5) / f  # v grows down
    scene = _scene([((x, y_edge, -20.0), (x + 1e-4, 20.0, 20.0), 0)])
    fr = camera_cls(scene, CAM, threads=1).render(Pose(0.0, 0.0, 1.0))
    assert (fr.depth_m[:, :101] > 0).all() and (fr.depth_m[:, 101:] == 0).all()
    scene = _scene([((x, -20.0, z_edge), (x + 1e-4, 20.0, 20.0), 0)])
    fr = camera_cls(scene, CAM, threads=1).render(Pose(0.0, 0.0, 1.0))
    assert (fr.depth_m[:61] > 0).all() and (fr.depth_m[61:] == 0).all()
    half = math.radians(CAM.hfov_deg) / 2
    col0 = math.atan(cx / f)  # angle of the outermost column's centre ray
    for ang, n_cols in ((0.5 * (col0 + math.atan((cx - 1) / f)), 1), (0.5 * (col0 + half), 0)):
        scene = _scene([((x, x * math.tan(ang), -20.0), (x + 1e-4, 20.0, 20.0), 0)])
        fr = camera_cls(scene, CAM, threads=1).render(Pose(0.0, 0.0, 1.0))
        assert int((fr.depth_m[180] > 0).sum()) == n_cols


def test_pitch_down_sees_floor_at_height(camera_cls: type) -> None:
    """Pitched -90 degrees at 1.3 m above a floor, the centre pixel reads 1.3 m; pitch +30 deg moves
    the camera sees no floor at all."""
    floor = ((-20, -20, -0.1), (20, 20, 0.0), 0)
    cam = camera_cls(_scene([floor]), CAM, threads=1)
    fr = cam.render(Pose(0.0, 0.0, 1.3, cam_pitch_rad=-math.pi / 2))
    assert fr.depth_m[179:181, 319:321].mean() == pytest.approx(1.3, abs=0.01)
    fr_level = cam.render(Pose(0.0, 0.0, 1.3))
    assert (fr_level.depth_m[:180] == 0).all()  # level camera: upper half sees no floor
    fr_up = cam.render(Pose(0.0, 0.0, 1.3, cam_pitch_rad=math.radians(30)))
    assert (fr_up.depth_m == 0).all()  # 30 deg up > half the vertical FOV: no floor at all


def test_validity_range_and_instance_ids(camera_cls: type) -> None:
    """Hits nearer than depth_min or beyond depth_max read 0; the instance image names the box hit."""
    near = camera_cls(_scene([_wall_x(0.3)]), CAM, threads=1).render(Pose(0, 0, 0))
    far = camera_cls(_scene([_wall_x(6.0)]), CAM, threads=1).render(Pose(0, 0, 0))
    assert (near.depth_m == 0).all() and (far.depth_m == 0).all()
    scene = _scene([_wall_x(4.0), ((2.0, -0.3, -0.3), (2.5, 0.3, 0.3), 5)])
    fr = camera_cls(scene, CAM, threads=2).render(Pose(0.0, 0.0, 0.0))
    assert fr.instance_id[180, 320] == 5 and fr.depth_m[180, 320] == pytest.approx(2.0, abs=0.01)
    assert fr.instance_id[5, 5] == 0 and fr.depth_m[5, 5] == pytest.approx(4.0, abs=0.01)
    assert fr.rgb[180, 320, 0] > fr.rgb[180, 320, 2]  # the red box is red


def test_threads_do_not_change_the_image_and_noise_is_seeded(camera_cls: type) -> None:
    """1 and 3 threads give identical frames; seeded noise is reproducible, changes depth, keeps validity."""
    scene = _scene([_wall_x(3.0), ((2.0, -0.3, -0.3), (2.5, 0.3, 0.3), 1)])
    a = camera_cls(scene, CAM, threads=1).render(Pose(0, 0, 0, 0.1))
    b = camera_cls(scene, CAM, threads=3).render(Pose(0, 0, 0, 0.1))
    assert np.array_equal(a.depth_m, b.depth_m) and np.array_equal(a.rgb, b.rgb)
    assert np.array_equal(a.instance_id, b.instance_id)
    noise = CameraNoiseConfig(enabled=True, sigma_m_per_m2=0.01, dropout=0.1)
    n1 = camera_cls(scene, CAM, noise, np.random.default_rng(4), threads=1).render(Pose(0, 0, 0, 0.1))
    n2 = camera_cls(scene, CAM, noise, np.random.default_rng(4), threads=1).render(Pose(0, 0, 0, 0.1))
    assert np.array_equal(n1.depth_m, n2.depth_m)
    assert not np.array_equal(n1.depth_m, a.depth_m)
    dropped = float(((n1.depth_m == 0) & (a.depth_m > 0)).mean())
    assert 0.05 < dropped < 0.15
    assert np.abs(n1.depth_m - a.depth_m)[n1.depth_m > 0].max() < 0.5


def test_empty_scene_renders_nothing(camera_cls: type) -> None:
    """A scene without triangles gives an all-invalid frame, no exception."""
    empty = Scene(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), [], [], (0, 0), None, [])
    fr = camera_cls(empty, CAM, threads=1).render(Pose(0, 0, 1))
    assert (fr.depth_m == 0).all() and (fr.instance_id == 0).all()
