"""Raster camera (OpenGL, headless EGL) against the raycast: pixel agreement over houses, determinism,
rendering from other threads and spawned processes, and the fallback to the raycast without GL.

The GL tests skip where no headless GL context can be made, except in CI (``CI`` set), where they fail.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import sys
import threading

import numpy as np
import pytest

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.config import CameraNoiseConfig, SitlConfig
from sitl.scene.generate import default_house, generate_house
from sitl.world import camera as camera_mod
from sitl.world import raster
from sitl.world.camera import RaycastCamera, make_camera
from sitl.world.camera_check import Agreement, agreement_poses, compare_frames
from sitl.world.collision import VoxelCollider
from sitl.world.lockstep import World, start_poses

CAM = CameraConfig()


@pytest.fixture(scope="module", autouse=True)
def _need_gl() -> None:
    reason = raster.gl_unavailable_reason()
    if reason is not None:
        if os.environ.get("CI"):
            pytest.fail(f"CI must be able to rasterize: {reason}")
        pytest.skip(reason)


def test_raster_agrees_with_raycast_over_three_houses() -> None:
    """24 poses in houses 7, 101 and 202 (through doors, in door gaps, 20-30 cm from walls, straight
    down and up, pitch and roll): depth within 1 cm on >= 99.5 % of the pixels valid in both, and ids,
    colours and validity identical on >= 99.5 % of all pixels, for every pose and in total."""
    total = Agreement()
    for seed in (7, 101, 202):
        scene = generate_house(seed)
        ray = RaycastCamera(scene, CAM, threads=2)
        ras = raster.RasterCamera(scene, CAM)
        poses = agreement_poses(scene, 8, np.random.default_rng(seed))
        assert any(abs(p.roll_rad) > 0.1 for p in poses) and any(abs(p.pitch_rad) > 0.1 for p in poses)
        for pose in poses:
            a, b = ray.render(pose), ras.render(pose)
            assert b.rgb.shape == a.rgb.shape and b.rgb.dtype == np.uint8
            assert b.depth_m.dtype == np.float32 and b.instance_id.dtype == np.int32
            assert b.pose == a.pose
            ag = compare_frames(a, b, tol_m=0.01)
            assert ag.depth_frac >= 0.995 and ag.ids_frac >= 0.995, (seed, pose, ag)
            assert ag.rgb_frac >= 0.995 and ag.validity_frac >= 0.995, (seed, pose, ag)
            total = total + ag
        ray.close()
    assert total.both_valid > 0.3 * total.pixels  # the poses do see valid depth
    assert total.depth_frac >= 0.995 and total.ids_frac >= 0.995 and total.rgb_frac >= 0.995


def test_same_pose_same_bytes() -> None:
    """A pose rendered again (after other poses, and by a second camera of the scene) gives the same bytes;
    seeded noise is the same on both backends' frames."""
    scene = default_house()
    cam = raster.RasterCamera(scene, CAM)
    pose = Pose(*scene.rooms[0].center_xy, 1.2, 0.7, 0.1, -0.2, -0.3)
    first = cam.render(pose)
    cam.render(Pose(*scene.rooms[1].center_xy, 1.5, 2.0))
    again = cam.render(pose)
    other = raster.RasterCamera(scene, CAM).render(pose)
    for fr in (again, other):
        assert fr.rgb.tobytes() == first.rgb.tobytes()
        assert fr.depth_m.tobytes() == first.depth_m.tobytes()
        assert fr.instance_id.tobytes() == first.instance_id.tobytes()
    noise = CameraNoiseConfig(enabled=True, sigma_m_per_m2=0.01, dropout=0.05)
    n1 = raster.RasterCamera(scene, CAM, noise, np.random.default_rng(3)).render(pose)
    n2 = raster.RasterCamera(scene, CAM, noise, np.random.default_rng(3)).render(pose)
    assert n1.depth_m.tobytes() == n2.depth_m.tobytes() and not np.array_equal(n1.depth_m, first.depth_m)


def test_renders_from_another_thread() -> None:
    """The real-time SITL renders on its camera thread: same frame as on the thread that made the camera."""
    scene = default_house()
    cam = raster.RasterCamera(scene, CAM)
    pose = Pose(*scene.rooms[0].center_xy, 1.3, 0.4)
    here = cam.render(pose)
    out: dict[str, object] = {}
    th = threading.Thread(target=lambda: out.update(fr=cam.render(pose)))
    th.start()
    th.join(timeout=60)
    assert np.array_equal(out["fr"].depth_m, here.depth_m)  # type: ignore[attr-defined]


def _spawned_render(q: mp.Queue) -> None:
    scene = default_house()
    cam = make_camera(scene, CAM)
    fr = cam.render(Pose(*scene.rooms[0].center_xy, 1.3, 0.4))
    q.put((type(cam).__name__, fr.depth_m.tobytes()))


def test_spawned_worker_makes_its_own_context() -> None:
    """An eval worker (multiprocessing spawn) rasterizes in its own context, with the parent's result."""
    scene = default_house()
    here = raster.RasterCamera(scene, CAM).render(Pose(*scene.rooms[0].center_xy, 1.3, 0.4))
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_spawned_render, args=(q,))
    p.start()
    name, depth = q.get(timeout=120)
    p.join(timeout=30)
    assert name == "RasterCamera" and depth == here.depth_m.tobytes()


