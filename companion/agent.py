"""One drone's decision loop (DESIGN §4): observation in, command out, every boundary injected.

``Agent.step`` runs one tick: perceive (every N-th tick), map, value map, swarm exchange,
frontiers + allocation (every ``agent.replan_every_ticks``), geodesic path, reactive navigation and
the altitude phase. The detector, the swarm bus and the RNG are constructor arguments, so the
same class flies a drone (``companion/app.py``, real ZMQ and MAVLink) and runs in the lockstep
evaluation (in-process detector and bus). Nothing here knows whether it is simulated.

Choices the paper leaves open, made here (docs/architecture.md):

* The value-map observation is the gate value of :mod:`companion.perception.gate` (eq. 5 with
  the mask area normalised to ``gate_area_ref_frac``), not eq. 5 as written: the raw area-weighted
  score of a chair at 3 m is ~0.02 and would pull the mean *below* the prior where the goal is.
* A goal is planned to once confirmed (2 consecutive gated answers) and projected onto at least
  ``goal_min_cells`` cells of the goal channel; of several blobs, the one whose viewpoint is
  nearest by geodesic cost (``agent.goal_blob``); it is exploited by the nearest drone when the
  median combined value-map mean around it exceeds ``tau_goal`` (eq. 10's exploit rule). A goal a
  peer announced is exploited the same way once its cells arrive with the map.
* The drone sends only its *own* observations on the bus; peers' map channels are max-fused into
  the map it plans on, their value layers kept apart and combined at read time.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from companion.agent_swarm import SwarmView
from companion.config import CompanionConfig
from companion.core.allocation import AllocationContext, Assignment, GoalTarget, PeerState, make_strategy
from companion.core.altitude import AltitudeManager
from companion.core.frontiers import (
    Frontier,
    extract_frontiers,
    relaxed_levels,
    score_ucb,
    search_targets,
)
from companion.core.geofence import Fence, fence_velocity
from companion.core.goal import disc_cells, localize_goal
from companion.core.grid import GridGeometry
from companion.core.landing import landing_spot
from companion.core.navigation import DepthSectorController, OccupancyView
from companion.core.planner import Planner, Window
from companion.core.projection import LocalObservation, mask_points_world, points_to_cells, project_depth
from companion.core.replan import Replan, replan
from companion.core.safety import SafetyFilter
from companion.core.semantic_map import SEMANTIC_BASE, SemanticMap
from companion.core.steering import approach, face, path_waypoint
from companion.core.types import Pose, VelocityCommand
from companion.core.value_map import ValueMap
from companion.core.verify import GoalCheck, aim_pitch_rad, gimbal_steps_rad, in_view
from companion.goal_check import GoalChecker
from companion.link.bus import Bus
from companion.link.codec import GoalFound, MapDeltaEncoder, PeerValueLayers
from companion.memory_search import FrameContext, MemorySearch
from companion.perception.client import Detector
from companion.perception.deferred import DeferredDetector, PendingQueries, PendingQuery, max_wait_ticks
from companion.perception.gate import ConfirmationGate, filter_small, gate_confidence
from companion.perception.immediate import ImmediateDetector
from companion.perception.protocol import Detection

__all__ = ["Agent", "AgentCommand", "Observation", "SubtaskState"]

log = logging.getLogger(__name__)

GOAL_CHANNEL = SEMANTIC_BASE  # slot 0
_MAX_BIDS = 32  # bids kept for the snapshot (a house has ~5-20 frontiers at a time)
XY = tuple[float, float]


@dataclass(frozen=True, slots=True)
class Observation:
    """One tick's input: rgb uint8 (H, W, 3), z-depth float32 (H, W) m (0 = invalid), pose, tick, time s."""

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    pose: Pose
    tick: int
    time_s: float
    frame_id: int = -1


@dataclass(slots=True)
class SubtaskState:
    """Everything that belongs to one goal prompt; :meth:`Agent.set_goal` replaces it whole.

    ``tick`` counts this subtask's ticks; ``gate`` is the confirmation window of this prompt's
    answers and ``pending`` its queries in flight (answers about an earlier prompt find no query and
    are dropped). The rest is the last allocation (assignment, cost field, path, frontiers, bids),
    the goal found (``goal_xy``, ``confirmed``, ``announced``), the abort target ``returning``, the
    unconfirmed ``candidate`` detection (world xy, expiry tick) and whether this tick's answer gated.
    """

    prompt: str | None
    gate: ConfirmationGate
    pending: PendingQueries[FrameContext]
    tick: int = 0
    assignment: Assignment | None = None
    cost_field: NDArray[np.float64] | None = None
    path: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 2)))  # world xy (N, 2)
    frontiers: list[Frontier] = field(default_factory=list)
    bids: list[list[float]] = field(default_factory=list)
    goal_xy: tuple[float, float] | None = None
    goal_object_xy: tuple[float, float] | None = (
        None  # the blob the exploit viewpoint was chosen for, world m
    )
    confirmed: bool = False
    announced: bool = False
    returning: tuple[float, float] | None = None
    gated_now: bool = False
    candidate: tuple[tuple[float, float], int] | None = None
    peer_goals_seen: int = 0  # how many of the swarm's announced goals were marked on the map
    from_memory: bool = False  # the goal was confirmed by answers about remembered frames
    replan_now: bool = False  # allocate on this tick (a goal was just confirmed from memory)
    goal_z_range_m: tuple[float, float] | None = (
        None  # confirmed object's mask points, 10th-90th % height, world m
    )
    candidate_z_range_m: tuple[float, float] | None = None  # same for the unconfirmed candidate
    check: GoalCheck | None = None  # the look again before the STOP (issue 15), while it runs
    check_target: tuple[float, float] | None = None  # the viewpoint the check runs from (the STOP point)
    goal_held: bool = False  # the exploit goal point is where the drone was (planner.hold_view_m)
    no_hold: bool = False  # a check from a held view saw the object too far: fly to the standoff
    verified: tuple[tuple[float, float] | None, tuple[float, float]] | None = (
        None  # the check verified: (the point it ran from, the object), world m; the STOP waits for rest
    )
    settle_ticks: int = 0  # ticks hovered since the check verified, waiting to be at rest
    rejected: list[tuple[float, float]] = field(default_factory=list)  # objects the check rejected, world xy


