"""Lockstep, in-process episode runner: the companion Agent flies the simulated world, no sockets.

Per tick, for each drone in id order, the mission step the drone process also runs
(:func:`companion.mission.mission_step`) on that drone's :class:`~sitl.eval.plant.LockstepPlant`:
render its camera (every drone's frame is started at the top of the tick with ``World.prefetch``,
so the raster camera draws the later drones' frames while the first Agent thinks: same frames,
less wall time), register the frame's ground truth with the drone's detector adapter,
``Agent.step`` on the observation, and apply the command to the vehicle (velocity setpoint +
gimbal pitch); then ``World.step(dt)`` and advance the simulated swarm bus clock. Scoring,
coverage and termination are the :class:`~sitl.eval.task.SearchTask`'s hooks, called in the order
its docstring gives. A STOP ends the subtask at once (right or wrong); the next subtask starts
where the drones are. Everything random comes from the episode's :class:`RngTree`, so the
same (configuration, seed, episode) gives identical records.

A configuration's ``faults`` (:class:`~sitl.eval.config.FaultConfig`, :mod:`sitl.eval.faults`) change
the swarm bus's loss and latency, give the Agent a drifting odometry pose instead of the true one
(commands are turned back into the true frame) and delay detector answers by whole ticks; with no
faults the loop is exactly the one above. A faulted episode's record has a ``faults`` summary.
"""

from __future__ import annotations

import functools
import logging
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import CompanionConfig
from companion.core.grid import GridGeometry, geometry_from_map_config
from companion.core.types import Pose
from companion.mission import mission_step
from sitl.eval.backends import FrameDetector, SimBackends
from sitl.eval.config import EvalConfig, FaultConfig
from sitl.eval.episodes import Episode, RngTree, generate_episode
from sitl.eval.faults import DelayedFrameDetector, OdometryError, latency_ticks
from sitl.eval.groundtruth import GroundTruth
from sitl.eval.plant import LockstepClock, LockstepPlant
from sitl.eval.task import SearchTask, fused_map

__all__ = ["EpisodeOutcome", "EpisodeProgress", "SceneCache", "run_episode", "run_unit"]

logger = logging.getLogger(__name__)


@dataclass
class EpisodeOutcome:
    """A finished episode: the JSON-able ``record`` and, when asked for, the fused map and trajectories."""

    record: dict[str, Any]
    fused_map: np.ndarray | None = None
    trajectories: list[np.ndarray] = field(default_factory=list)
    geometry: GridGeometry | None = None


@dataclass(frozen=True, slots=True)
class EpisodeProgress:
    """Where a running episode is, after a tick: for a progress display (``run_episode(on_tick=...)``).

    ``tick`` counts every tick of the episode, ``steps`` / ``budget_ticks`` those of the current
    subtask ``subtask`` (0-based) of ``n_subtasks``; ``coverage`` is the team's latest sampled
    coverage of the free space (fraction, None before the first sample); ``modes`` each drone's
    last command mode (explore, exploit, ...; "stop" once it stopped).
    """

    tick: int
    steps: int
    budget_ticks: int
    subtask: int
    n_subtasks: int
    coverage: float | None
    modes: tuple[str, ...]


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
    prompts: tuple[str, ...] | None = None,
    on_tick: Callable[[EpisodeProgress], None] | None = None,
) -> EpisodeOutcome:
    """Fly one episode with ``n_agents`` drones under companion config ``cfg``; returns its record.

    The record holds one entry per subtask (success, STOP, false STOP, steps, l*, l, SPL, collisions)
    and the team's coverage over the episode's ticks. ``prompts`` (one per subtask) are the texts
    the drones search for instead of the subtasks' category names (the score stays by category);
    ``on_tick`` is called after every tick.
    """
    if prompts is not None and len(prompts) != len(episode.subtasks):
        raise ValueError(f"{len(prompts)} prompts for {len(episode.subtasks)} subtasks")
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
            prompts,
            on_tick,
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
    prompts: tuple[str, ...] | None = None,
    on_tick: Callable[[EpisodeProgress], None] | None = None,
) -> EpisodeOutcome:
    """The tick loop of :func:`run_episode` on a built world: wiring of plants, agents and the task."""
    sitl_cfg = eval_cfg.sitl_config()
    faults = _faults(eval_cfg, name)
    bus_cfg = eval_cfg.bus_for(name) if name in eval_cfg.configs else eval_cfg.bus
    hub = backends.hub(n_agents, cfg, truth.geometry, bus_cfg, tree.hub())
    ids = list(range(1, n_agents + 1))
    delay = latency_ticks(faults.detector_latency_s, cfg.timing.dt_s)
    detectors = {
        i: _frame_detector(
            backends.detector(scene, sitl_cfg, tree.detector(i)), faults.detector_latency_s, cfg
        )
        for i in ids
    }
    if getattr(world, "camera", None) is not None:  # stored-frame queries re-render at the stored pose
        for d in detectors.values():
            d.render_ids = functools.partial(render_ids, world)
    agents = {i: backends.agent(i, cfg, detectors[i], hub.bus(i), tree.agent(i), n_agents) for i in ids}
    odom = (
        {i: OdometryError(faults.odom_noise, world.pose(i), tree.odometry(i)) for i in ids}
        if faults.odom_noise is not None
        else {}
    )
    clock = LockstepClock()
    plants = {i: LockstepPlant(world, i, detectors[i], clock, odom.get(i)) for i in ids}
    task = SearchTask(
        world,
        truth,
        ids,
        lambda: [agents[i].map_layers() for i in ids],
        cfg.timing.subtask_budget_ticks,
        eval_cfg.coverage_every_ticks,
        stats=lambda: [agents[i].snapshot().get("stats", {}) for i in ids],
        airframe_radius_m=sitl_cfg.vehicle.radius_m,
        airframe_height_m=sitl_cfg.vehicle.height_m,
    )
    dt_s = cfg.timing.dt_s
    tick = 0
    subtasks: list[dict[str, Any]] = []
    modes = ["idle"] * n_agents
    prefetch = getattr(world, "prefetch", None)  # the raster world's; test worlds may lack it
    for k, category in enumerate(episode.subtasks):
        for i in ids:
            agents[i].set_goal(prompts[k] if prompts is not None else category)
        task.before_subtask(k, category)
        while not task.get_termination():
            clock.tick = tick
            time_s = float(world.time_s)
            if prefetch is not None:
                prefetch(ids)  # the camera draws the next drones' frames while the first Agent thinks
            stopped = False
            for i in ids:
                result = mission_step(agents[i], plants[i], backends.observation, tick, time_s)
                if result.command is not None:
                    modes[i - 1] = str(result.command.mode)
                if task.after_agent_step(i, result):
                    modes[i - 1] = "stop"
                    stopped = True
                    break
            if not stopped:
                world.step(dt_s)
                hub.advance()
                task.after_world_step()
            tick += 1
            task.after_tick(tick)
            if on_tick is not None:
                on_tick(
                    EpisodeProgress(
                        tick,
                        task.steps,
                        task.budget_ticks,
                        k,
                        len(episode.subtasks),
                        task.last_coverage,
                        tuple(modes),
                    )
                )
        subtasks.append(task.subtask_record())
    coverage = task.finish(tick)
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
        out.fused_map = fused_map([agents[i].map_layers() for i in ids])
        out.trajectories = task.trajectories()
        out.geometry = truth.geometry
    return out


