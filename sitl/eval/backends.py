"""The simulated parts the lockstep runner drives, as injectable factories.

:class:`SimBackends` bundles one factory per boundary of an episode (scene, ground truth, world,
detector backend, swarm hub, agent, observation type). :func:`default_backends` wires the real
components (``sitl.scene``, ``sitl.world.lockstep``, ``sitl.detector.backend``, ``companion.link.bus``,
``companion.agent``); tests replace single factories with fakes. :class:`FrameDetector` is the
per-drone adapter that gives an Agent the companion-side ``Detector`` interface on top of the
in-process SITL detector backend.
"""

from __future__ import annotations

import functools
import logging
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import CompanionConfig
from companion.core.grid import GridGeometry
from companion.core.types import Pose
from sitl.config import SitlConfig
from sitl.eval.config import BusSimConfig, EvalConfig
from sitl.eval.groundtruth import GroundTruth

__all__ = ["FrameDetector", "SimBackends", "default_backends", "shared_text_matcher"]

logger = logging.getLogger(__name__)


class FrameDetector:
    """The ``Detector`` an Agent sees: ``detect(prompt, frame_id, rgb)`` answered by the SITL backend.

    The runner registers each rendered frame (instance ids and depth) under its frame id; the
    backend is queried with that frame's ground truth, so the noise model is the same as the
    detector server's. A frame id that was never registered falls back to the latest frame and
    is counted in ``unknown_frames``. Only the last ``keep`` frames are held.

    A stored-frame query (:meth:`detect_stored`, a keyframe of the Agent's memory) is answered from
    the scene at the stored pose: ``render_ids(pose)`` (given by the runner: the world's camera)
    draws the instance ids and depth again, and the backend answers them with the same noise model,
    so answers stay honest for frames long gone from the ``keep`` buffer. Without ``render_ids`` a
    stored query has no answer (None, counted in ``unknown_frames``).
    """

    def __init__(
        self,
        backend: Any,
        keep: int = 4,
        render_ids: Callable[[Pose], tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        self._backend = backend
        self.render_ids = render_ids
        self.stored_queries = 0
        self._frames: OrderedDict[int, tuple[np.ndarray, np.ndarray]] = OrderedDict()
        self._keep = int(keep)
        self.queries = 0
        self.unknown_frames = 0

    def put(self, frame_id: int, instance_id: np.ndarray, depth_m: np.ndarray) -> None:
        """Register the ground truth of frame ``frame_id``."""
        self._frames[int(frame_id)] = (instance_id, depth_m)
        while len(self._frames) > self._keep:
            self._frames.popitem(last=False)

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray | None = None) -> list[Any] | None:
        """Detections of ``prompt`` in frame ``frame_id`` (``rgb`` is not needed: the backend uses ground truth)."""
        self.queries += 1
        item = self._frames.get(int(frame_id))
        if item is None:
            if not self._frames:
                return None
            self.unknown_frames += 1
            item = next(reversed(self._frames.values()))
        return list(self._backend.detect(prompt, item[0], item[1]))

    def detect_stored(
        self, prompt: str, frame_id: int, rgb: np.ndarray | None, pose: Pose, time_s: float
    ) -> list[Any] | None:
        """Detections of ``prompt`` in a stored frame taken at ``pose`` (``time_s``, s, is not needed:
        the scene is static), from the instance ids rendered again at that pose."""
        self.queries += 1
        self.stored_queries += 1
        if self.render_ids is None:
            self.unknown_frames += 1
            return None
        ids, depth = self.render_ids(pose)
        return list(self._backend.detect(prompt, ids, depth))


@dataclass
class SimBackends:
    """Factories of everything an episode needs; every argument that is random gets its own generator.

    - ``scene(seed, sitl_cfg) -> Scene``
    - ``truth(scene, geometry, eval_cfg, companion_cfg) -> GroundTruth``
    - ``world(scene, sitl_cfg, starts, rng) -> World``
    - ``detector(scene, sitl_cfg, rng) -> backend`` with ``detect(prompt, instance_id, depth_m)``
    - ``hub(n_agents, cfg, geometry, bus_cfg, rng) -> hub`` with ``bus(agent_id)`` and ``advance()`` (one tick)
    - ``agent(agent_id, cfg, detector, bus, rng, n_agents) -> Agent``
    - ``observation(rgb=, depth_m=, pose=, tick=, time_s=, frame_id=) -> Observation``
    """

    scene: Callable[[int, SitlConfig], Any]
    truth: Callable[[Any, GridGeometry, EvalConfig, CompanionConfig], GroundTruth]
    world: Callable[[Any, SitlConfig, list[Pose], np.random.Generator], Any]
    detector: Callable[[Any, SitlConfig, np.random.Generator], Any]
    hub: Callable[[int, CompanionConfig, GridGeometry, BusSimConfig, np.random.Generator], Any]
    agent: Callable[..., Any]
    observation: Callable[..., Any]


def _scene(seed: int, sitl_cfg: SitlConfig) -> Any:
    from sitl.scene.generate import generate_house

    return generate_house(int(seed), sitl_cfg.scene)


def _truth(scene: Any, geometry: GridGeometry, eval_cfg: EvalConfig, cfg: CompanionConfig) -> GroundTruth:
    z_m = eval_cfg.truth_z_m if eval_cfg.truth_z_m is not None else cfg.altitude.inspect_m
    return GroundTruth.from_scene(
        scene,
        geometry,
        radius_m=cfg.planner.airframe_radius_m,
        z_m=z_m,
        viewpoint_radius_m=eval_cfg.viewpoint_radius_m,
        success_radius_m=eval_cfg.success_radius_m,
    )


_COLLIDERS: OrderedDict[int, tuple[Any, float, Any]] = OrderedDict()


def _world(scene: Any, sitl_cfg: SitlConfig, starts: list[Pose], rng: np.random.Generator) -> Any:
    """A World of ``scene``; the voxel collider (deterministic, ~0.5 s to build) is shared per scene."""
    from sitl.world.collision import VoxelCollider
    from sitl.world.lockstep import World

    voxel_m = sitl_cfg.vehicle.collision_voxel_m
    hit = _COLLIDERS.get(id(scene))
    if hit is None or hit[0] is not scene or hit[1] != voxel_m:
        hit = (scene, voxel_m, VoxelCollider(scene, voxel_m))
        _COLLIDERS[id(scene)] = hit
        while len(_COLLIDERS) > 2:
            _COLLIDERS.popitem(last=False)
    return World(scene, sitl_cfg, starts, rng, collider=hit[2])


@functools.lru_cache(maxsize=1)
def _matcher() -> Any:
    """One sentence-transformers matcher per process (loading it takes seconds)."""
    from sitl.detector.textmatch import TextMatcher

    return TextMatcher()


def shared_text_matcher() -> Any:
    """The process's text matcher of the SITL detector backend (the demo resolves --target with it)."""
    return _matcher()


def _detector(scene: Any, sitl_cfg: SitlConfig, rng: np.random.Generator) -> Any:
    from sitl.detector.backend import SitlDetectorBackend

    return SitlDetectorBackend(scene, sitl_cfg.detector, rng, _matcher())


class _HubAdapter:
    """Gives the runner ``bus(agent_id)`` and ``advance()`` on top of ``companion.link.bus.InMemoryHub``."""

    def __init__(
        self,
        n_agents: int,
        cfg: CompanionConfig,
        geometry: GridGeometry,
        bus_cfg: BusSimConfig,
        rng: np.random.Generator,
    ) -> None:
        from companion.link.bus import InMemoryHub
        from companion.link.messages import geometry_checksum

        self.hub = InMemoryHub(
            cfg.swarm,
            geometry_checksum(geometry, cfg.map.n_channels),
            rng,
            cfg.timing.dt_s,
            latency_ticks=bus_cfg.latency_ticks,
            loss_prob=bus_cfg.loss_prob,
        )
        self._buses = {i: self.hub.endpoint(i) for i in range(1, n_agents + 1)}

    def bus(self, agent_id: int) -> Any:
        """Drone ``agent_id``'s endpoint."""
        return self._buses[agent_id]

    def advance(self) -> None:
        """One tick of hub time."""
        self.hub.step()

    @property
    def stats(self) -> dict[str, int]:
        """The hub's counters (``deliveries``, ``lost``, ...)."""
        return dict(self.hub.stats)


def _agent(agent_id: int, cfg: CompanionConfig, detector: Any, bus: Any, rng: Any, n_agents: int) -> Any:
    from companion.agent import Agent

    return Agent(agent_id, cfg, detector, bus, rng, n_agents)


def _observation(rgb: Any, depth_m: Any, pose: Pose, tick: int, time_s: float, frame_id: int = -1) -> Any:
    from companion.agent import Observation

    return Observation(rgb=rgb, depth_m=depth_m, pose=pose, tick=tick, time_s=time_s, frame_id=frame_id)


def default_backends() -> SimBackends:
    """The real simulated world, SITL detector backend, in-memory swarm bus and companion Agent."""
    return SimBackends(
        scene=_scene,
        truth=_truth,
        world=_world,
        detector=_detector,
        hub=_HubAdapter,
        agent=_agent,
        observation=_observation,
    )
