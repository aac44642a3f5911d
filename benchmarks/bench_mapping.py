"""Map update speed: one 360x640 depth frame into the 480x480x18 map plus the value-map update.

Frames are rendered analytically (tests/unit/projection_scenes.py: a furnished 6 x 5 m room)
from poses that cover the altitude phases and camera pitches, before timing starts. One update =
``project_depth`` + ``SemanticMap.integrate`` + ``ValueMap.update_window``, single thread.
``map_update_ms_*`` are wall-clock; ``map_update_cpu_ms_*`` count this thread's CPU time only, so
on a shared machine they show the work without the time spent descheduled.
"""

from __future__ import annotations

import math
import time

import numpy as np

from companion.config import CameraConfig, MapConfig, ValueMapConfig
from companion.core.grid import GridGeometry
from companion.core.projection import project_depth
from companion.core.semantic_map import SemanticMap
from companion.core.types import Pose
from companion.core.value_map import ValueMap
from tests.unit.projection_scenes import render_depth, room_boxes

THREADS_USED = {"map_update": 1}


def _frames(cam: CameraConfig) -> list[tuple[np.ndarray, Pose]]:
    boxes = room_boxes()
    out = []
    phases = [(3.0, -30.0), (2.0, -30.0), (1.5, 0.0), (1.31, 0.0), (2.0, -60.0), (3.0, -90.0)]
    for i, (h, p) in enumerate(phases):
        for yaw_deg in (0.0, 50.0, 140.0, 230.0):
            pose = Pose(
                -0.7 + 0.2 * i, 0.3 - 0.1 * i, h, yaw_rad=math.radians(yaw_deg), cam_pitch_rad=math.radians(p)
            )
            out.append((render_depth(boxes, pose, cam), pose))
    return out


def run(quick: bool = False) -> dict[str, float]:
    cam, mcfg, vcfg = CameraConfig(), MapConfig(), ValueMapConfig()
    geom = GridGeometry(mcfg.width_cells, mcfg.cell_m)
    smap = SemanticMap(mcfg, geom)
    vmap = ValueMap(vcfg, mcfg.width_cells)
    frames = _frames(cam)
    reps = 3 if quick else 25
    total, proj, cpu = [], [], []
    for rep in range(reps + 1):
        for depth, pose in frames:
            c0 = time.thread_time()
            t0 = time.perf_counter()
            obs = project_depth(depth, pose, cam, mcfg, geom, vcfg)
            t1 = time.perf_counter()
            smap.integrate(obs)
            vmap.update_window(obs.window, obs.conf_win, 0.2, in_view=obs.explored_win)
            t2 = time.perf_counter()
            c2 = time.thread_time()
            if rep:
                cpu.append((c2 - c0) * 1e3)  # the first pass warms caches
                total.append((t2 - t0) * 1e3)
                proj.append((t1 - t0) * 1e3)
    return {
        "map_update_ms_p50": float(np.percentile(total, 50)),
        "map_update_ms_p99": float(np.percentile(total, 99)),
        "map_project_ms_p50": float(np.percentile(proj, 50)),
        "map_update_cpu_ms_p50": float(np.percentile(cpu, 50)),
        "map_update_cpu_ms_p99": float(np.percentile(cpu, 99)),
    }


if __name__ == "__main__":
    print(run())
