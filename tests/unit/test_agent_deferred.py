"""The Agent with a detector whose answers arrive ticks later (companion.perception.deferred).

A late answer must be fused with the map projection, depth and pose of the frame it was asked
about, exactly as if it had arrived at once, never with the frame of the tick it arrives on; an
answer later than the client's wait counts as no answer. The world is the analytic room of
``tests.unit.projection_scenes`` seen from fixed poses.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from companion.agent import Agent, Observation
from companion.config import CompanionConfig
from companion.core.projection import project_mask
from companion.core.types import Pose
from companion.perception.deferred import DeferredDetector, PendingQueries, PendingQuery, max_wait_ticks
from companion.perception.protocol import Detection
from tests.unit.agent_helpers import OBJECT, BoxDetector, small_config
from tests.unit.projection_scenes import render_depth, room_boxes

P0 = Pose(-1.0, -0.2, 1.31, 0.35)  # the chair-sized OBJECT is in view
P1 = Pose(-0.2, 0.6, 1.31, -1.2)  # where the drone is when late answers arrive


class LateBoxDetector:
    """BoxDetector's answer for the frame asked about, handed back ``delay`` collect calls later.

    The Agent calls ``collect`` once per tick, so ``delay`` is in ticks.
    """

    def __init__(self, inner: BoxDetector, delay: int) -> None:
        self.inner = inner
        self.delay = delay
        self._tick = 0
        self._queue: deque[tuple[int, int, list[Detection] | None]] = deque()

    def submit(self, prompt: str, frame_id: int, rgb: np.ndarray) -> None:
        self._queue.append((self._tick + self.delay, frame_id, self.inner.detect(prompt, frame_id, rgb)))

    def collect(self) -> list[tuple[int, list[Detection] | None]]:
        out = []
        while self._queue and self._queue[0][0] <= self._tick:
            _, fid, dets = self._queue.popleft()
            out.append((fid, dets))
        self._tick += 1
        return out


def _obs(cfg: CompanionConfig, pose: Pose, tick: int) -> Observation:
    rgb = np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8)
    depth = render_depth(room_boxes() + [OBJECT], pose, cfg.camera)
    return Observation(rgb, depth, pose, tick, tick * cfg.timing.dt_s)


def _agent(cfg: CompanionConfig, det: object) -> Agent:
    a = Agent(1, cfg, det, None, np.random.default_rng(0), 1, (0.0, 0.0))  # type: ignore[arg-type]
    a.set_goal("chair")
    return a


def _poses(ticks: int) -> list[Pose]:
    return [P0] + [P1] * (ticks - 1)


def test_late_detection_is_fused_k_ticks_later_at_the_frame_pose() -> None:
    """Asked on tick 0 (pose P0), answered k = 2 ticks later while the drone is at P1: nothing is fused
    before tick k; on tick k the candidate goal and the value map are exactly those of an agent that got
    the same answer on tick 0, and the candidate is where the frame-0 projection puts it, not P1's."""
    cfg = small_config()
    cfg.agent = cfg.agent.model_copy(
        update={"lookaround_ticks": 0}
    )  # queries at the paper's rate from tick 0
    k = 2
    assert k < cfg.perception.query_every_ticks and k <= max_wait_ticks(cfg.perception, cfg.timing.dt_s)
    sync_det = BoxDetector(cfg)
    sync = _agent(cfg, sync_det)
    late_inner = BoxDetector(cfg)
    late_det = LateBoxDetector(late_inner, k)
    assert isinstance(late_det, DeferredDetector) and not isinstance(sync_det, DeferredDetector)
    late = _agent(cfg, late_det)
    sync_det.pose = late_inner.pose = P0
    first = sync_det.detect("chair", 0, np.zeros((1, 1, 3), np.uint8))
    assert first, "the object must be in view from P0"
    for t, pose in enumerate(_poses(k + 1)):
        sync_det.pose = late_inner.pose = pose
        sync.step(_obs(cfg, pose, t))
        late.step(_obs(cfg, pose, t))
        if t < k:
            assert late.subtask.candidate is None and late.stats["late_answers"] == 0, (
                f"fused early, tick {t}"
            )
            assert np.array_equal(late.value_map.mean, np.full_like(late.value_map.mean, cfg.value_map.mu0))
    assert late.stats["late_answers"] == 1 and late.stats["gated"] == 1 == sync.stats["gated"]
    assert sync.subtask.candidate is not None and late.subtask.candidate is not None
    assert late.subtask.candidate[0] == sync.subtask.candidate[0]
    np.testing.assert_array_equal(late.value_map.mean, sync.value_map.mean)
    np.testing.assert_array_equal(late.value_map.var, sync.value_map.var)
    # fusing the same mask with the current frame (depth and pose at P1) would put it elsewhere
    d1 = render_depth(room_boxes() + [OBJECT], P1, cfg.camera)
    rc = project_mask(first[0].mask, d1, P1, cfg.camera, cfg.map, late.geometry)
    if rc.shape[0]:
        wrong = late.geometry.cell_to_world(rc[:, 0].mean(), rc[:, 1].mean())
        assert math.dist(wrong, late.subtask.candidate[0]) > 0.3


