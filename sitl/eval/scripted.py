"""A scripted reactive agent that satisfies the Agent contract; used to check the harness itself.

It wanders (straight ahead, turning away from near depth), asks its detector for the goal every
``perception.query_every_ticks`` ticks, turns toward a detection above ``perception.tau_gate`` and
commands STOP when the detected object is closer than ``planner.viewpoint_radius_m`` (median depth
of its mask). Its "map" only marks the cells within ``camera.depth_max_m`` of where it has been as
explored, so the coverage plumbing can be exercised. It is not a baseline of the paper: it lets the
runner, metrics, report and executors be tested and benchmarked without the companion stack.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import CompanionConfig
from companion.core.grid import geometry_from_map_config
from companion.core.types import VelocityCommand, wrap_angle

__all__ = ["ScriptedAgent", "ScriptedCommand", "ScriptedMap", "ScriptedObservation"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScriptedObservation:
    """Same fields as ``companion.agent.Observation``: rgb uint8 (H, W, 3), depth float32 (H, W) m."""

    rgb: np.ndarray
    depth_m: np.ndarray
    pose: Any
    tick: int
    time_s: float
    frame_id: int = -1


@dataclass(frozen=True)
class ScriptedCommand:
    """Same fields as ``companion.agent.AgentCommand``."""

    velocity: VelocityCommand
    stop: bool
    phase: str
    goal_xy: tuple[float, float] | None = None
    mode: str = "scripted"


class ScriptedMap:
    """Just enough of a semantic map: ``data`` uint8 (C, W, W) with channel 1 = explored."""

    def __init__(self, cfg: CompanionConfig) -> None:
        origin = cfg.map.origin_enu_m or (0.0, 0.0)
        self.geometry = geometry_from_map_config(cfg.map.width_cells, cfg.map.cell_m, origin)
        w = cfg.map.width_cells
        self.data = np.zeros((cfg.map.n_channels, w, w), dtype=np.uint8)

    def mark_disc(self, x_m: float, y_m: float, radius_m: float) -> None:
        """Mark the cells within ``radius_m`` of (x, y) as explored."""
        g = self.geometry
        r0, c0 = g.world_to_cell(x_m - radius_m, y_m - radius_m)
        r1, c1 = g.world_to_cell(x_m + radius_m, y_m + radius_m)
        w = g.width_cells
        r0, r1 = max(int(r0), 0), min(int(r1), w - 1)
        c0, c1 = max(int(c0), 0), min(int(c1), w - 1)
        if r1 < r0 or c1 < c0:
            return
        rr, cc = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
        xs, ys = g.cell_to_world(rr, cc)
        inside = np.hypot(xs - x_m, ys - y_m) <= radius_m
        self.data[1, r0 : r1 + 1, c0 : c1 + 1][inside] = 255


class ScriptedAgent:
    """Wander, look, approach, STOP. Constructor as ``companion.agent.Agent``."""

    def __init__(
        self,
        agent_id: int,
        cfg: CompanionConfig,
        detector: Any,
        bus: Any,
        rng: np.random.Generator,
        n_agents: int,
    ) -> None:
        self.agent_id = int(agent_id)
        self.cfg = cfg
        self._detector = detector
        self._bus = bus
        self._rng = rng
        self.n_agents = int(n_agents)
        self.semantic_map = ScriptedMap(cfg)
        self._prompt: str | None = None
        self._ticks = 0
        self._turn_sign = 1.0
        self._target_bearing: float | None = None
        self._close_hits = 0

    def set_goal(self, prompt: str) -> None:
        """Start searching for ``prompt``."""
        self._prompt = prompt
        self._ticks = 0
        self._target_bearing = None
        self._close_hits = 0

    def return_to(self, xy_m: tuple[float, float]) -> bool:
        """No way home is planned: False (the caller flies the breadcrumbs back)."""
        return False

    def map_layers(self) -> dict[str, np.ndarray]:
        """The explored map only (``semantic_map``)."""
        return {"semantic_map": self.semantic_map.data}

    def snapshot(self) -> dict[str, Any]:
        """State for logs."""
        return {"id": self.agent_id, "goal": self._prompt, "ticks": self._ticks}

    def _look(self, obs: Any) -> bool:
        """Query the detector; returns True when the goal is close enough to STOP."""
        dets = self._detector.detect(self._prompt or "", int(obs.tick), obs.rgb)
        if not dets:
            self._target_bearing = None
            return False
        best = max(dets, key=lambda d: d.score)
        if best.score < self.cfg.perception.tau_gate:
            self._target_bearing = None
            return False
        depth = np.asarray(obs.depth_m)[best.mask]
        depth = depth[depth > 0]
        u = 0.5 * (best.box_xyxy[0] + best.box_xyxy[2])
        width = np.asarray(obs.depth_m).shape[1]
        f = self.cfg.camera.focal_px
        self._target_bearing = wrap_angle(obs.pose.yaw_rad - math.atan2(u - (width - 1) / 2.0, f))
        near = depth.size > 0 and float(np.median(depth)) < self.cfg.planner.viewpoint_radius_m + 0.3
        self._close_hits = self._close_hits + 1 if near else 0
        return self._close_hits >= self.cfg.perception.confirm_count

    def step(self, obs: Any) -> ScriptedCommand:
        """One tick: returns the velocity setpoint (world ENU) and whether to STOP."""
        self._ticks += 1
        pose = obs.pose
        cfg = self.cfg
        self.semantic_map.mark_disc(pose.x_m, pose.y_m, cfg.camera.depth_max_m * 0.5)
        if (
            self._prompt is not None
            and self._ticks % cfg.perception.query_every_ticks == 0
            and self._look(obs)
        ):
            return ScriptedCommand(VelocityCommand(stop=True), True, "stop", (pose.x_m, pose.y_m))
        depth = np.asarray(obs.depth_m)
        h, w = depth.shape
        centre = depth[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
        valid = centre[centre > 0]
        blocked = valid.size > 0.2 * centre.size and float(np.percentile(valid, 10)) < cfg.navigation.d_safe_m
        dt = cfg.timing.dt_s
        max_yaw = math.radians(cfg.navigation.max_turn_deg) / dt
        speed = cfg.navigation.max_step_m / dt
        if self._target_bearing is not None:
            err = wrap_angle(self._target_bearing - pose.yaw_rad)
            yaw_rate = float(np.clip(err / dt, -max_yaw, max_yaw))
            fwd = 0.5 * speed if abs(err) < math.radians(cfg.navigation.forward_cone_deg) else 0.0
        elif blocked:
            if self._rng.random() < 0.1:
                self._turn_sign = -self._turn_sign
            yaw_rate, fwd = self._turn_sign * max_yaw, 0.0
        else:
            yaw_rate, fwd = float(self._rng.normal(0.0, 0.2)), speed
        if blocked:
            fwd = 0.0
        z_target = cfg.altitude.takeoff_m + cfg.map.floor_z_m
        vz = float(
            np.clip(
                cfg.altitude.kp * (z_target - pose.z_m), -cfg.altitude.vz_max_m_s, cfg.altitude.vz_max_m_s
            )
        )
        vel = VelocityCommand(
            fwd * math.cos(pose.yaw_rad), fwd * math.sin(pose.yaw_rad), vz, yaw_rate, 0.0, False
        )
        return ScriptedCommand(vel, False, "wander", None)
