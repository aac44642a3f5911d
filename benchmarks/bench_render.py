"""Simulated-world speed: raycast rendering (360x640 rgb + depth + ids), house generation, collider.

``render_fps``: frames per second (wall clock) of one RaycastCamera (threads: the camera's default,
the machine's cores up to 4) rendering the default house from poses spread over its rooms, rgb +
depth + instance ids; ``render_cpu_ms_per_frame`` is the CPU time of all its threads per frame.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.camera import RaycastCamera
from sitl.collision import VoxelCollider
from sitl.config import SitlConfig
from sitl.scene.generate import default_house, generate_house
from sitl.scene.model import Scene
from sitl.world import World, start_poses

THREADS_USED: dict[str, int] = {"render": min(4, os.cpu_count() or 1)}


def _poses(scene: Scene, n: int) -> list[Pose]:
    out = []
    for k in range(n):
        room = scene.rooms[k % len(scene.rooms)]
        cx, cy = room.center_xy
        out.append(Pose(cx, cy, 1.3, 2 * math.pi * k / 7.0, cam_pitch_rad=-0.2 * (k % 3)))
    return out


def run(quick: bool) -> dict[str, float]:
    """Measure; ``quick`` does fewer repetitions."""
    scene = default_house()
    cam = RaycastCamera(scene, CameraConfig())
    THREADS_USED["render"] = cam.threads
    poses = _poses(scene, 20 if quick else 120)
    cam.render(poses[0])
    t0 = time.perf_counter()
    c0 = time.process_time()
    for p in poses:
        cam.render(p)
    fps = len(poses) / (time.perf_counter() - t0)
    cpu_ms = 1000.0 * (time.process_time() - c0) / len(poses)
    cam.close()
    cam1 = RaycastCamera(scene, CameraConfig(), threads=1)
    cam1.render(poses[0])
    t0 = time.perf_counter()
    for p in poses[:20]:
        cam1.render(p)
    fps1 = 20 / (time.perf_counter() - t0)
    seeds = range(3 if quick else 10)
    t0 = time.perf_counter()
    for s in seeds:
        generate_house(100 + s)
    gen_s = (time.perf_counter() - t0) / len(seeds)
    t0 = time.perf_counter()
    collider = VoxelCollider(scene)
    build_s = time.perf_counter() - t0
    cfg = SitlConfig()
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
        "render_fps_1thread": fps1,
        # CPU time of all threads per frame: on a shared machine this shows what the frame costs
        # when the cores are free (wall-clock fps there ~ cores * 1000 / render_cpu_ms_per_frame)
        "render_cpu_ms_per_frame": cpu_ms,
        "scene_generate_s": gen_s,
        "collider_build_s": build_s,
        "vehicle_steps_per_s": steps,
    }
