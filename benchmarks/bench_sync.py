"""Map-sync bandwidth: bytes of a 25-tick MapDelta and of a FullMap, on maps the real Agent built.

``sync_*``: the real companion :class:`~companion.agent.Agent` flies alone in the evaluation's
lockstep world (``sitl.eval.runner.run_episode`` with the default backends: rendered house, vehicle
model, SITL detector), in house ``AGENT_SEED`` (10000, the first of the table's seeds), from the
episode's first start, with the configuration of ``configs/eval/table1_2subtasks.yaml``. Its goal
is ``ABSENT_GOAL`` ("piano"), which no generated house holds (every house has every furniture
category), so the subtask runs its whole budget (500 ticks) exploring: the largest map a subtask
gives. Every 25 ticks (``timing.sync_every_ticks``, as the loop sends them) the Agent's own map and
value layers (what ``SwarmView.publish_map`` encodes) go through a ``MapDeltaEncoder``;
``sync_full_bytes`` is the FullMap after the subtask, ``sync_coverage`` the fraction of the house's
true free space explored by then: 0.99 in house 10000, so this is what a fully explored house costs
(a longer flight adds nothing: its map stops changing). ``sync_full_map_only_bytes`` is the same
FullMap with the value layers at their prior (what it costs right after a new goal, which resets
the value map): the difference is the value layers' share.

``sync_randomwalk_synthetic_*`` (a stand-in, no sitl needed; also the map source of the bus tests):
``SyntheticExplorer``, a random walk in a 16 m x 12 m house of six rooms (walls 10 cm thick, 1 m
doors) with furniture, inside the 24 m / 5 cm / 18-channel map of the paper. One drone flies 0.25 m
per tick (turning away from walls, with seeded heading noise) and each tick sees a 5 m x 42 degree
fan of rays that stop at the first wall. Seen cells become explored (255), hit cells obstacles
(255), hit furniture also raises its semantic channel; every third tick the value map is updated
over the view with a cone confidence (eqs. 6-8) and a detection score v_t that is non-zero (uniform
0.2..0.6) only while a goal object (2 of the 12) is in view.

Metrics: ``sync_`` / ``sync_randomwalk_synthetic_`` + ``bytes_p50`` / ``bytes_max`` (bytes of one
encoded 25-tick delta), ``full_bytes`` (a FullMap after the subtask), ``encode_ms_p50``,
``decode_ms_p50``, ``explored_m2``; ``sync_coverage``, ``sync_full_map_only_bytes``; and
``sync_raw_map_bytes`` (the map as float32, for comparison).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numpy.typing import NDArray

from companion.config import CompanionConfig
from companion.link.codec import MapDeltaEncoder, decode, encode

THREADS_USED = {"bench_sync": 1}

HOUSE_W_M = 16.0
HOUSE_H_M = 12.0
N_RAYS = 96


class SyntheticExplorer:
    """A drone exploring a synthetic house; ``map_data`` (C, W, W) uint8 and the own value layers grow."""

    def __init__(self, seed: int, cfg: CompanionConfig | None = None) -> None:
        self.cfg = cfg or CompanionConfig()
        m = self.cfg.map
        self.w = m.width_cells
        self.cell_m = m.cell_m
        self.n_channels = m.n_channels
        self.rng = np.random.default_rng(seed)
        self.walls, self.labels = self._house()
        self.map_data = np.zeros((self.n_channels, self.w, self.w), dtype=np.uint8)
        vm = self.cfg.value_map
        self.mean = np.full((self.w, self.w), vm.mu0, dtype=np.float32)
        self.var = np.full((self.w, self.w), vm.var0, dtype=np.float32)
        self.x_m = 0.0
        self.y_m = 0.0
        self.yaw_rad = float(self.rng.uniform(-math.pi, math.pi))
        self.tick = 0

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        half = 0.5 * self.w * self.cell_m
        return int((y_m + half) / self.cell_m), int((x_m + half) / self.cell_m)

    def _house(self) -> tuple[NDArray[np.bool_], NDArray[np.int16]]:
        walls = np.zeros((self.w, self.w), dtype=bool)
        labels = np.full((self.w, self.w), -1, dtype=np.int16)
        t = max(1, round(0.10 / self.cell_m))
        door = round(1.0 / self.cell_m)
        r0, c0 = self._cell(-HOUSE_W_M / 2, -HOUSE_H_M / 2)
        r1, c1 = self._cell(HOUSE_W_M / 2, HOUSE_H_M / 2)
        walls[r0 : r0 + t, c0:c1] = walls[r1 - t : r1, c0:c1] = True
        walls[r0:r1, c0 : c0 + t] = walls[r0:r1, c1 - t : c1] = True
        rm = (r0 + r1) // 2
        walls[rm : rm + t, c0:c1] = True
        for k in range(3):  # doors in the middle wall, one per room pair
            cc = c0 + (2 * k + 1) * (c1 - c0) // 6
            walls[rm : rm + t, cc : cc + door] = False
        for k in (1, 2):  # two interior walls split each half into three rooms, with doors
            cc = c0 + k * (c1 - c0) // 3
            walls[r0:r1, cc : cc + t] = True
            for a, b in ((r0, rm), (rm, r1)):
                mid = (a + b) // 2
                walls[mid : mid + door, cc : cc + t] = False
        for i in range(12):  # furniture: boxes 0.4-1.2 m with a semantic label
            sr, sc = (self.rng.integers(8, 24, size=2)).tolist()
            rr = int(self.rng.integers(r0 + 2 * t, r1 - 2 * t - sr))
            cc = int(self.rng.integers(c0 + 2 * t, c1 - 2 * t - sc))
            walls[rr : rr + sr, cc : cc + sc] = True
            labels[rr : rr + sr, cc : cc + sc] = i % 6  # 6 kinds; kind 0 (2 of 12 objects) is the goal
        r, c = self._cell(0.0, 0.0)
        walls[r - 10 : r + 10, c - 10 : c + 10] = False  # the start is free
        labels[r - 10 : r + 10, c - 10 : c + 10] = -1
        return walls, labels

    def _blocked(self, x_m: float, y_m: float) -> bool:
        r, c = self._cell(x_m, y_m)
        rad = round(0.4 / self.cell_m)
        return bool(self.walls[max(r - rad, 0) : r + rad + 1, max(c - rad, 0) : c + rad + 1].any())

    def _move(self) -> None:
        step = self.cfg.navigation.max_step_m
        self.yaw_rad += float(self.rng.normal(0.0, math.radians(10.0)))
        for _ in range(12):
            nx = self.x_m + step * math.cos(self.yaw_rad)
            ny = self.y_m + step * math.sin(self.yaw_rad)
            if not self._blocked(nx, ny):
                self.x_m, self.y_m = nx, ny
                return
            self.yaw_rad += math.radians(float(self.rng.choice([-1.0, 1.0])) * 30.0)

    def _sense(self) -> None:
        cam = self.cfg.camera
        half_fov = math.radians(cam.hfov_deg) / 2
        angles = self.yaw_rad + np.linspace(-half_fov, half_fov, N_RAYS)
        dists = np.arange(cam.depth_min_m * 0.0, cam.depth_max_m, self.cell_m / 2)
        xs = self.x_m + np.cos(angles)[:, None] * dists[None, :]
        ys = self.y_m + np.sin(angles)[:, None] * dists[None, :]
        half = 0.5 * self.w * self.cell_m
        rows = np.clip(((ys + half) / self.cell_m).astype(np.int64), 0, self.w - 1)
        cols = np.clip(((xs + half) / self.cell_m).astype(np.int64), 0, self.w - 1)
        hit = self.walls[rows, cols]
        first = np.where(hit.any(axis=1), hit.argmax(axis=1), dists.size)
        seen = np.arange(dists.size)[None, :] <= first[:, None]
        seen &= dists[None, :] >= cam.depth_min_m
        vr, vc = rows[seen], cols[seen]
        self.map_data[1, vr, vc] = 255
        hr = rows[np.arange(N_RAYS)[first < dists.size], first[first < dists.size]]
        hc = cols[np.arange(N_RAYS)[first < dists.size], first[first < dists.size]]
        self.map_data[0, hr, hc] = 255
        lab = self.labels[hr, hc]
        obj = lab >= 0
        if obj.any():
            conf = self.rng.integers(120, 256, size=int(obj.sum())).astype(np.uint8)
            ch = 2 + lab[obj].astype(np.int64)
            self.map_data[ch, hr[obj], hc[obj]] = np.maximum(self.map_data[ch, hr[obj], hc[obj]], conf)
        if self.tick % self.cfg.perception.query_every_ticks == 0:
            self._update_value(seen, angles, dists, rows, cols, bool((lab == 0).any()))

    def _update_value(
        self,
        seen: NDArray[np.bool_],
        angles: NDArray[np.float64],
        dists: NDArray[np.float64],
        rows: NDArray[np.int64],
        cols: NDArray[np.int64],
        goal_in_view: bool,
    ) -> None:
        vm = self.cfg.value_map
        half_fov = math.radians(self.cfg.camera.hfov_deg) / 2
        theta = (angles - self.yaw_rad)[:, None] * np.ones_like(dists)[None, :]
        c_ang = np.cos(theta / half_fov * (math.pi / 2)) ** 2
        c_dep = np.clip(1.0 - dists / vm.depth_falloff_m, 0.0, 1.0)[None, :]
        conf = np.clip(c_ang * c_dep, vm.c_min, 1.0)[seen]
        flat = rows[seen] * self.w + cols[seen]
        flat, first_idx = np.unique(flat, return_index=True)
        conf = conf[first_idx]
        v_t = float(self.rng.uniform(0.2, 0.6)) if goal_in_view else 0.0
        sig2 = 1.0 - conf + vm.eps
        m = self.mean.reshape(-1)
        v = self.var.reshape(-1)
        new_var = 1.0 / (1.0 / v[flat] + 1.0 / sig2)
        m[flat] = (new_var * (m[flat] / v[flat] + v_t / sig2)).astype(np.float32)
        v[flat] = np.maximum(new_var, vm.eps).astype(np.float32)

    def step(self) -> None:
        """One tick: move, then sense."""
        self.tick += 1
        self._move()
        self._sense()


AGENT_SEED = 10000
"""House of the Agent runs (the first seed of the evaluation tables)."""


ABSENT_GOAL = "piano"
"""A goal no generated house holds (no furniture category), so a subtask explores for its whole
budget; the SITL detector still runs on every query (its ghosts and confusions included)."""


class _Sync:
    """The 25-tick deltas of one Agent's own map and value layers (what it publishes), encoded and
    decoded as the bus does (sizes, times), and a FullMap at the end of each subtask."""

    def __init__(self, cfg: CompanionConfig) -> None:
        self.cfg = cfg
        m = cfg.map
        self.enc = MapDeltaEncoder(m.n_channels, m.width_cells, cfg.value_map.mu0, cfg.value_map.var0)
        self.sizes: list[list[int]] = [[]]  # per subtask
        self.enc_ms: list[float] = []
        self.dec_ms: list[float] = []
        self.full_bytes: list[int] = []  # after each subtask
        self.map_only_bytes: list[int] = []  # the same, value layers at the prior
        self.explored_m2: list[float] = []
        self.steps = 0

    def after_step(self, agent: object) -> None:
        self.steps += 1
        own, value = agent.own_map, agent.value_map  # type: ignore[attr-defined]
        if self.steps % self.cfg.timing.sync_every_ticks == 0:
            t0 = time.perf_counter()
            data = encode(self.enc.encode_delta(own.data, value.mean, value.var))
            t1 = time.perf_counter()
            decode(data)
            t2 = time.perf_counter()
            self.sizes[-1].append(len(data))
            self.enc_ms.append(1e3 * (t1 - t0))
            self.dec_ms.append(1e3 * (t2 - t1))
        if self.steps % self.cfg.timing.subtask_budget_ticks == 0:
            self.full_bytes.append(len(encode(self.enc.full_map(own.data, value.mean, value.var))))
            vm = self.cfg.value_map
            mean0 = np.full_like(value.mean, vm.mu0)
            var0 = np.full_like(value.var, vm.var0)
            self.map_only_bytes.append(len(encode(self.enc.full_map(own.data, mean0, var0))))
            self.explored_m2.append(float(np.count_nonzero(own.data[1]) * self.cfg.map.cell_m**2))
            self.sizes.append([])


def agent_run(n_subtasks: int, seed: int = AGENT_SEED) -> tuple[_Sync, list[float]]:
    """The real Agent alone in house ``seed`` for ``n_subtasks`` subtasks of the full budget back to
    back (goal ``ABSENT_GOAL``, which no house holds; the Agent keeps its map from one to the next):
    its sync figures and the team's coverage of the free space after each subtask. Raises if a
    subtask ended early (a false STOP), since the figures are of full-budget subtasks."""
    import dataclasses
    from pathlib import Path

    from companion.config import load_config
    from sitl.eval.backends import default_backends
    from sitl.eval.config import EvalConfig
    from sitl.eval.episodes import generate_episode
    from sitl.eval.runner import SceneCache, run_episode

    root = Path(__file__).resolve().parents[1]
    eval_cfg = load_config(root / "configs" / "eval" / "table1_2subtasks.yaml", EvalConfig)
    alone = eval_cfg.configs["goalswarm"].model_copy(update={"n_agents": 1})
    eval_cfg = eval_cfg.model_copy(update={"configs": {"alone": alone}})
    cfg = eval_cfg.companion_config("alone")
    base = default_backends()
    syncs: list[_Sync] = []

    def agent(*args: object) -> object:
        a = base.agent(*args)
        sync = _Sync(cfg)
        step = a.step

        def stepped(obs: object) -> object:
            out = step(obs)
            sync.after_step(a)
            return out

        a.step = stepped
        syncs.append(sync)
        return a

    backends = dataclasses.replace(base, agent=agent)
    scene, truth, _ = SceneCache(backends).get(seed, eval_cfg, cfg)
    ep = generate_episode(
        truth,
        tuple(scene.start_xy),
        seed,
        0,
        n_subtasks=1,
        max_agents=1,
        start_radius_m=eval_cfg.start_radius_m,
        start_min_sep_m=eval_cfg.start_min_sep_m,
        start_z_m=cfg.altitude.takeoff_m + cfg.map.floor_z_m,
    )
    ep = dataclasses.replace(ep, subtasks=(ABSENT_GOAL,) * n_subtasks)
    rec = run_episode("alone", cfg, 1, ep, scene, truth, eval_cfg, backends).record
    (sync,) = syncs
    budget = cfg.timing.subtask_budget_ticks
    if rec["ticks"] != budget * n_subtasks:
        raise RuntimeError(f"the Agent stopped early ({rec['ticks']} of {budget * n_subtasks} ticks)")
    coverage = [c for t, c in rec["coverage"] if t % budget == 0]
    return sync, coverage


def _agent_metrics() -> dict[str, float]:
    """``sync_*`` from one full-budget subtask of the real Agent in house AGENT_SEED."""
    sync, coverage = agent_run(1)
    first = sync.sizes[0]
    return {
        "sync_bytes_p50": float(np.median(first)),
        "sync_bytes_max": float(np.max(first)),
        "sync_full_bytes": float(sync.full_bytes[0]),
        "sync_full_map_only_bytes": float(sync.map_only_bytes[0]),
        "sync_encode_ms_p50": float(np.median(sync.enc_ms)),
        "sync_decode_ms_p50": float(np.median(sync.dec_ms)),
        "sync_explored_m2": sync.explored_m2[0],
        "sync_coverage": float(coverage[0]),
    }


def _measure(explorer: SyntheticExplorer, cfg: CompanionConfig, ticks: int) -> dict[str, float]:
    enc = MapDeltaEncoder(cfg.map.n_channels, cfg.map.width_cells, cfg.value_map.mu0, cfg.value_map.var0)
    every = cfg.timing.sync_every_ticks
    sizes: list[int] = []
    enc_ms: list[float] = []
    dec_ms: list[float] = []
    for t in range(1, ticks + 1):
        explorer.step()
        if t % every == 0:
            t0 = time.perf_counter()
            data = encode(enc.encode_delta(explorer.map_data, explorer.mean, explorer.var))
            t1 = time.perf_counter()
            decode(data)
            t2 = time.perf_counter()
            sizes.append(len(data))
            enc_ms.append(1e3 * (t1 - t0))
            dec_ms.append(1e3 * (t2 - t1))
    full = encode(enc.full_map(explorer.map_data, explorer.mean, explorer.var))
    return {
        "bytes_p50": float(np.median(sizes)),
        "bytes_max": float(np.max(sizes)),
        "full_bytes": float(len(full)),
        "encode_ms_p50": float(np.median(enc_ms)),
        "decode_ms_p50": float(np.median(dec_ms)),
        "explored_m2": float(np.count_nonzero(explorer.map_data[1]) * cfg.map.cell_m**2),
    }


def run(quick: bool = False) -> dict[str, float]:
    """25-tick deltas and the FullMap of the real Agent's map over one subtask (also with ``quick``:
    the subtask is the figure), and of the synthetic random-walk stand-in."""
    cfg = CompanionConfig()
    out = _agent_metrics()
    ticks = 150 if quick else cfg.timing.subtask_budget_ticks
    synth = _measure(SyntheticExplorer(seed=7, cfg=cfg), cfg, ticks)
    out.update({f"sync_randomwalk_synthetic_{k}": v for k, v in synth.items()})
    out["sync_raw_map_bytes"] = float(cfg.map.n_channels * cfg.map.width_cells**2 * 4)
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
