"""What only the evaluation does around the shared mission step: scoring, coverage, termination.

:class:`SearchTask` follows one episode's subtasks on the lockstep world. The runner
(:mod:`sitl.eval.runner`) calls its hooks in one fixed order, as dm_control's ``Environment.step``
calls its task's:

1. ``before_subtask(k, category)``: start positions, collision counts, the shortest path l*;
2. per tick, per drone in id order: :func:`companion.mission.mission_step`, then
   ``after_agent_step(i, result)`` (a STOP ends the tick: later drones do not step);
3. if nobody stopped: the world steps, the bus advances, ``after_world_step()`` (paths grow);
4. ``after_tick(tick)`` (coverage every ``coverage_every_ticks``), then ``get_termination()``;
5. ``subtask_record()`` after the subtask, ``finish(tick)`` after the episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from companion.mission import StepResult, StepStatus
from sitl.eval.groundtruth import GroundTruth
from sitl.eval.metrics import path_length_m, spl_term

__all__ = ["SearchTask", "coverage", "fused_map"]

XY = tuple[float, float]
MapsOf = Callable[[], Sequence[dict[str, np.ndarray]]]
StatsOf = Callable[[], Sequence[dict[str, Any]]]

HANDOFF_STATS = ("goals_announced", "peer_goals", "checks", "checks_rejected")
"""Agent counters whose per-subtask increase the record reports: GoalFound messages sent, peers' goals
marked, goal checks begun before a STOP and checks that rejected their goal."""


def fused_map(layers: Sequence[dict[str, np.ndarray]]) -> np.ndarray | None:
    """Element-wise max of the agents' semantic maps (uint8 (C, W, W)); None if they have none."""
    maps = [m for m in (lay.get("semantic_map") for lay in layers) if isinstance(m, np.ndarray)]
    if not maps:
        return None
    out = maps[0].copy()
    for m in maps[1:]:
        if m.shape == out.shape:
            np.maximum(out, m, out=out)
    return out


def coverage(layers: Sequence[dict[str, np.ndarray]], truth: GroundTruth) -> float | None:
    """Fraction of the true free space explored by the team (channel 1 of any agent's map)."""
    w = truth.geometry.width_cells
    explored = np.zeros((w, w), dtype=bool)
    seen = False
    for lay in layers:
        data = lay.get("semantic_map")
        if isinstance(data, np.ndarray) and data.ndim == 3 and data.shape[1:] == (w, w):
            explored |= data[1] > 0
            seen = True
    return truth.coverage(explored) if seen else None


CLEARANCE_BINS = 50
"""Per-tick drone clearances are counted in 1 cm bins 0..49 cm, and one bin for 50 cm or more (or none near)."""