def _faults(eval_cfg: EvalConfig, name: str) -> FaultConfig:
    """The faults of configuration ``name`` (none for a run outside the eval config, e.g. the demo)."""
    spec = eval_cfg.configs.get(name)
    return spec.faults if spec is not None else FaultConfig()


def render_ids(world: Any, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Instance ids int32 (H, W) and z-depth float32 (H, W) m seen from ``pose`` through ``world``'s
    camera, drawn without depth noise so the live frames' noise stream is the same with or without
    stored-frame queries (a world without a camera raises ValueError)."""
    camera = getattr(world, "camera", None)
    if camera is None:
        raise ValueError("this world has no camera to render a stored pose")
    noise = getattr(camera, "noise", None)
    camera.noise = None
    try:
        frame = camera.render(pose)
    finally:
        camera.noise = noise
    return frame.instance_id, frame.depth_m


def _frame_detector(backend: Any, latency_s: float, cfg: CompanionConfig) -> FrameDetector:
    """The per-drone detector adapter: answers within the tick, or, with a server latency of
    ``latency_s`` > 0, as the companion's worker and client would (:class:`DelayedFrameDetector`)."""
    if latency_s <= 0:
        return FrameDetector(backend)
    return DelayedFrameDetector(backend, latency_s, cfg.timing.dt_s, cfg.perception.timeout_ms)


def _fault_summary(
    hub: Any, detectors: dict[int, FrameDetector], odom: dict[int, OdometryError], delay_ticks: int
) -> dict[str, Any]:
    """What the faults did in one episode: bus deliveries and losses, detector delay, odometry drift."""
    stats = getattr(hub, "stats", None)
    out: dict[str, Any] = {"detector_delay_ticks": int(delay_ticks)}
    delayed = [d for d in detectors.values() if isinstance(d, DelayedFrameDetector)]
    if delayed:  # what the companion's worker and client did with the slow server's replies
        for key in ("answered", "timed_out", "superseded"):
            out[f"detector_{key}"] = sum(int(getattr(d, key)) for d in delayed)
    if isinstance(stats, dict):
        out["bus_deliveries"] = int(stats.get("deliveries", 0))
        out["bus_lost"] = int(stats.get("lost", 0))
    if odom:
        out["odom_error_m"] = [round(o.horizontal_error_m(), 4) for o in odom.values()]
        out["odom_distance_m"] = [round(o.distance_m, 3) for o in odom.values()]
    return out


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
        start_clearance_m=eval_cfg.start_clearance_m,
        start_z_m=start_z_m,
        first_goal_min_geodesic_m=eval_cfg.first_goal_min_geodesic_m,
    )
    return run_episode(name, cfg, spec.n_agents, episode, scene, truth, eval_cfg, backends, keep_artifacts)
