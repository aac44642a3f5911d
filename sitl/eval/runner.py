"""Lockstep, in-process episode runner: the companion Agent flies the simulated world, no sockets.

Per tick, for each drone in id order: render its camera (``World.render``), register the frame's
ground truth with the drone's detector adapter, ``Agent.step`` on the observation, and apply the
command to the vehicle (velocity setpoint + gimbal pitch); then ``World.step(dt)`` and advance the
simulated swarm bus clock. A STOP ends the subtask at once (right or wrong); the next subtask
starts where the drones are. Everything random comes from the episode's :class:`RngTree`, so the
same (configuration, seed, episode) gives identical records.

A configuration's ``faults`` (:class:`~sitl.eval.config.FaultConfig`, :mod:`sitl.eval.faults`) change
the swarm bus's loss and latency, give the Agent a drifting odometry pose instead of the true one
(commands are turned back into the true frame) and delay detector answers by whole ticks; with no
faults the loop is exactly the one above. A faulted episode's record has a ``faults`` summary.
"""

from __future__ import annotations

import logging
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import CompanionConfig
from companion.core.grid import GridGeometry, geometry_from_map_config
from sitl.eval.backends import FrameDetector, SimBackends
from sitl.eval.config import EvalConfig, FaultConfig
from sitl.eval.episodes import Episode, RngTree, generate_episode
from sitl.eval.faults import DelayedFrameDetector, OdometryError, latency_ticks
from sitl.eval.groundtruth import GroundTruth
from sitl.eval.metrics import path_length_m, spl_term

__all__ = ["EpisodeOutcome", "SceneCache", "run_episode", "run_unit"]

logger = logging.getLogger(__name__)


@dataclass
class EpisodeOutcome:
    """A finished episode: the JSON-able ``record`` and, when asked for, the fused map and trajectories."""

    record: dict[str, Any]
    fused_map: np.ndarray | None = None
    trajectories: list[np.ndarray] = field(default_factory=list)
    geometry: GridGeometry | None = None


class SceneCache:
    """Scenes and their ground truth by seed, a few at a time (configurations of one seed share them)."""

    def __init__(self, backends: SimBackends, size: int = 2) -> None:
        self._backends = backends
        self._size = int(size)
        self._items: OrderedDict[int, tuple[Any, GroundTruth, GridGeometry]] = OrderedDict()

    def get(
        self, seed: int, eval_cfg: EvalConfig, cfg: CompanionConfig
    ) -> tuple[Any, GroundTruth, GridGeometry]:
        """(scene, ground truth, mission grid) of scene ``seed``; the grid is centred on the scene."""
        if seed in self._items:
            self._items.move_to_end(seed)
            return self._items[seed]
        scene = self._backends.scene(seed, eval_cfg.sitl_config())
        origin = cfg.map.origin_enu_m if cfg.map.origin_enu_m is not None else tuple(scene.center_xy())
        geometry = geometry_from_map_config(cfg.map.width_cells, cfg.map.cell_m, origin)
        truth = self._backends.truth(scene, geometry, eval_cfg, cfg)
        self._items[seed] = (scene, truth, geometry)
        while len(self._items) > self._size:
            self._items.popitem(last=False)
        return self._items[seed]


def _fused(agents: list[Any]) -> np.ndarray | None:
    """Element-wise max of the agents' semantic maps (uint8 (C, W, W)); None if they have none."""
    maps = [getattr(getattr(a, "semantic_map", None), "data", None) for a in agents]
    maps = [m for m in maps if isinstance(m, np.ndarray)]
    if not maps:
        return None
    out = maps[0].copy()
    for m in maps[1:]:
        if m.shape == out.shape:
            np.maximum(out, m, out=out)
    return out


def _coverage(agents: list[Any], truth: GroundTruth) -> float | None:
    """Fraction of the true free space explored by the team (channel 1 of any agent's map)."""
    w = truth.geometry.width_cells
    explored = np.zeros((w, w), dtype=bool)
    seen = False
    for a in agents:
        data = getattr(getattr(a, "semantic_map", None), "data", None)
        if isinstance(data, np.ndarray) and data.ndim == 3 and data.shape[1:] == (w, w):
            explored |= data[1] > 0
            seen = True
    return truth.coverage(explored) if seen else None


