"""MAVLink autopilot emulation of one vehicle: ArduPilot-Copter or PX4 flavour.

An :class:`Autopilot` sits between MAVLink and a :class:`~sitl.world.vehicle.Multirotor`: incoming
messages go to :meth:`Autopilot.handle` (dispatched in :mod:`sitl.autopilot.messages` and
:mod:`sitl.autopilot.commands`, which see it as :class:`~sitl.autopilot.view.AutopilotView`), :meth:`Autopilot.update` runs the flight modes once per physics step and
commands the vehicle's world-ENU velocity, and :meth:`Autopilot.telemetry` emits the scheduled
streams. The outgoing side is an injected :class:`Outbox` (encoder + send), so tests can drive an
autopilot without sockets. Times: ``now_s`` is simulated seconds since boot.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot import modes
from sitl.autopilot import telemetry as ap_telemetry
from sitl.autopilot.avoidance import Proximity, ardupilot_limit, px4_limit
from sitl.autopilot.control import Fence, Target
from sitl.autopilot.effects import (
    Count,
    Effect,
    Send,
    SendBuilt,
    SetGimbalPitch,
    SetHome,
    SetProximity,
    SetSpeedLimit,
    SetStreamInterval,
    Status,
)
from sitl.autopilot.flavor import Behavior, Flavor, ModeSpec
from sitl.autopilot.frames import GeoOrigin
from sitl.autopilot.messages import dispatch
from sitl.autopilot.modes import FlightState, ModeChanged, ModeContext, StatusText
from sitl.autopilot.params import ParamStore, default_params
from sitl.autopilot.signing import VehicleSigning
from sitl.autopilot.streams import StreamScheduler
from sitl.autopilot.view import Outbox, VehicleLike
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.world.vehicle import VehicleState

__all__ = ["Autopilot", "Outbox", "VehicleLike"]

logger = logging.getLogger(__name__)
M = mavlink

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: force


_DEFAULT_STREAMS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 0.5,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 0.2,
    M.MAVLINK_MSG_ID_HOME_POSITION: 2.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 0.25,
}


class _InFlightState:
    """An :class:`Autopilot` attribute kept in its :class:`~sitl.autopilot.modes.FlightState` (``ap.flight``)."""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, obj: Any, objtype: type | None = None) -> Any:
        return self if obj is None else getattr(obj.flight, self.name)

    def __set__(self, obj: Any, value: Any) -> None:
        setattr(obj.flight, self.name, value)


class Autopilot:
    """One emulated autopilot (system id ``sysid``, component 1) flying ``vehicle``.

    ``fence_min_m`` / ``fence_max_m``: horizontal extent of the scene (x, y) in world ENU; the fence
    grows it by the configured margin and caps the height at ``max_alt_m`` above the floor.
    ``signing``: the link's MAVLink signing state that SETUP_SIGNING changes (None: SETUP_SIGNING
    is ignored, as by an autopilot built without signing).

    The flight state the mode machine changes is one :class:`~sitl.autopilot.modes.FlightState`
    (``flight``); its fields read and write as attributes of the autopilot (``ap.armed``, ``ap.mode``...).
    """

    time_boot_s = _InFlightState()
    armed = _InFlightState()
    mode = _InFlightState()
    home_m = _InFlightState()
    hold_m = _InFlightState()
    target = _InFlightState()
    last_setpoint_s = _InFlightState()
    takeoff_goal_z_m = _InFlightState()
    rtl_phase = _InFlightState()
    flown = _InFlightState()
    armed_at_s = _InFlightState()
    landed_at_s = _InFlightState()
    rest_z_m = _InFlightState()
    land_still_s = _InFlightState()
    speed_limit_m_s = _InFlightState()

    def __init__(
        self,
        sysid: int,
        flavor: Flavor,
        vehicle: VehicleLike,
        outbox: Outbox,
        cfg: AutopilotConfig,
        vehicle_cfg: VehicleConfig,
        camera_cfg: CameraConfig,
        fence_min_xy_m: tuple[float, float],
        fence_max_xy_m: tuple[float, float],
        floor_z_m: float = 0.0,
        signing: VehicleSigning | None = None,
    ) -> None:
        self.sysid = sysid
        self.signing = signing
        self.flavor = flavor
        self.vehicle = vehicle
        self.out = outbox
        self.cfg = cfg
        self.vcfg = vehicle_cfg
        self.ccfg = camera_cfg
        self.params = ParamStore(default_params(flavor, sysid, cfg, vehicle_cfg), flavor.int_params_bytewise)
        self.geo = GeoOrigin(cfg.origin_lat_deg, cfg.origin_lon_deg, cfg.origin_alt_m)
        self.streams = StreamScheduler(
            {**_DEFAULT_STREAMS, **{mid: 1.0 / cfg.telemetry_rate_hz for mid in self._fast_streams()}}
        )
        m = cfg.geofence_margin_m
        self.fence = Fence(
            np.array([fence_min_xy_m[0] - m, fence_min_xy_m[1] - m, floor_z_m - 1.0]),
            np.array([fence_max_xy_m[0] + m, fence_max_xy_m[1] + m, floor_z_m + cfg.max_alt_m]),
            cfg.pos_gain_1_s,
        )
        self.flight = FlightState(
            mode=flavor.mode(flavor.boot_mode),
            home_m=self._pos().copy(),
            hold_m=self._pos().copy(),
            speed_limit_m_s=vehicle_cfg.max_speed_m_s,
        )
        self.ctx = ModeContext(flavor, cfg, vehicle_cfg, float(self.fence.max_m[2]), self.param)
        self.flight_s = 0.0
        self.counters: dict[str, int] = {"bad_setpoint": 0, "ignored_setpoint": 0, "fence": 0}
        self.setpoint_count = 0  # setpoints taken (lockstep gating)
        self.setpoints_since_arm = 0
        self._fence_text_s = -math.inf
        self._tilt_rad = (0.0, 0.0)
        self._last_vel: tuple[float, float] | None = None
        self.proximity: Proximity | None = None  # latest OBSTACLE_DISTANCE

    @staticmethod
    def _fast_streams() -> tuple[int, ...]:
        return (
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            M.MAVLINK_MSG_ID_ATTITUDE,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
        )

    # ----------------------------------------------------------------- state views
    @property
    def mav(self) -> mavlink.MAVLink:
        """The encoder of this vehicle's link (system id, component 1)."""
        return self.out.mav

    @property
    def state(self) -> VehicleState:
        """The vehicle's state (world ENU)."""
        return self.vehicle.state

    def _pos(self) -> np.ndarray:
        s = self.vehicle.state
        return np.array([s.x_m, s.y_m, s.z_m], dtype=float)

    @property
    def roll_pitch_rad(self) -> tuple[float, float]:
        """Roll and pitch (FRD, rad) a multirotor would need for its horizontal acceleration.

        The vehicle model is kinematic; the tilt is derived from the velocity change of the last
        step (nose down to accelerate forward, right side down to accelerate right).
        """
        return self._tilt_rad

    @property
    def position_ok(self) -> bool:
        """The position estimate is valid (after the EKF start-up time)."""
        return self.time_boot_s >= self.cfg.ekf_init_s

    @property
    def battery_remaining_frac(self) -> float:
        """Battery left, 0..1, from flight time over the configured endurance."""
        return max(0.0, 1.0 - self.flight_s / self.cfg.battery_capacity_s)

    @property
    def battery_remaining_pct(self) -> int:
        """Battery left, percent."""
        return int(round(100 * self.battery_remaining_frac))

    @property
    def battery_voltage_mv(self) -> int:
        """4S pack voltage, 16.8 V full to 13.2 V empty."""
        return int(13200 + 3600 * self.battery_remaining_frac)

    @property
    def battery_time_left_s(self) -> float:
        """Remaining hover time, s."""
        return self.battery_remaining_frac * self.cfg.battery_capacity_s

    @property
    def armable(self) -> bool:
        """Pre-arm checks pass (position estimate, battery, mode)."""
        return self.position_ok and self.battery_remaining_frac > 0.07 and self.mode.armable

    @property
    def on_ground(self) -> bool:
        """Touching the floor or resting where the land detector found it (:func:`~sitl.autopilot.modes.on_ground`)."""
        return modes.on_ground(self.flight, self.vehicle.state)

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.on_ground and self.takeoff_goal_z_m is None:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.takeoff_goal_z_m is not None:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.mode.behavior is Behavior.LAND or (
            self.mode.behavior is Behavior.RTL and self.rtl_phase == "land"
        ):
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def param(self, name: str) -> float:
        """Current value of one of this flavour's parameters."""
        return self.params.get(name)

    # ----------------------------------------------------------------- output helpers
    def statustext(self, severity: int, text: str) -> None:
        """Send a STATUSTEXT (truncated to 50 characters) and log it."""
        logger.info("vehicle %d: %s", self.sysid, text)
        self.out.send(self.mav.statustext_encode(severity, text[:50].encode(), 0, 0))

    def send_built(self, msg_id: int) -> bool:
        """Send one message by id now; False if the emulation cannot build it."""
        msg = ap_telemetry.build(self, msg_id)
        if msg is None:
            return False
        self.out.send(msg)
        return True

    def telemetry(self, wall_s: float) -> None:
        """Send every stream that is due at wall-clock time ``wall_s``."""
        for mid in self.streams.due(wall_s):
            if mid == M.MAVLINK_MSG_ID_EKF_STATUS_REPORT and self.flavor.name != "ardupilot":
                continue
            self.send_built(mid)

    def apply(self, effects: list[Effect]) -> None:
        """Carry out a handler's effects (:mod:`sitl.autopilot.effects`), in order."""
        for fx in effects:
            if isinstance(fx, Send):
                self.out.send(fx.msg)
            elif isinstance(fx, SendBuilt):
                self.send_built(fx.msg_id)
            elif isinstance(fx, Status):
                self.statustext(fx.severity, fx.text)
            elif isinstance(fx, Count):
                self.counters[fx.name] = self.counters.get(fx.name, 0) + 1
            elif isinstance(fx, SetHome):
                self.home_m = fx.home_m
            elif isinstance(fx, SetSpeedLimit):
                self.speed_limit_m_s = fx.speed_m_s
            elif isinstance(fx, SetStreamInterval):
                self.streams.set_interval(fx.msg_id, fx.interval_s)
            elif isinstance(fx, SetProximity):
                assert isinstance(fx.proximity, Proximity)
                self.proximity = fx.proximity
            elif isinstance(fx, SetGimbalPitch):
                self.vehicle.set_gimbal_pitch(fx.pitch_rad)

    def handle(self, msg: mavlink.MAVLink_message) -> None:
        """Process one incoming message (anything malformed is dropped inside)."""
        dispatch(self, msg)

    # ----------------------------------------------------------------- modes and arming
    def set_mode(self, spec: ModeSpec, reason: str = "") -> tuple[bool, str]:
        """Switch flight mode; returns (accepted, refusal text)."""
        events: list[modes.Event] = []
        result = modes.enter_mode(self.flight, self.ctx, self.vehicle.state, spec, reason, events)
        self._emit(events)
        return result

    def _emit(self, events: list[modes.Event]) -> None:
        """Turn the mode machine's events into output, in order."""
        for ev in events:
            if isinstance(ev, StatusText):
                self.statustext(ev.severity, ev.text)
            elif isinstance(ev, ModeChanged):
                logger.info("vehicle %d: mode %s -> %s %s", self.sysid, ev.prev, ev.new, ev.reason)

    def arm(self, arm: bool, force: bool) -> tuple[int, str]:
        """Arm or disarm; returns (MAV_RESULT, STATUSTEXT reason when refused)."""
        ap = self.flavor.name == "ardupilot"
        if arm:
            if self.armed:
                return M.MAV_RESULT_ACCEPTED, ""
            if not force:
                if not self.position_ok:
                    return M.MAV_RESULT_FAILED, (
                        "PreArm: EKF3 waiting for position" if ap else "Preflight Fail: ekf2 missing data"
                    )
                if not self.mode.armable:
                    return M.MAV_RESULT_FAILED, (
                        "Arm: Mode not armable" if ap else f"Arming denied: not in {self.mode.name} mode"
                    )
                if self.battery_remaining_frac <= 0.07:
                    return (
                        M.MAV_RESULT_FAILED,
                        "PreArm: Battery below minimum" if ap else "Preflight Fail: low battery",
                    )
            self.armed = True
            self.armed_at_s = self.time_boot_s
            self.setpoints_since_arm = 0
            self.flown = not self.on_ground
            self.landed_at_s = None
            self.hold_m = self._pos().copy()
            if self.on_ground:
                self.home_m = self._pos().copy()
            self.statustext(M.MAV_SEVERITY_INFO, "Arming motors" if ap else "Armed by external command")
            return M.MAV_RESULT_ACCEPTED, ""
        if not self.armed:
            return M.MAV_RESULT_ACCEPTED, ""
        if not self.on_ground and not force:
            return M.MAV_RESULT_FAILED, "Disarm: vehicle not landed" if ap else "Disarming denied: not landed"
        self.disarm("Disarming motors" if ap else "Disarmed by external command")
        return M.MAV_RESULT_ACCEPTED, ""

    def disarm(self, text: str) -> None:
        """Disarm now (no checks) and say why."""
        events: list[modes.Event] = []
        modes.disarm(self.flight, text, events)
        self._emit(events)

    def _start_takeoff(self, alt_m: float) -> None:
        events: list[modes.Event] = []
        modes.start_takeoff(self.flight, self.ctx, self.vehicle.state, alt_m, events)
        self._emit(events)

    def takeoff(self, alt_m: float) -> tuple[int, str]:
        """NAV_TAKEOFF to ``alt_m`` above home; the flavour's preconditions apply."""
        ap = self.flavor.name == "ardupilot"
        if not self.armed:
            return (M.MAV_RESULT_FAILED if ap else M.MAV_RESULT_DENIED), "Takeoff: not armed"
        if ap and self.mode.name != "GUIDED":
            return M.MAV_RESULT_FAILED, "Takeoff: mode must be GUIDED"
        if not self.on_ground:
            return M.MAV_RESULT_FAILED, "Takeoff: already flying"
        if not (math.isfinite(alt_m) and 0.0 < alt_m < 1000.0):
            return M.MAV_RESULT_DENIED, "Takeoff: bad altitude"
        if not ap:
            self.mode = self.flavor.mode(self.flavor.takeoff_mode or self.flavor.hold_mode)
        self._start_takeoff(alt_m)
        return M.MAV_RESULT_ACCEPTED, ""

    # ----------------------------------------------------------------- setpoints
    def accept_setpoint(self, target: Target) -> None:
        """Store a setpoint: followed in GUIDED/OFFBOARD; PX4 also tracks the stream outside OFFBOARD."""
        clamped_pos = list(target.pos_m)
        if target.has_position:
            full = np.array(
                [p if p is not None else q for p, q in zip(target.pos_m, self._pos(), strict=True)]
            )
            q, hit = self.fence.clamp(full)
            if hit:
                clamped_pos = [float(q[k]) if target.pos_m[k] is not None else None for k in range(3)]
                self._fence_breach("target outside fence, clamped")
        target = Target(
            tuple(clamped_pos), target.vel_m_s, target.yaw_rad, target.yaw_rate_rad_s, target.received_s
        )  # type: ignore[arg-type]
        if (
            self.mode.behavior is Behavior.OFFBOARD
            and self.takeoff_goal_z_m is not None
            and not self.on_ground
        ):
            self.takeoff_goal_z_m = None  # ArduPilot GUIDED: a new target ends the takeoff submode
            self.hold_m = self._pos().copy()
        if self.mode.behavior is Behavior.OFFBOARD or self.flavor.offboard_needs_stream:
            self.last_setpoint_s = self.time_boot_s
            self.target = target
            self.setpoint_count += 1
            self.setpoints_since_arm += 1
        else:
            self.counters["ignored_setpoint"] += 1

    def _fence_breach(self, what: str) -> None:
        self.counters["fence"] += 1
        if self.time_boot_s - self._fence_text_s > 2.0:
            self._fence_text_s = self.time_boot_s
            self.statustext(M.MAV_SEVERITY_WARNING, f"Fence: {what}")

    # ----------------------------------------------------------------- control loop
    def update(self, dt_s: float) -> None:
        """Advance the autopilot by ``dt_s`` simulated seconds and command the vehicle."""
        self.time_boot_s += dt_s
        if self.armed:
            self.flight_s += dt_s
        self._update_tilt(dt_s)
        step = modes.step_modes(self.flight, self.ctx, self.vehicle.state, dt_s)
        self.flight = step.state
        self._emit(step.events)
        v = step.velocity
        cmd = np.array(v[:3], dtype=float)
        cmd[0], cmd[1] = self._avoid(float(cmd[0]), float(cmd[1]))
        if self.armed:
            cmd, hit = self.fence.limit(self._pos(), cmd)
            if hit:
                self._fence_breach("limit reached")
        self.vehicle.command(float(cmd[0]), float(cmd[1]), float(cmd[2]), float(v[3]))

    def _avoid(self, vx_m_s: float, vy_m_s: float) -> tuple[float, float]:
        """Obstacle avoidance (:mod:`sitl.autopilot.avoidance`) on GUIDED velocity control (ArduPilot);
        on PX4 OFFBOARD only with ``px4_cp_offboard`` (PX4 documents Collision Prevention for Position
        mode, which the emulation, having no sticks, does not fly)."""
        t = self.target
        if (
            not self.armed
            or self.mode.behavior is not Behavior.OFFBOARD
            or self.takeoff_goal_z_m is not None
            or t is None
            or t.pos_m[0] is not None
            or t.pos_m[1] is not None
            or t.vel_m_s[0] is None
        ):
            return vx_m_s, vy_m_s
        yaw, now, p = self.vehicle.state.yaw_rad, self.time_boot_s, self.param
        if self.flavor.name == "px4":
            if not self.cfg.px4_cp_offboard:  # as documented: Collision Prevention is a Position-mode feature
                return vx_m_s, vy_m_s
            v, hit = px4_limit(
                (vx_m_s, vy_m_s), yaw, self.proximity, now, p("CP_DIST"), p("CP_DELAY"),
                p("MPC_ACC_HOR"), p("CP_GO_NO_DATA") == 1, self.cfg.pos_gain_1_s,
            )  # fmt: skip
        elif int(p("PRX1_TYPE")) == 2 and int(p("AVOID_ENABLE")) & 2:
            v, hit = ardupilot_limit(
                (vx_m_s, vy_m_s), yaw, self.proximity, now, p("AVOID_MARGIN"), p("AVOID_ACCEL_MAX"),
                int(p("AVOID_BEHAVE")) == 1, self.cfg.pos_gain_1_s,
            )  # fmt: skip
        else:
            return vx_m_s, vy_m_s
        if hit:
            self.counters["avoid_limited"] = self.counters.get("avoid_limited", 0) + 1
        return v

    def _update_tilt(self, dt_s: float) -> None:
        s = self.vehicle.state
        v = (s.vx_m_s, s.vy_m_s)
        if self._last_vel is not None and dt_s > 0:
            ax, ay = (v[0] - self._last_vel[0]) / dt_s, (v[1] - self._last_vel[1]) / dt_s
            c, sn = math.cos(s.yaw_rad), math.sin(s.yaw_rad)
            a_fwd, a_right = ax * c + ay * sn, ax * sn - ay * c
            g = 9.80665
            self._tilt_rad = (math.atan2(a_right, g), -math.atan2(a_fwd, g))
        self._last_vel = v

    def hold_command(self) -> tuple[float, float, float, float]:
        """Velocity that holds :attr:`hold_m` (position hold)."""
        return modes.hold_velocity(self.flight, self.ctx, self.vehicle.state)

    def target_command(self) -> tuple[float, float, float, float]:
        """Velocity that follows :attr:`target` (or holds when there is none)."""
        return modes.target_velocity(self.flight, self.ctx, self.vehicle.state)
