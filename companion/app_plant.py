"""The drone process's :class:`~companion.mission.Plant`: a MAVLink autopilot and a camera source.

The pose is the autopilot's (local ENU, m, rad); frames come from the camera source, each one
attached to the detector adapter before the Agent's tick (so a detection asked during that tick
carries that frame's meta, :class:`~companion.link.camera.FrameMetaDetector`). Velocity setpoints
go to the autopilot at once, the gimbal pitch only when it changes (the link's rule).
"""

from __future__ import annotations

from typing import Protocol

from companion.core.types import Pose, VelocityCommand
from companion.link.camera import CameraFrame, CameraSource
from companion.link.mavlink import AutopilotLink
from companion.link.mavlink_flight import FlightController

__all__ = ["FrameTap", "MavlinkPlant"]


class FrameTap(Protocol):
    """A detector adapter that wants each frame before the Agent's tick."""

    def attach(self, frame: CameraFrame) -> None: ...


class MavlinkPlant:
    """``link`` + ``camera`` (+ the detector adapter to ``attach`` frames to) as a Plant."""

    def __init__(
        self,
        link: AutopilotLink,
        camera: CameraSource,
        flight: FlightController,
        detector: FrameTap | None = None,
    ) -> None:
        self.link = link
        self.camera = camera
        self.flight = flight
        self.detector = detector

    def pose(self) -> Pose | None:
        """The autopilot's latest pose (None before the first position)."""
        return self.link.state().pose

    def frame(self, timeout_s: float) -> CameraFrame | None:
        """The newest camera frame within ``timeout_s`` s, attached to the detector adapter."""
        frame = self.camera.latest(timeout_s=timeout_s)
        if frame is not None and self.detector is not None:
            self.detector.attach(frame)
        return frame

    def command(self, velocity: VelocityCommand) -> None:
        """One velocity setpoint (sent only while the companion is commanding)."""
        self.link.set_velocity(velocity)

    def gimbal(self, pitch_rad: float) -> None:
        """Camera pitch, sent when it changed (nothing once the camera is known fixed)."""
        self.link.set_camera_pitch(pitch_rad)

    @property
    def fixed_camera_pitch_rad(self) -> float | None:
        """The camera's fixed pitch (rad, positive up) once the vehicle has shown it has no gimbal
        (its gimbal command refused or unanswered); None while a gimbal may be there. An agent
        that plans camera pitch reads this to fly a pitch policy by altitude instead."""
        return self.link.fixed_camera_pitch_rad

    def hover(self) -> None:
        """Zero-velocity setpoint."""
        self.link.hover()

    def land(self) -> None:
        """The flavour's land sequence, waiting for touchdown."""
        self.flight.land()
