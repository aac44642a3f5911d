"""The Agent tests' world: a chair-sized box in the analytic room, a detector that sees it, a
small config, an agent factory and a flight loop. A helper module."""

from __future__ import annotations

import numpy as np

from companion.agent import Agent, AgentCommand, Observation
from companion.config import CompanionConfig
from companion.core.types import Pose
from companion.perception.protocol import Detection
from tests.unit.projection_scenes import Box, render_depth, room_boxes

OBJECT = Box((1.8, 0.8, 0.0), (2.3, 1.3, 0.9))  # a chair-sized box in the room's far corner


class BoxDetector:
    """Detects OBJECT wherever it is the first surface hit; ``down`` = never answers."""

    def __init__(self, cfg: CompanionConfig, down: bool = False) -> None:
        self.cfg = cfg
        self.down = down
        self.pose: Pose | None = None
        self.calls = 0

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[Detection] | None:
        self.calls += 1
        if self.down:
            return None
        assert self.pose is not None
        d_all = render_depth(room_boxes() + [OBJECT], self.pose, self.cfg.camera)
        d_obj = render_depth([OBJECT], self.pose, self.cfg.camera, floor=False)
        mask = (d_obj > 0) & (np.abs(d_all - d_obj) < 1e-4)
        if mask.sum() < 25:
            return []
        v, u = np.nonzero(mask)
        return [Detection(0.9, (int(u.min()), int(v.min()), int(u.max()), int(v.max())), mask, prompt)]


def fly(agent: Agent, det: BoxDetector | None, ticks: int, start: Pose) -> tuple[list[AgentCommand], Pose]:
    """Run ``ticks`` ticks of the agent against the analytic room with a kinematic vehicle (its
    velocity is the command's at once); the commands and the last pose."""
    cmds, _, _, pose = _fly(agent, det, ticks, start, None)
    return cmds, pose


def fly_braking(
    agent: Agent, det: BoxDetector | None, ticks: int, start: Pose, accel_m_s2: float
) -> tuple[list[AgentCommand], list[Pose], list[float]]:
    """As :func:`fly`, with a vehicle whose horizontal velocity follows the command at no more than
    ``accel_m_s2`` (m/s^2): it coasts on after a zero setpoint, as a real autopilot brakes. Returns
    the commands, the pose at each command and the vehicle's horizontal speed (m/s) then."""
    cmds, poses, speeds, _ = _fly(agent, det, ticks, start, accel_m_s2)
    return cmds, poses, speeds


def _fly(
    agent: Agent, det: BoxDetector | None, ticks: int, start: Pose, accel_m_s2: float | None
) -> tuple[list[AgentCommand], list[Pose], list[float], Pose]:
    cfg = agent.cfg
    dt = cfg.timing.dt_s
    pose, vel = start, np.zeros(2)
    cmds: list[AgentCommand] = []
    poses: list[Pose] = []
    speeds: list[float] = []
    rgb = np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8)
    for t in range(ticks):
        if det is not None:
            det.pose = pose
        depth = render_depth(room_boxes() + [OBJECT], pose, cfg.camera)
        cmd = agent.step(Observation(rgb, depth, pose, t, t * dt))
        cmds.append(cmd)
        poses.append(pose)
        speeds.append(float(np.hypot(*vel)))
        if cmd.stop:
            break
        v = cmd.velocity
        want = np.array([v.vx_m_s, v.vy_m_s])
        if accel_m_s2 is None:
            vel = want
        else:
            dv = want - vel
            n = float(np.hypot(*dv))
            if n > accel_m_s2 * dt:
                dv *= accel_m_s2 * dt / n
            vel = vel + dv
        pose = Pose(
            pose.x_m + float(vel[0]) * dt,
            pose.y_m + float(vel[1]) * dt,
            max(0.3, pose.z_m + v.vz_m_s * dt),
            pose.yaw_rad + v.yaw_rate_rad_s * dt,
            cam_pitch_rad=v.cam_pitch_rad,
        )
    return cmds, poses, speeds, pose


def small_config() -> CompanionConfig:
    """Paper parameters with a 90 x 160 camera (same HFOV and aspect): the analytic renderer is slow."""
    cfg = CompanionConfig()
    cfg.camera = cfg.camera.model_copy(update={"height_px": 90, "width_px": 160})
    cfg.agent = cfg.agent.model_copy(update={"ceiling_m": 2.8})
    return cfg


def make_agent(seed: int, det: BoxDetector | None, cfg: CompanionConfig | None = None) -> Agent:
    cfg = cfg or small_config()
    a = Agent(1, cfg, det, None, np.random.default_rng(seed), 1, (0.0, 0.0))
    a.set_goal("chair")
    return a


START = Pose(-2.0, -1.2, 1.31, 0.3)
