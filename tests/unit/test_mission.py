"""The shared mission step (companion.mission) against spec'd mocks of the Plant and the Agent (as
dm_control's control_test); the runner's task-hook order is tested in tests/integration/test_eval_runner.py."""

from __future__ import annotations

from dataclasses import dataclass
from unittest import mock

import numpy as np
import pytest

from companion.core.types import Pose, VelocityCommand
from companion.mission import AgentLike, Plant, StepStatus, mission_step
from tests.unit.app_doubles import Cmd, Obs

POSE = Pose(1.0, 2.0, 1.2, 0.3)


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray
    depth_m: np.ndarray
    frame_id: int
    pose: Pose | None


def _frame(pose: Pose | None = POSE) -> Frame:
    return Frame(np.zeros((4, 6, 3), np.uint8), np.ones((4, 6), np.float32), 17, pose)


def _mocks(cmd: Cmd, frame: Frame | None) -> tuple[mock.Mock, mock.Mock, mock.Mock]:
    """(parent, plant, agent): both children attached to one parent so the call order is recorded."""
    parent = mock.Mock()
    plant = mock.Mock(spec=Plant)
    agent = mock.Mock(spec=AgentLike)
    plant.frame.return_value = frame
    plant.pose.return_value = Pose(9.0, 9.0, 1.0, 0.0)
    plant.fixed_camera_pitch_rad = None  # a gimbal (or not yet known)
    agent.step.return_value = cmd
    parent.attach_mock(plant, "plant")
    parent.attach_mock(agent, "agent")
    return parent, plant, agent


def test_step_order_frame_agent_command_gimbal() -> None:
    """A flying tick: frame, agent.step on the frame's pose, then the velocity, then the gimbal pitch."""
    vel = VelocityCommand(0.4, 0.0, 0.1, 0.2, -0.5)
    parent, plant, agent = _mocks(Cmd(vel), _frame())
    res = mission_step(agent, plant, Obs, tick=5, time_s=2.5, timeout_s=0.1)
    assert res.status is StepStatus.FLOWN and res.stepped and res.pose == POSE
    names = [c[0] for c in parent.mock_calls]
    assert names == ["plant.frame", "agent.step", "plant.command", "plant.gimbal"]
    plant.frame.assert_called_once_with(0.1)
    obs = agent.step.call_args.args[0]
    assert (obs.tick, obs.time_s, obs.frame_id, obs.pose) == (5, 2.5, 17, POSE)
    plant.command.assert_called_once_with(vel)
    plant.gimbal.assert_called_once_with(-0.5)
    plant.pose.assert_not_called()  # the frame carried its pose


def test_a_fixed_camera_is_passed_to_the_agent_before_its_step() -> None:
    """Once the plant knows its camera has no gimbal, the agent is told (before it steps) on every tick."""
    parent, plant, agent = _mocks(Cmd(VelocityCommand(0.1)), _frame())
    plant.fixed_camera_pitch_rad = -0.5
    mission_step(agent, plant, Obs, 0, 0.0)
    names = [c[0] for c in parent.mock_calls]
    assert names[:3] == ["plant.frame", "agent.use_fixed_camera", "agent.step"]
    agent.use_fixed_camera.assert_called_once_with(-0.5)


@pytest.mark.parametrize("flag", ["cmd", "velocity"])
def test_stop_hovers_and_sends_nothing_else(flag: str) -> None:
    """A STOP (on the command or on its velocity) is a hover; no setpoint, no gimbal."""
    cmd = Cmd(VelocityCommand(stop=True)) if flag == "velocity" else Cmd(VelocityCommand(0.5), stop=True)
    parent, plant, agent = _mocks(cmd, _frame())
    res = mission_step(agent, plant, Obs, 0, 0.0)
    assert res.status is StepStatus.STOPPED and res.command is cmd
    assert [c[0] for c in parent.mock_calls] == ["plant.frame", "agent.step", "plant.hover"]


def test_no_frame_steps_nothing() -> None:
    """No frame: the agent is not stepped and the plant gets no command."""
    parent, plant, agent = _mocks(Cmd(VelocityCommand()), None)
    res = mission_step(agent, plant, Obs, 0, 0.0)
    assert res.status is StepStatus.NO_FRAME and not res.stepped
    assert [c[0] for c in parent.mock_calls] == ["plant.frame"]


def test_frame_without_pose_uses_the_plant_pose_or_skips() -> None:
    """A frame without a pose is flown on the plant's pose; with no pose at all the tick is skipped."""
    parent, plant, agent = _mocks(Cmd(VelocityCommand(0.1)), _frame(pose=None))
    res = mission_step(agent, plant, Obs, 0, 0.0)
    assert res.status is StepStatus.FLOWN and res.pose == Pose(9.0, 9.0, 1.0, 0.0)
    plant.pose.return_value = None
    agent.step.reset_mock()
    res = mission_step(agent, plant, Obs, 1, 0.1)
    assert res.status is StepStatus.NO_POSE
    agent.step.assert_not_called()
