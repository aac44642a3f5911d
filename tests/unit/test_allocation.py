"""Allocation: bidding (eqs. 10-11), claims and conflicts, exploit, strategies by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import BiddingConfig, FrontierConfig, PlannerConfig
from companion.core.allocation import (
    STRATEGIES,
    AllocationContext,
    Assignment,
    GoalTarget,
    PeerClaim,
    PeerState,
    make_strategy,
    separation_penalty,
)
from companion.core.frontiers import Frontier, extract_frontiers, score_ucb
from companion.core.grid import GridGeometry
from companion.core.planner import Planner

GEOM = GridGeometry(480, 0.05, 0.0, 0.0)
STARTS = {1: (-0.3, 0.0), 2: (0.3, 0.0)}


def _toy_map() -> tuple[np.ndarray, np.ndarray]:
    """Explored corridor x in [-4, 4] m, y in [-1, 1] m with walls north and south; a 1.0 m door (the
    houses' door width) in the north wall at x = 0; open (frontier) ends east and west."""
    explored = np.zeros((480, 480), dtype=bool)
    obstacle = np.zeros_like(explored)
    r0, r1 = GEOM.world_to_cell(0.0, -1.0)[0], GEOM.world_to_cell(0.0, 1.0)[0]
    c0, c1 = GEOM.world_to_cell(-4.0, 0.0)[1], GEOM.world_to_cell(4.0, 0.0)[1]
    explored[r0 : r1 + 1, c0 : c1 + 1] = True
    obstacle[r0, c0 : c1 + 1] = True
    obstacle[r1, c0 : c1 + 1] = True
    g0, g1 = GEOM.world_to_cell(-0.5, 0.0)[1], GEOM.world_to_cell(0.5, 0.0)[1]
    obstacle[r1, g0:g1] = False
    return explored, obstacle


def _inputs() -> tuple[list[Frontier], dict[int, tuple[np.ndarray, np.ndarray]]]:
    explored, obstacle = _toy_map()
    fcfg = FrontierConfig()
    fronts = extract_frontiers(explored, obstacle, fcfg.min_size_cells)
    mean = np.full((480, 480), 0.5, np.float32)
    var = np.full((480, 480), 0.5, np.float32)
    fronts = score_ucb(fronts, mean, var, fcfg.ucb_radius_m / GEOM.cell_m, fcfg.ucb_beta)
    planner = Planner(PlannerConfig(), GEOM)
    trav = planner.traversable(obstacle, explored)
    win = planner.window(explored, STARTS.values())
    per_drone = {
        i: planner.frontier_targets(planner.cost_field(trav, xy, win), fronts, trav)
        for i, xy in STARTS.items()
    }
    return fronts, per_drone


def _negotiate(cfg: BiddingConfig, rounds: int = 4, name: str = "goalswarm") -> dict[int, Assignment]:
    """Both drones allocate in turn, each seeing the other's position and latest claim."""
    fronts, per_drone = _inputs()
    strategies = {i: make_strategy(name, cfg, np.random.default_rng(i)) for i in STARTS}
    claims: dict[int, PeerClaim] = {}
    result: dict[int, Assignment] = {}
    for t in range(rounds):
        for i in (1, 2):
            j = 3 - i
            peer = PeerState(j, STARTS[j], claims.get(j))
            xy, cost = per_drone[i]
            ctx = AllocationContext(i, STARTS[i], float(t), fronts, xy, cost, [peer])
            result[i] = strategies[i].allocate(ctx)
            assert result[i].target_xy is not None
            claims[i] = PeerClaim(result[i].target_xy, result[i].score, float(t))
    return result


def _sep(a: dict[int, Assignment]) -> float:
    (x1, y1), (x2, y2) = a[1].target_xy, a[2].target_xy  # type: ignore[misc]
    return math.hypot(x1 - x2, y1 - y2)


def test_toy_map_has_three_frontiers() -> None:
    """The toy corridor has frontiers at both ends and at the gap."""
    fronts, per_drone = _inputs()
    assert len(fronts) == 3
    assert all(np.isfinite(c).all() for _, c in per_drone.values())


def test_side_by_side_drones_pick_different_frontiers() -> None:
    """Two drones 0.6 m apart negotiate via claims to different frontiers (even with lambda = 0)."""
    for lam in (0.0, BiddingConfig().sep_lambda):
        a = _negotiate(BiddingConfig(sep_lambda=lam))
        assert a[1].frontier_id != a[2].frontier_id
        assert _sep(a) > 1.0


def test_raising_lambda_pushes_drones_apart() -> None:
    """The distance between the two drones' goals grows (weakly) with lambda and is larger at high lambda."""
    seps = [_sep(_negotiate(BiddingConfig(sep_lambda=lam))) for lam in (0.0, 0.5, 2.0, 5.0)]
    assert all(b >= a - 1e-9 for a, b in zip(seps, seps[1:], strict=False))
    assert seps[-1] > seps[0] + 2.0, seps


def test_same_inputs_same_allocation() -> None:
    """Allocation is a function of its inputs: repeated runs agree exactly for every strategy."""
    for name in STRATEGIES:
        assert _negotiate(BiddingConfig(), name=name) == _negotiate(BiddingConfig(), name=name)


def _ctx(costs: list[float], peers: list[PeerState] = (), goal: GoalTarget | None = None, my_id: int = 1,
         utilities: list[float] | None = None, t: float = 0.0) -> AllocationContext:  # fmt: skip
    n = len(costs)
    utilities = utilities or [1.0] * n
    fronts = [
        Frontier(i, np.zeros((10, 2), np.int64), (0.0, 0.0), 10, utilities[i], (0, 0)) for i in range(n)
    ]
    xy = np.array([[5.0 * (i + 1), 0.0] for i in range(n)]).reshape(-1, 2)
    return AllocationContext(my_id, (0.0, 0.0), t, fronts, xy, np.array(costs, float), peers, goal)


def test_score_equation_and_separation() -> None:
    """Score = w1 U - w2 C + w3 S - lambda max(0, d_min - d); unreachable frontiers are never picked."""
    cfg = BiddingConfig()
    strat = make_strategy("goalswarm", cfg, np.random.default_rng(0))
    ctx = _ctx([2.0, math.inf], peers=[PeerState(2, (5.0, 1.0))])
    a = strat.allocate(ctx)
    expect = cfg.w_utility - cfg.w_cost * 2.0 + cfg.w_size * 10 - cfg.sep_lambda * (cfg.d_min_m - 1.0)
    assert a.frontier_id == 0 and a.score == pytest.approx(expect)
    pen = separation_penalty(np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[1.0, 0.0]]), 2.0, 3.0)
    np.testing.assert_allclose(pen, [4.0, 0.0])


