"""GOAT-style episodes: a scene seed, start poses for the swarm and a sequence of object subtasks.

An episode is a pure function of (scene seed, episode index) and the scene's ground truth, so every
configuration of a comparison flies the same episode list. All randomness of an episode (its layout,
the world, the detector noise, the swarm bus and each agent) comes from one numpy ``SeedSequence``
tree rooted at ``(scene_seed, index)`` (:class:`RngTree`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from companion.core.types import Pose
from sitl.eval.groundtruth import GroundTruth

__all__ = ["Episode", "EpisodeError", "RngTree", "generate_episode", "parse_seed_range"]

logger = logging.getLogger(__name__)


class EpisodeError(ValueError):
    """An episode cannot be generated for this scene (one-line message)."""


class RngTree:
    """Independent generators for every random part of one episode, from ``SeedSequence((seed, index))``.

    Children have fixed spawn keys, so a drone's stream does not depend on how many drones fly:
    0 = episode layout, 1 = world, 2 = detector noise, 3 = swarm bus, 100 + i = drone i (1-based),
    200 + i = drone i's detector, 300 + i = drone i's odometry error (only drawn from when the
    configuration injects odometry noise, so the other streams are the same with or without it).
    """

    def __init__(self, scene_seed: int, index: int) -> None:
        self.entropy = (int(scene_seed), int(index))

    def _child(self, key: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence(entropy=self.entropy, spawn_key=(key,)))

    def episode(self) -> np.random.Generator:
        return self._child(0)

    def world(self) -> np.random.Generator:
        return self._child(1)

    def detector(self, agent_id: int | None = None) -> np.random.Generator:
        return self._child(2 if agent_id is None else 200 + int(agent_id))

    def hub(self) -> np.random.Generator:
        return self._child(3)

    def agent(self, agent_id: int) -> np.random.Generator:
        return self._child(100 + int(agent_id))

    def odometry(self, agent_id: int) -> np.random.Generator:
        return self._child(300 + int(agent_id))


@dataclass(frozen=True)
class Episode:
    """One episode: ``starts`` holds ``max_agents`` start poses (a run with n drones uses the first n)."""

    scene_seed: int
    index: int
    starts: tuple[Pose, ...]
    subtasks: tuple[str, ...]

    def starts_for(self, n_agents: int) -> list[Pose]:
        """The first ``n_agents`` start poses."""
        if n_agents > len(self.starts):
            raise EpisodeError(f"episode has {len(self.starts)} starts, {n_agents} drones asked for")
        return list(self.starts[:n_agents])


def _draw_starts(
    truth: GroundTruth,
    start_xy: tuple[float, float],
    n: int,
    radius_m: float,
    min_sep_m: float,
    z_m: float,
    rng: np.random.Generator,
    clearance_m: float = 0.0,
) -> tuple[Pose, ...]:
    geo = truth.geometry
    free = truth.free
    if clearance_m > 0.0:
        # keep only cells at least clearance_m beyond the airframe from anything (free is already
        # shrunk by the airframe radius); fall back to all free cells where none is that clear
        clear = ndimage.distance_transform_edt(free) * geo.cell_m >= clearance_m + 0.5 * geo.cell_m
        if clear.any():
            free = clear
    rows, cols = np.nonzero(free)
    xs, ys = geo.cell_to_world(rows, cols)
    d = np.hypot(xs - start_xy[0], ys - start_xy[1])
    # widen the start area until it holds enough separated cells (small houses, cluttered halls)
    for grow in (1.0, 1.5, 2.0, 3.0, 4.0):
        near = np.nonzero(d <= radius_m * grow)[0]
        if near.size >= n:
            break
    if near.size < n:
        raise EpisodeError(f"start area around {start_xy} has only {near.size} free cells for {n} drones")
    order = rng.permutation(near)
    chosen: list[tuple[float, float]] = []
    for k in order:
        p = (float(xs[k]), float(ys[k]))
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) >= min_sep_m for q in chosen):
            chosen.append(p)
            if len(chosen) == n:
                break
    if len(chosen) < n:
        raise EpisodeError(f"cannot place {n} drones {min_sep_m} m apart near {start_xy}")
    yaws = rng.uniform(-math.pi, math.pi, size=n)
    return tuple(Pose(x, y, z_m, float(yaw)) for (x, y), yaw in zip(chosen, yaws, strict=True))


def _draw_subtasks(categories: list[str], n: int, rng: np.random.Generator) -> tuple[str, ...]:
    if not categories:
        raise EpisodeError("scene has no category with a reachable viewpoint")
    out: list[str] = []
    while len(out) < n:
        # without replacement while categories last, then a fresh permutation (no immediate repeat)
        perm = [categories[i] for i in rng.permutation(len(categories))]
        if out and len(perm) > 1 and perm[0] == out[-1]:
            perm.append(perm.pop(0))
        out.extend(perm[: n - len(out)])
    return tuple(out)


def _far_first(
    truth: GroundTruth,
    starts: tuple[Pose, ...],
    subtasks: tuple[str, ...],
    min_geodesic_m: float,
    rng: np.random.Generator,
) -> tuple[str, ...]:
    """``subtasks`` with a first goal at least ``min_geodesic_m`` (geodesic) from every start.

    A first goal that is nearer is replaced by one drawn from the categories that are far enough
    (other than the second goal, so no goal follows itself); when only the second goal is far enough
    the first two trade places (if that makes no repeat). The sequence is unchanged, and ``rng``
    untouched, when the first goal already qualifies."""
    xy = [(p.x_m, p.y_m) for p in starts]

    def far(category: str) -> bool:
        return truth.shortest_m(category, xy) >= min_geodesic_m

    if min_geodesic_m <= 0 or far(subtasks[0]):
        return subtasks
    banned = subtasks[1] if len(subtasks) > 1 else None
    pool = [c for c in truth.categories() if c != banned and far(c)]
    if pool:
        return (pool[int(rng.integers(len(pool)))], *subtasks[1:])
    if banned is not None and far(banned) and (len(subtasks) < 3 or subtasks[2] != subtasks[0]):
        return (banned, subtasks[0], *subtasks[2:])
    raise EpisodeError(f"no category is {min_geodesic_m} m (geodesic) or more from every start")


def generate_episode(
    truth: GroundTruth,
    start_xy: tuple[float, float],
    scene_seed: int,
    index: int,
    n_subtasks: int,
    max_agents: int,
    start_radius_m: float,
    start_min_sep_m: float,
    start_z_m: float,
    first_goal_min_geodesic_m: float = 0.0,
    start_clearance_m: float = 0.0,
) -> Episode:
    """The episode ``index`` of scene ``scene_seed``: starts in free space near ``start_xy``, subtasks
    drawn from the categories with a reachable viewpoint. Starts are at height ``start_z_m`` (m),
    at least ``start_min_sep_m`` apart, within ``start_radius_m`` of the start point (widened if needed).
    As in Habitat/GOAT episodes, the first goal's nearest viewpoint is at least
    ``first_goal_min_geodesic_m`` (geodesic) from every start, so a subtask never begins solved.
    A start keeps ``start_clearance_m`` beyond the airframe radius from walls and furniture (nobody
    launches a drone touching a wall; where no cell of the start area is that clear, any free one).
    """
    rng = RngTree(scene_seed, index).episode()
    starts = _draw_starts(
        truth, start_xy, max_agents, start_radius_m, start_min_sep_m, start_z_m, rng, start_clearance_m
    )
    subtasks = _draw_subtasks(truth.categories(), n_subtasks, rng)
    subtasks = _far_first(truth, starts, subtasks, first_goal_min_geodesic_m, rng)
    return Episode(int(scene_seed), int(index), starts, subtasks)


def parse_seed_range(text: str) -> list[int]:
    """``"A-B"`` (inclusive) or ``"A"`` -> list of seeds; raises ValueError with one line."""
    s = text.strip()
    try:
        if "-" in s:
            a, b = s.split("-", 1)
            first, last = int(a), int(b)
        else:
            first = last = int(s)
    except ValueError:
        raise ValueError(f"bad seed range {text!r} (expected A-B or A)") from None
    if first < 0 or last < first:
        raise ValueError(f"bad seed range {text!r} (need 0 <= A <= B)")
    return list(range(first, last + 1))