@dataclass(frozen=True, slots=True)
class AgentCommand:
    """One tick's output: world-frame velocity + yaw rate + gimbal pitch, STOP, and what led to it."""

    velocity: VelocityCommand
    stop: bool
    phase: str
    mode: str
    goal_xy: tuple[float, float] | None = None
    target_xy: tuple[float, float] | None = None
    object_xy: tuple[float, float] | None = None  # on a STOP: the goal object's map position (world m)


def _z_range_of(pts: NDArray[np.float64]) -> tuple[float, float] | None:
    """10th and 90th percentile world heights (m) of an object's mask points (3, N), None without any."""
    if not pts.shape[1]:
        return None
    lo, hi = np.percentile(pts[2], [10.0, 90.0])
    return (float(lo), float(hi))


class Agent:
    """The companion's brain for drone ``agent_id`` (1-based) in a swarm of ``n_agents``.

    ``origin_xy_m`` is the mission's map centre (identical for every drone), used when
    ``cfg.map.origin_enu_m`` is not set. ``detector`` may be None (no perception: pure exploration)
    and ``bus`` None (alone). A :class:`~companion.perception.deferred.DeferredDetector` answers on
    later ticks; a synchronous detector is wrapped as one (:class:`~companion.perception.immediate.
    ImmediateDetector`, answers on the same tick), so every answer takes one path: it is fused with
    the projection, depth and pose of the frame it is about. Per-prompt state is one
    :class:`SubtaskState` (``self.subtask``).
    """

    def __init__(
        self,
        agent_id: int,
        cfg: CompanionConfig,
        detector: Detector | None,
        bus: Bus | None,
        rng: np.random.Generator,
        n_agents: int = 1,
        origin_xy_m: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.id = int(agent_id)
        self.cfg = cfg
        self.n_agents = int(n_agents)
        self.detector = detector
        self.rng = rng
        origin = cfg.map.origin_enu_m if cfg.map.origin_enu_m is not None else origin_xy_m
        self.geometry = GridGeometry(cfg.map.width_cells, cfg.map.cell_m, float(origin[0]), float(origin[1]))
        self.own_map = SemanticMap(cfg.map, self.geometry)
        self.semantic_map = SemanticMap(cfg.map, self.geometry)  # own + peers: what we plan on
        self.value_map = ValueMap(cfg.value_map, self.geometry.width_cells)
        self.strategy = make_strategy(cfg.strategy, cfg.bidding, rng)
        shared = self.strategy.uses_shared_map
        self.swarm = SwarmView(
            self.id,
            bus,
            MapDeltaEncoder(
                cfg.map.n_channels, self.geometry.width_cells, cfg.value_map.mu0, cfg.value_map.var0
            ),
            PeerValueLayers(self.geometry.width_cells, cfg.value_map.mu0, cfg.value_map.var0),
            shared_map=shared,
        )
        self._queries: DeferredDetector | None = (
            None
            if detector is None
            else detector
            if isinstance(detector, DeferredDetector)
            else ImmediateDetector(detector)
        )
        self.subtask = self._new_subtask(None)
        self.memory = MemorySearch(cfg, self.geometry)  # kept across subtasks (issue 16)
        self.planner = Planner(cfg.planner, self.geometry)
        self.nav = DepthSectorController(cfg.navigation, cfg.timing.dt_s, rng, cfg.camera)
        self.altitude = AltitudeManager(cfg.altitude, cfg.timing.dt_s, cfg.camera)
        self.safety = SafetyFilter(
            cfg.safety, cfg.camera, cfg.map, self.geometry, cfg.planner.airframe_radius_m
        )
        self.stats: Counter[str] = Counter()
        self.checker = GoalChecker(cfg, self.geometry, (self.own_map, self.semantic_map), self.stats)
        self._pitches_rad = gimbal_steps_rad(cfg.camera)  # what the camera can point at (one if fixed)
        self._fixed_pitch_rad: float | None = None
        self._last_xy_m_s = (0.0, 0.0)  # the last command's horizontal velocity, world m/s
        self._last_fix: tuple[float, float, float] | None = None  # (x m, y m, time s) of the last pose
        self.speed_m_s = 0.0  # horizontal speed measured from the last two poses, m/s
        self._last_frame_id = -1
        # drones allocate on different ticks (agent.replan_stagger), each seeing the others' fresh claims
        self._replan_phase = (self.id - 1) % cfg.agent.replan_every_ticks if cfg.agent.replan_stagger else 0
        self._ucb_radius_cells = cfg.frontier.ucb_radius_m / cfg.map.cell_m
        g, m, nav = self.geometry, cfg.agent.fence_margin_m, cfg.navigation
        self._fence = Fence(
            g.min_x_m + m,
            g.min_x_m + g.size_m - m,
            g.min_y_m + m,
            g.min_y_m + g.size_m - m,
            cfg.altitude.min_alt_m,
            cfg.agent.max_alt_m,
            nav.max_step_m / cfg.timing.dt_s,
            cfg.altitude.vz_max_m_s,
            math.radians(nav.max_turn_deg) / cfg.timing.dt_s,
        )

    # ------------------------------------------------------------------ mission control
    def _new_subtask(self, prompt: str | None) -> SubtaskState:
        p = self.cfg.perception
        return SubtaskState(
            prompt,
            ConfirmationGate(p.tau_gate, p.confirm_count, p.confirm_window, p.gate_area_ref_frac),
            PendingQueries(max_wait_ticks(p, self.cfg.timing.dt_s)),
        )

    @property
    def prompt(self) -> str | None:
        """The current goal prompt (None before the first :meth:`set_goal`)."""
        return self.subtask.prompt

    @property
    def gate(self) -> ConfirmationGate:
        """This prompt's confirmation gate."""
        return self.subtask.gate

    def set_goal(self, prompt: str) -> None:
        """Start a subtask: search for ``prompt`` (free text). Maps are kept; the per-prompt state
        (:class:`SubtaskState`) is replaced whole, the components' goal state is reset."""
        prompt = prompt.strip()
        if not prompt:
            raise ValueError("goal prompt must not be empty")
        self.subtask = self._new_subtask(prompt)
        self.own_map.set_goal(prompt)
        self.semantic_map.set_goal(prompt)
        self.value_map.reset()
        self.strategy.reset()
        self.nav.reset()
        self.altitude.start_subtask()
        self.swarm.goals.clear()
        self.memory.start(self._queries, self.stats)

    def use_fixed_camera(self, pitch_rad: float) -> None:
        """The vehicle has no gimbal (its gimbal command was refused or never answered): the camera
        stays at ``pitch_rad`` (rad, positive up). From now on every command carries that pitch and
        a look at an object changes the camera's height instead (idempotent)."""
        if not math.isfinite(pitch_rad):
            raise ValueError(f"fixed camera pitch must be finite, got {pitch_rad}")
        if self._fixed_pitch_rad == pitch_rad:
            return
        log.info("fixed camera at %.0f deg: aiming by height", math.degrees(pitch_rad))
        self._fixed_pitch_rad = float(pitch_rad)
        self._pitches_rad = [float(pitch_rad)]

    def landing_spot(self, xy_m: tuple[float, float]) -> tuple[float, float] | None:
        """Where to land from ``xy_m`` once the search is over: None to land here (clear of the mapped
        obstacles by ``agent.landing_clear_m``), else the nearest explored spot that is, within
        ``agent.landing_search_m`` (:func:`companion.core.landing.landing_spot`)."""
        m = self.semantic_map
        ac = self.cfg.agent
        return landing_spot(
            m.obstacle(), m.explored(), self.geometry, xy_m, ac.landing_clear_m, ac.landing_search_m
        )

    def return_to(self, xy_m: tuple[float, float]) -> bool:
        """Abort the search: fly back to ``xy_m`` along a path through the known map (DESIGN §6b).

        Always True: the Agent plans the way back itself (and STOPs at ``xy_m``, or where it cannot go on)."""
        self.subtask.returning = (float(xy_m[0]), float(xy_m[1]))
        self.subtask.assignment = None
        return True

    # ------------------------------------------------------------------ the tick
    def step(self, obs: Observation) -> AgentCommand:
        """One tick of DESIGN §4; never raises for bad sensor data (it hovers and counts instead).

        Every command passes the safety filter (:mod:`companion.core.safety`: no faster than the drone
        can stop within the free distance along its motion) and then the geofence
        (:mod:`companion.core.geofence`) on its way out.
        """
        pose = obs.pose
        pose_ok = all(math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad))
        self._measure_speed(pose, obs.time_s, obs.frame_id, pose_ok)
        cmd = self._tick(obs)
        if not pose_ok:
            return cmd  # a hover from _tick: nothing to filter against
        if not cmd.stop and np.shape(obs.depth_m) == (self.cfg.camera.height_px, self.cfg.camera.width_px):
            m = self.semantic_map
            peers = None
            if self.cfg.safety.peer_margin_m > 0.0:
                peers = self.swarm.peer_tracks(obs.time_s, self.cfg.safety.peer_predict_s)
            res = self.safety.filter(cmd.velocity, pose, obs.depth_m, m.obstacle(), m.explored(), peers)
            if res.action != "clear":
                self.stats[f"safety_{res.action}"] += 1
                cmd = replace(cmd, velocity=res.velocity)
        alt_m = pose.z_m + self.cfg.camera.mount_offset_m - self.cfg.map.floor_z_m
        safe = fence_velocity(cmd.velocity, pose, alt_m, self._fence, self.cfg.timing.dt_s)
        if safe != cmd.velocity:
            self.stats["fenced"] += 1
            cmd = replace(cmd, velocity=safe)
        self._last_xy_m_s = (cmd.velocity.vx_m_s, cmd.velocity.vy_m_s)  # what the next heartbeat says
        return cmd

    def _measure_speed(self, pose: Pose, time_s: float, frame_id: int, pose_ok: bool) -> None:
        """Horizontal speed (m/s) between the last pose and this one (what the vehicle does, not what
        it was told); 0 on the first, after a bad pose and when time did not advance; unchanged when
        the tick got the same camera frame (and pose) again."""
        if frame_id >= 0 and frame_id == self._last_frame_id and pose_ok:
            return
        self._last_frame_id = frame_id
        last = self._last_fix
        self._last_fix = (pose.x_m, pose.y_m, float(time_s)) if pose_ok and math.isfinite(time_s) else None
        if last is None or self._last_fix is None or not self._last_fix[2] > last[2]:
            self.speed_m_s = 0.0
            return
        x, y, t = self._last_fix
        self.speed_m_s = math.hypot(x - last[0], y - last[1]) / (t - last[2])

    def _tick(self, obs: Observation) -> AgentCommand:
        pose = obs.pose
        depth = np.asarray(obs.depth_m)
        cam = self.cfg.camera
        if depth.shape != (cam.height_px, cam.width_px) or not all(
            math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad)
        ):
            self.stats["bad_observation"] += 1
            return self._hover(pose, "bad_observation")
        if not bool(
            self.planner.geometry.in_bounds(*self.planner.geometry.world_to_cell(pose.x_m, pose.y_m))
        ):
            self.stats["off_map"] += 1  # the geofence brings it back inside
            return self._hover(pose, "off_map")
        self.swarm.receive(self.semantic_map, obs.time_s)
        self._mark_peer_goals()
        self.checker.drop_rejected(self.subtask)
        self._perceive_and_map(obs)
        self._exchange(obs)
        if self.subtask.returning is not None:
            return self._fly_home(obs)
        if self.prompt is None:
            return self._hover(pose, "idle")
        st = self.subtask
        replan = st.check is None and (
            st.assignment is None
            or (st.tick + self._replan_phase) % self.cfg.agent.replan_every_ticks == 0
            or st.replan_now
            or self._near_held_view(pose)
        )
        st.replan_now = False
        if replan:
            self._allocate(obs)
            a = self.subtask.assignment
            target = a.target_xy if a is not None else None
            self.subtask.path = (
                self.planner.path(self.subtask.cost_field, target) if target is not None else np.zeros((0, 2))
            )
        cmd = self._navigate(obs)
        self.subtask.tick += 1
        return cmd

    # ------------------------------------------------------------------ perceive + map
    def _perceive_and_map(self, obs: Observation) -> None:
        cfg = self.cfg
        pose = obs.pose
        try:
            local = project_depth(obs.depth_m, pose, cfg.camera, cfg.map, self.geometry, cfg.value_map)
        except ValueError as err:
            self.stats["projection_error"] += 1
            log.warning("depth frame dropped: %s", err)
            return
        self.own_map.integrate(local)
        self.semantic_map.integrate(local)
        self.memory.offer(obs.rgb, obs.depth_m, pose, obs.tick, obs.time_s, local, self.stats)
        st = self.subtask
        st.gated_now = False
        queries = self._queries
        if queries is None:
            return
        every = cfg.perception.query_every_ticks
        if st.check is not None:
            every = cfg.verify.query_every_ticks
        elif self._looking_around():
            every = cfg.agent.lookaround_query_every_ticks
        # faster than the paper's rate only as fast as the detector answers: a new frame would
        # supersede the one still in flight (the background worker keeps one live query)
        busy = every < cfg.perception.query_every_ticks and st.pending.live_waiting() > 0
        if st.prompt is not None and st.tick % every == 0 and not busy:
            frame_id = obs.frame_id if obs.frame_id >= 0 else obs.tick
            try:
                queries.submit(st.prompt, frame_id, obs.rgb)
            except Exception as err:  # a detector adapter that raises is treated as no answer
                self.stats["detector_error"] += 1
                log.warning("detector failed: %s", err)
                self._fuse(None, local, obs.depth_m, pose)
            else:
                st.pending.add(
                    PendingQuery(frame_id, obs.tick, FrameContext(local, obs.depth_m, pose, False, st.tick))
                )
        if st.prompt is not None and not st.confirmed:
            self.memory.submit(queries, st.prompt, self.value_map.mean, obs.tick, st.pending, self.stats)
        self._collect(queries, obs.tick)

    def _collect(self, queries: DeferredDetector, tick: int) -> None:
        """Fuse the answers that arrived (a synchronous detector's on its own tick), each with the
        frame it is about."""
        try:
            answers = queries.collect()
        except Exception as err:  # a broken adapter: nothing arrived this tick
            self.stats["detector_error"] += 1
            log.warning("detector collect failed: %s", err)
            answers = []
        for context, dets in self.subtask.pending.resolve(answers, tick, self.stats):
            self._fuse(dets, *context)

    def _fuse(
        self,
        dets: list[Detection] | None,
        local: LocalObservation,
        depth_m: NDArray[np.float32],
        pose: Pose,
        from_memory: bool = False,
        subtask_tick: int = -1,
    ) -> None:
        """Gate one detector answer (None = no answer) and fuse it with the frame it is about
        (``from_memory``: a keyframe of the memory, asked about on a new prompt; ``subtask_tick``:
        when the frame was taken, -1 for a stored frame). While a goal check runs, a live answer
        about a frame taken since it began, with the object in view, is also counted for the check.

        Answers about remembered frames take exactly this path (the same gate and confirmation);
        with ``memory.focus`` a gated one also puts first the frames that saw the same place."""
        cfg = self.cfg
        if dets is not None:
            dets = filter_small(dets, cfg.perception.min_mask_px)
        if (
            from_memory
            and dets is not None
            and not self.gate.passes(dets, cfg.camera.height_px, cfg.camera.width_px)
        ):
            # a remembered frame without the goal is weak evidence (an old view, often from afar): it
            # neither lowers the value map's variance (the space stays unsearched for this prompt)
            # nor breaks the confirmation run of live answers; no answer at all is counted below
            self.stats["queries"] += 1
            self.stats["memory_misses"] += 1
            return
        if dets is not None and self._blind_to_candidate(dets, pose):
            # a live answer without the goal about a frame that did not look at the candidate says
            # nothing about it: it lowers the value map where the frame looked, but does not break
            # the candidate's confirmation run (a turning camera, or live answers between stored ones)
            self.stats["queries"] += 1
            self.stats["candidate_not_in_view"] += 1
            v = gate_confidence(dets, cfg.camera.height_px, cfg.camera.width_px, self.gate.area_ref_frac)
            self.value_map.update_window(
                local.window, local.conf_win, min(1.0, max(0.0, v)), local.explored_win
            )
            self.checker.count(self.subtask, self.gate, dets, depth_m, pose, subtask_tick)
            return
        res = self.gate.observe(dets, cfg.camera.height_px, cfg.camera.width_px)
        self.stats["queries"] += 1
        if not res.answered:
            self.stats["no_answer"] += 1
            return
        if dets is not None:
            self.checker.count(self.subtask, self.gate, dets, depth_m, pose, subtask_tick)
        self.value_map.update_window(
            local.window, local.conf_win, min(1.0, max(0.0, res.v_gate)), local.explored_win
        )
        self.subtask.gated_now = res.gated
        if res.gated and res.best is not None:
            self.stats["gated"] += 1
            if from_memory:
                self.stats["memory_detections"] += 1
            try:
                pts = mask_points_world(res.best.mask, depth_m, pose, cfg.camera)
                rc = points_to_cells(pts, self.geometry)  # project_mask, keeping the points
            except ValueError as err:
                self.stats["mask_error"] += 1
                log.warning("detection mask dropped: %s", err)
                return
            if from_memory and rc.shape[0] > 0 and self.cfg.memory.focus:
                self.memory.focus(rc)  # ask next about the frames that saw this place
            if rc.shape[0] > 0 and self.checker.rejected_at(self.subtask, rc):
                self.stats["rejected_seen_again"] += 1  # the check already rejected this object
                return
            z_range = _z_range_of(pts)
            if rc.shape[0] > 0 and not res.confirmed:
                cx, cy = self.geometry.cell_to_world(rc[:, 0].mean(), rc[:, 1].mean())
                self.subtask.candidate = (
                    (float(cx), float(cy)),
                    self.subtask.tick + cfg.altitude.inspect_hold_ticks,
                )
                self.subtask.candidate_z_range_m = z_range
            if res.confirmed and rc.shape[0] > 0:
                if z_range is not None:
                    self.subtask.goal_z_range_m = z_range
                self.subtask.candidate = None
                value = int(round(255 * min(1.0, res.v_gate)))
                self.own_map.integrate_cells(GOAL_CHANNEL, rc, value)
                self.semantic_map.integrate_cells(GOAL_CHANNEL, rc, value)
                if not self.subtask.confirmed:
                    self.subtask.from_memory = from_memory
                    if from_memory:
                        self.stats["memory_goals"] += 1
                    # go for it now: until the next replan tick the drone flew on toward its frontier
                    self.subtask.replan_now = True
                self.subtask.confirmed = True
                self.memory.stop()
                if self.cfg.bidding.goal_handoff and not self.subtask.announced and self.prompt is not None:
                    # hand-off (issue 15): tell the team at once, with the object's position, so a
                    # peer can plan to it before the next map delta carries the goal cells
                    cx, cy = self.geometry.cell_to_world(rc[:, 0].mean(), rc[:, 1].mean())
                    self.swarm.send(
                        GoalFound(
                            x_m=float(cx),
                            y_m=float(cy),
                            label=self.prompt,
                            confidence=min(1.0, res.v_gate),
                            from_memory=self.subtask.from_memory,
                        )
                    )
                    self.subtask.announced = True
                    self.stats["goals_announced"] += 1

    def _blind_to_candidate(self, dets: list[Detection], pose: Pose) -> bool:
        """True when an answer that does not gate is about a frame whose view missed the unexpired
        candidate (its position and measured height range not in view, whole fields of view)."""
        st = self.subtask
        cand = st.candidate
        if cand is None or st.tick > cand[1]:
            return False
        cam = self.cfg.camera
        if self.gate.passes(dets, cam.height_px, cam.width_px):
            return False
        zr = self.checker.z_range(st.candidate_z_range_m)
        xyz = (cand[0][0], cand[0][1], 0.5 * (zr[0] + zr[1]))
        return not in_view(pose, xyz, cam, 1.0, zr)

    def _mark_peer_goals(self) -> None:
        """Goals peers announced for this prompt become goal-channel cells of the map we plan on (a
        disc of ``goal_min_cells`` or more around the object), so they are localized at once."""
        goals = self.swarm.goals
        if not self.cfg.bidding.goal_handoff:
            self.subtask.peer_goals_seen = len(goals)  # without the hand-off a peer's goal waits for its map
            return
        while self.subtask.peer_goals_seen < len(goals):
            g = goals[self.subtask.peer_goals_seen]
            self.subtask.peer_goals_seen += 1
            if self.prompt is None or g.label != self.prompt:
                continue
            if self.checker.rejected_xy(self.subtask, (g.x_m, g.y_m)):
                self.stats["rejected_peer_goals"] += 1
                continue
            rc = disc_cells(self.geometry, (g.x_m, g.y_m), max(1.5, math.sqrt(self.cfg.agent.goal_min_cells)))
            if rc.shape[0]:
                value = int(round(255 * min(1.0, max(0.0, g.confidence))))
                self.semantic_map.integrate_cells(GOAL_CHANNEL, rc.astype(np.int64), max(1, value))
                self.stats["peer_goals"] += 1

    def _exchange(self, obs: Observation) -> None:
        a = self.subtask.assignment
        self.swarm.heartbeat(obs.pose, self.altitude.phase.value, a, self._last_xy_m_s)
        sync = obs.tick > 0 and obs.tick % self.cfg.timing.sync_every_ticks == 0
        self.stats["sync_cells"] += self.swarm.sync(self.own_map, self.value_map, sync)

    # ------------------------------------------------------------------ coordinate
    def _cost_field(self, pose: Pose) -> NDArray[np.float64]:
        m = self.semantic_map
        trav = self.planner.traversable(m.obstacle(), m.explored())
        window = self.planner.window(m.explored(), [(pose.x_m, pose.y_m)])
        return self.planner.cost_field(trav, (pose.x_m, pose.y_m), window)

    def _combined_value(self) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        layers = self.swarm.value_layers()
        if not layers:
            return self.value_map.mean, self.value_map.var
        return self.value_map.combined(layers)

    def _goal_target(
        self,
        mean: NDArray[np.float32],
        obstacle: NDArray[np.bool_],
        trav: NDArray[np.bool_],
        window: Window,
        peers: list[PeerState],
        my_xy: XY,
    ) -> GoalTarget | None:
        """The goal to exploit once one is known: confirmed by us, announced by a peer, or goal cells
        that arrived with a peer's map (see :func:`localize_goal`)."""
        known = self.subtask.confirmed or bool(self.swarm.goals)
        if (
            not known
            and np.count_nonzero(self.semantic_map.data[GOAL_CHANNEL]) < self.cfg.agent.goal_min_cells
        ):
            return None
        goal = localize_goal(
            self.semantic_map.data[GOAL_CHANNEL],
            mean,
            self.planner,
            trav,
            window,
            {self.id: my_xy} | {p.id: p.xy for p in peers},
            my_xy,
            self._ucb_radius_cells,
            self.cfg.agent.goal_min_cells,
            self.planner.coarse_obstacle(obstacle),
            self.cfg.agent.goal_blob,
            hold=not self.subtask.no_hold,
        )
        if goal is None:
            self.stats["goal_not_localized"] += 1
        return goal

    def _near_held_view(self, pose: Pose) -> bool:
        """Exploiting, not yet at the goal point, and within ``planner.hold_view_m`` + 1 m of the goal
        object's centroid: allocate on every tick, so the drone stops where it first holds a view of
        the object (:meth:`Planner.holds_view`), not up to a replan period (1 m at full speed) later."""
        st = self.subtask
        a = st.assignment
        hold_m = self.cfg.planner.hold_view_m
        if (
            hold_m <= 0.0
            or a is None
            or a.mode != "exploit"
            or a.target_xy is None
            or st.goal_object_xy is None
        ):
            return False
        xy = (pose.x_m, pose.y_m)
        if self.planner.at_goal(xy, a.target_xy):
            return False
        return math.dist(xy, st.goal_object_xy) <= hold_m + 1.0

    def _allocate(self, obs: Observation) -> None:
        pose = obs.pose
        my_xy = (pose.x_m, pose.y_m)
        m = self.semantic_map
        obstacle, explored = m.obstacle(), m.explored()
        mean, var = self._combined_value()
        frontiers = extract_frontiers(explored, obstacle, self.cfg.frontier.min_size_cells)
        frontiers = score_ucb(frontiers, mean, var, self._ucb_radius_cells, self.cfg.frontier.ucb_beta)
        peers = self.swarm.peers(obs.time_s) if self.strategy.uses_peers else []
        trav = self.planner.traversable(obstacle, explored)
        window = self.planner.window(explored, [my_xy, *(p.xy for p in peers)])
        goal = self._goal_target(mean, obstacle, trav, window, peers, my_xy)
        plan = replan(
            self.strategy, self.planner, trav, window, frontiers, self.id, my_xy, obs.time_s, peers, goal
        )
        ac = self.cfg.agent
        if plan.assignment.target_xy is None and ac.search_when_no_frontiers:
            # no reachable frontier and no goal: search the explored space not yet looked at for this
            # prompt; once all of it was looked at, the space looked at least (the threshold relaxed
            # step by step, last to any explored free block: a drone never hovers while budget is left)
            block = max(1, int(round(ac.search_block_m / self.cfg.map.cell_m)))
            levels = relaxed_levels(
                ac.search_var_frac * self.cfg.value_map.var0, ac.search_relax, ac.search_relax_steps
            )
            window = self.planner.window(explored, [my_xy, *(p.xy for p in peers)])
            for k, var_min in enumerate(levels):
                targets = search_targets(explored, obstacle, var, var_min, block, ac.search_min_cells)
                if not targets:
                    continue
                targets = score_ucb(targets, mean, var, self._ucb_radius_cells, self.cfg.frontier.ucb_beta)
                trial = replan(
                    self.strategy,
                    self.planner,
                    trav,
                    window,
                    targets,
                    self.id,
                    my_xy,
                    obs.time_s,
                    peers,
                    goal,
                )
                self.stats["search_replans"] += 1
                if trial.assignment.target_xy is None:
                    continue  # none of these reachable (target points by walls): relax further
                if k > 0:
                    self.stats["search_relaxed"] += 1
                plan, frontiers = trial, targets
                break
        a = plan.assignment
        self.subtask.cost_field = plan.field
        self.subtask.frontiers = frontiers
        self.subtask.assignment = a
        self.subtask.bids = self._bid_list(plan, my_xy, obs.time_s, frontiers, peers, goal)
        self.subtask.goal_held = False
        if a.mode == "exploit" and a.target_xy is not None:
            self.subtask.goal_xy = a.target_xy
            if goal is not None and goal.xy == a.target_xy:
                self.subtask.goal_object_xy = goal.object_xy
                self.subtask.goal_held = goal.held
            if not self.subtask.announced and self.prompt is not None:  # without the hand-off: as before
                self.swarm.send(
                    GoalFound(x_m=a.target_xy[0], y_m=a.target_xy[1], label=self.prompt, confidence=1.0)
                )
                self.subtask.announced = True
        elif a.mode == "explore" and a.target_xy is not None and a.frontier_id is not None:
            self.swarm.claim(a.frontier_id, a.target_xy, a.score, self.cfg.bidding.claim_timeout_s)

    def _bid_list(
        self,
        plan: Replan,
        my_xy: XY,
        time_s: float,
        frontiers: list[Frontier],
        peers: list[PeerState],
        goal: GoalTarget | None,
    ) -> list[list[float]]:
        """[goal x, goal y, score] of every reachable frontier of this replan, best first (at most
        ``_MAX_BIDS``): what this drone bid, before claims (mission log; empty for unscored strategies)."""
        if not frontiers:
            return []
        ctx = AllocationContext(self.id, my_xy, time_s, frontiers, plan.target_xy, plan.cost_m, peers, goal)
        scores = self.strategy.score_all(ctx)
        if scores is None:
            return []
        order = [int(i) for i in np.argsort(-scores) if np.isfinite(scores[i])][:_MAX_BIDS]
        return [
            [
                round(float(plan.target_xy[i, 0]), 3),
                round(float(plan.target_xy[i, 1]), 3),
                round(float(scores[i]), 4),
            ]
            for i in order
        ]

    # ------------------------------------------------------------------ navigate
    def _navigate(self, obs: Observation) -> AgentCommand:
        pose = obs.pose
        a = self.subtask.assignment
        xy = (pose.x_m, pose.y_m)
        exploit = a is not None and a.mode == "exploit"
        target = a.target_xy if a is not None else None
        st = self.subtask
        if st.check is not None or (exploit and target is not None and self.planner.at_goal(xy, target)):
            cmd = self._check_goal(obs, target if st.check is None else st.check_target)
            if cmd is not None:
                return cmd
            # the goal was rejected: allocate again now and fly on toward what is left
            self._allocate(obs)
            a = self.subtask.assignment
            target = a.target_xy if a is not None else None
            self.subtask.path = (
                self.planner.path(self.subtask.cost_field, target) if target is not None else np.zeros((0, 2))
            )
            exploit = a is not None and a.mode == "exploit"
            if exploit and target is not None and self.planner.at_goal(xy, target):
                return self._hover(pose, "verify")  # another goal right here: its check starts next tick
        looking = self._looking_around(xy)
        if looking:
            exploit = False  # a remembered or announced goal waits for the end of the turn
        cand = self.subtask.candidate
        if not exploit and cand is not None and self.subtask.tick <= cand[1]:
            pitch = None
            if self.cfg.verify.aim_candidates:
                pitch = self._aim_pitch(pose, cand[0], self.checker.z_range(self.subtask.candidate_z_range_m))
            return self._with_altitude(obs, self._face(pose, cand[0]), "inspect", cand[0], pitch)
        if looking:
            turn = math.radians(self.cfg.navigation.max_turn_deg) / self.cfg.timing.dt_s
            look = VelocityCommand(0.0, 0.0, 0.0, turn, pose.cam_pitch_rad)
            low = None
            if self.subtask.tick >= self.cfg.agent.lookaround_ticks:  # the second, low turn
                want = math.radians(self.cfg.agent.lookaround_low_pitch_deg)
                low = min(self._pitches_rad, key=lambda p: abs(p - want))
            return self._with_altitude(obs, look, "look", target, low)
        waypoint = self._path_waypoint(xy)
        occ = OccupancyView(self.semantic_map.obstacle(), self.geometry)
        horiz = self.nav.step(obs.depth_m, pose, waypoint, exploit, occ)
        if exploit and target is not None and math.dist(xy, target) <= self.cfg.agent.approach_m:
            horiz = self._approach(pose, target)
        return self._with_altitude(obs, horiz, a.mode if a is not None else "idle", target)

    def _looking_around(self, xy: XY | None = None) -> bool:
        """The first ``agent.lookaround_ticks`` ticks of a subtask (and ``lookaround_low_ticks`` more
        with the camera lowered, unless it is fixed), until a goal is known: turn in place and ask on
        every step (the goal may be in sight of the start; the memory's answers come in meanwhile).
        With ``lookaround_full`` only a goal confirmed by a live answer, or one whose goal point is
        where the drone is (``xy``, world m), ends the turn early."""
        st = self.subtask
        a = st.assignment
        ac = self.cfg.agent
        ticks = ac.lookaround_ticks + (ac.lookaround_low_ticks if self._fixed_pitch_rad is None else 0)
        if st.tick >= ticks:
            return False
        exploit = a is not None and a.mode == "exploit"
        if not ac.lookaround_full:
            return not st.confirmed and not exploit
        if st.confirmed and not st.from_memory:
            return False
        if a is None or not exploit or a.target_xy is None or xy is None:
            return True
        return not self.planner.at_goal(xy, a.target_xy)

    # ------------------------------------------------------------------ look again before the STOP
    def _check_goal(self, obs: Observation, target: XY | None) -> AgentCommand | None:
        """At the goal's viewpoint ``target``: STOP at once (check off), or what the check decides
        (:meth:`GoalChecker.decide`): turn to the object and aim the camera at it, hover until at
        rest, STOP; None when the drone must allocate again (the goal rejected, a held view that did
        not hold, or it came to rest too far from where it checked)."""
        pose = obs.pose
        st = self.subtask
        if not self.cfg.verify.enabled or self._queries is None:
            self.stats["stops"] += 1
            return self._hover(pose, "stop", stop=True, goal=target, object_xy=st.goal_object_xy)
        here = (pose.x_m, pose.y_m)
        step = self.checker.decide(st, self.gate, self.semantic_map, target, here, self.speed_m_s)
        if step.kind == "reallocate":
            return None
        if step.kind == "settle":
            return self._hover(pose, "verify", goal=step.goal_xy, object_xy=step.object_xy)
        if step.kind == "stop":
            self.stats["stops"] += 1
            return self._hover(pose, "stop", stop=True, goal=step.goal_xy, object_xy=step.object_xy)
        assert step.object_xy is not None
        horiz = self._face(pose, step.object_xy)
        pitch, alt_cam = self.checker.aim(st, pose, self._pitches_rad, self._ceiling_m())
        return self._with_altitude(obs, horiz, "verify", step.goal_xy, pitch, alt_cam)

    def _aim_pitch(self, pose: Pose, xy: XY, z_range_m: tuple[float, float]) -> float:
        """Gimbal pitch (rad) that puts the middle of an object at ``xy`` spanning world heights
        ``z_range_m`` nearest the image centre."""
        cam = (pose.x_m, pose.y_m, pose.z_m + self.cfg.camera.mount_offset_m)
        z = 0.5 * (z_range_m[0] + z_range_m[1])
        return aim_pitch_rad(cam, (xy[0], xy[1], z), self._pitches_rad)

    def _path_waypoint(self, xy: XY) -> XY | None:
        return path_waypoint(self.subtask.path, xy, self.cfg.planner.waypoint_lookahead_m)

    def _face(self, pose: Pose, xy: XY) -> VelocityCommand:
        """Hover and turn toward ``xy`` (keep a candidate detection in view until it is confirmed)."""
        return face(pose, xy, math.radians(self.cfg.navigation.max_turn_deg), self.cfg.timing.dt_s)

    def _approach(self, pose: Pose, target: XY) -> VelocityCommand:
        """Straight at the goal point, slowing so the last tick lands within the STOP radius."""
        return approach(pose, target, self.cfg.navigation.max_step_m, self.cfg.timing.dt_s)

    def _fly_home(self, obs: Observation) -> AgentCommand:
        assert self.subtask.returning is not None
        pose = obs.pose
        home = self.subtask.returning
        self.subtask.cost_field = self._cost_field(pose)
        if math.dist((pose.x_m, pose.y_m), home) <= self.cfg.planner.stop_cells * self.cfg.map.cell_m * 2:
            return self._hover(pose, "home", stop=True, goal=home)
        waypoint = self.planner.waypoint(self.subtask.cost_field, (pose.x_m, pose.y_m), home)
        if waypoint is None:
            return self._hover(pose, "home_unreachable", stop=True, goal=None)
        occ = OccupancyView(self.semantic_map.obstacle(), self.geometry)
        horiz = self.nav.step(obs.depth_m, pose, waypoint, False, occ)
        if math.dist((pose.x_m, pose.y_m), home) <= self.cfg.agent.approach_m:
            horiz = self._approach(pose, home)
        vel = VelocityCommand(horiz.vx_m_s, horiz.vy_m_s, 0.0, horiz.yaw_rate_rad_s, pose.cam_pitch_rad)
        return AgentCommand(vel, False, self.altitude.phase.value, "return", None, home)

    def _ceiling_m(self) -> float:
        a = self.cfg.agent
        return a.ceiling_m if a.ceiling_m is not None else a.default_ceiling_m

    def _with_altitude(
        self,
        obs: Observation,
        horiz: VelocityCommand,
        mode: str,
        target: tuple[float, float] | None,
        pitch_rad: float | None = None,
        hold_alt_m: float | None = None,
    ) -> AgentCommand:
        """The horizontal command with the altitude phase's vz and gimbal pitch (``pitch_rad`` instead
        of the phase's when given: aimed at an object; ``hold_alt_m``: camera height above the floor
        to fly instead of the phase's)."""
        alt_m = obs.pose.z_m + self.cfg.camera.mount_offset_m - self.cfg.map.floor_z_m
        alt = self.altitude.step(
            alt_m,
            self._ceiling_m(),
            gated=self.subtask.gated_now,
            exploit=mode in ("exploit", "inspect", "verify"),
            hold_alt_m=hold_alt_m,
        )
        pitch = alt.cam_pitch_rad if pitch_rad is None else pitch_rad
        if self._fixed_pitch_rad is not None:
            pitch = self._fixed_pitch_rad
        vel = VelocityCommand(horiz.vx_m_s, horiz.vy_m_s, alt.vz_m_s, horiz.yaw_rate_rad_s, pitch)
        goal = self.subtask.goal_xy if mode in ("exploit", "verify") else None
        return AgentCommand(vel, False, alt.phase.value, mode, goal, target)

    def _hover(
        self,
        pose: Pose,
        mode: str,
        stop: bool = False,
        goal: tuple[float, float] | None = None,
        object_xy: tuple[float, float] | None = None,
    ) -> AgentCommand:
        vel = VelocityCommand(0.0, 0.0, 0.0, 0.0, pose.cam_pitch_rad, stop)
        return AgentCommand(vel, stop, self.altitude.phase.value, mode, goal, goal, object_xy)

    # ------------------------------------------------------------------ introspection
    def frontiers(self) -> list[Frontier]:
        """Frontiers of the last allocation (for display)."""
        return list(self.subtask.frontiers)

    def map_layers(self) -> dict[str, np.ndarray]:
        """The maps by name: ``semantic_map`` (own + peers, uint8 (C, W, W)), ``own_map``, and the own
        value map's ``value_mean`` / ``value_var`` (float32 (W, W))."""
        return {
            "semantic_map": self.semantic_map.data,
            "own_map": self.own_map.data,
            "value_mean": self.value_map.mean,
            "value_var": self.value_map.var,
        }

    def snapshot(self) -> dict[str, object]:
        """A JSON-able summary of the agent's state (mission log, ground station)."""
        a = self.subtask.assignment
        return {
            "id": self.id,
            "prompt": self.prompt,
            "mode": a.mode if a is not None else "idle",
            "target_xy": list(a.target_xy) if a is not None and a.target_xy is not None else None,
            "frontier_id": a.frontier_id if a is not None else None,
            "yielded_to": a.yielded_to if a is not None else None,
            "yielded_xy": list(a.yielded_xy) if a is not None and a.yielded_xy is not None else None,
            "goal_xy": list(self.subtask.goal_xy) if self.subtask.goal_xy is not None else None,
            "confirmed": self.subtask.confirmed,
            "goal_from_memory": self.subtask.from_memory,
            "phase": self.altitude.phase.value,
            "n_frontiers": len(self.subtask.frontiers),
            "bids": self.subtask.bids,
            "explored_cells": int(np.count_nonzero(self.semantic_map.data[1])),
            "stats": dict(self.stats) | {f"swarm_{k}": v for k, v in self.swarm.stats.items()},
        }