def test_claims_stronger_peer_wins_ties_to_lower_id_and_stale_claims_expire() -> None:
    """A stronger peer claim excludes a frontier; equal scores go to the lower id; old claims are ignored."""
    cfg = BiddingConfig(sep_lambda=0.0)
    strat = make_strategy("goalswarm", cfg, np.random.default_rng(0))
    base = strat.allocate(_ctx([1.0, 3.0], my_id=2))
    assert base.frontier_id == 0
    claim = PeerClaim((5.0, 0.0), base.score + 1.0, 0.0)
    assert strat.allocate(_ctx([1.0, 3.0], [PeerState(1, (9.0, 9.0), claim)], my_id=2)).frontier_id == 1
    tie = PeerClaim((5.0, 0.0), base.score, 0.0)
    assert strat.allocate(_ctx([1.0, 3.0], [PeerState(1, (9.0, 9.0), tie)], my_id=2)).frontier_id == 1
    assert strat.allocate(_ctx([1.0, 3.0], [PeerState(3, (9.0, 9.0), tie)], my_id=2)).frontier_id == 0
    late = cfg.claim_timeout_s + 1.0
    assert (
        strat.allocate(_ctx([1.0, 3.0], [PeerState(1, (9.0, 9.0), claim)], my_id=2, t=late)).frontier_id == 0
    )


