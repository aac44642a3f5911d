"""The keyframe memory wired into the Agent (companion.memory_search, issue 16).

Every mapped frame is offered to the memory; the memory survives ``set_goal``; on a new prompt its
frames are asked about as stored-frame queries (with their own pose and capture time), and each
answer is fused with its own frame's depth and pose through the live gate, so a goal seen during an
earlier subtask is confirmed without being in view now. The world is the analytic room of
``tests.unit.projection_scenes``; the detector sees the chair-sized OBJECT only for the prompt "chair".
"""

from __future__ import annotations

import threading

import numpy as np

from companion.agent import GOAL_CHANNEL, Agent, Observation
from companion.config import CompanionConfig
from companion.core.types import Pose
from companion.memory_search import stored_frame_id
from companion.perception.background import BackgroundDetector
from companion.perception.protocol import Detection
from tests.unit.agent_helpers import OBJECT, BoxDetector, small_config
from tests.unit.projection_scenes import render_depth, room_boxes

P0 = Pose(-1.0, -0.2, 1.31, 0.35)  # OBJECT in view
P0B = Pose(-1.0, 1.5, 1.31, -0.15)  # OBJECT in view from elsewhere (a second keyframe)
P1 = Pose(-0.2, 0.6, 1.31, -1.2)  # OBJECT out of view (facing away)


class PromptBoxDetector(BoxDetector):
    """BoxDetector that answers only the prompt "chair"; a stored-frame query is answered at the
    stored pose (as the SITL backend does by rendering again), and recorded."""

    def __init__(self, cfg: CompanionConfig) -> None:
        super().__init__(cfg)
        self.stored: list[tuple[int, Pose, float]] = []

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[Detection] | None:
        if prompt != "chair":
            self.calls += 1
            return []
        return super().detect(prompt, frame_id, rgb)

    def detect_stored(
        self, prompt: str, frame_id: int, rgb: np.ndarray, pose: Pose, time_s: float
    ) -> list[Detection] | None:
        self.stored.append((frame_id, pose, time_s))
        live, self.pose = self.pose, pose
        try:
            return self.detect(prompt, frame_id, rgb)
        finally:
            self.pose = live


def _obs(cfg: CompanionConfig, pose: Pose, tick: int) -> Observation:
    rgb = np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8)
    depth = render_depth(room_boxes() + [OBJECT], pose, cfg.camera)
    return Observation(rgb, depth, pose, tick, tick * cfg.timing.dt_s)


def _first_subtask(cfg: CompanionConfig, det: PromptBoxDetector) -> tuple[Agent, int]:
    """Search for a "table" while the chair is in view (P0, then P0B), then look away (P1); returns
    the agent and the next tick."""
    agent = Agent(1, cfg, det, None, np.random.default_rng(0), 1, (0.0, 0.0))
    agent.set_goal("table")
    tick = 0
    for pose in [P0, P0B, P1, P1]:
        det.pose = pose
        agent.step(_obs(cfg, pose, tick))
        tick += 1
    return agent, tick


def _live_reference(cfg: CompanionConfig) -> Agent:
    """A drone searching for the chair live, asking on every tick, at P0 then P0B (confirmed there)."""
    live_cfg = cfg.model_copy(deep=True)
    live_cfg.perception = live_cfg.perception.model_copy(update={"query_every_ticks": 1})
    det = PromptBoxDetector(live_cfg)
    ref = Agent(1, live_cfg, det, None, np.random.default_rng(0), 1, (0.0, 0.0))
    ref.set_goal("chair")
    for tick, pose in enumerate([P0, P0B]):
        det.pose = pose
        ref.step(_obs(live_cfg, pose, tick))
    assert ref.subtask.confirmed
    return ref


def _goal_cells(agent: Agent) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in np.argwhere(agent.semantic_map.data[GOAL_CHANNEL] > 0)}


