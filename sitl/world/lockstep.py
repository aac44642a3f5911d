"""N vehicles in one scene on a lockstep clock, one shared camera and collider.

Vehicle ids are 1-based (they equal the MAVLink system ids). ``step(dt_s)`` advances every vehicle
by the same time; ``render(i)`` renders vehicle i's camera from its current ground-truth pose.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from companion.core.types import Pose
from sitl.config import SitlConfig
from sitl.scene.model import Scene
from sitl.world.camera import Camera, Frame, make_camera
from sitl.world.collision import VoxelCollider
from sitl.world.vehicle import Collider, Multirotor, VehicleState

__all__ = ["World", "start_poses"]

logger = logging.getLogger(__name__)


def start_poses(
    scene: Scene, n: int, spacing_m: float = 0.6, z_m: float = 0.0, yaw_rad: float = 0.0
) -> list[Pose]:
    """``n`` start poses on a square lattice of ``spacing_m`` centred on the scene's start area
    (the generator keeps a furniture-free square there)."""
    if n < 1:
        raise ValueError("need at least one vehicle")
    side = math.ceil(math.sqrt(n))
    off = (side - 1) / 2.0
    out = []
    for k in range(n):
        r, c = divmod(k, side)
        out.append(
            Pose(
                scene.start_xy[0] + (c - off) * spacing_m,
                scene.start_xy[1] + (r - off) * spacing_m,
                z_m,
                yaw_rad,
            )
        )
    return out


class World:
    """The simulated world: ``scene``, vehicles starting at ``starts`` (z = 0 means on the floor).

    ``collider`` and ``camera`` may be passed in to share them between worlds of the same scene
    (both take a moment to build); by default they are built here from ``cfg`` (the camera of
    ``cfg.camera.backend``, see :func:`sitl.world.camera.make_camera`). Every vehicle renders through the
    one camera, so the scene's geometry (Embree BVH or GL vertex buffers) is held once.
    """

    def __init__(
        self,
        scene: Scene,
        cfg: SitlConfig,
        starts: list[Pose],
        rng: np.random.Generator,
        collider: Collider | None = None,
        camera: Camera | None = None,
    ) -> None:
        if not starts:
            raise ValueError("a world needs at least one start pose")
        self.scene = scene
        self.cfg = cfg
        self.rng = rng
        self.collider: Collider = (
            collider if collider is not None else VoxelCollider(scene, cfg.vehicle.collision_voxel_m)
        )
        self.camera: Camera = (
            camera
            if camera is not None
            else make_camera(
                scene,
                cfg.camera,
                cfg.camera_noise,
                rng,
                backend=cfg.camera.backend,
                threads=cfg.render_threads or None,
            )
        )
        self._vehicles = [
            Multirotor(
                cfg.vehicle,
                self.collider,
                VehicleState(p.x_m, p.y_m, p.z_m, yaw_rad=p.yaw_rad, cam_pitch_rad=p.cam_pitch_rad),
            )
            for p in starts
        ]
        self._time_s = 0.0
        self._pending: dict[int, tuple[Pose, Any]] = {}

    @property
    def n_vehicles(self) -> int:
        return len(self._vehicles)

    @property
    def time_s(self) -> float:
        """Simulated time since the start, s."""
        return self._time_s

    def _index(self, i: int) -> int:
        if not 1 <= int(i) <= len(self._vehicles):
            raise IndexError(f"vehicle id {i} out of range 1..{len(self._vehicles)}")
        return int(i) - 1

    def vehicle(self, i: int) -> Multirotor:
        """Vehicle i (1-based)."""
        return self._vehicles[self._index(i)]

    def pose(self, i: int) -> Pose:
        """Ground-truth pose of vehicle i (level attitude: the model has no roll/pitch)."""
        s = self.vehicle(i).state
        return Pose(s.x_m, s.y_m, s.z_m, s.yaw_rad, 0.0, 0.0, s.cam_pitch_rad)

    def render(self, i: int) -> Frame:
        """Camera frame of vehicle i at its current pose (the prefetched one if it is of this pose)."""
        pose = self.pose(i)
        hit = self._pending.pop(self._index(i) + 1, None)
        if hit is not None:
            if hit[0] == pose:
                return self.camera.render_end(hit[1])  # type: ignore[attr-defined]
            self.camera.discard(hit[1])  # type: ignore[attr-defined]
        return self.camera.render(pose)

    def prefetch(self, ids: Iterable[int]) -> None:
        """Start rendering vehicles ``ids``' frames at their current poses, where the camera can work
        in the background (the raster camera: llvmpipe's threads or the GPU draw while the caller
        goes on); :meth:`render` then collects them. Frames are the same as without it (noise is
        drawn when a frame is collected, in collection order); a prefetched frame whose vehicle
        moved first (a step) is dropped. No-op for the raycast camera."""
        begin = getattr(self.camera, "render_begin", None)
        if begin is None:
            return
        self._drop_pending()
        for i in ids:
            pose = self.pose(i)
            self._pending[self._index(i) + 1] = (pose, begin(pose))

    def _drop_pending(self) -> None:
        for _, pending in self._pending.values():
            self.camera.discard(pending)  # type: ignore[attr-defined]
        self._pending.clear()

    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds (lockstep) and the clock with them;
        ValueError for a non-positive or non-finite step."""
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"world step must be a positive number of seconds, got {dt_s!r}")
        self._drop_pending()
        for v in self._vehicles:
            v.step(dt_s)
        self._time_s += dt_s

    def collisions(self) -> list[int]:
        """Collision counts per vehicle (index 0 = vehicle 1)."""
        return [v.state.collisions for v in self._vehicles]

    def close(self) -> None:
        """Release the camera's worker threads (a raster camera's GL context stays with the process)."""
        self._drop_pending()
        self.camera.close()
