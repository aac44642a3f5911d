"""Map-sync bandwidth: bytes of a 25-tick MapDelta and of a FullMap, on a rendered and a synthetic house.

``HouseExplorer`` flies one drone through the built-in rendered house (``sitl.scene.default_house``,
Embree depth, ``companion.core.projection``, ``SemanticMap`` / ``ValueMap``): the ``sync_*``
metrics. ``SyntheticExplorer`` needs no sitl and is also the map source of the bus tests: a 16 m x
12 m house of six rooms (walls 10 cm thick, 1 m doors) with furniture, inside the 24 m / 5 cm /
18-channel map of the paper. One drone flies 0.25 m per tick (turning away from walls, with seeded
heading noise) and each tick sees a 5 m x 42 degree fan of rays that stop at the first wall. Seen
cells become explored (255), hit cells obstacles (255), hit furniture also raises its semantic
channel; every third tick the value map is updated over the view with a cone confidence
(eqs. 6-8) and a detection score v_t that is non-zero (uniform 0.2..0.6) only while a goal object
(2 of the 12) is in view: the ``sync_synth_*`` metrics. The encoder runs every 25 ticks, as in
the loop.

Metrics (prefix ``sync_`` / ``sync_synth_``): ``bytes_p50`` / ``bytes_max`` (bytes of one encoded
25-tick delta), ``full_bytes`` (a FullMap at the end of the run), ``encode_ms_p50``,
``decode_ms_p50``, ``explored_m2``; and ``sync_raw_map_bytes`` (the map as float32, for comparison).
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


class HouseExplorer:
    """A drone exploring the built-in rendered house: Embree depth -> projection -> SemanticMap/ValueMap.

    The drone flies at the room altitude with the room camera pitch, 0.25 m a tick on free cells
    of the ground-truth free space (seeded heading noise, ±30° turns at obstacles). Every third
    tick its value map takes v_t = 0.8 |mask| / (H W) of the largest goal-category instance in
    view (eq. 5 with a fixed score), and the goal masks go into semantic slot 0.
    """

    def __init__(self, seed: int, cfg: CompanionConfig | None = None, goal: str = "chair") -> None:
        from companion.core.grid import geometry_from_map_config
        from companion.core.semantic_map import SemanticMap
        from companion.core.value_map import ValueMap
        from sitl.camera import RaycastCamera
        from sitl.scene.generate import default_house
        from sitl.scene.truth import free_space

        self.cfg = cfg or CompanionConfig()
        m = self.cfg.map
        self.scene = default_house()
        self.geometry = geometry_from_map_config(m.width_cells, m.cell_m, self.scene.center_xy())
        self.camera = RaycastCamera(self.scene, self.cfg.camera, threads=1)
        self.z_m = self.cfg.altitude.room_m
        self.free = free_space(self.scene, self.geometry, 0.3, self.z_m)
        self.smap = SemanticMap(m, self.geometry)
        self.smap.set_goal(goal)
        self.vmap = ValueMap(self.cfg.value_map, m.width_cells)
        self.goal_ids = [i.id for i in self.scene.instances_of(goal)]
        self.rng = np.random.default_rng(seed)
        self.x_m, self.y_m = (float(v) for v in self.scene.start_xy)
        self.yaw_rad = float(self.rng.uniform(-math.pi, math.pi))
        self.tick = 0

    @property
    def map_data(self) -> NDArray[np.uint8]:
        return self.smap.data

    @property
    def mean(self) -> NDArray[np.float32]:
        return self.vmap.mean

    @property
    def var(self) -> NDArray[np.float32]:
        return self.vmap.var

    def _is_free(self, x_m: float, y_m: float) -> bool:
        r, c = self.geometry.world_to_cell(x_m, y_m)
        return bool(self.geometry.in_bounds(r, c) and self.free[int(r), int(c)])

    def step(self) -> None:
        """One tick: move on free space, render, project, fuse, update the value map."""
        from companion.core.projection import project_depth, project_mask
        from companion.core.types import Pose

        self.tick += 1
        step = self.cfg.navigation.max_step_m
        self.yaw_rad += float(self.rng.normal(0.0, math.radians(10.0)))
        for _ in range(12):
            nx, ny = self.x_m + step * math.cos(self.yaw_rad), self.y_m + step * math.sin(self.yaw_rad)
            if self._is_free(nx, ny):
                self.x_m, self.y_m = nx, ny
                break
            self.yaw_rad += math.radians(float(self.rng.choice([-1.0, 1.0])) * 30.0)
        pose = Pose(
            self.x_m,
            self.y_m,
            self.z_m,
            self.yaw_rad,
            cam_pitch_rad=math.radians(self.cfg.altitude.room_pitch_deg),
        )
        frame = self.camera.render(pose)
        c = self.cfg
        obs = project_depth(frame.depth_m, pose, c.camera, c.map, self.geometry, c.value_map)
        self.smap.integrate(obs)
        if self.tick % c.perception.query_every_ticks == 0:
            h, w = frame.depth_m.shape
            v_t = 0.0
            for gid in self.goal_ids:
                mask = frame.instance_id == gid
                area = int(mask.sum())
                if area >= c.perception.min_mask_px:
                    v_t = max(v_t, 0.8 * area / (h * w))
                    rc = project_mask(mask, frame.depth_m, pose, c.camera, c.map, self.geometry)
                    self.smap.integrate_cells(2, rc, round(255 * 0.8))
            self.vmap.update_window(obs.window, obs.conf_win, v_t)


def _measure(
    explorer: SyntheticExplorer | HouseExplorer, cfg: CompanionConfig, ticks: int
) -> dict[str, float]:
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
    """25-tick deltas and a final FullMap on the rendered built-in house and on the synthetic one."""
    cfg = CompanionConfig()
    ticks = 150 if quick else cfg.timing.subtask_budget_ticks
    house = _measure(HouseExplorer(seed=7, cfg=cfg), cfg, ticks)
    synth = _measure(SyntheticExplorer(seed=7, cfg=cfg), cfg, ticks)
    out = {f"sync_{k}": v for k, v in house.items()}
    out.update({f"sync_synth_{k}": v for k, v in synth.items()})
    out["sync_raw_map_bytes"] = float(cfg.map.n_channels * cfg.map.width_cells**2 * 4)
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
