"""An empty world for the SITL: N multirotors over a bare floor, no scene geometry and no camera.

``goalswarm sitl --scene none`` flies this: the autopilot protocol, dynamics and fence without
meshes, for MAVLink client tests and flight-stack work where no images are needed. It offers the
part of :class:`sitl.world.lockstep.World`'s interface the SITL runner uses (``n_vehicles``, ``vehicle(i)``,
``pose(i)``, ``step(dt_s)``, ``time_s``).
"""

from __future__ import annotations

from companion.core.types import Pose
from sitl.config import VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState

__all__ = ["OpenWorld"]


class OpenWorld:
    """Vehicles at ``starts`` (ENU, z ignored: they start on the floor), no collisions but the floor."""

    def __init__(self, cfg: VehicleConfig, starts: list[Pose]) -> None:
        self._vehicles = [
            Multirotor(cfg, None, VehicleState(x_m=p.x_m, y_m=p.y_m, z_m=0.0, yaw_rad=p.yaw_rad))
            for p in starts
        ]
        self.time_s = 0.0

    @property
    def n_vehicles(self) -> int:
        """Number of vehicles."""
        return len(self._vehicles)

    def vehicle(self, i: int) -> Multirotor:
        """Vehicle ``i`` (1-based)."""
        return self._vehicles[i - 1]

    def pose(self, i: int) -> Pose:
        """Pose of vehicle ``i`` (ENU)."""
        s = self._vehicles[i - 1].state
        return Pose(s.x_m, s.y_m, s.z_m, s.yaw_rad, cam_pitch_rad=s.cam_pitch_rad)

    def step(self, dt_s: float) -> None:
        """Advance every vehicle by ``dt_s`` seconds."""
        for v in self._vehicles:
            v.step(dt_s)
        self.time_s += dt_s
