"""Ask the detector about the past first: the keyframe memory re-queried on a new prompt (issue 16).

:class:`MemorySearch` owns one drone's :class:`~companion.core.keyframes.KeyframeMemory`. The Agent
offers it every frame it maps (with the projection's view cells); the memory outlives
:meth:`~companion.agent.Agent.set_goal` and is dropped with the Agent. On a new prompt
(:meth:`MemorySearch.start`) every keyframe kept so far is queued; on each tick (:meth:`MemorySearch.
submit`) up to ``memory.queries_per_tick`` of them, most promising first by the new prompt's value
map (re-ranked every tick; with ``memory.focus``, once a stored frame's answer gates,
:meth:`MemorySearch.focus` puts the frames that saw the same place first), are decoded, projected
with their own depth and pose, and submitted to the detector as *stored-frame* queries beside the
live one. Their answers take the live path (same
:class:`~companion.perception.deferred.PendingQueries`, the same gate, the same confirmation, the
same inspect candidate); the query's context carries ``from_memory=True`` so the Agent can count
and report them.

A stored-frame query is ``submit_stored(prompt, frame_id, rgb, pose, time_s)`` on the deferred
detector (frame ids are negative: ``-1 - key``, never a live stream frame); ``stored_room()``, where
the detector has it, says how many it takes now, so a busy detector worker is never flooded. A
detector without ``submit_stored`` gets no memory queries (counted in ``memory_unsupported``).
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig
from companion.core.grid import GridGeometry
from companion.core.keyframes import Keyframe, KeyframeMemory
from companion.core.projection import LocalObservation, project_depth
from companion.core.types import Pose
from companion.perception.deferred import PendingQueries, PendingQuery

__all__ = ["FrameContext", "MemorySearch", "stored_frame_id"]

log = logging.getLogger(__name__)


class FrameContext(NamedTuple):
    """What fusing one detector answer needs: the frame's projection, depth (m), pose, whether
    the frame came from the keyframe memory, and the subtask tick it was taken on (-1: a stored frame)."""

    local: LocalObservation
    depth_m: NDArray[np.float32]
    pose: Pose
    from_memory: bool = False
    subtask_tick: int = -1


def stored_frame_id(key: int) -> int:
    """The query frame id of keyframe ``key``: negative, so it never meets a live frame id (>= 0)."""
    return -1 - int(key)


class MemorySearch:
    """The keyframe memory of one drone and its re-query on a new prompt (None memory when disabled)."""

    def __init__(self, cfg: CompanionConfig, geometry: GridGeometry) -> None:
        self.cfg = cfg
        self.geometry = geometry
        self.memory: KeyframeMemory | None = (
            KeyframeMemory(cfg.memory, geometry.width_cells, geometry.cell_m) if cfg.memory.enabled else None
        )
        self._time_s: dict[int, float] = {}  # capture time of each keyframe by key, s
        self._queue: set[int] = set()  # keys still to ask about for this prompt
        self._focus: NDArray[np.int64] = np.zeros(0, dtype=np.int64)  # coarse cells of gated answers

    @property
    def queued(self) -> int:
        """Keyframes not yet asked about for the current prompt."""
        return len(self._queue)

    def offer(
        self,
        rgb: NDArray[np.uint8],
        depth_m: NDArray[np.float32],
        pose: Pose,
        tick: int,
        time_s: float,
        local: LocalObservation,
        stats: Counter[str],
    ) -> None:
        """Offer one mapped frame to the memory (its view cells are ``local``'s explored cells)."""
        mem = self.memory
        if mem is None:
            return
        try:
            kept = mem.offer(rgb, depth_m, pose, tick, local.explored_rc)
        except (
            ValueError,
            TypeError,
            AttributeError,
        ) as err:  # a frame that cannot be stored: dropped, counted
            stats["memory_bad_frame"] += 1
            log.warning("frame not stored: %s", err)
            return
        if kept:
            self._time_s[mem.frames[-1].key] = float(time_s)
        if len(self._time_s) > 2 * len(mem):  # forget the times of evicted frames
            live = {f.key for f in mem.frames}
            self._time_s = {k: t for k, t in self._time_s.items() if k in live}
        stats["memory_frames"] = len(mem)
        stats["memory_bytes"] = mem.nbytes

    def start(self, queries: Any, stats: Counter[str]) -> None:
        """A new prompt: queue every keyframe kept so far (none when the detector cannot take
        stored-frame queries)."""
        self._queue.clear()
        self._focus = np.zeros(0, dtype=np.int64)
        mem = self.memory
        if mem is None or len(mem) == 0 or queries is None:
            return
        if not callable(getattr(queries, "submit_stored", None)):
            stats["memory_unsupported"] += 1
            return
        self._queue = {f.key for f in mem.frames}

    def focus(self, goal_rc: NDArray[np.integer]) -> None:
        """A stored frame's answer gated with its mask on map cells ``goal_rc`` (N, 2) (row, col):
        the frames that saw those cells are asked next (most of them first), so a second view of
        the same object can confirm it."""
        if self.memory is None:
            return
        self._focus = np.union1d(self._focus, self.memory.coarse_cells(goal_rc))

    def stop(self) -> None:
        """Ask nothing more for this prompt (the goal is confirmed)."""
        self._queue.clear()

    def submit(
        self,
        queries: Any,
        prompt: str,
        value_mean: NDArray[np.floating],
        tick: int,
        pending: PendingQueries[FrameContext],
        stats: Counter[str],
    ) -> int:
        """Submit this tick's stored-frame queries (most promising first by ``value_mean``, float
        (W, W)); each goes into ``pending`` with its own frame's context. Returns how many."""
        mem = self.memory
        if mem is None or not self._queue:
            return 0
        n = self.cfg.memory.queries_per_tick
        room = getattr(queries, "stored_room", None)
        frames = mem.frames
        alive = {f.key for f in frames}
        self._queue &= alive  # frames evicted or replaced since the prompt are gone
        ranked = [f for f in mem.ranked(value_mean) if f.key in self._queue]
        if self._focus.size:  # stable: among equal overlaps the value-map order is kept
            ranked.sort(key=lambda f: -np.intersect1d(f.cells, self._focus, assume_unique=True).size)
        sent = 0
        for f in ranked:
            if sent >= n or (callable(room) and int(room()) <= 0):  # a busy worker takes no more now
                break
            self._queue.discard(f.key)
            if self._submit_one(queries, prompt, f, tick, pending, stats):
                sent += 1
        return sent

    def _submit_one(
        self,
        queries: Any,
        prompt: str,
        frame: Keyframe,
        tick: int,
        pending: PendingQueries[FrameContext],
        stats: Counter[str],
    ) -> bool:
        cfg = self.cfg
        try:
            rgb, depth = frame.rgb(), frame.depth_m()
            local = project_depth(depth, frame.pose, cfg.camera, cfg.map, self.geometry, cfg.value_map)
        except (ValueError, TypeError, AttributeError) as err:  # a frame that no longer decodes
            stats["memory_bad_frame"] += 1
            log.warning("keyframe %d dropped: %s", frame.key, err)
            return False
        frame_id = stored_frame_id(frame.key)
        time_s = self._time_s.get(frame.key, frame.tick * cfg.timing.dt_s)
        try:
            queries.submit_stored(prompt, frame_id, rgb, frame.pose, time_s)
        except Exception as err:  # an adapter that raises: no answer, as for a live query
            stats["detector_error"] += 1
            log.warning("stored-frame query failed: %s", err)
            return False
        pending.add(PendingQuery(frame_id, tick, FrameContext(local, depth, frame.pose, True)))
        stats["memory_queries"] += 1
        return True
