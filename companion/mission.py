"""One mission step, shared by the drone process and the lockstep evaluation.

A :class:`Plant` is what an Agent flies: the vehicle and its camera, behind five calls (pose,
frame, command, gimbal, hover/land). The drone process flies a MAVLink autopilot and a camera
stream (:class:`companion.app_plant.MavlinkPlant`); the evaluation flies one vehicle of the
lockstep world (``sitl.eval.plant.LockstepPlant``). :func:`mission_step` is the tick both run, in
one fixed order (as dm_control's ``Environment.step`` calls its task's hooks in one order):

1. ``plant.frame()``: the newest camera frame (None: no frame this tick);
2. the pose the Agent sees: the frame's own pose, else ``plant.pose()`` (None: skip the tick);
3. ``agent.step(observation)``;
4. STOP (``cmd.stop`` or its velocity's ``stop``): ``plant.hover()``; otherwise
   ``plant.command(velocity)`` then ``plant.gimbal(velocity.cam_pitch_rad)``.

What only the evaluation does (scoring, coverage, termination) is its task object
(``sitl.eval.task``); what only the drone process does (pacing, link loss, pilot takeover, ground
station commands, the mission log) stays in :class:`companion.app.CompanionApp`. The Agent's
contract is :class:`AgentLike`: every call either loop makes on it is declared here.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from companion.core.types import Pose, VelocityCommand

__all__ = [
    "AgentCommandLike",
    "AgentLike",
    "FrameLike",
    "ObservationFactory",
    "Plant",
    "StepResult",
    "StepStatus",
    "mission_step",
]


class AgentCommandLike(Protocol):
    """What ``Agent.step`` returns (companion.agent.AgentCommand)."""

    velocity: VelocityCommand
    stop: bool
    phase: str
    mode: str
    goal_xy: tuple[float, float] | None
    object_xy: tuple[float, float] | None


class AgentLike(Protocol):
    """The Agent contract (docs/contracts.md): everything the mission loops call on an Agent."""

    def set_goal(self, prompt: str) -> None:
        """Start a subtask: search for ``prompt``."""
        ...

    def step(self, obs: Any) -> AgentCommandLike:
        """One tick: observation in, command out."""
        ...

    def snapshot(self) -> dict[str, Any]:
        """A JSON-able summary of the agent's state (mission log)."""
        ...

    def return_to(self, xy_m: tuple[float, float]) -> bool:
        """Abort: fly back to ``xy_m`` (and STOP there); False if this agent cannot plan a way back."""
        ...

    def use_fixed_camera(self, pitch_rad: float) -> None:
        """The vehicle has no gimbal: its camera stays at ``pitch_rad`` (called only then)."""
        ...

    def map_layers(self) -> dict[str, np.ndarray]:
        """The agent's maps by name (``semantic_map`` uint8 (C, W, W), ``own_map``, ``value_mean``,
        ``value_var`` float32 (W, W)); those it does not keep are left out."""
        ...


class FrameLike(Protocol):
    """One camera frame: rgb uint8 (H, W, 3), depth float32 (H, W) m, its id, and its pose when known."""

    @property
    def rgb(self) -> np.ndarray: ...

    @property
    def depth_m(self) -> np.ndarray: ...

    @property
    def frame_id(self) -> int: ...

    @property
    def pose(self) -> Pose | None: ...


class Plant(Protocol):
    """The vehicle an Agent flies and its camera (world ENU frame, m, rad)."""

    def pose(self) -> Pose | None:
        """The vehicle's pose as its navigation knows it; None if unknown."""
        ...

    def frame(self, timeout_s: float) -> FrameLike | None:
        """The newest camera frame, waiting up to ``timeout_s``; None if none came."""
        ...

    def command(self, velocity: VelocityCommand) -> None:
        """Fly ``velocity`` (world-frame m/s and yaw rate rad/s) until the next command."""
        ...

    def gimbal(self, pitch_rad: float) -> None:
        """Point the camera at ``pitch_rad`` (negative = down)."""
        ...

    @property
    def fixed_camera_pitch_rad(self) -> float | None:
        """The camera's pitch (rad) once the vehicle has shown it has no gimbal; None while it may have one."""
        ...

    def hover(self) -> None:
        """Hold position (a STOP)."""
        ...

    def land(self) -> None:
        """Land where the vehicle is."""
        ...


ObservationFactory = Callable[..., Any]
"""``make(rgb=, depth_m=, pose=, tick=, time_s=, frame_id=)`` -> the Agent's observation."""


class StepStatus(enum.Enum):
    """How one mission step went."""

    NO_FRAME = "no_frame"  # no camera frame came: nothing was commanded
    NO_POSE = "no_pose"  # a frame but no pose: nothing was commanded
    FLOWN = "flown"  # the command and the gimbal pitch went to the plant
    STOPPED = "stopped"  # the agent STOPped: the plant hovers


@dataclass(frozen=True, slots=True)
class StepResult:
    """One step: its status, the frame and pose the agent saw, and its command (None when not stepped)."""

    status: StepStatus
    frame: FrameLike | None = None
    pose: Pose | None = None
    command: AgentCommandLike | None = None

    @property
    def stepped(self) -> bool:
        """Whether the agent ran this tick."""
        return self.status in (StepStatus.FLOWN, StepStatus.STOPPED)


def mission_step(
    agent: AgentLike,
    plant: Plant,
    make_observation: ObservationFactory,
    tick: int,
    time_s: float,
    timeout_s: float = 0.0,
) -> StepResult:
    """One tick of a mission (the order of the module docstring); ``time_s`` is the mission time, s."""
    frame = plant.frame(timeout_s)
    if frame is None:
        return StepResult(StepStatus.NO_FRAME)
    pose = frame.pose if frame.pose is not None else plant.pose()
    if pose is None:
        return StepResult(StepStatus.NO_POSE, frame)
    obs = make_observation(
        rgb=frame.rgb, depth_m=frame.depth_m, pose=pose, tick=tick, time_s=time_s, frame_id=frame.frame_id
    )
    fixed = plant.fixed_camera_pitch_rad
    if fixed is not None:  # the vehicle has no gimbal: the agent aims by height from now on
        agent.use_fixed_camera(fixed)
    cmd = agent.step(obs)
    vel = cmd.velocity
    if cmd.stop or vel.stop:
        plant.hover()
        return StepResult(StepStatus.STOPPED, frame, pose, cmd)
    plant.command(vel)
    plant.gimbal(vel.cam_pitch_rad)
    return StepResult(StepStatus.FLOWN, frame, pose, cmd)
