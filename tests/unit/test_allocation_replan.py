"""replan(): the narrow-band shortcut gives the same allocation as the full cost field."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import BiddingConfig, FrontierConfig, PlannerConfig
from companion.core.allocation import AllocationContext, PeerState, make_strategy
from companion.core.frontiers import extract_frontiers, score_ucb
from companion.core.grid import GridGeometry
from companion.core.planner import Planner
from companion.core.replan import replan

GEOM = GridGeometry(480, 0.05, 0.0, 0.0)


def _rooms(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A 16 m x 16 m house of 3 x 3 rooms with doors; explored: a few random discs inside it."""
    w = GEOM.width_cells
    obstacle = np.zeros((w, w), dtype=bool)
    lo, hi = 80, 400
    for k in range(4):
        r = lo + k * (hi - lo) // 3
        obstacle[r : r + 2, lo : hi + 2] = True
        obstacle[lo : hi + 2, r : r + 2] = True
    for k in (1, 2):
        r = lo + k * (hi - lo) // 3
        for j in range(3):
            a = lo + j * (hi - lo) // 3 + 45
            obstacle[r : r + 2, a : a + 18] = False
            obstacle[a : a + 18, r : r + 2] = False
    yy, xx = np.mgrid[:w, :w]
    explored = np.zeros((w, w), dtype=bool)
    for _ in range(4):
        cr, cc = rng.integers(lo + 10, hi - 10, size=2)
        explored |= (yy - cr) ** 2 + (xx - cc) ** 2 <= int(rng.integers(40, 110)) ** 2
    explored[:lo] = explored[hi + 2 :] = False
    explored[:, :lo] = explored[:, hi + 2 :] = False
    return explored, obstacle & explored


@pytest.mark.parametrize("name", ["goalswarm", "greedy", "random"])
def test_replan_matches_full_field_allocation(name: str) -> None:
    """Over random maps and positions, replan() picks the frontier a full-field allocation picks."""
    rng = np.random.default_rng(5)
    planner = Planner(PlannerConfig(), GEOM)
    fcfg = FrontierConfig()
    used_band = 0
    for _ in range(4):
        explored, obstacle = _rooms(rng)
        mean = rng.uniform(0.3, 0.8, explored.shape).astype(np.float32)
        var = rng.uniform(0.1, 0.5, explored.shape).astype(np.float32)
        fronts = score_ucb(
            extract_frontiers(explored, obstacle, fcfg.min_size_cells), mean, var, 10, fcfg.ucb_beta
        )
        trav = planner.traversable(obstacle, explored)
        free = np.argwhere(explored & trav.repeat(2, 0).repeat(2, 1))
        for _ in range(4):
            p = free[rng.integers(free.shape[0], size=2)]
            xs, ys = GEOM.cell_to_world(p[:, 0], p[:, 1])
            me, peer = (float(xs[0]), float(ys[0])), (float(xs[1]), float(ys[1]))
            peers = [PeerState(2, peer)]
            win = planner.window(explored, [me, peer])
            seed = int(rng.integers(1 << 30))
            fast = replan(
                make_strategy(name, BiddingConfig(), np.random.default_rng(seed)),
                planner,
                trav,
                win,
                fronts,
                1,
                me,
                0.0,
                peers,
            )
            used_band += int(not fast.full_field)
            field = planner.cost_field(trav, me, win)
            txy, cost = planner.frontier_targets(field, fronts, trav)
            ctx = AllocationContext(1, me, 0.0, fronts, txy, cost, peers)
            full = make_strategy(name, BiddingConfig(), np.random.default_rng(seed)).allocate(ctx)
            assert fast.assignment.frontier_id == full.frontier_id
            assert fast.assignment.cost_m == pytest.approx(full.cost_m, rel=0.02)
    if name == "random":
        assert used_band == 0  # stateful: never evaluated twice
    else:
        assert used_band > 0  # the shortcut was actually exercised