def test_answer_past_the_client_wait_is_no_answer() -> None:
    """An answer arriving later than the worker can deliver one (max_wait_ticks) is counted as a timeout
    and not fused."""
    cfg = small_config()
    k = max_wait_ticks(cfg.perception, cfg.timing.dt_s) + 1
    inner = BoxDetector(cfg)
    late = _agent(cfg, LateBoxDetector(inner, k))
    for t, pose in enumerate(_poses(k + 1)):
        inner.pose = pose
        late.step(_obs(cfg, pose, t))
    assert late.stats["late_answer_timeout"] >= 1 and late.stats["late_answers"] == 0
    assert late.stats["gated"] == 0 and late.subtask.candidate is None
    assert late.stats["no_answer"] == late.stats["queries"] >= 1


def test_pending_queries_bookkeeping() -> None:
    """Answers are matched by frame id; unknown ids and malformed items are dropped and counted;
    a query whose wait ran out is expired as no answer; the wait is two deadlines, 2 x 1000 ms / 250 ms
    = 8 ticks (rounded up: 2 x 300 ms / 250 ms = 3 ticks)."""
    from collections import Counter

    perception = CompanionConfig().perception
    assert max_wait_ticks(perception, 0.25) == 8
    assert max_wait_ticks(perception.model_copy(update={"timeout_ms": 300}), 0.25) == 3
    pq: PendingQueries[str] = PendingQueries(2)
    pq.add(PendingQuery(10, 10, "a"))
    pq.add(PendingQuery(13, 13, "b"))
    stats: Counter[str] = Counter()
    got = pq.resolve([(10, []), (99, []), "junk"], 11, stats)
    assert got == [("a", [])] and len(pq) == 1
    assert stats == Counter(late_answers=1, late_answer_dropped=1, late_answer_bad=1)
    assert pq.resolve([], 16, stats) == [("b", None)] and stats["late_answer_timeout"] == 1 and len(pq) == 0


def test_synchronous_detector_takes_the_same_path_and_is_not_late() -> None:
    """A synchronous detector is wrapped as submit/collect (ImmediateDetector): its answer is fused on
    the tick it was asked, counted as a query, never as a late answer, and nothing stays in flight."""
    from companion.perception.immediate import ImmediateDetector

    cfg = small_config()
    det = BoxDetector(cfg)
    det.pose = P0
    a = _agent(cfg, det)
    assert isinstance(a._queries, ImmediateDetector) and isinstance(a._queries, DeferredDetector)
    a.step(_obs(cfg, P0, 0))
    assert a.stats["queries"] == 1 and a.stats["late_answers"] == 0 and a.stats["gated"] == 1
    assert len(a.subtask.pending) == 0 and a.subtask.candidate is not None


def test_set_goal_replaces_the_whole_subtask_state() -> None:
    """Everything of one prompt lives in Agent.subtask; set_goal makes a new one, so no per-prompt
    field (candidate, confirmation window, queries in flight, tick, ...) survives into the next subtask."""
    from dataclasses import fields

    from companion.agent import SubtaskState

    cfg = small_config()
    inner = BoxDetector(cfg)
    inner.pose = P0
    a = _agent(cfg, LateBoxDetector(inner, 5))
    for t in range(cfg.perception.query_every_ticks + 1):
        a.step(_obs(cfg, P0, t))
    old = a.subtask
    assert old.tick > 0 and len(old.pending) > 0 and old.assignment is not None
    a.set_goal("table")
    new = a.subtask
    assert new is not old and new.prompt == "table" and a.prompt == "table"
    fresh = a._new_subtask("table")
    for f in fields(SubtaskState):
        if f.name in ("gate", "pending", "path"):
            continue
        assert getattr(new, f.name) == getattr(fresh, f.name), f.name
    assert new.gate is not old.gate and new.gate.history == ()
    assert new.pending is not old.pending and len(new.pending) == 0 and new.path.shape == (0, 2)