def test_goal_seen_in_an_earlier_subtask_is_confirmed_from_memory() -> None:
    """After set_goal("chair") the drone faces away (P1: the live frames never see the chair), yet the
    stored frames of P0 are asked about (with P0 and their capture time), gate twice and confirm the
    goal; the goal cells lie at the chair (fused with P0's depth and pose, not P1's)."""
    cfg = small_config()
    det = PromptBoxDetector(cfg)
    agent, tick = _first_subtask(cfg, det)
    det.pose = P1
    assert det.detect("chair", 0, np.zeros((1, 1, 3), np.uint8)) == [], "the chair must be out of view at P1"
    n_frames = agent.stats["memory_frames"]
    assert n_frames >= 2 and agent.stats["memory_bytes"] > 0
    assert agent.stats["memory_queries"] == 0 and not agent.subtask.confirmed
    agent.set_goal("chair")
    assert len(agent.memory.memory or ()) == n_frames, "the memory must survive set_goal"
    for _ in range(4):
        det.pose = P1
        agent.step(_obs(cfg, P1, tick))
        tick += 1
        if agent.subtask.confirmed:
            break
    assert agent.subtask.confirmed and agent.subtask.from_memory
    assert agent.snapshot()["goal_from_memory"] is True
    assert agent.stats["memory_queries"] >= 2 and agent.stats["memory_detections"] >= 2
    assert agent.stats["memory_goals"] == 1
    assert det.stored and all(fid < 0 for fid, _, _ in det.stored)
    assert {P0, P0B} <= {p for _, p, _ in det.stored}, "a stored query carries its frame's own pose"
    assert all(t < 4 * cfg.timing.dt_s for _, _, t in det.stored), "capture times are the first subtask's"
    # the goal cells are those of a drone that saw the chair live from P0 then P0B (fused with the
    # stored frames' depth and pose; with P1's they would lie elsewhere)
    goal = _goal_cells(agent)
    ref = _goal_cells(_live_reference(cfg))
    assert len(goal & ref) >= 0.9 * max(len(goal), len(ref)) > 0


def test_without_memory_the_goal_is_not_found_from_the_past() -> None:
    """memory.enabled = false: nothing is stored or asked, the goal stays unconfirmed from P1."""
    cfg = small_config()
    cfg.memory = cfg.memory.model_copy(update={"enabled": False})
    det = PromptBoxDetector(cfg)
    agent, tick = _first_subtask(cfg, det)
    agent.set_goal("chair")
    for _ in range(4):
        det.pose = P1
        agent.step(_obs(cfg, P1, tick))
        tick += 1
    assert agent.memory.memory is None and not det.stored
    assert agent.stats["memory_queries"] == 0 and not agent.subtask.confirmed


def test_stored_queries_are_bounded_per_tick_and_asked_once() -> None:
    """At most memory.queries_per_tick stored queries per tick; each keyframe is asked once per prompt,
    and a new prompt asks again."""
    cfg = small_config()
    cfg.memory = cfg.memory.model_copy(update={"queries_per_tick": 1})
    det = PromptBoxDetector(cfg)
    agent, tick = _first_subtask(cfg, det)
    n = len(agent.memory.memory or ())
    assert n >= 2, "the first subtask should have kept frames of P0 and P1"
    kept = {stored_frame_id(f.key) for f in (agent.memory.memory or ()).frames}
    agent.set_goal("lamp")
    for _ in range(n + 2):
        det.pose = P1
        before = len(det.stored)
        agent.step(_obs(cfg, P1, tick))
        tick += 1
        assert len(det.stored) - before <= 1
    asked = [fid for fid, _, _ in det.stored]
    assert len(asked) == len(set(asked)) and set(asked) == kept
    agent.set_goal("sofa")
    det.pose = P1
    agent.step(_obs(cfg, P1, tick))
    assert len(det.stored) == len(asked) + 1


class _GatedDetector:
    """A blocking detector whose calls wait for ``go``; records the order of the frames it answers."""

    def __init__(self) -> None:
        self.go = threading.Event()
        self.order: list[int] = []

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[Detection]:
        self.go.wait(5.0)
        self.order.append(frame_id)
        return []

    def detect_stored(
        self, prompt: str, frame_id: int, rgb: np.ndarray, pose: Pose, time_s: float
    ) -> list[Detection]:
        return self.detect(prompt, frame_id, rgb)


