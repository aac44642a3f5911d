"""Detector answers that arrive ticks after the frame they were asked about.

A :class:`DeferredDetector` takes a query with ``submit`` and later hands back the answers that have
arrived with ``collect``: ``(frame_id, detections)``, detections None for "no answer". The lockstep
evaluation uses one to model detector latency (``sitl.eval.faults.DelayedFrameDetector``). The Agent
keeps what it needs to fuse each answer (the frame's map projection, depth and pose) in
:class:`PendingQueries`, so a late answer is fused with the frame it was asked about, never with the
current one. An answer that comes later than the companion's worker could possibly deliver it
(:func:`max_wait_ticks`: a query waits behind at most one in flight, and each takes at most the
client's deadline ``timeout_ms``) counts as no answer.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar, runtime_checkable

import numpy as np

from companion.config import PerceptionConfig
from companion.perception.protocol import Detection

__all__ = ["DeferredDetector", "PendingQueries", "PendingQuery", "max_wait_ticks"]

log = logging.getLogger(__name__)

C = TypeVar("C")


@runtime_checkable
class DeferredDetector(Protocol):
    """A detector whose answers come back on a later tick."""

    def submit(self, prompt: str, frame_id: int, rgb: np.ndarray) -> None:
        """Ask for ``prompt`` in frame ``frame_id`` (``rgb`` uint8 (H, W, 3)); the answer comes from collect."""
        ...

    def collect(self) -> list[tuple[int, list[Detection] | None]]:
        """The answers that arrived since the last call: (frame id, detections or None)."""
        ...


def max_wait_ticks(cfg: PerceptionConfig, dt_s: float) -> int:
    """Ticks of ``dt_s`` seconds by which an answer has come: ``2 * timeout_ms``, rounded up.

    The companion's worker (:class:`~companion.perception.background.BackgroundDetector`) holds one
    query in flight and one waiting, and the client ends each query by its deadline ``timeout_ms``
    (:class:`~companion.perception.client.DetectorClient`), so a query is answered (or given up on)
    at most two deadlines after it was submitted.
    """
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    return int(math.ceil(round(2 * cfg.timeout_ms / (1000.0 * dt_s), 9)))


@dataclass(frozen=True, slots=True)
class PendingQuery(Generic[C]):
    """A query in flight: asked on tick ``tick`` about frame ``frame_id``; ``context`` is what fusing needs."""

    frame_id: int
    tick: int
    context: C


class PendingQueries(Generic[C]):
    """Queries in flight by frame id; an answer more than ``max_age_ticks`` after its query is too late."""

    def __init__(self, max_age_ticks: int) -> None:
        if max_age_ticks < 0:
            raise ValueError(f"max_age_ticks must be >= 0, got {max_age_ticks}")
        self.max_age_ticks = int(max_age_ticks)
        self._items: dict[int, PendingQuery[C]] = {}

    def __len__(self) -> int:
        return len(self._items)

    def live_waiting(self) -> int:
        """How many live-frame queries (frame id >= 0; stored frames have negative ids) still wait."""
        return sum(1 for fid in self._items if fid >= 0)

    def add(self, query: PendingQuery[C]) -> None:
        """Hold ``query`` until its answer arrives (a second query about the same frame replaces it)."""
        self._items[int(query.frame_id)] = query

    def take(self, frame_id: int) -> PendingQuery[C] | None:
        """The query about ``frame_id``, removed; None if none is in flight (never asked, or expired)."""
        return self._items.pop(int(frame_id), None)

    def too_late(self, query: PendingQuery[C], now_tick: int) -> bool:
        """Whether an answer to ``query`` arriving on ``now_tick`` is past the client's wait."""
        return int(now_tick) - query.tick > self.max_age_ticks

    def expire(self, now_tick: int) -> list[PendingQuery[C]]:
        """Remove and return the queries whose answer can no longer come in time (oldest first)."""
        old = [q for q in self._items.values() if self.too_late(q, now_tick)]
        for q in old:
            del self._items[q.frame_id]
        return sorted(old, key=lambda q: q.tick)

    def resolve(
        self, answers: Iterable[Any], now_tick: int, stats: Counter[str]
    ) -> list[tuple[C, list[Detection] | None]]:
        """Match ``answers`` (from ``collect`` on tick ``now_tick``) to their queries, then expire the rest.

        Returns (context, detections) in the order to fuse them, detections None = no answer (an
        answer past the client's wait, or a query whose wait ran out). Counted in ``stats``:
        ``late_answers`` used after their query's tick (an answer on its own tick is not late),
        ``late_answer_timeout`` past the wait, ``late_answer_dropped`` about no query in flight (an
        earlier goal's frame), ``late_answer_bad`` not a (frame id, detections) pair.
        """
        out: list[tuple[C, list[Detection] | None]] = []
        for item in answers:
            try:
                frame_id, dets = item
                q = self.take(int(frame_id))
            except (TypeError, ValueError):
                stats["late_answer_bad"] += 1
                continue
            if q is None:
                stats["late_answer_dropped"] += 1
                continue
            late = self.too_late(q, now_tick)
            if late:
                stats["late_answer_timeout"] += 1
            elif int(now_tick) > q.tick:  # an answer on its own tick (a synchronous detector) is not late
                stats["late_answers"] += 1
            out.append((q.context, None if late else dets))
        for q in self.expire(now_tick):
            stats["late_answer_timeout"] += 1
            out.append((q.context, None))
        return out

    def clear(self) -> None:
        """Forget every query in flight (a new goal: answers about the old one are not wanted)."""
        self._items.clear()
