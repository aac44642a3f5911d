"""What the large split's 48 m map (960 x 960 cells of 5 cm) costs, measured on the code that ships.

Two real Agents (goalswarm) fly one 500-tick subtask in a large building of
``configs/eval/large.yaml`` (dev seed 0) in the lockstep world, exactly as ``goalswarm eval`` runs
them. The prompt ("grand piano") names nothing in the building, so no STOP cuts the run short and
the maps are those of a whole subtask's exploration.

Metrics (suffix ``_large``): ``companion_tick_ms_p50_large`` (``Agent.step`` alone, median),
``sim_agent_steps_per_s_large`` (the whole loop, render included), ``sync_bytes_p50_large`` /
``sync_bytes_max_large`` (drone 1's 25-tick map deltas, encoded as on the bus),
``sync_full_bytes_large`` (its full map at the end: what a drone joining late receives),
``explored_m2_large`` (the area behind that map) and ``map_bytes_large`` (the raw uint8 map in
memory). Compare with the 24 m map's ``companion_tick_ms_p50``, ``sync_*`` figures.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import load_config
from companion.link.codec import encode
from companion.link.mapsync import MapDeltaEncoder
from sitl.eval.backends import default_backends
from sitl.eval.config import EvalConfig, RunSpec
from sitl.eval.episodes import generate_episode
from sitl.eval.runner import SceneCache, run_episode

THREADS_USED = {"companion_tick_ms_p50_large": 1}

_LARGE_YAML = Path(__file__).resolve().parent.parent / "configs" / "eval" / "large.yaml"
_ABSENT_GOAL = "grand piano"  # no building has one: the drones search for the whole budget


class _Recorder:
    """Wraps an agent: times ``step`` and, for drone 1, encodes its map every sync period."""

    def __init__(self, inner: Any, ticks_s: list[float], sink: dict[str, Any]) -> None:
        self._inner = inner
        self._ticks_s = ticks_s
        self._sink = sink
        self._n = 0
        if "agent" not in sink:
            sink["agent"] = inner

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)  # everything but step is the agent's own

    def step(self, obs: Any) -> Any:
        t0 = time.perf_counter()
        out = self._inner.step(obs)
        self._ticks_s.append(time.perf_counter() - t0)
        if self._sink["agent"] is self._inner:
            self._n += 1
            enc: MapDeltaEncoder = self._sink["encoder"]
            if self._n % self._sink["every"] == 0:
                vm = self._inner.value_map
                data = encode(enc.encode_delta(self._inner.semantic_map.data, vm.mean, vm.var))
                self._sink["deltas"].append(len(data))
        return out


def run(quick: bool) -> dict[str, float]:
    """Run one subtask in the large building and return the ``*_large`` metrics."""
    base_cfg = load_config(_LARGE_YAML, EvalConfig)
    ticks = 60 if quick else 500
    eval_cfg = base_cfg.model_copy(
        update={
            "configs": {"bench": RunSpec(strategy="goalswarm", n_agents=2)},
            "baseline": "bench",
            "subtasks_per_episode": 1,
            "companion": {**base_cfg.companion, "timing": {"subtask_budget_ticks": ticks}},
        }
    )
    cfg = eval_cfg.companion_config("bench")
    base = default_backends()
    ticks_s: list[float] = []
    sink: dict[str, Any] = {
        "encoder": MapDeltaEncoder(
            cfg.map.n_channels, cfg.map.width_cells, cfg.value_map.mu0, cfg.value_map.var0
        ),
        "every": cfg.timing.sync_every_ticks,
        "deltas": [],
    }

    def agent(*args: Any) -> Any:
        return _Recorder(base.agent(*args), ticks_s, sink)

    backends = dataclasses.replace(base, agent=agent)
    scene, truth, _ = SceneCache(backends).get(0, eval_cfg, cfg)
    ep = generate_episode(truth, tuple(scene.start_xy), 0, 0, 1, 8, 1.5, 0.6, cfg.altitude.takeoff_m)
    ep = dataclasses.replace(ep, subtasks=(_ABSENT_GOAL,))
    from sitl.eval.backends import _matcher

    _matcher()  # load the text matcher outside the timed loop
    t0 = time.perf_counter()
    run_episode("bench", cfg, 2, ep, scene, truth, eval_cfg, backends)
    wall = time.perf_counter() - t0
    agent1 = sink["agent"]
    vm = agent1.value_map
    full = encode(sink["encoder"].full_map(agent1.semantic_map.data, vm.mean, vm.var))
    deltas = sink["deltas"] or [0]
    return {
        "companion_tick_ms_p50_large": float(np.median(ticks_s) * 1e3),
        "sim_agent_steps_per_s_large": len(ticks_s) / wall if wall > 0 else 0.0,
        "sync_bytes_p50_large": float(np.median(deltas)),
        "sync_bytes_max_large": float(np.max(deltas)),
        "sync_full_bytes_large": float(len(full)),
        "explored_m2_large": float(np.count_nonzero(agent1.semantic_map.data[1]) * cfg.map.cell_m**2),
        "map_bytes_large": float(agent1.semantic_map.data.nbytes),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run(quick=True), indent=2))