def test_without_gl_the_world_falls_back_to_raycast_with_one_warning(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    """No GL (a process without moderngl: its import fails): worlds get the raycast camera and the
    process logs exactly one warning line naming the reason; ``backend: raycast`` asks for the raycast
    without any warning."""
    monkeypatch.setitem(sys.modules, "moderngl", None)  # import moderngl -> ImportError
    monkeypatch.setitem(raster._STATE, "gl", None)  # a process that has made no context yet
    monkeypatch.setitem(raster._STATE, "pid", os.getpid())
    monkeypatch.setitem(raster._STATE, "failed", None)
    monkeypatch.setitem(camera_mod._FALLBACK_WARNED, "done", False)
    scene = default_house()
    collider = VoxelCollider(scene, 0.1)
    cfg = SitlConfig()
    assert cfg.camera.backend == "raster"
    with caplog.at_level(logging.WARNING):
        worlds = [
            World(scene, cfg, start_poses(scene, 2), np.random.default_rng(0), collider) for _ in range(2)
        ]
    assert all(isinstance(w.camera, RaycastCamera) for w in worlds)
    warnings = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "moderngl is not installed" in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()
    assert worlds[0].render(1).depth_m.shape == (CAM.height_px, CAM.width_px)
    for w in worlds:
        w.close()
    caplog.clear()
    cfg.camera.backend = "raycast"
    w = World(scene, cfg, start_poses(scene, 1), np.random.default_rng(0), collider)
    assert isinstance(w.camera, RaycastCamera) and not caplog.records
    w.close()


def test_world_uses_the_raster_by_default() -> None:
    """With GL, a world of the default config renders with the raster camera; a bad backend is refused."""
    scene = default_house()
    w = World(scene, SitlConfig(), start_poses(scene, 2), np.random.default_rng(0), VoxelCollider(scene, 0.1))
    assert isinstance(w.camera, raster.RasterCamera)
    assert w.render(2).instance_id.dtype == np.int32
    w.close()
    with pytest.raises(ValueError, match="backend"):
        make_camera(scene, CAM, backend="opengl")
    with pytest.raises(ValueError):
        SitlConfig.model_validate({"camera": {"backend": "opengl"}})


def test_background_is_cleared_between_frames() -> None:
    """Pixels that hit nothing read id 0, depth 0 and black, also right after a frame full of an object
    (the framebuffer is shared by every camera of the size, so a stale id would show here)."""
    from sitl.scene.mesh import MeshBuilder
    from sitl.scene.model import Instance, Scene

    mb = MeshBuilder()
    mb.add_box((2.0, -1.0, -1.0), (2.5, 1.0, 1.0), (200, 40, 40), 5)
    v, f, fi, fc = mb.arrays()
    inst = Instance(5, "chair", "red chair", (200, 40, 40), "wood", (2, -1, -1), (2.5, 1, 1), 0, len(f), "r")
    scene = Scene(v, f, fi, fc, [inst], [], (0.0, 0.0), None, ["chair"])
    cam = raster.RasterCamera(scene, CAM)
    full = cam.render(Pose(0.0, 0.0, 0.0))
    assert (full.instance_id[150:210, 280:360] == 5).all() and full.depth_m[180, 320] == pytest.approx(
        2.0, abs=0.01
    )
    away = cam.render(Pose(0.0, 0.0, 0.0, yaw_rad=np.pi))
    assert not away.instance_id.any() and not away.depth_m.any() and not away.rgb.any()


def test_prefetched_frames_equal_rendered_ones() -> None:
    """World.prefetch starts every vehicle's frame; render(i) then returns the same bytes as a plain
    render, seeded noise included (drawn in collection order); after a step a prefetched frame is
    dropped and the frame is of the new pose; the pool of framebuffers does not grow per frame."""
    scene = default_house()
    collider = VoxelCollider(scene, 0.1)
    cfg = SitlConfig.model_validate({"camera_noise": {"enabled": True, "dropout": 0.05}})
    starts = start_poses(scene, 3, z_m=1.2)
    plain = World(scene, cfg, starts, np.random.default_rng(5), collider)
    pre = World(scene, cfg, starts, np.random.default_rng(5), collider)
    for w in (plain, pre):
        for i in (1, 2, 3):
            w.vehicle(i).command(0.5, 0.2 * i, 0.0, 0.3)
    for _ in range(3):
        pre.prefetch([1, 2, 3])
        for i in (1, 2, 3):
            a, b = plain.render(i), pre.render(i)
            assert a.pose == b.pose and a.depth_m.tobytes() == b.depth_m.tobytes()
            assert a.rgb.tobytes() == b.rgb.tobytes() and a.instance_id.tobytes() == b.instance_id.tobytes()
        plain.step(0.25)
        pre.step(0.25)
    pre.prefetch([1, 2])
    pre.step(0.25)  # the vehicles move: the prefetched frames are stale
    plain.step(0.25)
    assert pre.render(1).depth_m.tobytes() == plain.render(1).depth_m.tobytes()
    gl = raster._gl()
    assert len(gl.free_targets[(CAM.width_px, CAM.height_px)]) <= 4
    plain.close()
    pre.close()