class SearchTask:
    """Scoring of one episode on ``world`` (``pose``/``vehicle``) for drones ``ids``.

    ``maps()`` gives the agents' map layers (``AgentLike.map_layers``) for the coverage; ``budget_ticks``
    is the step budget of each subtask; ``stats()``, when given, the agents' counters
    (``snapshot()["stats"]``), read at the start and the end of each subtask.

    Per subtask it also counts, from the drones' commands: ``idle_drone_ticks`` (a drone's command
    was ``idle`` while no drone of the team flew to a known goal: the goal unknown and budget left)
    and ``first_exploit_tick`` (the subtask tick at which a drone first flew to a goal it holds as
    found, None if none did).
    """

    def __init__(
        self,
        world: Any,
        truth: GroundTruth,
        ids: list[int],
        maps: MapsOf,
        budget_ticks: int,
        coverage_every_ticks: int,
        stats: StatsOf | None = None,
        airframe_radius_m: float = 0.17,
        airframe_height_m: float = 0.2,
    ) -> None:
        self.world = world
        self.airframe_radius_m = float(airframe_radius_m)
        self.airframe_height_m = float(airframe_height_m)
        self.stats = stats
        self.truth = truth
        self.ids = list(ids)
        self.maps = maps
        self.budget_ticks = int(budget_ticks)
        self.coverage_every_ticks = int(coverage_every_ticks)
        self._coverage: list[list[float]] = []
        self._trajectories: dict[int, list[XY]] = {i: [self._xy(i)] for i in self.ids}
        self._k = -1
        self._category = ""
        self._paths: dict[int, list[XY]] = {}
        self._coll0: dict[int, int] = {}
        self._shortest = math.inf
        self._stopper: int | None = None
        self._steps = 0
        self._clearance_hist = np.zeros(CLEARANCE_BINS + 1, dtype=np.int64)
        self._clearance_min = math.inf
        self._idle_ticks = 0
        self._drone_contacts = 0
        self._touching: set[tuple[int, int]] = set()
        self._idle_now = 0
        self._exploit_now = False
        self._first_exploit: int | None = None
        self._stats0: dict[str, int] = {}

    @property
    def steps(self) -> int:
        """Ticks of the current subtask so far."""
        return self._steps

    @property
    def last_coverage(self) -> float | None:
        """The team's latest sampled coverage of the free space (fraction), None before the first sample."""
        return self._coverage[-1][1] if self._coverage else None

    def _xy(self, i: int) -> XY:
        p = self.world.pose(i)
        return (p.x_m, p.y_m)

    # ------------------------------------------------------------------ hooks, in call order
    def before_subtask(self, k: int, category: str) -> None:
        """Subtask ``k`` (search for ``category``) starts where the drones are."""
        self._k, self._category = k, category
        start_xy = {i: self._xy(i) for i in self.ids}
        self._paths = {i: [start_xy[i]] for i in self.ids}
        self._coll0 = {i: int(self.world.vehicle(i).state.collisions) for i in self.ids}
        self._shortest = self.truth.shortest_m(category, start_xy.values())
        self._stopper = None
        self._steps = 0
        self._clearance_hist[:] = 0
        self._clearance_min = math.inf
        self._idle_ticks = self._idle_now = 0
        self._drone_contacts = 0
        self._touching = self._pairs_touching()
        self._exploit_now = False
        self._first_exploit = None
        self._stats0 = self._handoff_counts()

    def _handoff_counts(self) -> dict[str, int]:
        if self.stats is None:
            return {}
        totals = dict.fromkeys(HANDOFF_STATS, 0)
        for st in self.stats():
            for key in HANDOFF_STATS:
                totals[key] += int(st.get(key, 0))
        return totals

    def after_agent_step(self, i: int, result: StepResult) -> bool:
        """Drone ``i`` stepped; True when its STOP ends the tick (and the subtask)."""
        mode = str(result.command.mode) if result.command is not None else ""
        if mode in ("exploit", "verify"):  # flying to, or looking again at, a goal it holds as found
            self._exploit_now = True
        elif mode == "idle":
            self._idle_now += 1
        if result.status is StepStatus.STOPPED:
            self._stopper = i
            return True
        return False

    def _pairs_touching(self) -> set[tuple[int, int]]:
        """Pairs of drones whose airframe cylinders overlap now (horizontal centre distance under two
        radii and vertical under one height): the world's collider knows only the scene."""
        poses = {i: self.world.pose(i) for i in self.ids}
        out: set[tuple[int, int]] = set()
        for a_i, a in enumerate(self.ids):
            for b in self.ids[a_i + 1 :]:
                pa, pb = poses[a], poses[b]
                if (
                    math.hypot(pa.x_m - pb.x_m, pa.y_m - pb.y_m) < 2.0 * self.airframe_radius_m
                    and abs(pa.z_m - pb.z_m) < self.airframe_height_m
                ):
                    out.add((a, b))
        return out

    def after_world_step(self) -> None:
        """The world moved one tick: the drones' paths grow, each drone's least clearance to the scene
        over the tick (``Multirotor.clearance_m``) goes into the subtask's 1 cm histogram, and pairs of
        drones that came to overlap (sampled once per tick) count as drone-drone contacts."""
        for i in self.ids:
            xy = self._xy(i)
            self._paths[i].append(xy)
            self._trajectories[i].append(xy)
            c = float(self.world.vehicle(i).clearance_m)
            self._clearance_min = min(self._clearance_min, c)
            k = CLEARANCE_BINS if not c < CLEARANCE_BINS / 100.0 else max(0, int(math.floor(c * 100.0)))
            self._clearance_hist[k] += 1
        touching = self._pairs_touching()
        self._drone_contacts += len(touching - self._touching)
        self._touching = touching

    def after_tick(self, tick: int) -> None:
        """Tick ``tick`` (episode count, after the increment) is over: coverage sample every N ticks."""
        if self._exploit_now and self._first_exploit is None:
            self._first_exploit = self._steps
        if not self._exploit_now:
            self._idle_ticks += self._idle_now
        self._idle_now, self._exploit_now = 0, False
        self._steps += 1
        if tick % self.coverage_every_ticks == 0:
            cov = coverage(self.maps(), self.truth)
            if cov is not None:
                self._coverage.append([tick, cov])

    def get_termination(self) -> bool:
        """The subtask is over: a drone STOPped or the budget is spent."""
        return self._stopper is not None or self._steps >= self.budget_ticks

    def subtask_record(self) -> dict[str, Any]:
        """The record of the subtask that just ended (see docs/evaluation.md for each field)."""
        success = False
        path_m: float | None = None
        stopper, shortest = self._stopper, self._shortest
        if stopper is not None:
            x_m, y_m = self._xy(stopper)
            success = self.truth.is_success(self._category, x_m, y_m)
            path_m = path_length_m(np.asarray(self._paths[stopper]))
        scorable = math.isfinite(shortest)
        spl = spl_term(success, shortest, path_m or 0.0) if scorable else 0.0
        rec = {
            "index": self._k,
            "category": self._category,
            "success": bool(success),
            "stopped": stopper is not None,
            "false_stop": stopper is not None and not success,
            "stop_agent": stopper,
            "steps": int(self._steps),
            "shortest_m": float(shortest) if scorable else None,
            "path_m": path_m,
            "spl": float(spl),
            "collisions": int(
                sum(int(self.world.vehicle(i).state.collisions) - self._coll0[i] for i in self.ids)
            ),
            "team_path_m": float(sum(path_length_m(np.asarray(self._paths[i])) for i in self.ids)),
            "min_clearance_m": float(self._clearance_min) if math.isfinite(self._clearance_min) else None,
            "clearance_hist_cm": [int(n) for n in self._clearance_hist],
            "idle_drone_ticks": int(self._idle_ticks),
            "drone_contacts": int(self._drone_contacts),
            "first_exploit_tick": self._first_exploit,
        }
        if self.stats is not None:
            end = self._handoff_counts()
            rec.update({key: end[key] - self._stats0.get(key, 0) for key in HANDOFF_STATS})
        return rec

    def finish(self, tick: int) -> list[list[float]]:
        """The episode is over after ``tick`` ticks: the team's coverage over the episode, [[tick, fraction]],
        with a last sample unless one was taken then."""
        cov = coverage(self.maps(), self.truth)
        if cov is not None and (not self._coverage or self._coverage[-1][0] != tick):
            self._coverage.append([tick, cov])
        return list(self._coverage)

    def trajectories(self) -> list[np.ndarray]:
        """Every drone's flown xy (m), float64 (T + 1, 2), in id order."""
        return [np.asarray(self._trajectories[i], dtype=np.float64) for i in self.ids]
