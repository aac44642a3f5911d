"""The SITL main loop: sockets, autopilots, physics clock (real time x speed-up, or lockstep), cameras.

One thread serves every vehicle's MAVLink sockets through a selector, so a command is answered as
soon as it arrives, not at the next physics tick. Physics advances in steps of ``physics_dt_s``
simulated seconds:

- real time: one step every ``physics_dt_s / speedup`` wall seconds (a stall is not caught up
  beyond one second);
- lockstep: the clock advances by ``lockstep_dt_s`` (one companion tick) as soon as every vehicle
  under offboard control (armed, in GUIDED/OFFBOARD, and it has received a setpoint since arming)
  has sent a new setpoint since the previous tick, or after ``lockstep_timeout_s`` of wall time
  without one (a stalled companion cannot freeze the others forever). Vehicles not under
  offboard control do not gate the clock; when none is, time runs as in real time. After each
  lockstep tick the position/attitude telemetry is sent at once and, with cameras, each vehicle's
  frame of the new pose is published before the next tick.
"""

from __future__ import annotations

import logging
import math
import selectors
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import Behavior
from sitl.autopilot.link import VehicleLink
from sitl.world.camera_stream import CameraStreams, CameraWorker

__all__ = ["ClockConfig", "SitlRunner", "WorldLike"]

logger = logging.getLogger(__name__)
_POSE_STREAMS = (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_ATTITUDE)


class WorldLike(Protocol):
    """What the runner needs of :class:`sitl.world.lockstep.World` (or :class:`sitl.world.open_world.OpenWorld`)."""

    n_vehicles: int
    time_s: float

    def vehicle(self, i: int) -> Any:
        """Vehicle i (1-based)."""

    def step(self, dt_s: float) -> None:
        """Advance all vehicles."""


@dataclass(frozen=True, slots=True)
class ClockConfig:
    """How simulated time advances."""

    physics_dt_s: float = 0.05
    speedup: float = 1.0
    lockstep: bool = False
    lockstep_dt_s: float = 0.25
    lockstep_timeout_s: float = 2.0
    camera_rate_hz: float = 4.0