def test_confirmed_goal_sends_only_the_nearest_drone() -> None:
    """mu~ > tau_goal: the drone with the lowest geodesic cost exploits; the other yields to it once the
    nearer one's heartbeat says it is exploiting (the hand-off), and goes for the goal itself until then."""
    cfg = BiddingConfig()
    goal = GoalTarget((3.0, 3.0), cfg.tau_goal + 0.1, {1: 4.0, 2: 6.0})
    s1 = make_strategy("goalswarm", cfg, np.random.default_rng(0))
    s2 = make_strategy("goalswarm", cfg, np.random.default_rng(0))
    a1 = s1.allocate(_ctx([1.0], [PeerState(2, (1.0, 1.0))], goal, my_id=1))
    assert a1.mode == "exploit" and a1.target_xy == (3.0, 3.0) and a1.cost_m == 4.0
    unaware = s2.allocate(_ctx([1.0], [PeerState(1, (1.0, 1.0))], goal, my_id=2))
    assert unaware.mode == "exploit"  # the nearer drone has not acknowledged the goal yet
    a2 = s2.allocate(_ctx([1.0], [PeerState(1, (1.0, 1.0), None, "exploit")], goal, my_id=2))
    assert a2.mode == "explore"
    old = make_strategy("goalswarm", BiddingConfig(goal_handoff=False), np.random.default_rng(0))
    assert old.allocate(_ctx([1.0], [PeerState(1, (1.0, 1.0))], goal, my_id=2)).mode == "explore"
    weak = GoalTarget((3.0, 3.0), cfg.tau_goal, {1: 4.0, 2: 6.0})
    assert s1.allocate(_ctx([1.0], [], weak)).mode == "explore"


def test_greedy_ignores_utility_and_single_ignores_peers() -> None:
    """greedy takes the cheapest frontier whatever its utility; single/no_shared_map ignore peers."""
    cfg = BiddingConfig()
    greedy = make_strategy("greedy", cfg, np.random.default_rng(0))
    assert greedy.allocate(_ctx([3.0, 1.0], utilities=[5.0, 0.0])).frontier_id == 1
    near_peer = [PeerState(2, (5.0, 0.0), PeerClaim((5.0, 0.0), 99.0, 0.0))]  # on frontier 0
    for name in ("single", "no_shared_map"):
        assert (
            make_strategy(name, cfg, np.random.default_rng(0))
            .allocate(_ctx([1.0, 1.0], near_peer))
            .frontier_id
            == 0
        )
    assert (
        make_strategy("goalswarm", cfg, np.random.default_rng(0))
        .allocate(_ctx([1.0, 1.0], near_peer))
        .frontier_id
        == 1
    )
    assert STRATEGIES["no_shared_map"].uses_shared_map is False
    assert all(STRATEGIES[n].uses_shared_map for n in ("goalswarm", "greedy", "random", "single"))


def test_random_is_seeded_sticky_and_repicks_when_reached() -> None:
    """random: same seed same picks; keeps its target until reached or vanished."""
    cfg = BiddingConfig()
    picks = []
    for _ in range(2):
        s = make_strategy("random", cfg, np.random.default_rng(7))
        picks.append([s.allocate(_ctx([1.0] * 6)).frontier_id for _ in range(5)])
    assert picks[0] == picks[1] and len(set(picks[0])) == 1
    s = make_strategy("random", cfg, np.random.default_rng(7))
    ctx = _ctx([1.0] * 6)
    a = s.allocate(ctx)
    seen = [a.frontier_id]
    for _ in range(10):  # arrive at each target in turn
        assert a.target_xy is not None
        a = s.allocate(AllocationContext(1, a.target_xy, 0.0, ctx.frontiers, ctx.target_xy, ctx.cost_m))
        seen.append(a.frontier_id)
    assert len(set(seen)) > 1
    keep = [i for i in range(6) if i != a.frontier_id]  # the current target vanishes
    gone = AllocationContext(
        1, (0.0, 0.0), 0.0, [ctx.frontiers[i] for i in keep], ctx.target_xy[keep], ctx.cost_m[keep]
    )
    assert s.allocate(gone).frontier_id in keep


def test_idle_unknown_name_and_bad_shapes() -> None:
    """No frontiers -> idle; unknown strategy and mismatched arrays are one-line ValueErrors."""
    s = make_strategy("goalswarm", BiddingConfig(), np.random.default_rng(0))
    assert s.allocate(_ctx([])).mode == "idle"
    assert s.allocate(_ctx([math.inf])).mode == "idle"
    with pytest.raises(ValueError, match="unknown strategy 'nope'; known: goalswarm"):
        make_strategy("nope", BiddingConfig(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="target_xy must be"):
        AllocationContext(1, (0.0, 0.0), 0.0, [], np.zeros((1, 2)), np.zeros(1))