def run_episode(
    name: str,
    cfg: CompanionConfig,
    n_agents: int,
    episode: Episode,
    scene: Any,
    truth: GroundTruth,
    eval_cfg: EvalConfig,
    backends: SimBackends,
    keep_artifacts: bool = False,
) -> EpisodeOutcome:
    """Fly one episode with ``n_agents`` drones under companion config ``cfg``; returns its record.

    The record holds one entry per subtask (success, STOP, false STOP, steps, l*, l, SPL, collisions)
    and the team's coverage over the episode's ticks.
    """
    t_wall = time.perf_counter()
    if cfg.map.origin_enu_m is None:
        g = truth.geometry
        cfg = cfg.model_copy(deep=True)
        cfg.map.origin_enu_m = (g.origin_x_m, g.origin_y_m)
    sitl_cfg = eval_cfg.sitl_config()
    tree = RngTree(episode.scene_seed, episode.index)
    world = backends.world(scene, sitl_cfg, episode.starts_for(n_agents), tree.world())
    try:
        return _fly(
            name,
            cfg,
            n_agents,
            episode,
            truth,
            eval_cfg,
            backends,
            keep_artifacts,
            world,
            scene,
            tree,
            t_wall,
        )
    finally:
        close = getattr(world, "close", None)
        if callable(close):
            close()


def _fly(
    name: str,
    cfg: CompanionConfig,
    n_agents: int,
    episode: Episode,
    truth: GroundTruth,
    eval_cfg: EvalConfig,
    backends: SimBackends,
    keep_artifacts: bool,
    world: Any,
    scene: Any,
    tree: RngTree,
    t_wall: float,
) -> EpisodeOutcome:
    """The tick loop of :func:`run_episode` on a built world."""
    sitl_cfg = eval_cfg.sitl_config()
    faults = _faults(eval_cfg, name)
    bus_cfg = eval_cfg.bus_for(name) if name in eval_cfg.configs else eval_cfg.bus
    hub = backends.hub(n_agents, cfg, truth.geometry, bus_cfg, tree.hub())
    ids = list(range(1, n_agents + 1))
    delay = latency_ticks(faults.detector_latency_s, cfg.timing.dt_s)
    detectors = {i: _frame_detector(backends.detector(scene, sitl_cfg, tree.detector(i)), delay) for i in ids}
    agents = {i: backends.agent(i, cfg, detectors[i], hub.bus(i), tree.agent(i), n_agents) for i in ids}
    odom = (
        {i: OdometryError(faults.odom_noise, world.pose(i), tree.odometry(i)) for i in ids}
        if faults.odom_noise is not None
        else {}
    )
    dt_s = cfg.timing.dt_s
    budget = cfg.timing.subtask_budget_ticks
    tick = 0
    coverage: list[list[float]] = []
    trajectories: dict[int, list[tuple[float, float]]] = {i: [] for i in ids}
    for i in ids:
        p = world.pose(i)
        trajectories[i].append((p.x_m, p.y_m))
    subtasks: list[dict[str, Any]] = []
    agent_list = [agents[i] for i in ids]
    for k, category in enumerate(episode.subtasks):
        for i in ids:
            agents[i].set_goal(category)
        start_xy = {i: (world.pose(i).x_m, world.pose(i).y_m) for i in ids}
        paths: dict[int, list[tuple[float, float]]] = {i: [start_xy[i]] for i in ids}
        coll0 = {i: int(world.vehicle(i).state.collisions) for i in ids}
        shortest = truth.shortest_m(category, start_xy.values())
        stopper: int | None = None
        steps = 0
        while steps < budget and stopper is None:
            time_s = float(world.time_s)
            for i in ids:
                frame = world.render(i)
                detectors[i].put(tick, frame.instance_id, frame.depth_m)
                pose = world.pose(i)
                if odom:  # the Agent flies on its odometry; the world (and the score) on the true pose
                    pose = odom[i].observe(pose, time_s)
                obs = backends.observation(frame.rgb, frame.depth_m, pose, tick, time_s)
                cmd = agents[i].step(obs)
                vel = cmd.velocity
                veh = world.vehicle(i)
                if cmd.stop or vel.stop:
                    veh.command(0.0, 0.0, 0.0, 0.0)
                    stopper = i
                    break
                vx, vy = (
                    odom[i].to_true_velocity(vel.vx_m_s, vel.vy_m_s) if odom else (vel.vx_m_s, vel.vy_m_s)
                )
                veh.command(vx, vy, vel.vz_m_s, vel.yaw_rate_rad_s)
                veh.set_gimbal_pitch(vel.cam_pitch_rad)
            steps += 1
            if stopper is None:
                world.step(dt_s)
                hub.advance()
                for i in ids:
                    p = world.pose(i)
                    paths[i].append((p.x_m, p.y_m))
                    trajectories[i].append((p.x_m, p.y_m))
            tick += 1
            if tick % eval_cfg.coverage_every_ticks == 0:
                cov = _coverage(agent_list, truth)
                if cov is not None:
                    coverage.append([tick, cov])
        subtasks.append(_score(k, category, stopper, steps, paths, shortest, truth, world, ids, coll0))
    cov = _coverage(agent_list, truth)
    if cov is not None and (not coverage or coverage[-1][0] != tick):
        coverage.append([tick, cov])
    record = {
        "config": name,
        "seed": episode.scene_seed,
        "episode": episode.index,
        "strategy": cfg.strategy,
        "n_agents": n_agents,
        "subtasks": subtasks,
        "ticks": tick,
        "coverage": coverage,
        "free_area_m2": truth.free_area_m2,
        "detector_queries": int(sum(d.queries for d in detectors.values())),
        "wall_s": time.perf_counter() - t_wall,
    }
    if faults.any():
        record["faults"] = _fault_summary(hub, detectors, odom, delay)
    out = EpisodeOutcome(record)
    if keep_artifacts:
        out.fused_map = _fused(agent_list)
        out.trajectories = [np.asarray(trajectories[i], dtype=np.float64) for i in ids]
        out.geometry = truth.geometry
    return out


