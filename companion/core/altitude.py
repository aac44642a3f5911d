"""Altitude phases (paper §III-E) and the vertical-speed PID.

Phases and their camera heights above the floor: ``survey`` (3.0 m), ``room`` (2.0 m),
``inspect`` (1.5 m), each clamped to ``ceiling - ceiling_margin_m`` (and never below
``min_alt_m``). Switching rule, evaluated every tick:

1. ``inspect`` while exploiting a confirmed goal, or within ``inspect_hold_ticks`` ticks of the
   last gated detection (close-range look at a candidate);
2. otherwise ``survey`` for the first ``survey_ticks`` ticks after a subtask starts (a wide look
   from high up before choosing where to go);
3. otherwise ``room`` (room-level search while exploring frontiers).

Each phase has a gimbal pitch (config, degrees), snapped to the camera's LOOK_UP/DOWN step and
limits. The altitude loop is a PID on the vertical speed setpoint with derivative on the
measurement (no kick on a phase change), clamped output and a clamped, conditionally frozen
integral (anti-windup). Its default gains were designed with python-control on the model "the
vehicle tracks vz with a first-order lag ``vertical_tau_s``; altitude integrates vz" (see
tests/unit/test_altitude.py).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import StrEnum

from companion.config import AltitudeConfig, CameraConfig

__all__ = ["AltitudeCommand", "AltitudeManager", "Phase", "VerticalPid"]

logger = logging.getLogger(__name__)


class Phase(StrEnum):
    """Altitude phase."""

    SURVEY = "survey"
    ROOM = "room"
    INSPECT = "inspect"


@dataclass(frozen=True, slots=True)
class AltitudeCommand:
    """One tick's output: phase, target camera height above the floor (m), vz setpoint (m/s, up),
    gimbal pitch (rad, positive up)."""

    phase: Phase
    target_alt_m: float
    vz_m_s: float
    cam_pitch_rad: float


class VerticalPid:
    """Discrete PID from altitude error to a vz setpoint, sampled every ``dt_s`` seconds.

    ``vz = kp*e + ki*I - kd*d(alt)/dt`` with ``e = target - alt`` (m), ``I += e*dt`` (backward Euler,
    frozen while the output saturates in the error's direction; ``|ki*I| <= integral_limit``), the
    derivative taken on the measured altitude, output clipped to ``+-vz_max_m_s``.
    """

    def __init__(
        self, kp: float, ki: float, kd: float, vz_max_m_s: float, integral_limit: float, dt_s: float
    ) -> None:
        if dt_s <= 0 or vz_max_m_s <= 0:
            raise ValueError(f"dt_s and vz_max_m_s must be positive, got {dt_s} and {vz_max_m_s}")
        self.kp, self.ki, self.kd = kp, ki, kd
        self.vz_max_m_s = vz_max_m_s
        self.integral_limit = integral_limit
        self.dt_s = dt_s
        self._integral = 0.0
        self._prev_alt_m: float | None = None

    @classmethod
    def from_config(cls, cfg: AltitudeConfig, dt_s: float) -> VerticalPid:
        """The PID with the gains and limits of ``cfg``."""
        return cls(cfg.kp, cfg.ki, cfg.kd, cfg.vz_max_m_s, cfg.integral_limit, dt_s)

    def reset(self) -> None:
        """Clear the integral and the derivative memory."""
        self._integral = 0.0
        self._prev_alt_m = None

    def update(self, target_m: float, alt_m: float) -> float:
        """The vz setpoint in m/s (up positive) for the measured altitude ``alt_m``."""
        if not (math.isfinite(target_m) and math.isfinite(alt_m)):
            raise ValueError(f"altitude target and measurement must be finite, got {target_m} and {alt_m}")
        e = target_m - alt_m
        d_alt = 0.0 if self._prev_alt_m is None else (alt_m - self._prev_alt_m) / self.dt_s
        self._prev_alt_m = alt_m
        trial = self._integral + e * self.dt_s
        if self.ki > 0:
            bound = self.integral_limit / self.ki
            trial = max(-bound, min(bound, trial))
        u = self.kp * e + self.ki * trial - self.kd * d_alt
        saturated = abs(u) > self.vz_max_m_s and (u > 0) == (e > 0)
        if not saturated:
            self._integral = trial
        else:
            u = self.kp * e + self.ki * self._integral - self.kd * d_alt
        return max(-self.vz_max_m_s, min(self.vz_max_m_s, u))


class AltitudeManager:
    """Chooses the phase, its target height and gimbal pitch, and runs the vertical PID."""

    def __init__(self, cfg: AltitudeConfig, dt_s: float, camera: CameraConfig | None = None) -> None:
        self.cfg = cfg
        self.camera = camera if camera is not None else CameraConfig()
        self.pid = VerticalPid.from_config(cfg, dt_s)
        self._ticks = 0
        self._since_gated: int | None = None
        self.phase = Phase.SURVEY

    def start_subtask(self) -> None:
        """A new subtask (goal prompt): survey again and forget detections."""
        self._ticks = 0
        self._since_gated = None
        self.phase = Phase.SURVEY

    def phase_alt_m(self, phase: Phase) -> float:
        """Nominal camera height of a phase above the floor, m."""
        return {
            Phase.SURVEY: self.cfg.survey_m,
            Phase.ROOM: self.cfg.room_m,
            Phase.INSPECT: self.cfg.inspect_m,
        }[phase]

    def target_alt_m(self, phase: Phase, ceiling_m: float) -> float:
        """Phase height clamped to ``ceiling_m - ceiling_margin_m`` and to at least ``min_alt_m``."""
        if not (math.isfinite(ceiling_m) and ceiling_m > 0):
            raise ValueError(f"ceiling_m must be a positive height, got {ceiling_m}")
        return max(self.cfg.min_alt_m, min(self.phase_alt_m(phase), ceiling_m - self.cfg.ceiling_margin_m))

    def cam_pitch_rad(self, phase: Phase) -> float:
        """Gimbal pitch of a phase: its configured angle snapped to the LOOK step and camera limits."""
        deg = {
            Phase.SURVEY: self.cfg.survey_pitch_deg,
            Phase.ROOM: self.cfg.room_pitch_deg,
            Phase.INSPECT: self.cfg.inspect_pitch_deg,
        }[phase]
        step = self.camera.pitch_step_deg
        deg = round(deg / step) * step
        deg = max(self.camera.pitch_min_deg, min(self.camera.pitch_max_deg, deg))
        return math.radians(deg)

    def choose_phase(self, gated: bool, exploit: bool) -> Phase:
        """Apply the switching rule for this tick (advances the tick counters)."""
        if gated:
            self._since_gated = 0
        elif self._since_gated is not None:
            self._since_gated += 1
        recent = self._since_gated is not None and self._since_gated <= self.cfg.inspect_hold_ticks
        if exploit or recent:
            phase = Phase.INSPECT
        elif self._ticks < self.cfg.survey_ticks:
            phase = Phase.SURVEY
        else:
            phase = Phase.ROOM
        self._ticks += 1
        if phase != self.phase:
            logger.debug("altitude phase %s -> %s", self.phase.value, phase.value)
        self.phase = phase
        return phase

    def step(
        self,
        alt_m: float,
        ceiling_m: float,
        gated: bool = False,
        exploit: bool = False,
        hold_alt_m: float | None = None,
    ) -> AltitudeCommand:
        """One tick: ``alt_m`` is the camera height above the floor (m), ``ceiling_m`` the ceiling height;
        ``hold_alt_m`` flies this height instead of the phase's (clamped like a phase height: a
        look at an object from the height that centres it)."""
        phase = self.choose_phase(gated, exploit)
        target = self.target_alt_m(phase, ceiling_m)
        if hold_alt_m is not None:
            if not (math.isfinite(hold_alt_m)):
                raise ValueError(f"hold_alt_m must be finite, got {hold_alt_m}")
            target = max(self.cfg.min_alt_m, min(hold_alt_m, ceiling_m - self.cfg.ceiling_margin_m))
        vz = self.pid.update(target, alt_m)
        return AltitudeCommand(phase, target, vz, self.cam_pitch_rad(phase))