def test_background_worker_sends_live_queries_before_stored_ones() -> None:
    """The worker's stored-frame slot holds one query, which is sent only when no live query waits;
    a second stored query replaces a waiting one (answered "no answer" at once)."""
    inner = _GatedDetector()
    bg = BackgroundDetector(inner)
    rgb = np.zeros((2, 2, 3), np.uint8)
    try:
        bg.submit("chair", 1, rgb)  # taken by the worker, blocked on go
        for _ in range(200):
            with bg._cv:
                if bg._waiting is None:
                    break
            threading.Event().wait(0.01)
        assert bg.stored_room() == 1
        bg.submit_stored("chair", -1, rgb, P0, 0.0)
        assert bg.stored_room() == 0
        bg.submit_stored("chair", -2, rgb, P0, 0.0)  # replaces -1
        bg.submit("chair", 2, rgb)  # live: goes before the stored one
        inner.go.set()
        got: dict[int, object] = {}
        for _ in range(500):
            got.update(dict(bg.collect()))
            if {1, 2, -1, -2} <= set(got):
                break
            threading.Event().wait(0.01)
        assert got[-1] is None and got[-2] == [] and got[1] == [] and got[2] == []
        assert inner.order == [1, 2, -2]
    finally:
        bg.close()


def test_focus_asks_first_the_frames_that_saw_the_place() -> None:
    """With memory.focus, the cells of a gated stored answer put the keyframes that saw them first
    (here the newest keyframe's own cells: it is asked before the value-map order would)."""
    cfg = small_config()
    cfg.memory = cfg.memory.model_copy(update={"queries_per_tick": 1, "focus": True})
    det = PromptBoxDetector(cfg)
    agent, tick = _first_subtask(cfg, det)
    mem = agent.memory.memory
    assert mem is not None and len(mem) >= 2
    agent.set_goal("lamp")
    unfocused = mem.ranked(agent.value_map.mean)[0]
    target = next(f for f in mem.frames if f.key != unfocused.key)
    k = int(round(cfg.memory.coverage_cell_m / cfg.map.cell_m))
    cw = -(-cfg.map.width_cells // k)
    rc = np.stack([target.cells // cw * k, target.cells % cw * k], axis=1)
    agent.memory.focus(rc)
    det.pose = P1
    agent.step(_obs(cfg, P1, tick))
    assert det.stored[0][0] == stored_frame_id(target.key)


def test_a_remembered_frame_without_the_goal_changes_nothing() -> None:
    """Asked about a prompt the memory never saw ("lamp"), every stored answer is a miss: the value
    map's variance stays where the live frames left it (the space is still unsearched for the
    prompt) and the confirmation window holds only live answers."""
    cfg = small_config()
    det = PromptBoxDetector(cfg)
    agent, tick = _first_subtask(cfg, det)
    n = len(agent.memory.memory or ())
    agent.set_goal("lamp")
    var0 = agent.value_map.var.copy()
    live_answers = 0
    for _ in range(n + 2):
        det.pose = P1
        before = agent.stats.get("queries", 0) - agent.stats.get("memory_misses", 0)
        agent.step(_obs(cfg, P1, tick))
        live_answers += agent.stats.get("queries", 0) - agent.stats.get("memory_misses", 0) - before
        tick += 1
    assert (
        agent.stats["memory_queries"] >= n and agent.stats["memory_misses"] == agent.stats["memory_queries"]
    )
    assert agent.stats["memory_detections"] == 0
    assert len(agent.gate.history) == min(live_answers, agent.gate.confirm_window)
    # the value map is exactly that of a drone without memory that flew the same ticks
    off = small_config()
    off.memory = off.memory.model_copy(update={"enabled": False})
    det_off = PromptBoxDetector(off)
    ref, tick = _first_subtask(off, det_off)
    ref.set_goal("lamp")
    for _ in range(n + 2):
        det_off.pose = P1
        ref.step(_obs(off, P1, tick))
        tick += 1
    assert not np.array_equal(agent.value_map.var, var0), "the live frames must have been fused"
    assert np.array_equal(agent.value_map.var, ref.value_map.var)
    assert np.array_equal(agent.value_map.mean, ref.value_map.mean)
