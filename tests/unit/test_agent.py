"""The Agent's tick on analytic rooms: determinism, bad input, finding an object, no false STOP.

The world here is the analytic box renderer of ``tests.unit.projection_scenes`` and a kinematic vehicle
(pose += velocity * dt): no simulator, so these exercise the Agent's own logic.
"""

from __future__ import annotations

import math
from dataclasses import replace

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
    """Run ``ticks`` ticks of the agent against the analytic room with a kinematic vehicle."""
    cfg = agent.cfg
    dt = cfg.timing.dt_s
    pose = start
    out: list[AgentCommand] = []
    rgb = np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8)
    for t in range(ticks):
        if det is not None:
            det.pose = pose
        depth = render_depth(room_boxes() + [OBJECT], pose, cfg.camera)
        cmd = agent.step(Observation(rgb, depth, pose, t, t * dt))
        out.append(cmd)
        if cmd.stop:
            break
        v = cmd.velocity
        pose = Pose(
            pose.x_m + v.vx_m_s * dt,
            pose.y_m + v.vy_m_s * dt,
            max(0.3, pose.z_m + v.vz_m_s * dt),
            pose.yaw_rad + v.yaw_rate_rad_s * dt,
            cam_pitch_rad=v.cam_pitch_rad,
        )
    return out, pose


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


def test_same_seed_same_commands() -> None:
    """Two agents with the same seed and inputs issue identical commands, tick for tick."""
    cfg = small_config()
    runs = []
    for _ in range(2):
        det = BoxDetector(cfg)
        cmds, _ = fly(make_agent(7, det, cfg), det, 40, START)
        runs.append([(c.velocity, c.stop, c.mode) for c in cmds])
    assert runs[0] == runs[1]


def test_bad_observation_hovers_and_counts() -> None:
    """A depth image of the wrong size or a NaN pose gives a hover command, never an exception."""
    cfg = small_config()
    a = make_agent(1, None, cfg)
    rgb = np.zeros((10, 10, 3), np.uint8)
    c1 = a.step(Observation(rgb, np.zeros((10, 10), np.float32), START, 0, 0.0))
    good = np.zeros((cfg.camera.height_px, cfg.camera.width_px), np.float32)
    c2 = a.step(Observation(rgb, good, replace(START, x_m=math.nan), 1, 0.25))
    for c in (c1, c2):
        assert (c.velocity.vx_m_s, c.velocity.vy_m_s, c.velocity.vz_m_s) == (0.0, 0.0, 0.0)
        assert not c.stop
    assert a.stats["bad_observation"] == 2


def _dist_to_box_xy(x: float, y: float, b: Box) -> float:
    dx = max(b.lo[0] - x, 0.0, x - b.hi[0])
    dy = max(b.lo[1] - y, 0.0, y - b.hi[1])
    return math.hypot(dx, dy)


def test_finds_the_object_and_stops_next_to_it() -> None:
    """With a detector that sees the box, the agent confirms it, exploits and STOPs within 1 m of it."""
    cfg = small_config()
    det = BoxDetector(cfg)
    agent = make_agent(3, det, cfg)
    cmds, pose = fly(agent, det, 240, START)
    assert cmds[-1].stop, (
        f"no STOP in {len(cmds)} ticks; last mode {cmds[-1].mode}, stats {dict(agent.stats)}"
    )
    assert any(c.mode == "exploit" for c in cmds)
    d = _dist_to_box_xy(pose.x_m, pose.y_m, OBJECT)
    assert 0.0 < d <= 1.0, f"stopped {d:.2f} m from the object footprint"


def test_detector_down_never_stops() -> None:
    """No detector answers: the agent keeps exploring and never declares a goal."""
    cfg = small_config()
    det = BoxDetector(cfg, down=True)
    cmds, _ = fly(make_agent(5, det, cfg), det, 80, START)
    assert det.calls > 0
    assert not any(c.stop for c in cmds)
    assert {c.mode for c in cmds} <= {"explore", "idle"}
