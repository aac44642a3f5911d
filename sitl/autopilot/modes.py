"""The flight-mode machine of the emulated autopilot: a pure step over a :class:`FlightState`.

:func:`step_modes` takes the flight state, the fixed context (flavour, configs, fence ceiling,
parameter reader), the vehicle's state and the step length, and returns a :class:`ModeStep`: the
new state (the input is not changed), the world-ENU velocity command for the current mode and the
events the autopilot turns into output (:class:`StatusText`, :class:`ModeChanged`). It makes the
transitions a real autopilot makes by itself: takeoff done -> hold (PX4) or stay in GUIDED
(ArduPilot); RTL climb -> return -> land; touchdown -> disarm; armed on the ground too long ->
disarm; setpoint loss in GUIDED (velocity target stops after GUID_TIMEOUT) or OFFBOARD (failsafe
after COM_OF_LOSS_T to the mode COM_OBL_RC_ACT names). Touchdown is decided as both autopilots'
land detectors do, not by height: a descent whose climb rate stays within ``land_detect_vz_m_s``
for ``land_detect_s`` has landed - on the floor or on furniture.

:func:`enter_mode` is the mode switch the step and the autopilot's commands share (it applies to the
state it is given: the step hands it its own working copy).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.control import Target, track, track_point
from sitl.autopilot.flavor import Behavior, Flavor, ModeSpec
from sitl.config import AutopilotConfig, VehicleConfig
from sitl.world.vehicle import VehicleState

__all__ = [
    "Event",
    "FlightState",
    "ModeChanged",
    "ModeContext",
    "ModeStep",
    "StatusText",
    "disarm",
    "enter_mode",
    "hold_velocity",
    "on_ground",
    "start_takeoff",
    "step_modes",
    "target_velocity",
]

M = mavlink
Velocity = tuple[float, float, float, float]  # world ENU vx, vy, vz m/s and yaw rate rad/s
_ZERO: Velocity = (0.0, 0.0, 0.0, 0.0)
# PX4 COM_OBL_RC_ACT -> failsafe mode (no RC fitted: the manual choices fall back to hold)
_PX4_OBL_ACTION = {0: "POSCTL", 1: "POSCTL", 2: "POSCTL", 3: "AUTO_RTL", 4: "AUTO_LAND", 5: "AUTO_LOITER"}


@dataclass
class FlightState:
    """Everything the mode machine changes (world ENU, m; times in simulated s since boot)."""

    mode: ModeSpec
    home_m: np.ndarray
    hold_m: np.ndarray
    speed_limit_m_s: float
    time_boot_s: float = 0.0
    armed: bool = False
    target: Target | None = None
    last_setpoint_s: float = -math.inf
    takeoff_goal_z_m: float | None = None
    rtl_phase: str = "climb"
    flown: bool = False  # left the ground since arming
    armed_at_s: float = 0.0
    landed_at_s: float | None = None
    rest_z_m: float | None = None  # height the land detector found the vehicle resting at
    land_still_s: float = 0.0  # how long a descent has not descended (land detector)

    def copy(self) -> FlightState:
        """An independent copy (the arrays copied; mode and target are replaced, never changed in place)."""
        return replace(self, home_m=self.home_m.copy(), hold_m=self.hold_m.copy())


@dataclass(frozen=True)
class ModeContext:
    """What the mode machine reads but never changes: flavour, configs, fence ceiling, parameters."""

    flavor: Flavor
    cfg: AutopilotConfig
    vcfg: VehicleConfig
    ceiling_z_m: float
    param: Callable[[str], float]


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT to send."""

    severity: int
    text: str


@dataclass(frozen=True)
class ModeChanged:
    """The mode changed from ``prev`` to ``new`` (names) for ``reason``."""

    prev: str
    new: str
    reason: str


Event = StatusText | ModeChanged


