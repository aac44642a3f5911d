"""Frontier allocation: cost-utility bidding with separation (paper eqs. 10-11) and baselines.

Every strategy has one interface: ``allocate(ctx: AllocationContext) -> Assignment``, called by
each drone on its own with plain data (its position, its geodesic costs to the frontiers, the
peers' positions and their last claims). Drones broadcast the claim of their assignment (goal
point + score + time); a drone skips a frontier that a peer claims with a higher score (ties go to
the lower drone id). Strategies are registered by name in :data:`STRATEGIES`; the Agent creates
one with :func:`make_strategy` per drone. Randomness comes only from the injected Generator.
:func:`companion.core.replan.replan` ties a strategy to the planner for one drone's replan.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from companion.config import BiddingConfig
from companion.core.frontiers import Frontier

__all__ = [
    "STRATEGIES",
    "AllocationContext",
    "Assignment",
    "GoalSwarmStrategy",
    "GoalTarget",
    "GreedyStrategy",
    "NoSharedMapStrategy",
    "PeerClaim",
    "PeerState",
    "RandomStrategy",
    "SingleStrategy",
    "Strategy",
    "make_strategy",
    "separation_penalty",
]

logger = logging.getLogger(__name__)

Mode = Literal["explore", "exploit", "idle"]


@dataclass(frozen=True, slots=True)
class PeerClaim:
    """A peer's last broadcast claim: goal point (world m), its score, and when it was made (s)."""

    xy: tuple[float, float]
    score: float
    time_s: float


@dataclass(frozen=True, slots=True)
class PeerState:
    """What a drone knows about one peer: id, last position (world m), current claim and the mode its
    last heartbeat reported (``exploit`` once it flies to a goal; "" when unknown)."""

    id: int
    xy: tuple[float, float]
    claim: PeerClaim | None = None
    mode: str = ""


@dataclass(frozen=True, slots=True)
class GoalTarget:
    """A localized goal: viewpoint ``xy`` (world m), mu~ of the value map there, and each drone's
    geodesic cost to it in metres by drone id (a drone missing from ``costs_m`` is ranked by
    straight-line distance); ``object_xy`` (world m) is the centroid of the goal blob the viewpoint
    was chosen for (the goal check looks at that blob); ``held``: ``xy`` is where the drone already
    holds a view of it (:meth:`Planner.holds_view`), so it checks and STOPs without moving."""

    xy: tuple[float, float]
    mean: float
    costs_m: Mapping[int, float] = field(default_factory=dict)
    object_xy: tuple[float, float] | None = None
    held: bool = False


@dataclass(frozen=True, slots=True)
class AllocationContext:
    """Inputs of one allocation for drone ``my_id`` at time ``time_s`` (s).

    ``frontiers`` carry their UCB utility (:func:`~companion.core.frontiers.score_ucb`);
    ``target_xy`` (F, 2) and ``cost_m`` (F,) are this drone's goal point and geodesic cost (m,
    ``inf`` = unreachable) per frontier, from :meth:`Planner.frontier_targets`.
    """

    my_id: int
    my_xy: tuple[float, float]
    time_s: float
    frontiers: Sequence[Frontier]
    target_xy: NDArray[np.float64]
    cost_m: NDArray[np.float64]
    peers: Sequence[PeerState] = ()
    goal: GoalTarget | None = None

    def __post_init__(self) -> None:
        n = len(self.frontiers)
        if np.shape(self.target_xy) != (n, 2) or np.shape(self.cost_m) != (n,):
            raise ValueError(
                f"target_xy must be ({n}, 2) and cost_m ({n},), got {np.shape(self.target_xy)} and {np.shape(self.cost_m)}"
            )


@dataclass(frozen=True, slots=True)
class Assignment:
    """Result: ``explore`` a frontier, ``exploit`` the goal, or ``idle`` (nothing reachable).

    ``target_xy`` world m; ``score`` is what the drone broadcasts in its claim; ``cost_m`` geodesic;
    ``contested``: every reachable frontier was claimed by a stronger peer, so it took the best anyway.
    ``yielded_to``: the peer whose stronger claim took this drone's best-scored frontier (None when
    the best was free), and ``yielded_xy`` that frontier's goal point (world m) - what the drone
    takes over once that peer is lost.
    """

    mode: Mode
    target_xy: tuple[float, float] | None = None
    frontier_id: int | None = None
    score: float = -math.inf
    cost_m: float = math.inf
    contested: bool = False
    yielded_to: int | None = None
    yielded_xy: tuple[float, float] | None = None