class SitlRunner:
    """Runs ``autopilots`` (one per vehicle, with their ``links``) against ``world``."""

    def __init__(
        self,
        world: WorldLike,
        autopilots: list[Autopilot],
        links: list[VehicleLink],
        selector: selectors.BaseSelector,
        clock: ClockConfig,
        cameras: CameraStreams | None = None,
    ) -> None:
        self.world = world
        self.autopilots = autopilots
        self.links = links
        self.selector = selector
        self.clock = clock
        self.cameras = cameras
        self.sim_time_s = 0.0
        self.errors = 0
        self._stop = threading.Event()
        self._seen_setpoints = [0] * len(autopilots)
        self._tick_wait_since: float | None = None
        self._next_camera_sim_s = 0.0
        self._last_stale_check = 0.0
        self.min_clearance_m = [math.inf] * world.n_vehicles

    def stop(self) -> None:
        """Ask :meth:`run` to return (thread-safe)."""
        self._stop.set()

    # ------------------------------------------------------------------ physics
    def _physics_step(self, dt_s: float) -> None:
        for ap in self.autopilots:
            ap.update(dt_s)
        self.world.step(dt_s)
        self.sim_time_s += dt_s
        for k in range(self.world.n_vehicles):  # the least airframe-to-scene gap of the run, per vehicle
            c = float(self.world.vehicle(k + 1).clearance_m)
            if c < self.min_clearance_m[k]:
                self.min_clearance_m[k] = c

    def contacts(self) -> list[int]:
        """Contacts (steps in which a vehicle's contact with the scene started) so far, per vehicle."""
        return [int(self.world.vehicle(k + 1).state.collisions) for k in range(self.world.n_vehicles)]

    def _gating(self) -> list[int]:
        out = []
        for k, ap in enumerate(self.autopilots):
            if ap.armed and ap.mode.behavior is Behavior.OFFBOARD and ap.setpoints_since_arm > 0:
                out.append(k)
        return out

    def _lockstep_ready(self, now: float) -> bool:
        gating = self._gating()
        if not gating:
            return False
        fresh = all(self.autopilots[k].setpoint_count > self._seen_setpoints[k] for k in gating)
        if self._tick_wait_since is None:
            self._tick_wait_since = now
        if fresh or now - self._tick_wait_since >= self.clock.lockstep_timeout_s:
            if not fresh:
                logger.warning(
                    "lockstep: no setpoint from every vehicle within %.1f s, stepping",
                    self.clock.lockstep_timeout_s,
                )
            return True
        return False

    def _lockstep_tick(self) -> None:
        n = max(1, round(self.clock.lockstep_dt_s / self.clock.physics_dt_s))
        for _ in range(n):
            self._physics_step(self.clock.lockstep_dt_s / n)
        self._seen_setpoints = [ap.setpoint_count for ap in self.autopilots]
        self._tick_wait_since = None
        for ap in self.autopilots:
            for mid in _POSE_STREAMS:
                ap.send_built(mid)
        if self.cameras is not None:
            for i in range(1, len(self.autopilots) + 1):
                self.cameras.publish_now(i, self.sim_time_s)

    # ------------------------------------------------------------------ I/O
    def _serve(self, timeout_s: float) -> None:
        for key, _ in self.selector.select(timeout=max(0.0, timeout_s)):
            link, endpoint, kind = key.data
            try:
                msgs = link.on_readable(endpoint, kind, key.fileobj)
            except Exception as err:  # a socket error must not end the loop
                self.errors += 1
                logger.warning("vehicle %d: link error: %s", link.sysid, err)
                continue
            self._deliver(link, msgs)
        now = time.monotonic()
        if now - self._last_stale_check > 0.1:
            self._last_stale_check = now
            for link in self.links:
                self._deliver(link, link.flush_stale(now))

    def _deliver(self, link: VehicleLink, msgs: list[mavlink.MAVLink_message]) -> None:
        ap = self.autopilots[link.sysid - 1]
        for m in msgs:
            try:
                ap.handle(m)
            except Exception as err:  # a handler bug on odd input must not end the loop
                self.errors += 1
                logger.warning("vehicle %d: error handling %s: %s", ap.sysid, m.get_type(), err)

    def run(self, duration_s: float | None = None, on_tick: Callable[[], None] | None = None) -> None:
        """Serve until :meth:`stop` (or for ``duration_s`` wall seconds)."""
        c = self.clock
        worker = None
        if self.cameras is not None and not c.lockstep:
            worker = CameraWorker(
                self.cameras, len(self.autopilots), c.camera_rate_hz, lambda: self.sim_time_s
            )
            worker.start()
        t0 = time.monotonic()
        next_step = t0
        last_flush = t0
        wall_dt = c.physics_dt_s / c.speedup
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if duration_s is not None and now - t0 >= duration_s:
                    break
                self._serve(min(max(0.0, next_step - now), 0.02))
                now = time.monotonic()
                if c.lockstep and self._gating():
                    if self._lockstep_ready(now):
                        self._lockstep_tick()
                    next_step = now + wall_dt
                else:
                    self._tick_wait_since = None
                    if now - next_step > 1.0:
                        next_step = now  # stalled: do not replay the lost second
                    while now >= next_step:
                        self._physics_step(c.physics_dt_s)
                        next_step += wall_dt
                    if c.lockstep and self.cameras is not None and self.sim_time_s >= self._next_camera_sim_s:
                        self._next_camera_sim_s = self.sim_time_s + 1.0 / c.camera_rate_hz
                        for i in range(1, len(self.autopilots) + 1):
                            self.cameras.publish_now(i, self.sim_time_s)
                for ap in self.autopilots:
                    ap.telemetry(now)
                if now - last_flush > 1.0:
                    last_flush = now
                    for link in self.links:
                        if link.tlog is not None:
                            link.tlog.flush()
                if on_tick is not None:
                    on_tick()
        finally:
            if worker is not None:
                worker.stop()