@dataclass(frozen=True)
class ModeStep:
    """One step of the mode machine: the new state, the velocity command and the events, in order."""

    state: FlightState
    velocity: Velocity
    events: list[Event] = field(default_factory=list)


def _pos(vehicle: VehicleState) -> np.ndarray:
    return np.array([vehicle.x_m, vehicle.y_m, vehicle.z_m], dtype=float)


def on_ground(st: FlightState, vehicle: VehicleState) -> bool:
    """Touching the floor (the vehicle model's flag or within 3 cm of home height), or resting
    where the land detector found it (a descent that stopped on furniture)."""
    if bool(getattr(vehicle, "landed", False)) or vehicle.z_m <= float(st.home_m[2]) + 0.03:
        return True
    return st.rest_z_m is not None and abs(vehicle.z_m - st.rest_z_m) <= 0.03


def hold_velocity(st: FlightState, ctx: ModeContext, vehicle: VehicleState) -> Velocity:
    """Velocity that holds ``st.hold_m`` (position hold)."""
    vx, vy, vz = track_point(
        st.hold_m, _pos(vehicle), st.speed_limit_m_s, ctx.vcfg.max_vz_m_s, ctx.cfg.pos_gain_1_s
    )
    return vx, vy, vz, 0.0


def target_velocity(st: FlightState, ctx: ModeContext, vehicle: VehicleState) -> Velocity:
    """Velocity that follows ``st.target`` (or holds when there is none)."""
    if st.target is None:
        return hold_velocity(st, ctx, vehicle)
    return track(
        st.target, _pos(vehicle), vehicle.yaw_rad, st.hold_m, ctx.cfg.pos_gain_1_s, ctx.cfg.yaw_gain_1_s
    )


def start_takeoff(
    st: FlightState, ctx: ModeContext, vehicle: VehicleState, alt_m: float, events: list[Event]
) -> None:
    """Begin a climb to ``alt_m`` above home (capped at the fence ceiling) on ``st``."""
    goal = float(st.home_m[2]) + alt_m
    ceiling = ctx.ceiling_z_m
    if goal > ceiling:
        events.append(
            StatusText(M.MAV_SEVERITY_WARNING, f"Takeoff altitude limited to fence {ceiling:.1f} m")
        )
        goal = ceiling
    st.takeoff_goal_z_m = goal
    st.hold_m = _pos(vehicle)


def enter_mode(
    st: FlightState,
    ctx: ModeContext,
    vehicle: VehicleState,
    spec: ModeSpec,
    reason: str,
    events: list[Event],
) -> tuple[bool, str]:
    """Switch ``st`` to mode ``spec``; (accepted, refusal text). Events are appended to ``events``."""
    flavor = ctx.flavor
    if spec.name == flavor.offboard_mode and flavor.offboard_needs_stream:
        fresh = st.time_boot_s - st.last_setpoint_s <= ctx.param("COM_OF_LOSS_T")
        if not fresh:
            return False, "Switching to Offboard is currently not available"
    if spec.behavior is Behavior.TAKEOFF and not st.armed:
        return False, "Takeoff denied: disarmed"
    prev = st.mode
    st.mode = spec
    st.hold_m = _pos(vehicle)
    st.land_still_s = 0.0
    if spec.behavior is Behavior.RTL:
        st.rtl_phase = "climb"
    if spec.behavior is Behavior.TAKEOFF:
        start_takeoff(st, ctx, vehicle, ctx.param("MIS_TAKEOFF_ALT"), events)
    elif prev.name != spec.name:
        st.takeoff_goal_z_m = None  # leaving the mode ends a takeoff in progress
    if spec.behavior is Behavior.OFFBOARD and flavor.name == "ardupilot":
        st.target = None  # GUIDED starts by holding where it is
    if prev.name != spec.name:
        events.append(ModeChanged(prev.name, spec.name, reason))
    return True, ""


def disarm(st: FlightState, text: str, events: list[Event]) -> None:
    """Disarm ``st`` now (no checks) and say why."""
    st.armed = False
    st.takeoff_goal_z_m = None
    events.append(StatusText(M.MAV_SEVERITY_INFO, text))


