"""The per-drone companion application: one Agent flown over a real MAVLink link.

:class:`CompanionApp` takes off (per-flavour sequence of :mod:`companion.link.mavlink_flight`),
then runs the loop every ``timing.dt_s`` (divided by the SITL speed-up): newest camera frame +
autopilot pose -> ``agent.step`` -> the velocity setpoint goes to the autopilot at once, the gimbal
pitch when it changes. It never fights the pilot: while the mode is not GUIDED/OFFBOARD the link
sends nothing and the loop waits. The mission ends when the agent STOPs (hover, announce the goal
on the swarm bus, land), the step budget is spent (land), the ground station aborts (the agent's
``return_to`` plans the way back through its map at the current altitude and STOPs at the start,
then land; an agent without it flies the own flown path back; land in place without a path), the
vehicle is landed by the pilot/failsafe, the link stays lost past ``reconnect_timeout_s``
(the autopilot's failsafe acts), or the autopilot restarted under it (its time since boot went
back: an autopilot that reboots in flight has dropped the vehicle; the companion stops commanding
and never re-arms it - that is the pilot's call - and ends with ``autopilot_rebooted``). Every tick
is appended to the mission log; at the end the final map (.npz) and a summary JSON are written.

The agent, bus, camera and link are injected; the agent only needs the shape of
``companion.agent.Agent`` (:class:`AgentLike`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.app_bus import BusLike, GcsTap
from companion.app_plant import MavlinkPlant
from companion.app_return import Breadcrumbs, follow_velocity
from companion.config import CompanionConfig
from companion.core.obstacle import obstacle_distances_cm, sector_limits_cm
from companion.core.types import Pose
from companion.link.camera import CameraSource, FrameMetaDetector
from companion.link.mavlink import (
    AutopilotCommandError,
    AutopilotLink,
    AutopilotLinkError,
    MavResult,
    StreamPolicy,
)
from companion.link.mavlink_flight import FlightController
from companion.link.mavlink_state import LinkState
from companion.link.messages import GoalFound
from companion.mission import (
    AgentCommandLike,
    AgentLike,
    FrameLike,
    ObservationFactory,
    StepStatus,
    mission_step,
)
from companion.missionlog import MissionLog
from companion.perception.background import BackgroundDetector

__all__ = ["AgentCommandLike", "AgentLike", "AppSettings", "BusLike", "CompanionApp", "GcsTap", "Outcome"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AppSettings:
    """Mission values of one companion run."""

    drone_id: int
    goal: str
    max_ticks: int
    speedup: float = 1.0
    land_at_end: bool = True
    reconnect_timeout_s: float = 60.0
    waypoint_tolerance_m: float = 0.3
    breadcrumb_spacing_m: float = 0.5


@dataclass
class Outcome:
    """How the mission ended for this drone (written as the summary JSON)."""

    drone_id: int
    goal: str
    goal_found: bool = False
    reason: str = "running"
    steps: int = 0
    path_length_m: float = 0.0
    goal_xy: tuple[float, float] | None = None
    final_pose: Pose | None = None
    landed: bool = False
    paused_ticks: int = 0
    no_frame_ticks: int = 0
    error: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def _result_name(err: AutopilotCommandError) -> str | None:
    """The refused command's MAV_RESULT by name (``DENIED``...), its number if unknown, None if unanswered."""
    r = err.result
    return r.name if isinstance(r, MavResult) else (None if r is None else str(r))


