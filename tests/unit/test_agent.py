"""The Agent's tick on analytic rooms: determinism, bad input, finding an object, no false STOP.

The world here is the analytic box renderer of ``tests.unit.projection_scenes`` and a kinematic vehicle
(pose += velocity * dt): no simulator, so these exercise the Agent's own logic.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from companion.agent import Observation
from tests.unit.agent_helpers import (
    OBJECT,
    START,
    BoxDetector,
    fly,
    make_agent,
    small_config,
)
from tests.unit.projection_scenes import Box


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
