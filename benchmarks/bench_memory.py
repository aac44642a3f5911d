"""Keyframe memory (issue 16): ``memory_requery_ms_p50`` and ``memory_bytes``.

Two drones (real Agent, SITL detector backend, default camera) fly the built-in default house for
subtasks of ``budget`` ticks each, one process, BLAS single-threaded. On every new prompt after the
first, each drone asks its detector about its memory (stored-frame queries, answered by rendering
the instance ids again at the stored poses). ``memory_requery_ms_p50`` is the median over those
(drone, prompt) re-queries of the wall time from ``set_goal`` to the tick on which the last memory
answer was fused (its queue empty, none in flight; a goal confirmed from memory ends it early), in
the lockstep loop, so it includes the live ticks flown meanwhile (rendering, detector, dynamics).
``memory_bytes`` is the largest memory of the two drones at the end of the run (the target is
<= 25 MB per drone at the default bound); ``memory_frames`` its keyframes. ``memory_query_prep_ms_p50``
is what one stored-frame query costs the flight loop itself on a drone (decoding the keyframe's
JPEG + PNG and projecting its depth; the detector runs on the worker thread), median over the
keyframes of that memory.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from sitl.eval.backends import default_backends
from sitl.eval.config import EvalConfig, RunSpec
from sitl.eval.episodes import generate_episode
from sitl.eval.runner import SceneCache, run_episode

THREADS_USED = {
    "memory_requery_ms_p50": 1,
    "memory_bytes": 1,
    "memory_frames": 1,
    "memory_query_prep_ms_p50": 1,
}
PROMPTS = ("chair", "sofa", "tv", "bed", "table")


class _Watched:
    """Wraps an Agent: times each re-query from ``set_goal`` to its last memory answer fused."""

    def __init__(self, inner: Any, sink: list[float]) -> None:
        self.inner = inner
        self._sink = sink
        self._t0: float | None = None
        self.semantic_map = getattr(inner, "semantic_map", None)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def set_goal(self, prompt: str) -> None:
        self._finish()
        mem = self.inner.memory.memory
        self._t0 = time.perf_counter() if mem is not None and len(mem) > 0 else None
        self.inner.set_goal(prompt)

    def _busy(self) -> bool:
        pending = self.inner.subtask.pending._items.values()  # noqa: SLF001 - a benchmark's peek
        return self.inner.memory.queued > 0 or any(q.context.from_memory for q in pending)

    def _finish(self) -> None:
        self._t0 = None

    def step(self, obs: Any) -> Any:
        out = self.inner.step(obs)
        if self._t0 is not None and not self._busy():
            self._sink.append(time.perf_counter() - self._t0)
            self._t0 = None
        return out


def run(quick: bool) -> dict[str, float]:
    """Re-query wall time per new prompt and the memory's size after a default-house run."""
    from sitl.eval.backends import _matcher
    from sitl.scene.generate import default_house

    budget = 60 if quick else 200
    eval_cfg = EvalConfig(
        configs={"bench": RunSpec(strategy="goalswarm", n_agents=2)},
        baseline="bench",
        subtasks_per_episode=len(PROMPTS),
        companion={"timing": {"subtask_budget_ticks": budget}},
    )
    base = default_backends()
    requery_s: list[float] = []
    agents: list[_Watched] = []

    def agent(*args: Any) -> Any:
        a = _Watched(base.agent(*args), requery_s)
        agents.append(a)
        return a

    backends = dataclasses.replace(base, scene=lambda _s, _c: default_house(), agent=agent)
    cfg = eval_cfg.companion_config("bench")
    scene, truth, _ = SceneCache(backends).get(0, eval_cfg, cfg)
    ep = generate_episode(truth, tuple(scene.start_xy), 0, 0, 1, 8, 1.5, 0.6, cfg.altitude.takeoff_m)
    ep = dataclasses.replace(ep, subtasks=PROMPTS)
    _matcher()  # load the text matcher outside the timed loop
    run_episode("bench", cfg, 2, ep, scene, truth, eval_cfg, backends)
    mems = [a.inner.memory.memory for a in agents if a.inner.memory.memory is not None]
    prep_s: list[float] = []
    if mems:
        from companion.core.projection import project_depth

        big = max(mems, key=len)
        g = agents[0].inner.geometry
        for f in big.frames:
            t0 = time.perf_counter()
            f.rgb()
            project_depth(f.depth_m(), f.pose, cfg.camera, cfg.map, g, cfg.value_map)
            prep_s.append(time.perf_counter() - t0)
    return {
        "memory_query_prep_ms_p50": float(np.median(prep_s) * 1e3) if prep_s else float("nan"),
        "memory_requery_ms_p50": float(np.median(requery_s) * 1e3) if requery_s else float("nan"),
        "memory_bytes": float(max((m.nbytes for m in mems), default=0)),
        "memory_frames": float(max((len(m) for m in mems), default=0)),
    }
