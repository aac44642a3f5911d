"""Lockstep simulation throughput: ``sim_agent_steps_per_s`` and ``companion_tick_ms_p50``.

One agent-step = one drone's tick: render (rgb + depth + ids with the default camera backend,
``camera.backend`` of the default SITL config: raster where a GL context can be made), SITL detector backend
(when the Agent asks), ``Agent.step`` and the vehicle dynamics. Measured with 2 drones on the
built-in default house, one process, BLAS single-threaded. ``companion_tick_ms_p50`` is the median
of ``Agent.step`` alone. ``sim_scripted_agent_steps_per_s`` is the same loop with the scripted
harness agent instead of the companion (the simulator's share of the cost).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import numpy as np

from sitl.eval.backends import default_backends
from sitl.eval.config import EvalConfig, RunSpec
from sitl.eval.episodes import generate_episode
from sitl.eval.runner import SceneCache, run_episode
from sitl.eval.scripted import ScriptedAgent, ScriptedObservation

# the camera uses render_threads = 0 (= the cores; raycast at most 4); the companion and BLAS one thread
THREADS_USED = {
    "sim_agent_steps_per_s": os.cpu_count() or 1,
    "sim_scripted_agent_steps_per_s": os.cpu_count() or 1,
    "companion_tick_ms_p50": 1,
}


class _Timed:
    """Wraps an agent and records the wall time of each ``step``."""

    def __init__(self, inner: Any, sink: list[float]) -> None:
        self._inner = inner
        self._sink = sink

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)  # everything but step is the agent's own

    def step(self, obs: Any) -> Any:
        t0 = time.perf_counter()
        out = self._inner.step(obs)
        self._sink.append(time.perf_counter() - t0)
        return out


def _loop(ticks: int, scripted: bool) -> tuple[float, list[float]]:
    from sitl.scene.generate import default_house

    eval_cfg = EvalConfig(
        configs={"bench": RunSpec(strategy="goalswarm", n_agents=2)},
        baseline="bench",
        subtasks_per_episode=1,
        companion={"timing": {"subtask_budget_ticks": ticks}},
    )
    base = default_backends()
    tick_s: list[float] = []
    make = ScriptedAgent if scripted else base.agent

    def agent(*args: Any) -> Any:
        return _Timed(make(*args), tick_s)

    backends = dataclasses.replace(base, scene=lambda _s, _c: default_house(), agent=agent)
    if scripted:
        backends = dataclasses.replace(backends, observation=ScriptedObservation)
    cfg = eval_cfg.companion_config("bench")
    scene, truth, _ = SceneCache(backends).get(0, eval_cfg, cfg)
    ep = generate_episode(truth, tuple(scene.start_xy), 0, 0, 1, 8, 1.5, 0.6, cfg.altitude.takeoff_m)
    # a goal the drones keep searching for, so no STOP shortens the run
    ep = dataclasses.replace(ep, subtasks=("chair",))
    from sitl.eval.backends import _matcher

    _matcher()  # load the text matcher outside the timed loop
    backends.world(
        scene, eval_cfg.sitl_config(), ep.starts_for(2), np.random.default_rng(0)
    ).close()  # collider
    t0 = time.perf_counter()
    run_episode("bench", cfg, 2, ep, scene, truth, eval_cfg, backends)
    wall = time.perf_counter() - t0
    return (len(tick_s) / wall if wall > 0 else 0.0), tick_s


def run(quick: bool) -> dict[str, float]:
    """Throughput of the full loop and the companion's median tick."""
    ticks = 40 if quick else 200
    rate, ticks_s = _loop(ticks, scripted=False)
    sim_rate, _ = _loop(ticks, scripted=True)
    return {
        "sim_agent_steps_per_s": rate,
        "companion_tick_ms_p50": float(np.median(ticks_s) * 1e3) if ticks_s else float("nan"),
        "sim_scripted_agent_steps_per_s": sim_rate,
    }