class CompanionApp:
    """One drone's mission; see the module docstring. :meth:`run` returns the :class:`Outcome`."""

    def __init__(
        self,
        cfg: CompanionConfig,
        settings: AppSettings,
        link: AutopilotLink,
        camera: CameraSource,
        agent: AgentLike,
        make_observation: ObservationFactory,
        mission_log: MissionLog,
        bus: GcsTap | None = None,
        detector: FrameMetaDetector | BackgroundDetector | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self.settings = settings
        self.link = link
        self.flight = FlightController(link)
        self.plant = MavlinkPlant(link, camera, self.flight, detector)
        self.camera = camera
        self.agent = agent
        self.make_observation = make_observation
        self.mission_log = mission_log
        self.bus = bus
        self.detector = detector
        self._clock = clock
        self._sleep = sleep
        self.period_s = cfg.timing.dt_s / settings.speedup
        self.crumbs = Breadcrumbs(settings.breadcrumb_spacing_m)
        self.outcome = Outcome(drone_id=settings.drone_id, goal=settings.goal)
        self._start_xy: tuple[float, float] | None = None  # first observed position (agent's frame)
        self._aborting = False
        self._to_landing: tuple[float, float] | None = None  # goal found, flying to a clear landing spot
        self._landing_deadline = 0  # the step by which it must be there
        self._t_start = clock()
        self._reboots = link.state().reboots  # restarts seen before this mission are not ours
        self.obstacle_errors = 0
        ob = cfg.obstacle
        if ob.enabled:  # OBSTACLE_DISTANCE at its own rate from the link's writer thread
            link.enable_obstacles(ob.rate_hz * settings.speedup, ob.max_age_s / settings.speedup)

    # ----------------------------------------------------------------- run

    def run(self) -> Outcome:
        """Take off, fly the search until it ends, land, write map and summary."""
        out = self.outcome
        try:
            self.flight.takeoff(self.cfg.altitude.takeoff_m + self.cfg.map.floor_z_m)
            flush = getattr(self.camera, "flush", None)  # frames queued on the ground are stale
            if flush is not None:
                log.info(
                    "drone %d: %d camera frames from before the takeoff dropped",
                    self.settings.drone_id,
                    flush(),
                )
            self.agent.set_goal(self.settings.goal)
            self._loop()
        except AutopilotLinkError as err:
            out.reason, out.error = "autopilot_error", str(err)
            if isinstance(err, AutopilotCommandError):  # the summary says which command and why
                out.extra["refused_command"] = {
                    "command": err.command,
                    "what": err.what,
                    "result": _result_name(err),
                }
            log.error("drone %d: %s", self.settings.drone_id, err)
        except KeyboardInterrupt:
            out.reason = "interrupted"
            self._land_safely()
        except Exception as err:  # a bug below must not leave the vehicle without a plan: land
            log.exception("drone %d: mission failed", self.settings.drone_id)
            out.reason, out.error = "error", f"{type(err).__name__}: {err}"
            self._land_safely()
        finally:
            self._finish()
        return out

    def _loop(self) -> None:
        out = self.outcome
        next_t = self._clock()
        missed = 0
        while True:
            next_t += self.period_s
            if self._handle_gcs():
                return
            st = self.link.state()
            if self._rebooted(st):
                return
            if not st.connected:
                if not self._wait_for_link():
                    return
                next_t = self._clock()
                continue
            if self.link.taken_over():
                out.paused_ticks += 1
                self._log_tick(st.pose, None, None, phase="paused")
                if not st.armed or st.landed:
                    out.reason, out.landed = "landed_by_pilot_or_failsafe", True
                    return
                self._pace(next_t)
                continue
            res = mission_step(
                self.agent,
                self.plant,
                self.make_observation,
                out.steps,
                out.steps * self.cfg.timing.dt_s,
                timeout_s=max(0.0, next_t - self._clock()),
            )
            if res.status is StepStatus.NO_FRAME:
                # no new image: keep the last setpoint one tick, then hold still rather than fly blind
                out.no_frame_ticks += 1
                missed += 1
                if missed >= 2:
                    self.plant.hover()
                    self._log_tick(st.pose, None, None, phase="no_frame")
                    if missed % 20 == 2:
                        log.warning("drone %d: no camera frame", self.settings.drone_id)
                self._pace(next_t)
                continue
            missed = 0
            if not res.stepped:  # a frame but no pose yet
                self._pace(next_t)
                continue
            frame, pose, cmd = res.frame, res.pose, res.command
            assert frame is not None and pose is not None and cmd is not None
            self._update_obstacles(frame, pose)
            flown = st.pose or pose  # the autopilot's frame, the one the way home is flown in
            self.crumbs.add(flown.x_m, flown.y_m)
            if self._start_xy is None:
                self._start_xy = (pose.x_m, pose.y_m)
            if res.status is StepStatus.STOPPED:
                self._log_tick(pose, cmd, frame, phase=cmd.phase)
                out.steps += 1
                if self._aborting or self._to_landing is not None:  # home or at the landing spot: land
                    return
                self._announce_goal(cmd.goal_xy or (pose.x_m, pose.y_m), cmd.object_xy)
                out.goal_found, out.reason = True, "goal_found"
                if self._reposition_for_landing(pose):
                    self._pace(next_t)
                    continue
                return
            self._log_tick(pose, cmd, frame, phase=cmd.phase)
            out.steps += 1
            if self._to_landing is not None and out.steps >= self._landing_deadline:
                log.warning("drone %d: landing spot not reached, landing where it is", self.settings.drone_id)
                return
            if out.steps >= self.settings.max_ticks * (2 if self._aborting else 1):
                out.reason = "aborted" if self._aborting else "budget"  # aborting: land where it is
                return
            self._pace(next_t)

    def _update_obstacles(self, frame: FrameLike, pose: Pose) -> None:
        """The 72 OBSTACLE_DISTANCE sectors of this frame and the agent's own map, to the link."""
        if not self.cfg.obstacle.enabled:
            return
        own = getattr(self.agent, "own_map", None)  # the Agent's map of what this drone saw
        try:
            if own is not None:
                grid = (own.geometry, own.obstacle(), own.explored())
                d = obstacle_distances_cm(
                    frame.depth_m, pose, self.cfg.camera, self.cfg.map, self.cfg.obstacle, *grid
                )
            else:
                d = obstacle_distances_cm(
                    frame.depth_m, pose, self.cfg.camera, self.cfg.map, self.cfg.obstacle
                )
        except ValueError as err:  # a bad frame: dropped and counted, the flight goes on
            self.obstacle_errors += 1
            if self.obstacle_errors == 1:
                log.warning("drone %d: obstacle sectors: %s", self.settings.drone_id, err)
            return
        self.link.set_obstacles(d, *sector_limits_cm(self.cfg.camera))

    def _pace(self, next_t: float) -> None:
        left = next_t - self._clock()
        if left > 0:
            self._sleep(left)

    # ----------------------------------------------------------------- events

    def _handle_gcs(self) -> bool:
        """Apply ground-station commands; True when the mission was aborted (and flown home)."""
        if self.bus is None:
            return False
        try:
            commands = self.bus.take_gcs()
        except Exception as err:  # a broken bus never stops the flight
            log.warning("swarm bus receive failed: %s", err)
            return False
        for cmd in commands:
            if cmd.command == "abort":
                log.warning("drone %d: abort from the ground station", self.settings.drone_id)
                self.outcome.reason = "aborted"
                if self._start_xy is not None and self.agent.return_to(self._start_xy):
                    # the agent plans the way back through its map (DESIGN §6b) and STOPs at home
                    self._aborting = True
                    return False
                self._fly_home()
                return True
            if cmd.command == "set_prompt" and cmd.prompt and not self._aborting and self._to_landing is None:
                self.settings = AppSettings(**{**self.settings.__dict__, "goal": cmd.prompt})
                self.outcome.goal = cmd.prompt
                self.agent.set_goal(cmd.prompt)
        return False

    def _wait_for_link(self) -> bool:
        """Link lost: the autopilot's failsafe acts; wait for it to come back. True = resume.

        Every wait step (0.1 s) is logged (phase ``link_lost``), so the log shows the outage. The
        link is back with the heartbeat *and* a fresh position (its ``time_boot_ms`` tells a
        restarted autopilot from one that kept running)."""
        log.warning("drone %d: autopilot link lost, waiting (failsafe acts)", self.settings.drone_id)
        t0 = self._clock()
        while self._clock() - t0 < self.settings.reconnect_timeout_s:
            st = self.link.state()
            back = st.connected and st.position_age_s <= self.link.cfg.link_lost_s
            self._log_tick(st.pose, None, None, phase="link_back" if back else "link_lost")
            if back:
                if self._rebooted(st):
                    return False
                if not st.armed or st.landed:
                    self.outcome.reason, self.outcome.landed = "landed_by_pilot_or_failsafe", True
                    return False
                log.warning("drone %d: link back in %s", self.settings.drone_id, st.mode)
                return True
            self._sleep(0.1)
        self.outcome.reason = "link_lost"
        return False

    def _rebooted(self, st: LinkState) -> bool:
        """True (and the mission ends, commanding off) once the autopilot has restarted."""
        if st.reboots <= self._reboots:
            return False
        log.error(
            "drone %d: the autopilot restarted in flight (mode %s, armed %s): not re-arming it",
            self.settings.drone_id,
            st.mode,
            st.armed,
        )
        self.link.set_stream(StreamPolicy.OFF)
        self._log_tick(st.pose, None, None, phase="autopilot_rebooted")  # the log shows when it was seen
        self.outcome.reason = "autopilot_rebooted"
        self.outcome.landed = bool(st.landed) or not st.armed
        return True

    def _announce_goal(
        self, goal_xy: tuple[float, float], object_xy: tuple[float, float] | None = None
    ) -> None:
        """Record the STOP point ``goal_xy`` and tell the team where the goal is: the object's map
        position ``object_xy`` when the agent gives it (a peer plans its own viewpoint to it; at the
        STOP point, 0.8 m from the object, a peer's viewpoint could fall 1.6 m from it), else the STOP point."""
        self.outcome.goal_xy = (float(goal_xy[0]), float(goal_xy[1]))
        if self.bus is None:
            return
        where = object_xy if object_xy is not None else goal_xy
        try:
            self.bus.send(
                GoalFound(x_m=float(where[0]), y_m=float(where[1]), label=self.settings.goal, confidence=1.0)
            )
        except Exception as err:  # the announcement is best effort; the drone already hovers
            log.warning("could not announce the goal: %s", err)

    def _reposition_for_landing(self, pose: Pose) -> bool:
        """The goal is found where the drone STOPped: True when the map shows an obstacle under or
        beside it (a late-braking vehicle can end over the object) and the agent flies to the nearest
        clear spot first (it STOPs there, then the mission lands); False to land here."""
        find = getattr(self.agent, "landing_spot", None)
        if not callable(find) or not self.settings.land_at_end:
            return False
        spot = find((pose.x_m, pose.y_m))
        if spot is None or not self.agent.return_to(spot):
            return False
        log.info(
            "drone %d: obstacle under the STOP point, landing at (%.2f, %.2f) instead",
            self.settings.drone_id,
            *spot,
        )
        self._to_landing = spot
        # time for a detour of twice the search radius at the speed limit, plus the turn to it
        nav = self.cfg.navigation
        detour_ticks = 2.0 * self.cfg.agent.landing_search_m / nav.max_step_m + 180.0 / nav.max_turn_deg
        self._landing_deadline = self.outcome.steps + int(math.ceil(detour_ticks))
        return True

    def _fly_home(self) -> None:
        """Abort: back along the flown path at the current altitude, then land at the start."""
        st = self.link.state()
        way = self.crumbs.way_back()
        if st.pose is None or not way or not self.link.commanding():
            log.warning("drone %d: no way back, landing in place", self.settings.drone_id)
            return
        hold_z = st.pose.z_m
        speed = self.cfg.navigation.max_step_m / self.cfg.timing.dt_s
        yaw_max = math.radians(self.cfg.navigation.max_turn_deg) / self.cfg.timing.dt_s
        for wp in way:
            deadline = (
                self._clock() + (20.0 + 4.0 * self.settings.waypoint_tolerance_m) / self.settings.speedup
            )
            while self._clock() < deadline:
                st = self.link.state()
                if st.pose is None or not self.link.commanding():
                    return
                if math.hypot(wp[0] - st.pose.x_m, wp[1] - st.pose.y_m) <= self.settings.waypoint_tolerance_m:
                    break
                self.link.set_velocity(
                    follow_velocity(
                        st.pose,
                        wp,
                        hold_z,
                        speed,
                        yaw_max,
                        self.cfg.altitude.kp,
                        self.cfg.altitude.vz_max_m_s,
                    )
                )
                self._log_tick(st.pose, None, None, phase="return")
                self._sleep(self.period_s / 2)
        self.link.hover()

    # ----------------------------------------------------------------- end

    def _land_safely(self) -> None:
        try:
            if self.link.state().armed and not self.link.taken_over():
                st = self.flight.land()
                self.outcome.landed = bool(st.landed or not st.armed)
        except AutopilotLinkError as err:
            log.error("drone %d: landing failed: %s", self.settings.drone_id, err)
            self.outcome.error = self.outcome.error or str(err)

    def _finish(self) -> None:
        out = self.outcome
        if out.reason in ("goal_found", "budget", "aborted") and (
            self.settings.land_at_end or out.reason == "aborted"
        ):
            self._land_safely()
        st = self.link.state()
        out.final_pose = st.pose
        out.path_length_m = self.crumbs.length_m
        if self.bus is not None:
            out.extra["bus_received"] = dict(self.bus.received)
            stats = getattr(self.bus.bus, "stats", None)
            if stats is not None:
                out.extra["bus_stats"] = dict(stats)
        arrays = {k: v for k, v in self._snapshot().items() if isinstance(v, np.ndarray)}
        arrays.update(self.agent.map_layers())
        arrays["trajectory_xy_m"] = np.asarray(self.crumbs.points, dtype=np.float64).reshape(-1, 2)
        try:
            self.mission_log.save_map(arrays)
            self.mission_log.write_summary(out.__dict__)
        finally:
            self.mission_log.close()
        log.info(
            "drone %d: %s after %d steps, %.1f m", out.drone_id, out.reason, out.steps, out.path_length_m
        )

    def _snapshot(self) -> dict[str, Any]:
        try:
            return dict(self.agent.snapshot())
        except Exception as err:  # logging must not end the flight
            log.warning("agent snapshot failed: %s", err)
            return {}

    def _fault_state(self) -> dict[str, Any]:
        """What the log needs to tell faults apart: the detector client's counters, the peers the
        bus knows (lost or not) and their live claims (world m); empty parts are left out."""
        out: dict[str, Any] = {}
        stats = getattr(getattr(self.detector, "client", None), "stats", None)
        if stats is not None:
            out["detector"] = stats
        if isinstance(self.detector, BackgroundDetector):
            d = self.detector
            out["detector_queue"] = {
                "submitted": d.submitted,
                "answered": d.answered,
                "superseded": d.superseded,
            }
        if self.bus is not None:
            try:
                out["peers"] = {str(p): {"lost": i.lost} for p, i in self.bus.peers().items()}
                out["claims"] = {str(p): [c.x_m, c.y_m, c.score] for p, c in self.bus.active_claims().items()}
            except Exception as err:  # a bus without these queries only loses the log fields
                log.debug("bus state not logged: %s", err)
        return out

    def _log_tick(
        self, pose: Pose | None, cmd: AgentCommandLike | None, frame: FrameLike | None, phase: str
    ) -> None:
        st = self.link.state()
        now = self._clock()
        rec: dict[str, Any] = {
            "drone": self.settings.drone_id,
            "tick": self.outcome.steps,
            "wall_s": round(now - self._t_start, 4),
            "clock_s": round(now, 4),  # the app's clock (monotonic: comparable across processes)
            "phase": phase,
            "mode": st.mode,
            "armed": st.armed,
            "connected": st.connected,
            "commanding": self.link.commanding(),
            "pose": pose,
            "ap_pose": st.pose,
            "frame_id": frame.frame_id if frame is not None else None,
            "setpoints_sent": self.link.setpoints_sent,
            "reconnects": st.reconnects,
            "reboots": st.reboots,
        }
        rec.update(self._fault_state())
        if cmd is not None:
            rec.update(
                velocity=cmd.velocity,
                stop=cmd.stop,
                goal_xy=cmd.goal_xy,
                agent_mode=cmd.mode,
            )
            rec["agent"] = {k: v for k, v in self._snapshot().items() if not isinstance(v, np.ndarray)}
        try:
            self.mission_log.write(rec)
        except (OSError, ValueError) as err:
            log.warning("mission log write failed: %s", err)