IDLE = Assignment("idle")


def separation_penalty(
    points_xy: NDArray[np.float64], peers_xy: NDArray[np.float64], lam: float, d_min_m: float
) -> NDArray[np.float64]:
    """Eq. 11 for each point (N, 2): ``lam * max(0, d_min - min_k ||p_k - f||)``; 0 with no peers."""
    pts = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    peers = np.asarray(peers_xy, dtype=np.float64).reshape(-1, 2)
    if peers.shape[0] == 0 or pts.shape[0] == 0:
        return np.zeros(pts.shape[0])
    d = np.sqrt(((pts[:, None, :] - peers[None, :, :]) ** 2).sum(axis=2)).min(axis=1)
    return lam * np.maximum(0.0, d_min_m - d)


class Strategy(ABC):
    """One drone's allocation policy; stateful strategies keep their state between calls.

    ``uses_shared_map``: False means the Agent must plan on its own map only (no peer fusion).
    ``uses_peers``: False means peers' positions and claims are ignored.
    """

    name: ClassVar[str] = ""
    uses_shared_map: ClassVar[bool] = True
    uses_peers: ClassVar[bool] = True
    supports_band: ClassVar[bool] = False

    def __init__(self, cfg: BiddingConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng

    def reset(self) -> None:
        """Forget per-subtask state (a new goal prompt); stateless strategies have none."""
        logger.debug("strategy %s reset", self.name)

    def allocate(self, ctx: AllocationContext) -> Assignment:
        """Exploit a localized goal if this drone is nearest to it, else pick a frontier."""
        peers = self._peers(ctx)
        goal = self._exploit(ctx, peers)
        if goal is not None:
            return goal
        if not ctx.frontiers:
            return IDLE
        return self._choose(ctx, peers)

    def score_all(self, ctx: AllocationContext) -> NDArray[np.float64] | None:
        """Score of every frontier before claims (``-inf`` if unreachable); None if not defined."""
        return None

    def range_needed(self, ctx: AllocationContext, best_score: float, band_m: float) -> float:
        """Geodesic range (m) a cost field must cover so that no frontier beyond it can beat ``best_score``.

        ``ctx.cost_m`` is ``inf`` for frontiers outside a band of ``band_m``; their true cost is at
        least ``max(band_m, straight-line distance)``. 0 when nothing beyond the band can win, inf
        when unknown (the full field is needed).
        """
        return math.inf if (~np.isfinite(ctx.cost_m)).any() else 0.0

    @abstractmethod
    def _choose(self, ctx: AllocationContext, peers: Sequence[PeerState]) -> Assignment:
        """Pick a frontier (there is at least one)."""

    def _peers(self, ctx: AllocationContext) -> list[PeerState]:
        if not self.uses_peers:
            return []
        return sorted((p for p in ctx.peers if p.id != ctx.my_id), key=lambda p: p.id)

    def _exploit(self, ctx: AllocationContext, peers: Sequence[PeerState]) -> Assignment | None:
        g = ctx.goal
        if g is None or not g.mean > self.cfg.tau_goal:
            return None

        def cost(did: int, xy: tuple[float, float]) -> float:
            c = g.costs_m.get(did)
            return float(c) if c is not None else math.hypot(xy[0] - g.xy[0], xy[1] - g.xy[1])

        mine = cost(ctx.my_id, ctx.my_xy)
        for p in peers:
            c = cost(p.id, p.xy)
            nearer = c < mine or (c == mine and p.id < ctx.my_id)
            # hand-off: yield only to a nearer peer that says it is flying to the goal; until one
            # does, every drone that knows the goal goes for it (a peer that never heard is no help)
            if nearer and (p.mode == "exploit" or not self.cfg.goal_handoff):
                return None
        if not math.isfinite(mine):
            return None
        return Assignment("exploit", (float(g.xy[0]), float(g.xy[1])), None, 0.0, mine)

    def _fresh_claims(
        self, ctx: AllocationContext, peers: Sequence[PeerState]
    ) -> list[tuple[int, PeerClaim]]:
        return [
            (p.id, p.claim)
            for p in peers
            if p.claim is not None and ctx.time_s - p.claim.time_s <= self.cfg.claim_timeout_s
        ]

    def _resolve(
        self, ctx: AllocationContext, peers: Sequence[PeerState], scores: NDArray[np.float64]
    ) -> Assignment:
        """Best frontier by score not claimed by a stronger peer; falls back to the best overall."""
        claims = self._fresh_claims(ctx, peers)
        ok = np.isfinite(scores) & np.isfinite(ctx.cost_m)
        if not ok.any():
            return IDLE
        free = ok.copy()
        taken_by = np.zeros(len(ctx.frontiers), dtype=np.int64)  # peer whose claim took it (0: none)
        for pid, cl in claims:
            d = np.hypot(ctx.target_xy[:, 0] - cl.xy[0], ctx.target_xy[:, 1] - cl.xy[1])
            near = d <= self.cfg.claim_radius_m
            stronger = (cl.score > scores) | ((cl.score == scores) & (pid < ctx.my_id))
            blocked = near & stronger
            taken_by[blocked & (taken_by == 0)] = pid
            free &= ~blocked
        pool = free if free.any() else ok
        best = self._best(ctx, scores, pool)
        f = ctx.frontiers[best]
        xy = (float(ctx.target_xy[best, 0]), float(ctx.target_xy[best, 1]))
        top = self._best(ctx, scores, ok)
        yielded = top != best and taken_by[top] != 0
        return Assignment(
            "explore",
            xy,
            f.id,
            float(scores[best]),
            float(ctx.cost_m[best]),
            not free.any(),
            int(taken_by[top]) if yielded else None,
            (float(ctx.target_xy[top, 0]), float(ctx.target_xy[top, 1])) if yielded else None,
        )

    @staticmethod
    def _best(ctx: AllocationContext, scores: NDArray[np.float64], pool: NDArray[np.bool_]) -> int:
        """Index of the highest score in ``pool`` (ties: the lowest frontier id)."""
        idx = np.flatnonzero(pool)
        return int(idx[np.lexsort((np.array([ctx.frontiers[i].id for i in idx]), -scores[idx]))[0]])


class GoalSwarmStrategy(Strategy):
    """Eq. 10: ``w1*U - w2*C + w3*S - P_sep`` with the separation penalty of eq. 11, claims respected."""

    name = "goalswarm"
    supports_band = True

    def range_needed(self, ctx: AllocationContext, best_score: float, band_m: float) -> float:
        """Score falls by ``w2`` per metre of cost: frontier i beyond the band can only win below
        ``(score_i(C=0) - best) / w2``; frontiers whose straight-line distance already exceeds that are out."""
        out = ~np.isfinite(ctx.cost_m)
        if not out.any():
            return 0.0
        if self.cfg.w_cost <= 0:
            return math.inf
        zero = AllocationContext(
            ctx.my_id,
            ctx.my_xy,
            ctx.time_s,
            ctx.frontiers,
            ctx.target_xy,
            np.zeros(len(ctx.frontiers)),
            ctx.peers,
            ctx.goal,
        )
        head = self.scores(zero, self._peers(ctx))[out]
        reach = (head - best_score) / self.cfg.w_cost
        eucl = np.hypot(ctx.target_xy[out, 0] - ctx.my_xy[0], ctx.target_xy[out, 1] - ctx.my_xy[1])
        live = reach > np.maximum(band_m, eucl)
        return float(reach[live].max()) if live.any() else 0.0

    def scores(self, ctx: AllocationContext, peers: Sequence[PeerState]) -> NDArray[np.float64]:
        """Score of every frontier for this drone (``-inf`` where unreachable)."""
        c = self.cfg
        u = np.array([f.utility for f in ctx.frontiers], dtype=np.float64)
        s = np.array([f.size for f in ctx.frontiers], dtype=np.float64)
        cost = np.asarray(ctx.cost_m, dtype=np.float64)
        peers_xy = np.array([p.xy for p in peers], dtype=np.float64).reshape(-1, 2)
        pen = separation_penalty(ctx.target_xy, peers_xy, c.sep_lambda, c.d_min_m)
        with np.errstate(invalid="ignore"):
            out = c.w_utility * u - c.w_cost * cost + c.w_size * s - pen
        out[~np.isfinite(cost)] = -np.inf
        return out

    def score_all(self, ctx: AllocationContext) -> NDArray[np.float64]:
        return self.scores(ctx, self._peers(ctx))

    def _choose(self, ctx: AllocationContext, peers: Sequence[PeerState]) -> Assignment:
        return self._resolve(ctx, peers, self.scores(ctx, peers))


class SingleStrategy(GoalSwarmStrategy):
    """GoalSwarm scoring for a drone alone: no peers, hence no separation and no claims."""

    name = "single"
    uses_peers = False


class NoSharedMapStrategy(GoalSwarmStrategy):
    """GoalSwarm scoring on the drone's own map only, ignoring peers (the Agent must not fuse maps)."""

    name = "no_shared_map"
    uses_shared_map = False
    uses_peers = False


class GreedyStrategy(Strategy):
    """Nearest frontier by geodesic cost: no UCB, no size, no separation; claims by score ``-cost``."""

    name = "greedy"
    supports_band = True

    def range_needed(self, ctx: AllocationContext, best_score: float, band_m: float) -> float:
        """A frontier beyond the band is farther than any inside it: 0 once one inside was found."""
        return 0.0 if math.isfinite(best_score) else math.inf

    def score_all(self, ctx: AllocationContext) -> NDArray[np.float64]:
        cost = np.asarray(ctx.cost_m, dtype=np.float64)
        return np.where(np.isfinite(cost), -cost, -np.inf)

    def _choose(self, ctx: AllocationContext, peers: Sequence[PeerState]) -> Assignment:
        return self._resolve(ctx, peers, self.score_all(ctx))


class RandomStrategy(Strategy):
    """A uniformly random reachable frontier, kept until reached (``reached_m``) or vanished.

    A target has vanished when no frontier goal point is within ``claim_radius_m`` of it. Ignores
    claims and separation; the map is still shared.
    """

    name = "random"

    def __init__(self, cfg: BiddingConfig, rng: np.random.Generator) -> None:
        super().__init__(cfg, rng)
        self._target: tuple[float, float] | None = None

    def reset(self) -> None:
        """Forget the current random target."""
        self._target = None

    def _choose(self, ctx: AllocationContext, peers: Sequence[PeerState]) -> Assignment:
        ok = np.flatnonzero(np.isfinite(ctx.cost_m))
        if ok.size == 0:
            self._target = None
            return IDLE
        pick: int | None = None
        if self._target is not None:
            tx, ty = self._target
            d = np.hypot(ctx.target_xy[ok, 0] - tx, ctx.target_xy[ok, 1] - ty)
            reached = math.hypot(ctx.my_xy[0] - tx, ctx.my_xy[1] - ty) <= self.cfg.reached_m
            if not reached and d.min() <= self.cfg.claim_radius_m:
                pick = int(ok[int(np.argmin(d))])
        if pick is None:
            pick = int(ok[int(self.rng.integers(ok.size))])
        xy = (float(ctx.target_xy[pick, 0]), float(ctx.target_xy[pick, 1]))
        self._target = xy
        return Assignment("explore", xy, ctx.frontiers[pick].id, 0.0, float(ctx.cost_m[pick]))


STRATEGIES: dict[str, type[Strategy]] = {
    cls.name: cls
    for cls in (GoalSwarmStrategy, GreedyStrategy, RandomStrategy, NoSharedMapStrategy, SingleStrategy)
}


def make_strategy(name: str, cfg: BiddingConfig, rng: np.random.Generator) -> Strategy:
    """A new strategy instance by registered name; unknown names are a one-line ValueError."""
    try:
        cls = STRATEGIES[name]
    except KeyError:
        raise ValueError(f"unknown strategy {name!r}; known: {', '.join(sorted(STRATEGIES))}") from None
    return cls(cfg, rng)