def _faults(eval_cfg: EvalConfig, name: str) -> FaultConfig:
    """The faults of configuration ``name`` (none for a run outside the eval config, e.g. the demo)."""
    spec = eval_cfg.configs.get(name)
    return spec.faults if spec is not None else FaultConfig()


def _frame_detector(backend: Any, delay_ticks: int) -> FrameDetector:
    """The per-drone detector adapter: answers within the tick, or ``delay_ticks`` ticks later."""
    return DelayedFrameDetector(backend, delay_ticks) if delay_ticks > 0 else FrameDetector(backend)


def _fault_summary(
    hub: Any, detectors: dict[int, FrameDetector], odom: dict[int, OdometryError], delay_ticks: int
) -> dict[str, Any]:
    """What the faults did in one episode: bus deliveries and losses, detector delay, odometry drift."""
    stats = getattr(hub, "stats", None)
    out: dict[str, Any] = {"detector_delay_ticks": int(delay_ticks)}
    if isinstance(stats, dict):
        out["bus_deliveries"] = int(stats.get("deliveries", 0))
        out["bus_lost"] = int(stats.get("lost", 0))
    if odom:
        out["odom_error_m"] = [round(o.horizontal_error_m(), 4) for o in odom.values()]
        out["odom_distance_m"] = [round(o.distance_m, 3) for o in odom.values()]
    return out


def _score(
    k: int,
    category: str,
    stopper: int | None,
    steps: int,
    paths: dict[int, list[tuple[float, float]]],
    shortest: float,
    truth: GroundTruth,
    world: Any,
    ids: list[int],
    coll0: dict[int, int],
) -> dict[str, Any]:
    """The record of one subtask (see docs/evaluation.md for each field)."""
    success = False
    path_m: float | None = None
    if stopper is not None:
        p = world.pose(stopper)
        success = truth.is_success(category, p.x_m, p.y_m)
        path_m = path_length_m(np.asarray(paths[stopper]))
    scorable = math.isfinite(shortest)
    spl = spl_term(success, shortest, path_m or 0.0) if scorable else 0.0
    return {
        "index": k,
        "category": category,
        "success": bool(success),
        "stopped": stopper is not None,
        "false_stop": stopper is not None and not success,
        "stop_agent": stopper,
        "steps": int(steps),
        "shortest_m": float(shortest) if scorable else None,
        "path_m": path_m,
        "spl": float(spl),
        "collisions": int(sum(int(world.vehicle(i).state.collisions) - coll0[i] for i in ids)),
        "team_path_m": float(sum(path_length_m(np.asarray(paths[i])) for i in ids)),
    }


def run_unit(
    eval_cfg: EvalConfig,
    name: str,
    seed: int,
    index: int,
    backends: SimBackends,
    cache: SceneCache,
    keep_artifacts: bool = False,
) -> EpisodeOutcome:
    """Generate episode ``index`` of scene ``seed`` and fly it under configuration ``name``."""
    cfg = eval_cfg.companion_config(name)
    spec = eval_cfg.configs[name]
    scene, truth, _ = cache.get(seed, eval_cfg, cfg)
    start_z_m = cfg.altitude.takeoff_m + cfg.map.floor_z_m
    episode = generate_episode(
        truth,
        tuple(scene.start_xy),
        seed,
        index,
        n_subtasks=eval_cfg.subtasks_per_episode,
        max_agents=eval_cfg.max_agents,
        start_radius_m=eval_cfg.start_radius_m,
        start_min_sep_m=eval_cfg.start_min_sep_m,
        start_z_m=start_z_m,
        first_goal_min_geodesic_m=eval_cfg.first_goal_min_geodesic_m,
    )
    return run_episode(name, cfg, spec.n_agents, episode, scene, truth, eval_cfg, backends, keep_artifacts)