class _Step:
    """One step's working copy of the state and its events."""

    def __init__(self, st: FlightState, ctx: ModeContext, vehicle: VehicleState, dt_s: float) -> None:
        self.st = st
        self.ctx = ctx
        self.v = vehicle
        self.dt_s = dt_s
        self.events: list[Event] = []

    @property
    def on_ground(self) -> bool:
        return on_ground(self.st, self.v)

    def set_mode(self, name: str, reason: str) -> None:
        enter_mode(self.st, self.ctx, self.v, self.ctx.flavor.mode(name), reason, self.events)

    def takeoff(self) -> Velocity | None:
        st, ctx = self.st, self.ctx
        goal_z = st.takeoff_goal_z_m
        if goal_z is None:
            return None
        p = _pos(self.v)
        if abs(goal_z - p[2]) <= ctx.cfg.arrive_radius_m:
            st.takeoff_goal_z_m = None
            st.hold_m = np.array([st.hold_m[0], st.hold_m[1], goal_z])
            if ctx.flavor.takeoff_mode is not None and st.mode.behavior is Behavior.TAKEOFF:
                self.set_mode(ctx.flavor.hold_mode, "(takeoff complete)")
            return None
        goal = np.array([st.hold_m[0], st.hold_m[1], goal_z])
        vx, vy, vz = track_point(goal, p, st.speed_limit_m_s, ctx.vcfg.max_vz_m_s, ctx.cfg.pos_gain_1_s)
        # climb at full rate until close: a takeoff does not creep up exponentially
        vz = math.copysign(min(ctx.vcfg.max_vz_m_s, max(abs(vz), 0.3)), vz)
        return vx, vy, vz, 0.0

    def land(self) -> Velocity:
        st, ctx = self.st, self.ctx
        p = _pos(self.v)
        goal = np.array([st.hold_m[0], st.hold_m[1], p[2]])
        vx, vy, _ = track_point(goal, p, st.speed_limit_m_s, ctx.vcfg.max_vz_m_s, ctx.cfg.pos_gain_1_s)
        if not self.on_ground:
            # land detector: commanded down, yet the climb rate stays ~0 (something is underneath)
            still = abs(self.v.vz_m_s) <= ctx.cfg.land_detect_vz_m_s
            st.land_still_s = st.land_still_s + self.dt_s if still else 0.0
            if st.land_still_s >= ctx.cfg.land_detect_s:
                st.rest_z_m = float(p[2])
        if self.on_ground:
            st.land_still_s = 0.0
            self.touchdown()
            return 0.0, 0.0, -0.1, 0.0
        return vx, vy, -ctx.cfg.land_speed_m_s, 0.0

    def touchdown(self) -> None:
        st = self.st
        if st.landed_at_s is None:
            st.landed_at_s = st.time_boot_s
            self.events.append(StatusText(M.MAV_SEVERITY_INFO, "Landed"))
        if st.armed and st.time_boot_s - st.landed_at_s >= self.ctx.cfg.land_disarm_s:
            ap = self.ctx.flavor.name == "ardupilot"
            disarm(st, "Disarming motors" if ap else "Disarmed by landing", self.events)

    def rtl(self) -> Velocity:
        st, ctx = self.st, self.ctx
        p = _pos(self.v)
        rtl_alt = (
            ctx.param("RTL_ALT") / 100.0 if ctx.flavor.name == "ardupilot" else ctx.param("RTL_RETURN_ALT")
        )
        cruise_z = min(max(float(st.home_m[2]) + rtl_alt, p[2]), ctx.ceiling_z_m)
        if st.rtl_phase == "climb":
            if self.on_ground and not st.armed:
                st.rtl_phase = "land"
            elif p[2] >= cruise_z - ctx.cfg.arrive_radius_m:
                st.rtl_phase = "return"
                st.hold_m = np.array([st.home_m[0], st.home_m[1], p[2]])
            else:
                return 0.0, 0.0, ctx.vcfg.max_vz_m_s, 0.0
        if st.rtl_phase == "return":
            goal = st.hold_m
            if math.hypot(goal[0] - p[0], goal[1] - p[1]) <= ctx.cfg.arrive_radius_m:
                st.rtl_phase = "land"
            else:
                vx, vy, vz = track_point(
                    goal, p, st.speed_limit_m_s, ctx.vcfg.max_vz_m_s, ctx.cfg.pos_gain_1_s
                )
                return vx, vy, vz, 0.0
        return self.land()

    def offboard(self) -> Velocity:
        st, ctx = self.st, self.ctx
        now = st.time_boot_s
        if ctx.flavor.offboard_needs_stream:
            if now - st.last_setpoint_s > ctx.param("COM_OF_LOSS_T"):
                action = int(ctx.param("COM_OBL_RC_ACT"))
                name = _PX4_OBL_ACTION.get(action, "AUTO_LOITER")
                self.events.append(
                    StatusText(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard signal lost")
                )
                self.set_mode(name, "(offboard loss)")
                return hold_velocity(st, ctx, self.v)
        elif st.target is not None and st.target.has_velocity_only:
            if now - st.target.received_s > ctx.param("GUID_TIMEOUT"):
                st.target = st.target.without_velocity(tuple(_pos(self.v)))  # type: ignore[arg-type]
                st.hold_m = _pos(self.v)
        if self.on_ground and st.takeoff_goal_z_m is None:
            if ctx.flavor.name == "ardupilot" or not st.armed:
                return _ZERO  # ArduPilot GUIDED needs NAV_TAKEOFF to leave the ground
            cmd = target_velocity(st, ctx, self.v)
            return cmd if cmd[2] > 0.05 else _ZERO  # PX4 offboard: climbs off the floor on an upward setpoint
        return target_velocity(st, ctx, self.v)

    def run(self) -> Velocity:
        st, ctx = self.st, self.ctx
        if st.rest_z_m is not None and not self.on_ground:
            st.rest_z_m = None  # it left the surface it had landed on
        if not st.armed:
            # motors off: a vehicle in the air falls (descends at full rate) until it hits the floor
            return _ZERO if self.on_ground else (0.0, 0.0, -ctx.vcfg.max_vz_m_s, 0.0)
        if not self.on_ground:
            st.flown = True
            st.landed_at_s = None
        takeoff = self.takeoff()
        if takeoff is not None:
            return takeoff
        behavior = st.mode.behavior
        if behavior is Behavior.LAND:
            return self.land()
        if behavior is Behavior.RTL:
            return self.rtl()
        if self.on_ground:
            preflight = ctx.cfg.preflight_disarm_s
            since = st.landed_at_s if st.flown and st.landed_at_s is not None else st.armed_at_s
            if st.flown and st.landed_at_s is None:
                st.landed_at_s = st.time_boot_s
            if preflight > 0 and st.time_boot_s - since >= preflight:
                disarm(
                    st,
                    "Disarming motors: not flown"
                    if ctx.flavor.name == "ardupilot"
                    else "Auto disarm: not taken off",
                    self.events,
                )
                return _ZERO
        if behavior is Behavior.OFFBOARD:
            return self.offboard()
        if self.on_ground:
            return _ZERO
        return hold_velocity(st, ctx, self.v)


def step_modes(st: FlightState, ctx: ModeContext, vehicle: VehicleState, dt_s: float) -> ModeStep:
    """One physics step of the mode machine (``st.time_boot_s`` is already the new time): the new
    state, the velocity command for the current mode (world ENU) and the events of the mode's own
    transitions. ``st`` is not changed."""
    work = _Step(st.copy(), ctx, vehicle, dt_s)
    velocity = work.run()
    return ModeStep(work.st, velocity, work.events)
