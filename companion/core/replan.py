"""One drone's replan: cost field, frontier costs and allocation, narrow band first.

The FMM's cost grows with the cells it marches, so :func:`replan` first marches only a narrow
band around the drone and keeps that result when no frontier beyond the band could change the
allocation (a frontier's score falls by ``w2`` per metre and its geodesic cost is at least its
straight-line distance); otherwise it marches to the range needed, or the whole window. The
result equals the allocation on the full field.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.core.allocation import AllocationContext, Assignment, GoalTarget, PeerState, Strategy
from companion.core.frontiers import Frontier
from companion.core.planner import Planner, Window

__all__ = ["Replan", "replan"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class Replan:
    """One drone's replan: its assignment, the cost field it used (coarse, m), its per-frontier goal
    points (F, 2) and costs (F,), and whether the full field was needed (False = narrow band sufficed)."""

    assignment: Assignment
    field: NDArray[np.float64]
    target_xy: NDArray[np.float64]
    cost_m: NDArray[np.float64]
    full_field: bool


def replan(
    strategy: Strategy,
    planner: Planner,
    traversable: NDArray[np.bool_],
    window: Window | None,
    frontiers: Sequence[Frontier],
    my_id: int,
    my_xy: tuple[float, float],
    time_s: float,
    peers: Sequence[PeerState] = (),
    goal: GoalTarget | None = None,
) -> Replan:
    """Cost field + frontier costs + allocation for one drone, narrow band first; same result as full.

    With ``planner.cfg.narrow_band_m`` set and a strategy that ``supports_band``, the field is first
    computed only within that geodesic range (skipped when even straight-line costs show that the
    band cannot decide). It is kept when :meth:`Strategy.range_needed` says no
    frontier beyond the band could score higher, the pick is not contested and an exploit goal lies
    inside the band; otherwise the field is recomputed once to the range needed (or in full) and
    the allocation repeated. Strategies that support the band are stateless, so repeats are harmless.
    """

    goals_xy, goals_rc = planner.frontier_goals(frontiers, traversable)

    def run(field: NDArray[np.float64]) -> tuple[Assignment, AllocationContext]:
        cost = planner.costs_at_cells(field, goals_rc)
        ctx = AllocationContext(my_id, my_xy, time_s, frontiers, goals_xy, cost, peers, goal)
        return strategy.allocate(ctx), ctx

    band = planner.cfg.narrow_band_m
    if (
        band is not None
        and strategy.supports_band
        and not _band_hopeless(strategy, goals_xy, band, my_id, my_xy, time_s, frontiers, peers, goal)
    ):
        field = planner.cost_field(traversable, my_xy, window, band)
        a, ctx = run(field)
        need = _range_needed(strategy, planner, field, a, ctx, band)
        if need <= band:
            return Replan(a, field, ctx.target_xy, ctx.cost_m, False)
        r0, r1, c0, c1 = window if window is not None else (0, planner.geometry.width_cells) * 2
        extent_m = math.hypot(r1 - r0, c1 - c0) * planner.cfg.plan_cell_m
        if math.isfinite(need) and need < 0.5 * extent_m:
            field = planner.cost_field(traversable, my_xy, window, need + planner.cfg.plan_cell_m)
            a2, ctx2 = run(field)
            if _range_needed(strategy, planner, field, a2, ctx2, need) <= need:
                return Replan(a2, field, ctx2.target_xy, ctx2.cost_m, False)
    field = planner.cost_field(traversable, my_xy, window)
    a, ctx = run(field)
    return Replan(a, field, ctx.target_xy, ctx.cost_m, True)


def _band_hopeless(
    strategy: Strategy,
    goals_xy: NDArray[np.float64],
    band_m: float,
    my_id: int,
    my_xy: tuple[float, float],
    time_s: float,
    frontiers: Sequence[Frontier],
    peers: Sequence[PeerState],
    goal: GoalTarget | None,
) -> bool:
    """True when a band of ``band_m`` certainly cannot decide: even with straight-line costs (a lower
    bound of the geodesic ones) the best frontier inside it loses to one outside."""
    if goal is not None or not frontiers:
        return False
    eucl = np.hypot(goals_xy[:, 0] - my_xy[0], goals_xy[:, 1] - my_xy[1])
    inside = eucl <= band_m
    if not inside.any():
        return True
    opt = AllocationContext(my_id, my_xy, time_s, frontiers, goals_xy, np.where(inside, eucl, np.inf), peers)
    scores = strategy.score_all(opt)
    if scores is None:
        return False
    return strategy.range_needed(opt, float(scores[inside].max()), band_m) > band_m


def _range_needed(
    strategy: Strategy,
    planner: Planner,
    field: NDArray[np.float64],
    a: Assignment,
    ctx: AllocationContext,
    band_m: float,
) -> float:
    if a.mode == "exploit":
        ok = a.target_xy is not None and math.isfinite(planner.cost_at(field, a.target_xy))
        return 0.0 if ok else math.inf
    if not (~np.isfinite(ctx.cost_m)).any():
        return 0.0
    if a.mode != "explore" or a.contested:
        return math.inf
    return strategy.range_needed(ctx, a.score, band_m)
