"""Test doubles of the Agent contract (companion.mission.AgentLike) shared by the app tests:
the observation and command records and a base agent that cannot plan home and keeps no maps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.core.types import Pose, VelocityCommand

__all__ = ["AgentDouble", "Cmd", "Obs"]


@dataclass
class Obs:
    """companion.agent.Observation's fields."""

    rgb: np.ndarray
    depth_m: np.ndarray
    pose: Pose
    tick: int
    time_s: float
    frame_id: int = -1


@dataclass
class Cmd:
    """companion.agent.AgentCommand's fields the app reads."""

    velocity: VelocityCommand
    stop: bool = False
    phase: str = "explore"
    goal_xy: tuple[float, float] | None = None
    mode: str = "scripted"
    object_xy: tuple[float, float] | None = None


class AgentDouble:
    """The parts of AgentLike a scripted test agent does not need: no way home, no maps, empty snapshot."""

    def return_to(self, xy_m: tuple[float, float]) -> bool:
        return False

    def map_layers(self) -> dict[str, np.ndarray]:
        return {}

    def snapshot(self) -> dict[str, Any]:
        return {}
