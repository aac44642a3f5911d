"""The Agent's tick on analytic rooms: determinism, bad input, finding an object, no false STOP.

The world here is the analytic box renderer of ``tests.unit.projection_scenes`` and a kinematic vehicle
(pose += velocity * dt): no simulator, so these exercise the Agent's own logic.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.agent import Observation
from tests.unit.agent_helpers import (
    OBJECT,
    START,
    BoxDetector,
    fly,
    fly_braking,
    make_agent,
    small_config,
)
from tests.unit.projection_scenes import Box


def test_same_seed_same_commands() -> None:
    """Two agents with the same seed and inputs issue identical commands, tick for tick."""
    cfg = small_config()
    runs = []
    for _ in range(2):
        det = BoxDetector(cfg)
        cmds, _ = fly(make_agent(7, det, cfg), det, 40, START)
        runs.append([(c.velocity, c.stop, c.mode) for c in cmds])
    assert runs[0] == runs[1]


def test_bad_observation_hovers_and_counts() -> None:
    """A depth image of the wrong size or a NaN pose gives a hover command, never an exception."""
    cfg = small_config()
    a = make_agent(1, None, cfg)
    rgb = np.zeros((10, 10, 3), np.uint8)
    c1 = a.step(Observation(rgb, np.zeros((10, 10), np.float32), START, 0, 0.0))
    good = np.zeros((cfg.camera.height_px, cfg.camera.width_px), np.float32)
    c2 = a.step(Observation(rgb, good, replace(START, x_m=math.nan), 1, 0.25))
    for c in (c1, c2):
        assert (c.velocity.vx_m_s, c.velocity.vy_m_s, c.velocity.vz_m_s) == (0.0, 0.0, 0.0)
        assert not c.stop
    assert a.stats["bad_observation"] == 2


def _dist_to_box_xy(x: float, y: float, b: Box) -> float:
    dx = max(b.lo[0] - x, 0.0, x - b.hi[0])
    dy = max(b.lo[1] - y, 0.0, y - b.hi[1])
    return math.hypot(dx, dy)


def test_finds_the_object_and_stops_next_to_it() -> None:
    """With a detector that sees the box, the agent confirms it, exploits and STOPs next to it: within
    ``planner.hold_view_m`` (1.5 m; where it first holds a view of the box), never nearer than 0.5 m."""
    cfg = small_config()
    det = BoxDetector(cfg)
    agent = make_agent(3, det, cfg)
    cmds, pose = fly(agent, det, 240, START)
    assert cmds[-1].stop, (
        f"no STOP in {len(cmds)} ticks; last mode {cmds[-1].mode}, stats {dict(agent.stats)}"
    )
    assert any(c.mode == "exploit" for c in cmds)
    d = _dist_to_box_xy(pose.x_m, pose.y_m, OBJECT)
    assert 0.5 < d <= cfg.planner.hold_view_m, f"stopped {d:.2f} m from the object footprint"


def test_the_stop_waits_until_the_drone_is_at_rest_where_it_checked() -> None:
    """A vehicle that brakes at 1 m/s^2 (it coasts on after a zero setpoint, as a jerk-limited
    ArduCopter does): the STOP comes only once the drone's measured speed is below
    ``verify.stop_speed_m_s``, within ``verify.stop_drift_m`` of the point it checked from (a check
    that ended while it coasted on is made again where it came to rest), next to the box."""
    cfg = small_config()
    det = BoxDetector(cfg)
    agent = make_agent(3, det, cfg)
    cmds, poses, speeds = fly_braking(agent, det, 300, START, 1.0)
    last, pose = cmds[-1], poses[-1]
    assert last.stop, dict(agent.stats)
    assert speeds[-1] <= cfg.verify.stop_speed_m_s, (speeds[-3:], dict(agent.stats))
    assert agent.speed_m_s <= cfg.verify.stop_speed_m_s
    assert last.goal_xy is not None
    assert math.dist((pose.x_m, pose.y_m), last.goal_xy) <= cfg.verify.stop_drift_m, (pose, last.goal_xy)
    assert 0.5 < _dist_to_box_xy(pose.x_m, pose.y_m, OBJECT) <= cfg.planner.hold_view_m


def test_the_measured_speed_comes_from_the_poses_of_new_frames() -> None:
    """speed_m_s is the horizontal distance between the last two frames' poses over the time between
    them: a tick that got the same frame again keeps it, a bad pose resets it to 0."""
    cfg = small_config()
    a = make_agent(1, None, cfg)
    rgb = np.zeros((cfg.camera.height_px, cfg.camera.width_px, 3), np.uint8)
    depth = np.zeros((cfg.camera.height_px, cfg.camera.width_px), np.float32)
    moved = replace(START, x_m=START.x_m + 0.15, y_m=START.y_m + 0.2)
    a.step(Observation(rgb, depth, START, 0, 0.0, frame_id=1))
    assert a.speed_m_s == 0.0
    a.step(Observation(rgb, depth, moved, 1, 0.25, frame_id=2))
    assert a.speed_m_s == pytest.approx(1.0)
    a.step(Observation(rgb, depth, moved, 2, 0.5, frame_id=2))  # the same frame again
    assert a.speed_m_s == pytest.approx(1.0)
    a.step(Observation(rgb, depth, moved, 3, 0.75, frame_id=3))  # a new frame, not moved
    assert a.speed_m_s == 0.0
    a.step(Observation(rgb, depth, replace(moved, x_m=math.nan), 4, 1.0, frame_id=4))
    assert a.speed_m_s == 0.0


def test_drones_allocate_on_ticks_staggered_by_id() -> None:
    """With ``agent.replan_stagger`` drone i allocates on the ticks where (tick + i - 1) % 4 == 0
    (after its first tick, which always allocates), so two drones never bid on the same tick; off,
    both allocate on ticks 0, 4, 8, ..."""
    from companion.agent import Agent

    for stagger in (True, False):
        cfg = small_config()
        cfg.agent = cfg.agent.model_copy(update={"replan_stagger": stagger, "lookaround_ticks": 0})
        ticks: dict[int, list[int]] = {}
        for i in (1, 2):
            agent = Agent(i, cfg, None, None, np.random.default_rng(i), 2, (0.0, 0.0))
            agent.set_goal("chair")
            orig = agent._allocate

            def alloc(obs, _orig=orig, _i=i, _t=ticks):  # type: ignore[no-untyped-def]
                _t.setdefault(_i, []).append(obs.tick)
                return _orig(obs)

            agent._allocate = alloc  # type: ignore[method-assign]
            fly(agent, None, 13, START)
        n = cfg.agent.replan_every_ticks
        for i in (1, 2):
            later = [t for t in ticks[i] if t > 0]
            phase = (i - 1) if stagger else 0
            assert later and all((t + phase) % n == 0 for t in later), (stagger, i, ticks[i])
        assert bool(set(ticks[1][1:]) & set(ticks[2][1:])) is not stagger, ticks


def test_detector_down_never_stops() -> None:
    """No detector answers: the agent keeps exploring and never declares a goal."""
    cfg = small_config()
    det = BoxDetector(cfg, down=True)
    cmds, _ = fly(make_agent(5, det, cfg), det, 80, START)
    assert det.calls > 0
    assert not any(c.stop for c in cmds)
    assert {c.mode for c in cmds} <= {"look", "explore", "idle"}


class FarOnlyDetector(BoxDetector):
    """A confusion seen only from afar: reports the box while the drone is over ``min_range_m`` from
    its centre, nothing closer (what a similar object does when a close view shows what it is). The
    2.0 m default lies beyond every goal point (``planner.hold_view_m`` 1.5 m from the box's edge,
    at most 1.85 m from its centre), so the check never sees it."""

    def __init__(self, cfg, min_range_m: float = 2.0) -> None:  # type: ignore[no-untyped-def]
        super().__init__(cfg)
        self.min_range_m = min_range_m

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray):  # type: ignore[no-untyped-def]
        assert self.pose is not None
        cx, cy = (OBJECT.lo[0] + OBJECT.hi[0]) / 2, (OBJECT.lo[1] + OBJECT.hi[1]) / 2
        if math.hypot(self.pose.x_m - cx, self.pose.y_m - cy) < self.min_range_m:
            self.calls += 1
            return []
        return super().detect(prompt, frame_id, rgb)


def test_true_goal_is_verified_before_the_stop() -> None:
    """At the viewpoint the agent looks again (mode ``verify``, gimbal aimed down at the box) and STOPs
    only after the check verified the goal."""
    cfg = small_config()
    det = BoxDetector(cfg)
    agent = make_agent(3, det, cfg)
    cmds, _ = fly(agent, det, 240, START)
    assert cmds[-1].stop
    assert agent.stats["checks_verified"] == 1 and agent.stats["check_hits"] >= cfg.verify.hits
    checking = [c for c in cmds if c.mode == "verify"]
    assert checking, "no tick looked again before the STOP"
    assert all(c.velocity.cam_pitch_rad < 0 for c in checking), "the 0.9 m box lies below the camera"


def test_goal_that_vanishes_up_close_is_rejected_not_stopped_at() -> None:
    """A goal confirmed from afar that close views do not show is rejected: no STOP, its cells dropped,
    and it is not confirmed again; with the check off the same flight STOPs at it (a false STOP)."""
    cfg = small_config()
    det = FarOnlyDetector(cfg)
    agent = make_agent(3, det, cfg)
    cmds, _ = fly(agent, det, 100, START)  # rejected on about tick 21: 80 more ticks without a STOP
    assert agent.stats["checks_rejected"] >= 1, dict(agent.stats)
    assert not any(c.stop for c in cmds)
    # never checked twice from the standoff (a first look from a held view decides only a STOP)
    assert agent.stats["checks_rejected"] == agent.stats["checks"] - agent.stats["checks_held_failed"] == 1
    off = small_config()
    off.verify = off.verify.model_copy(update={"enabled": False})
    det2 = FarOnlyDetector(off)
    cmds2, _ = fly(make_agent(3, det2, off), det2, 240, START)
    assert cmds2[-1].stop


def test_each_subtask_starts_with_a_look_around() -> None:
    """The first ``lookaround_ticks`` ticks turn in place at the full turn rate (no translation), asking
    the detector on every tick; then the drone explores and asks every ``query_every_ticks``; with the
    look-around off it explores from the first tick."""
    cfg = small_config()
    n = cfg.agent.lookaround_ticks
    assert n * cfg.navigation.max_turn_deg >= 360.0
    det = BoxDetector(cfg, down=True)
    cmds, _ = fly(make_agent(5, det, cfg), det, n + 9, START)
    look = cmds[:n]
    assert all(c.mode == "look" for c in look) and cmds[n].mode != "look"
    rate = math.radians(cfg.navigation.max_turn_deg) / cfg.timing.dt_s
    for c in look:
        assert (c.velocity.vx_m_s, c.velocity.vy_m_s) == (0.0, 0.0)
        assert c.velocity.yaw_rate_rad_s == pytest.approx(rate)
    assert det.calls == n + 9 // cfg.perception.query_every_ticks
    off = small_config()
    off.agent = off.agent.model_copy(update={"lookaround_ticks": 0})
    cmds_off, _ = fly(make_agent(5, None, off), None, 3, START)
    assert cmds_off[0].mode == "explore"


def test_fixed_camera_keeps_its_pitch_and_still_verifies_the_goal() -> None:
    """A vehicle without a gimbal: once told, every command carries the fixed pitch (the look at the
    goal changes height instead) and the box is still found, checked and STOPped at."""
    cfg = small_config()
    det = BoxDetector(cfg)
    agent = make_agent(3, det, cfg)
    agent.use_fixed_camera(math.radians(-30.0))
    cmds, _ = fly(agent, det, 300, START)
    assert cmds[-1].stop and agent.stats["checks_verified"] == 1, dict(agent.stats)
    assert {round(math.degrees(c.velocity.cam_pitch_rad)) for c in cmds} == {-30}
    with pytest.raises(ValueError, match="finite"):
        agent.use_fixed_camera(math.nan)


class SeenLog(BoxDetector):
    """A BoxDetector that notes, per call, whether the box was in the answer."""

    def __init__(self, cfg) -> None:  # type: ignore[no-untyped-def]
        super().__init__(cfg)
        self.seen: list[bool] = []

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray):  # type: ignore[no-untyped-def]
        out = super().detect(prompt, frame_id, rgb)
        self.seen.append(bool(out))
        return out


def test_the_low_turn_sees_a_low_object_next_to_the_start() -> None:
    """The box (0.9 m tall) 0.8 m beside a drone at 2 m: below the camera's view at the room pitch
    (-30 deg, 24 deg vertical field) on the whole first turn; the second turn, with the camera at the
    -60 deg gimbal step, sees it. With a fixed camera there is no second turn."""
    cfg = small_config()
    cfg.agent = cfg.agent.model_copy(update={"lookaround_low_ticks": 12})
    n = cfg.agent.lookaround_ticks
    near = replace(START, x_m=1.0, y_m=1.05, z_m=2.0)
    det = SeenLog(cfg)
    cmds, _ = fly(make_agent(5, det, cfg), det, n + 12, near)
    assert not any(det.seen[:n]), "the first turn should not see the low box"
    assert any(det.seen[n:]), "the low turn should see it"
    assert all(c.mode == "look" for c in cmds[:n])
    low = [c for c in cmds[n:] if c.mode == "look"]
    assert low and all(round(math.degrees(c.velocity.cam_pitch_rad)) == -60 for c in low)
    fixed = make_agent(5, None, cfg)
    fixed.use_fixed_camera(math.radians(-30.0))
    cmds_fixed, _ = fly(fixed, None, n + 2, near)
    assert cmds_fixed[n].mode != "look"


def _path_m(poses: list[tuple[float, float]]) -> float:
    return float(sum(math.dist(a, b) for a, b in zip(poses, poses[1:], strict=False)))


def test_a_drone_that_sees_the_goal_from_close_enough_stops_where_it_is() -> None:
    """The box 1.2 m from the start, in view at the room pitch: the drone confirms it, checks it from
    where it hovers and STOPs there (no horizontal motion at all: ``planner.hold_view_m`` 1.5); with
    the rule off it first flies to the 0.8 m standoff. Both STOPs are checked (verified) ones."""
    start = replace(START, x_m=0.6, y_m=1.05, z_m=1.31, yaw_rad=0.0)
    paths = {}
    for hold in (1.5, 0.0):
        cfg = small_config()
        cfg.planner = cfg.planner.model_copy(update={"hold_view_m": hold})
        det = BoxDetector(cfg)
        agent = make_agent(3, det, cfg)
        xy: list[tuple[float, float]] = []
        orig = agent.step

        def step(obs: Observation, _orig=orig, _xy=xy):  # type: ignore[no-untyped-def]
            _xy.append((obs.pose.x_m, obs.pose.y_m))
            return _orig(obs)

        agent.step = step  # type: ignore[method-assign]
        cmds, pose = fly(agent, det, 200, start)
        assert cmds[-1].stop and agent.stats["checks_verified"] == 1, (hold, dict(agent.stats))
        paths[hold] = _path_m(xy + [(pose.x_m, pose.y_m)])
        d = _dist_to_box_xy(pose.x_m, pose.y_m, OBJECT)
        assert d <= (hold if hold > 0 else 1.0) + 0.05, (hold, d)
    assert paths[1.5] < 1e-9, paths
    assert paths[0.0] > 0.2, paths


def test_a_full_look_around_is_not_cut_short_by_a_goal_farther_away() -> None:
    """A peer announces the box (4.6 m from the start) before the first tick. With
    ``agent.lookaround_full`` the drone still turns in place for the whole look-around (no horizontal
    motion) and only then flies to it; without it the announced goal ends the turn at once."""
    from companion.agent_swarm import PeerGoal

    cx, cy = (OBJECT.lo[0] + OBJECT.hi[0]) / 2, (OBJECT.lo[1] + OBJECT.hi[1]) / 2
    modes = {}
    for full in (True, False):
        cfg = small_config()
        cfg.agent = cfg.agent.model_copy(update={"lookaround_full": full})
        det = BoxDetector(cfg, down=True)
        agent = make_agent(5, det, cfg)
        agent.swarm.goals.append(PeerGoal(2, cx, cy, "chair", 0.9))
        cmds, _ = fly(agent, det, cfg.agent.lookaround_ticks + 4, START)
        modes[full] = [c.mode for c in cmds]
        n = cfg.agent.lookaround_ticks
        if full:
            assert modes[full][:n] == ["look"] * n, modes[full]
            assert all((c.velocity.vx_m_s, c.velocity.vy_m_s) == (0.0, 0.0) for c in cmds[:n])
            assert "exploit" in modes[full][n:], modes[full]
    assert "look" not in modes[False][1:], modes[False]
    assert "exploit" in modes[False][:3], modes[False]


class SeenOnlyUpClose(BoxDetector):
    """Sees the box on its first ``first`` calls (the confirmation), then only from within
    ``near_m`` of its centre: the held view, 1.2 m from its edge (1.45 m from the centre), misses it."""

    def __init__(self, cfg, first: int = 3, near_m: float = 1.3) -> None:  # type: ignore[no-untyped-def]
        super().__init__(cfg)
        self.first, self.near_m = first, near_m

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray):  # type: ignore[no-untyped-def]
        assert self.pose is not None
        cx, cy = (OBJECT.lo[0] + OBJECT.hi[0]) / 2, (OBJECT.lo[1] + OBJECT.hi[1]) / 2
        if self.calls >= self.first and math.hypot(self.pose.x_m - cx, self.pose.y_m - cy) > self.near_m:
            self.calls += 1
            return []
        return super().detect(prompt, frame_id, rgb)


def test_a_failed_look_from_a_held_view_flies_to_the_standoff_instead_of_rejecting() -> None:
    """Confirmed from 1.2 m, the box is not seen again from there: the first look (from the held
    view) does not reject it; the drone flies to the 0.8 m standoff, checks again and STOPs there."""
    start = replace(START, x_m=0.6, y_m=1.05, z_m=1.31, yaw_rad=0.0)
    cfg = small_config()
    det = SeenOnlyUpClose(cfg)
    agent = make_agent(3, det, cfg)
    cmds, pose = fly(agent, det, 200, start)
    assert cmds[-1].stop, dict(agent.stats)
    assert agent.stats["checks_held_failed"] == 1 and agent.stats["checks_rejected"] == 0, dict(agent.stats)
    assert agent.stats["checks_verified"] == 1
    assert _dist_to_box_xy(pose.x_m, pose.y_m, OBJECT) <= 1.0
