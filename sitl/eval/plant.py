"""The evaluation's :class:`~companion.mission.Plant`: one vehicle of the lockstep world.

``frame()`` renders the vehicle's camera at its true pose, registers the frame's ground truth
(instance ids, depth) with the drone's detector adapter under the current tick (the frame id), and
returns it with the pose the Agent sees: the true pose, or with odometry faults the drifting
odometry pose (:class:`~sitl.eval.faults.OdometryError`, advanced once per frame). ``command``
turns a velocity commanded in that frame back into the true one before the vehicle gets it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.core.types import Pose, VelocityCommand
from sitl.eval.backends import FrameDetector
from sitl.eval.faults import OdometryError

__all__ = ["LockstepClock", "LockstepFrame", "LockstepPlant"]


@dataclass
class LockstepClock:
    """The episode's tick, shared by the plants of one world (the frame ids of the tick's renders)."""

    tick: int = 0


@dataclass(frozen=True, slots=True)
class LockstepFrame:
    """A rendered frame: rgb uint8 (H, W, 3), depth float32 (H, W) m, the tick as id, the Agent's pose."""

    rgb: np.ndarray
    depth_m: np.ndarray
    frame_id: int
    pose: Pose


class LockstepPlant:
    """Vehicle ``vehicle_id`` of ``world`` (``render``/``pose``/``vehicle``/``time_s``) as a Plant."""

    def __init__(
        self,
        world: Any,
        vehicle_id: int,
        detector: FrameDetector,
        clock: LockstepClock,
        odometry: OdometryError | None = None,
    ) -> None:
        self.world = world
        self.id = int(vehicle_id)
        self.detector = detector
        self.clock = clock
        self.odometry = odometry
        self._seen: Pose | None = None

    def pose(self) -> Pose:
        """The pose the Agent sees: the last odometry pose with odometry faults, else the true pose."""
        if self.odometry is not None and self._seen is not None:
            return self._seen
        return self.world.pose(self.id)

    def frame(self, timeout_s: float = 0.0) -> LockstepFrame:
        """Render now (lockstep: never waits, ``timeout_s`` is unused) and register the ground truth."""
        frame = self.world.render(self.id)
        tick = self.clock.tick
        self.detector.put(tick, frame.instance_id, frame.depth_m)
        pose = self.world.pose(self.id)
        if self.odometry is not None:  # the Agent flies on its odometry, the world on the truth
            pose = self.odometry.observe(pose, float(self.world.time_s))
            self._seen = pose
        return LockstepFrame(frame.rgb, frame.depth_m, tick, pose)

    def command(self, velocity: VelocityCommand) -> None:
        """Velocity setpoint, horizontal part turned from the odometry frame into the true one."""
        vx, vy = velocity.vx_m_s, velocity.vy_m_s
        if self.odometry is not None:
            vx, vy = self.odometry.to_true_velocity(vx, vy)
        self.world.vehicle(self.id).command(vx, vy, velocity.vz_m_s, velocity.yaw_rate_rad_s)

    @property
    def fixed_camera_pitch_rad(self) -> float | None:
        """The emulated vehicles all have a gimbal: None."""
        return None

    def gimbal(self, pitch_rad: float) -> None:
        """Camera pitch, rad."""
        self.world.vehicle(self.id).set_gimbal_pitch(pitch_rad)

    def hover(self) -> None:
        """Zero velocity and yaw rate (the gimbal stays)."""
        self.world.vehicle(self.id).command(0.0, 0.0, 0.0, 0.0)

    def land(self) -> None:
        """The lockstep world has no landing sequence: the vehicle holds where it is (as :meth:`hover`)."""
        self.hover()
