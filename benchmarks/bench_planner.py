"""Planner benchmark: frontiers + UCB + cost fields + bids for 2 drones on the 480 x 480 map.

A synthetic multi-room house (20 m x 20 m, 4 x 4 rooms, 10 cm walls, 0.9 m doors, furniture
blocks) is explored to three extents (around the start, half the house, all of it); in each the
two drones replan many times from different positions. ``planner_ms_p50`` is the median wall
time of one replan of *both* drones (frontiers and UCB once, the traversability grid once, then
per drone: :func:`companion.core.replan.replan`, i.e. its FMM cost field within the narrow
band, its frontier costs and its allocation, and the full field only when the band cannot decide).
``planner_fmm_field_ms_p50`` is one full-window field for comparison; ``planner_cpu_ms_p50`` the
process CPU time of a 2-drone replan (less sensitive to a busy machine than wall time). Single-threaded.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from companion.config import CompanionConfig
from companion.core.allocation import PeerState, make_strategy
from companion.core.frontiers import extract_frontiers, score_ucb
from companion.core.grid import GridGeometry
from companion.core.planner import Planner
from companion.core.replan import replan

THREADS_USED = {"planner": 1}


def _house(geom: GridGeometry, rng: np.random.Generator) -> np.ndarray:
    """Bool (W, W) true obstacles of a 4 x 4-room house centred on the map."""
    w = geom.width_cells
    obs = np.zeros((w, w), dtype=bool)
    lo, hi = geom.world_to_cell(-10.0, -10.0), geom.world_to_cell(10.0, 10.0)
    r0, c0, r1, c1 = int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])
    step = (r1 - r0) // 4
    door = int(round(0.9 / geom.cell_m))
    for k in range(5):
        r = r0 + k * step
        obs[r : r + 2, c0 : c1 + 2] = True
        obs[r0 : r1 + 2, r - r0 + c0 : r - r0 + c0 + 2] = True
    for k in range(1, 4):  # doors in every inner wall segment
        for j in range(4):
            a = r0 + j * step + step // 2 - door // 2
            obs[r0 + k * step : r0 + k * step + 2, c0 + (a - r0) : c0 + (a - r0) + door] = False
            obs[a : a + door, c0 + k * step : c0 + k * step + 2] = False
    for _ in range(40):  # furniture
        rr, cc = rng.integers(r0 + 4, r1 - 20, size=2)
        hh, ww = rng.integers(8, 20, size=2)
        obs[rr : rr + hh, cc : cc + ww] = True
    return obs


def _explored(geom: GridGeometry, radius_m: float, centres: list[tuple[float, float]]) -> np.ndarray:
    w = geom.width_cells
    yy, xx = np.mgrid[:w, :w]
    out = np.zeros((w, w), dtype=bool)
    for x, y in centres:
        r, c = geom.world_to_cell(x, y)
        out |= (yy - r) ** 2 + (xx - c) ** 2 <= (radius_m / geom.cell_m) ** 2
    return out


def run(quick: bool) -> dict[str, float]:
    """Median replan times in ms (see the module docstring)."""
    cv2.setNumThreads(1)  # single-threaded, as reported in THREADS_USED
    cfg = CompanionConfig()
    geom = GridGeometry(cfg.map.width_cells, cfg.map.cell_m, 0.0, 0.0)
    rng = np.random.default_rng(0)
    truth = _house(geom, rng)
    planner = Planner(cfg.planner, geom)
    inside = np.zeros_like(truth)
    lo, hi = geom.world_to_cell(-10.0, -10.0), geom.world_to_cell(10.1, 10.1)
    inside[int(lo[0]) : int(hi[0]) + 1, int(lo[1]) : int(hi[1]) + 1] = (
        True  # nothing is seen outside the house
    )
    states = {
        "early": _explored(geom, 3.0, [(-7.5, -7.5), (-5.0, -7.5)]),
        "half": _explored(geom, 4.5, [(-7.5, -7.5), (-2.5, -7.5), (-7.5, -2.5), (2.5, -5.0), (-2.5, 0.0)]),
        "most": _explored(geom, 30.0, [(0.0, 0.0)]) & ~_explored(geom, 4.0, [(7.5, 7.5), (2.5, 7.5)]),
    }
    reps = 5 if quick else 30
    mean = np.full((geom.width_cells,) * 2, cfg.value_map.mu0, np.float32)
    var = np.full_like(mean, cfg.value_map.var0)
    strategies = {i: make_strategy("goalswarm", cfg.bidding, np.random.default_rng(i)) for i in (1, 2)}
    fc = cfg.frontier
    totals: dict[str, list[float]] = {k: [] for k in states}
    fields: list[float] = []
    n_full = 0
    cpu: list[float] = []
    for name, explored in states.items():
        explored = explored & inside
        obstacle = truth & explored
        free_xy = np.argwhere(explored & ~truth)
        for _ in range(reps):
            picks = free_xy[rng.integers(free_xy.shape[0], size=2)]
            xs, ys = geom.cell_to_world(picks[:, 0], picks[:, 1])
            pos = {1: (float(xs[0]), float(ys[0])), 2: (float(xs[1]), float(ys[1]))}
            t0 = time.perf_counter()
            c0 = time.process_time()
            fronts = extract_frontiers(explored, obstacle, fc.min_size_cells)
            fronts = score_ucb(fronts, mean, var, fc.ucb_radius_m / geom.cell_m, fc.ucb_beta)
            trav = planner.traversable(obstacle, explored)
            win = planner.window(explored, pos.values())
            for i in (1, 2):
                peers = [PeerState(3 - i, pos[3 - i])]
                res = replan(strategies[i], planner, trav, win, fronts, i, pos[i], 0.0, peers)
                n_full += int(res.full_field)
            totals[name].append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
            t1 = time.perf_counter()
            planner.cost_field(trav, pos[1], win)
            fields.append((time.perf_counter() - t1) * 1e3)
    every = [t for ts in totals.values() for t in ts]
    out = {"planner_ms_p50": float(np.median(every)), "planner_fmm_field_ms_p50": float(np.median(fields))}
    for name, ts in totals.items():
        out[f"planner_ms_p50_{name}"] = float(np.median(ts))
    out["planner_ms_p50_per_drone"] = out["planner_ms_p50"] / 2.0
    out["planner_cpu_ms_p50"] = float(np.median(cpu))
    out["planner_full_field_fraction"] = n_full / (2.0 * len(every))
    return out


if __name__ == "__main__":
    print(run(quick=True))
