"""Simulated-world speed: rendering (360x640 rgb + depth + ids), backend agreement, house generation, collider.

``render_fps``: frames per second (wall clock) of the default camera backend (``camera.backend`` of
the default SITL config: the raster camera where a headless GL context can be made, else the raycast;
threads: the default, every core for llvmpipe) rendering the default house from poses spread over its
rooms, rgb + depth + instance ids, one process; ``render_cpu_ms_per_frame`` is the CPU time of all
its threads per frame. ``render_fps_raycast`` / ``render_cpu_ms_per_frame_raycast``: the same for
the Embree raycast camera (threads: the machine's cores up to 4), ``render_fps_raycast_1thread`` with
one thread. ``render_backend_agreement``: over poses in houses 7, 101 and 202 (through doors, near
walls, pitch and roll; ``sitl.world.camera_check``), the lower of two fractions: pixels valid in both
whose depths agree within 1 cm, and pixels with identical instance ids (``_depth``, ``_ids`` and
``_rgb`` give each); 1.0 = every pixel; NaN if no GL context can be made.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.config import SitlConfig
from sitl.scene.generate import default_house, generate_house
from sitl.scene.model import Scene
from sitl.world.camera import RaycastCamera, make_camera
from sitl.world.camera_check import Agreement, agreement_poses, compare_frames
from sitl.world.collision import VoxelCollider
from sitl.world.lockstep import World, start_poses

THREADS_USED: dict[str, int] = {
    "render_fps": os.cpu_count() or 1,
    "render_fps_raycast": min(4, os.cpu_count() or 1),
    "render_fps_raycast_1thread": 1,
}


def _poses(scene: Scene, n: int) -> list[Pose]:
    out = []
    for k in range(n):
        room = scene.rooms[k % len(scene.rooms)]
        cx, cy = room.center_xy
        out.append(Pose(cx, cy, 1.3, 2 * math.pi * k / 7.0, cam_pitch_rad=-0.2 * (k % 3)))
    return out


def _fps(cam: object, poses: list[Pose]) -> tuple[float, float]:
    """(frames/s wall clock, CPU ms of all threads per frame) over ``poses`` after one warm-up frame."""
    cam.render(poses[0])  # type: ignore[attr-defined]
    t0 = time.perf_counter()
    c0 = time.process_time()
    for p in poses:
        cam.render(p)  # type: ignore[attr-defined]
    wall = time.perf_counter() - t0
    return len(poses) / wall, 1000.0 * (time.process_time() - c0) / len(poses)


def agreement(poses_per_house: int) -> Agreement:
    """Raster vs raycast pixel agreement over ``poses_per_house`` poses in each of houses 7, 101, 202."""
    from sitl.world.raster import RasterCamera

    total = Agreement()
    for seed in (7, 101, 202):
        scene = generate_house(seed)
        ray = RaycastCamera(scene, CameraConfig())
        ras = RasterCamera(scene, CameraConfig())
        for pose in agreement_poses(scene, poses_per_house, np.random.default_rng(seed)):
            total = total + compare_frames(ray.render(pose), ras.render(pose))
        ray.close()
    return total


def run(quick: bool) -> dict[str, float]:
    """Measure; ``quick`` does fewer repetitions."""
    from sitl.world.raster import gl_unavailable_reason

    scene = default_house()
    cfg = SitlConfig()
    poses = _poses(scene, 20 if quick else 120)
    cam = make_camera(scene, cfg.camera, backend=cfg.camera.backend, threads=cfg.render_threads or None)
    THREADS_USED["render_fps"] = cam.threads
    fps, cpu_ms = _fps(cam, poses)
    cam.close()
    ray = RaycastCamera(scene, CameraConfig())
    THREADS_USED["render_fps_raycast"] = ray.threads
    fps_ray, cpu_ms_ray = _fps(ray, poses[: 20 if quick else 60])
    ray.close()
    fps1, _ = _fps(RaycastCamera(scene, CameraConfig(), threads=1), poses[:20])
    if gl_unavailable_reason() is None:
        ag = agreement(4 if quick else 24)
        agree = {
            "render_backend_agreement": min(ag.depth_frac, ag.ids_frac),
            "render_backend_agreement_depth": ag.depth_frac,
            "render_backend_agreement_ids": ag.ids_frac,
            "render_backend_agreement_rgb": ag.rgb_frac,
        }
    else:
        agree = {k: math.nan for k in ("render_backend_agreement", "render_backend_agreement_depth")}
    seeds = range(3 if quick else 10)
    t0 = time.perf_counter()
    for s in seeds:
        generate_house(100 + s)
    gen_s = (time.perf_counter() - t0) / len(seeds)
    t0 = time.perf_counter()
    collider = VoxelCollider(scene)
    build_s = time.perf_counter() - t0
    world = World(scene, cfg, start_poses(scene, 8, z_m=1.2), np.random.default_rng(0), collider=collider)
    rng = np.random.default_rng(0)
    ticks = 20 if quick else 80
    t0 = time.perf_counter()
    for _ in range(ticks):
        for i in range(1, 9):
            a = rng.uniform(-math.pi, math.pi)
            world.vehicle(i).command(math.cos(a), math.sin(a), 0.0, 0.5)
        world.step(0.25)
    steps = ticks * 8 / (time.perf_counter() - t0)
    world.close()
    return {
        "render_fps": fps,
        "render_fps_raycast": fps_ray,
        "render_fps_raycast_1thread": fps1,
        # CPU time of all threads per frame: on a shared machine this shows what the frame costs
        # when the cores are free (wall-clock fps there ~ cores * 1000 / render_cpu_ms_per_frame)
        "render_cpu_ms_per_frame": cpu_ms,
        "render_cpu_ms_per_frame_raycast": cpu_ms_ray,
        **agree,
        "scene_generate_s": gen_s,
        "collider_build_s": build_s,
        "vehicle_steps_per_s": steps,
    }
