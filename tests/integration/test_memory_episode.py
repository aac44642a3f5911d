"""Lifelong memory across subtasks (issue 16) in the lockstep evaluation, real Agent and SITL detector.

House seed 20 (a dev seed), one drone, a 90 x 160 camera. Subtask 1 searches for the episode's
first goal (a toilet, not found within the 120-tick budget) and flies past a table; subtask 2 asks
for the table. With the keyframe memory, the stored frames are asked about on the new prompt
(answered by re-rendering the instance ids at their poses), the table is confirmed from them
within a few ticks, before any frontier flight, and the drone STOPs at it; without the memory the
same episode, whose first subtask is identical, does not find it sooner. Deterministic (seeded).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from sitl.eval.backends import _agent, default_backends
from sitl.eval.config import EvalConfig, RunSpec
from sitl.eval.episodes import generate_episode
from sitl.eval.runner import EpisodeProgress, SceneCache, run_episode

SEED = 20
SECOND_GOAL = "table"  # seen during subtask 1 of this episode (the test checks it was remembered)
CAMERA = {"height_px": 90, "width_px": 160}


def _eval_config() -> EvalConfig:
    return EvalConfig(
        configs={
            "goalswarm": RunSpec(strategy="goalswarm", n_agents=1),
            "goalswarm_no_memory": RunSpec(
                strategy="goalswarm", n_agents=1, overrides={"memory": {"enabled": False}}
            ),
        },
        baseline="goalswarm",
        subtasks_per_episode=2,
        max_agents=1,
        coverage_every_ticks=50,
        bootstrap_samples=100,
        # the SPL bound below is the straight flight to the nearest viewpoint; the line-of-sight rule
        # (tests/unit/test_planner.py) takes the table's far side here, because a 0.86 m chair lies on
        # the 2-D line from the near side that the camera sees over (SPL 0.71 with it, docs/notes/verify.md)
        companion={
            "timing": {"subtask_budget_ticks": 120},
            "camera": CAMERA,
            "planner": {"viewpoint_line_of_sight": False},
        },
        sitl={"camera": CAMERA, "render_threads": 1},
    )


def _fly(name: str) -> tuple[dict[str, Any], list[str], Any]:
    """Fly the two-subtask episode under ``name``: (record, drone modes of subtask 2 per tick, agent)."""
    ecfg = _eval_config()
    agents: list[Any] = []

    def agent(*a: Any, **k: Any) -> Any:
        ag = _agent(*a, **k)
        agents.append(ag)
        return ag

    backends = dataclasses.replace(default_backends(), agent=agent)
    cfg = ecfg.companion_config(name)
    scene, truth, _ = SceneCache(backends).get(SEED, ecfg, cfg)
    ep = generate_episode(
        truth,
        tuple(scene.start_xy),
        SEED,
        0,
        n_subtasks=2,
        max_agents=1,
        start_radius_m=ecfg.start_radius_m,
        start_min_sep_m=ecfg.start_min_sep_m,
        start_z_m=cfg.altitude.takeoff_m + cfg.map.floor_z_m,
        first_goal_min_geodesic_m=ecfg.first_goal_min_geodesic_m,
    )
    assert SECOND_GOAL in truth.categories() and ep.subtasks[0] != SECOND_GOAL
    ep = dataclasses.replace(ep, subtasks=(ep.subtasks[0], SECOND_GOAL))
    modes: list[str] = []

    def on_tick(p: EpisodeProgress) -> None:
        if p.subtask == 1:  # the mode of this tick, and whether the goal was confirmed by then
            modes.append(p.modes[0] + ("+" if agents[-1].subtask.confirmed else ""))

    out = run_episode(name, cfg, 1, ep, scene, truth, ecfg, backends, on_tick=on_tick)
    return out.record, modes, agents[-1]


@pytest.mark.slow
def test_second_goal_seen_in_the_first_subtask_is_found_from_memory() -> None:
    """With memory: the table is confirmed from stored frames during the look-around at the start
    (confirmed on tick 4 of the 12, nothing explored before) and the drone flies to it at once (no frontier flight after the confirmation, SPL >= 0.75) and STOPs
    there; without: more steps (or not found)."""
    rec, modes, agent = _fly("goalswarm")
    off, off_modes, off_agent = _fly("goalswarm_no_memory")
    assert rec["subtasks"][0] == off["subtasks"][0], "the first subtask must be the same flight"
    assert agent.stats["memory_frames"] >= 5 and agent.stats["memory_bytes"] > 0
    second = rec["subtasks"][1]
    assert second["success"] and agent.subtask.confirmed and agent.subtask.from_memory
    assert agent.snapshot()["goal_from_memory"] is True
    assert agent.stats["memory_detections"] >= 2
    # flown straight there: the path within 4/3 of the shortest (0.83 measured; 0.51 without memory).
    # A step bound would depend on where the first subtask ended (l* was 1-2 m in earlier versions, 5 m now)
    assert second["spl"] >= 0.75, (
        f"SPL {second['spl']:.2f}: path {second['path_m']} m for l* {second['shortest_m']} m"
    )
    confirmed_at = next(i for i, m in enumerate(modes) if m.endswith("+"))
    # confirmed while the drone turns at its start (the look-around, 12 ticks): it never explored
    assert confirmed_at < agent.cfg.agent.lookaround_ticks, f"confirmed on tick {confirmed_at} of the subtask"
    assert set(m.rstrip("+") for m in modes[:confirmed_at]) <= {"look", "inspect"}, f"moved before: {modes}"
    assert all(not m.startswith("explore") for m in modes[confirmed_at:]), f"explored after: {modes}"
    assert off_agent.stats["memory_queries"] == 0 and off_agent.memory.memory is None
    assert off["subtasks"][1]["steps"] > second["steps"]
    assert any(m.startswith("explore") for m in off_modes)
