"""Faults the lockstep runner injects per configuration (``RunSpec.faults``, docs/evaluation.md "Faults").

- :class:`OdometryError`: the pose the Agent sees is dead-reckoned with a drifting error; the world
  keeps flying (and success is scored at) the true pose. The Agent's velocity setpoints are in its
  own, drifted frame, as an autopilot flying on that odometry would take them, so they are turned
  back into the true frame before the vehicle gets them (:meth:`OdometryError.to_true_velocity`).
- :class:`DelayedFrameDetector`: a detector server that replies ``latency_s`` after each request,
  seen through what the companion ships: its query worker
  (:class:`~companion.perception.background.BackgroundDetector`: one query in flight, one waiting,
  a newer query replacing the waiting one) and its client
  (:class:`~companion.perception.client.DetectorClient`: a reply within the deadline
  ``perception.timeout_ms`` is used, a later one is lost, :func:`~companion.perception.client.
  query_outcome`). It is a :class:`~companion.perception.deferred.DeferredDetector`; an answer is
  collected on the first tick at or after it arrives.

The swarm-bus faults (loss, latency) need no code here: :meth:`EvalConfig.bus_for` hands them to the
simulated hub.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from companion.core.types import Pose
from companion.perception.client import query_outcome
from sitl.eval.backends import FrameDetector
from sitl.eval.config import OdomNoiseConfig

__all__ = ["DelayedFrameDetector", "OdometryError", "latency_ticks"]

logger = logging.getLogger(__name__)

# digits kept when converting seconds to ticks, so 0.25 s / 0.25 s is exactly 1 tick
_TICK_ROUND_DIGITS = 9


def latency_ticks(latency_s: float, dt_s: float) -> int:
    """Detector latency ``latency_s`` (s) as whole ticks of ``dt_s`` (s), rounded up (0.25 s at 0.25 s = 1)."""
    if not (latency_s >= 0 and math.isfinite(latency_s)):
        raise ValueError(f"latency must be a finite number of seconds >= 0, got {latency_s!r}")
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    return int(math.ceil(round(latency_s / dt_s, _TICK_ROUND_DIGITS)))


class OdometryError:
    """One drone's odometry error over an episode (model: :class:`~sitl.eval.config.OdomNoiseConfig`).

    The error starts at zero at ``start`` (the mission frame is set at takeoff). Call :meth:`observe`
    once per tick with the true pose and the world time (s); it returns the pose the Agent sees.
    Horizontal error e (m) and heading error psi (rad) evolve as, with true displacement d since the
    last call and dt the time since it:

        e   += ((1 + s) R(psi) - I) d + xy_walk * sqrt(|d|) * N(0, I2)
        psi += yaw_walk * sqrt(dt) * N(0, 1)

    and the observed pose is (x, y) + e + N(0, xy_white^2 I2), z + N(0, z_white^2),
    yaw + psi + N(0, yaw_white^2). All draws come from ``rng``. With every sigma 0 the observed
    pose is the true pose exactly.
    """

    def __init__(self, cfg: OdomNoiseConfig, start: Pose, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self._rng = rng
        self.scale = float(cfg.scale_sigma * rng.standard_normal())
        self.err_xy_m = np.zeros(2, dtype=np.float64)
        self.err_yaw_rad = 0.0
        self._last_xy = (float(start.x_m), float(start.y_m))
        self._last_time_s: float | None = None
        self.distance_m = 0.0

    def _advance(self, pose: Pose, time_s: float) -> None:
        cfg = self.cfg
        dx, dy = pose.x_m - self._last_xy[0], pose.y_m - self._last_xy[1]
        dist = math.hypot(dx, dy)
        c, s = math.cos(self.err_yaw_rad), math.sin(self.err_yaw_rad)
        k = 1.0 + self.scale
        drift = np.array([k * (c * dx - s * dy) - dx, k * (s * dx + c * dy) - dy])
        walk = cfg.xy_walk_m_per_sqrt_m * math.sqrt(dist) * self._rng.standard_normal(2)
        self.err_xy_m = self.err_xy_m + drift + walk
        dt = 0.0 if self._last_time_s is None else max(0.0, time_s - self._last_time_s)
        self.err_yaw_rad += cfg.yaw_walk_rad_per_sqrt_s * math.sqrt(dt) * float(self._rng.standard_normal())
        self._last_xy = (float(pose.x_m), float(pose.y_m))
        self._last_time_s = float(time_s)
        self.distance_m += dist

    def observe(self, pose: Pose, time_s: float) -> Pose:
        """The pose the Agent sees for the true ``pose`` at world time ``time_s`` (s)."""
        self._advance(pose, time_s)
        cfg = self.cfg
        w = self._rng.standard_normal(4)
        yaw = pose.yaw_rad + (self.err_yaw_rad + cfg.yaw_white_rad * float(w[3]))
        if yaw > math.pi or yaw < -math.pi:  # a true yaw inside [-pi, pi] with no error is kept as is
            yaw = (yaw + math.pi) % (2.0 * math.pi) - math.pi
        return Pose(
            pose.x_m + (float(self.err_xy_m[0]) + cfg.xy_white_m * float(w[0])),
            pose.y_m + (float(self.err_xy_m[1]) + cfg.xy_white_m * float(w[1])),
            pose.z_m + cfg.z_white_m * float(w[2]),
            yaw,
            pose.roll_rad,
            pose.pitch_rad,
            pose.cam_pitch_rad,
        )

    def to_true_velocity(self, vx_m_s: float, vy_m_s: float) -> tuple[float, float]:
        """A horizontal velocity (m/s) commanded in the drifted frame, in the true frame: R(-psi) v / (1 + s)."""
        c, s = math.cos(self.err_yaw_rad), math.sin(self.err_yaw_rad)
        k = 1.0 + self.scale
        return ((c * vx_m_s + s * vy_m_s) / k, (-s * vx_m_s + c * vy_m_s) / k)

    def horizontal_error_m(self) -> float:
        """The drift part of the horizontal error now (m, white noise excluded)."""
        return float(np.hypot(*self.err_xy_m))


class DelayedFrameDetector(FrameDetector):
    """A :class:`FrameDetector` behind the companion's worker and client, with a server that takes
    ``latency_s`` (s) per request; ticks are ``dt_s`` (s) apart and the client's deadline is
    ``timeout_ms`` (ms, ``perception.timeout_ms``).

    The runner calls :meth:`put` once per tick (frame id = tick; it is also the clock). A query
    (:meth:`submit`) is answered from its frame's ground truth at once, so the detector noise draws
    are the same as without latency; what the Agent gets, and when, follows the shipped path:

    - the worker sends one query at a time: a query submitted while one is in flight waits, and a
      newer one replaces a waiting one, which is answered "no answer" at once (``superseded``);
    - a sent query's reply comes ``latency_s`` later; within the deadline it is the answer
      (``answered``), past it the client gives up at the deadline and the answer is None
      (``timed_out``); the waiting query is sent when the one in flight ends.

    :meth:`collect` returns the answers that arrived by the current tick, in the order they arrived.
    ``detect`` (an answer within the tick) is refused with a one-line error.
    """

    def __init__(self, backend: Any, latency_s: float, dt_s: float, timeout_ms: float, keep: int = 4) -> None:
        self.delay_ticks = latency_ticks(latency_s, dt_s)  # also checks both
        if not (timeout_ms > 0 and math.isfinite(timeout_ms)):
            raise ValueError(f"timeout_ms must be a positive number of ms, got {timeout_ms!r}")
        super().__init__(backend, keep)
        self.latency_s = float(latency_s)
        self.dt_s = float(dt_s)
        self.timeout_ms = float(timeout_ms)
        self.answered = 0
        self.timed_out = 0
        self.superseded = 0
        self._now_s = -math.inf
        self._in_flight: tuple[float, int, list[Any] | None] | None = None  # (ends s, frame, answer)
        self._waiting: tuple[int, list[Any] | None] | None = None
        self._stored: tuple[int, list[Any] | None] | None = None  # the worker's stored-frame slot
        self._arrived: list[tuple[int, list[Any] | None]] = []

    def put(self, frame_id: int, instance_id: np.ndarray, depth_m: np.ndarray) -> None:
        """Register frame ``frame_id`` (the current tick)."""
        super().put(frame_id, instance_id, depth_m)
        self._now_s = round(int(frame_id) * self.dt_s, _TICK_ROUND_DIGITS)
        self._advance()

    def _send(self, at_s: float, frame_id: int, answer: list[Any] | None) -> None:
        ok, elapsed_ms = query_outcome(self.latency_s * 1000.0, self.timeout_ms)
        ends_s = round(at_s + elapsed_ms / 1000.0, _TICK_ROUND_DIGITS)
        self._in_flight = (ends_s, frame_id, answer if ok else None)
        if ok:
            self.answered += 1
        else:
            self.timed_out += 1

    def _advance(self) -> None:
        """Deliver the queries that ended by now, sending the waiting one as each ends."""
        while self._in_flight is not None and self._in_flight[0] <= self._now_s:
            ends_s, frame_id, answer = self._in_flight
            self._arrived.append((frame_id, answer))
            self._in_flight = None
            if self._waiting is not None:
                self._send(ends_s, *self._waiting)
                self._waiting = None
            elif self._stored is not None:
                self._send(ends_s, *self._stored)
                self._stored = None

    def submit(self, prompt: str, frame_id: int, rgb: np.ndarray | None = None) -> None:
        """Ask about frame ``frame_id`` now (see the class doc for when the answer comes)."""
        answer = super().detect(prompt, frame_id, rgb)
        self._advance()
        if self._in_flight is None:
            self._send(self._now_s, int(frame_id), answer)
            return
        if self._waiting is not None:
            self.superseded += 1
            self._arrived.append((self._waiting[0], None))
        self._waiting = (int(frame_id), answer)

    def stored_room(self) -> int:
        """How many stored-frame queries the worker takes now (its one stored slot: 0 or 1)."""
        self._advance()
        return 0 if self._stored is not None else 1

    def submit_stored(
        self, prompt: str, frame_id: int, rgb: np.ndarray | None, pose: Any, time_s: float
    ) -> None:
        """Ask about a stored frame (keyframe memory) as the companion's worker would: it waits in
        its own slot and is sent only when no live query waits (answered from the ids rendered again
        at ``pose``, see :meth:`FrameDetector.detect_stored`)."""
        answer = super().detect_stored(prompt, frame_id, rgb, pose, time_s)
        self._advance()
        if self._in_flight is None and self._waiting is None:
            self._send(self._now_s, int(frame_id), answer)
            return
        if self._stored is not None:
            self.superseded += 1
            self._arrived.append((self._stored[0], None))
        self._stored = (int(frame_id), answer)

    def collect(self) -> list[tuple[int, list[Any] | None]]:
        """The (frame id, detections or None) answers that arrived by the current tick, oldest first."""
        self._advance()
        out, self._arrived = self._arrived, []
        return out

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray | None = None) -> list[Any] | None:
        """Refused: this detector answers late (``submit`` then ``collect``)."""
        raise RuntimeError("DelayedFrameDetector answers late: call submit() and collect(), not detect()")
