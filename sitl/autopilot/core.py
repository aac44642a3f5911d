"""MAVLink autopilot emulation of one vehicle: ArduPilot-Copter or PX4 flavour.

An :class:`Autopilot` sits between MAVLink and a :class:`~sitl.vehicle.Multirotor`: incoming
messages go to :meth:`Autopilot.handle` (dispatched in :mod:`sitl.autopilot.messages` and
:mod:`sitl.autopilot.commands`, which see it as :class:`~sitl.autopilot.view.AutopilotView`), :meth:`Autopilot.update` runs the flight modes once per physics step and
commands the vehicle's world-ENU velocity, and :meth:`Autopilot.telemetry` emits the scheduled
streams. The outgoing side is an injected :class:`Outbox` (encoder + send), so tests can drive an
autopilot without sockets. Times: ``now_s`` is simulated seconds since boot.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot import telemetry as ap_telemetry
from sitl.autopilot.control import Fence, Target, track, track_point
from sitl.autopilot.flavor import Behavior, Flavor, ModeSpec
from sitl.autopilot.frames import GeoOrigin
from sitl.autopilot.messages import dispatch
from sitl.autopilot.modes import step_modes
from sitl.autopilot.params import ParamStore, default_params
from sitl.autopilot.signing import VehicleSigning
from sitl.autopilot.streams import StreamScheduler
from sitl.autopilot.view import Outbox, VehicleLike
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.vehicle import VehicleState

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


class Autopilot:
    """One emulated autopilot (system id ``sysid``, component 1) flying ``vehicle``.

    ``fence_min_m`` / ``fence_max_m``: horizontal extent of the scene (x, y) in world ENU; the fence
    grows it by the configured margin and caps the height at ``max_alt_m`` above the floor.
    ``signing``: the link's MAVLink signing state that SETUP_SIGNING changes (None: SETUP_SIGNING
    is ignored, as by an autopilot built without signing).
    """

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
        self.time_boot_s = 0.0
        self.armed = False
        self.mode: ModeSpec = flavor.mode(flavor.boot_mode)
        self.home_m = self._pos().copy()
        self.hold_m = self._pos().copy()
        self.target: Target | None = None
        self.last_setpoint_s = -math.inf
        self.takeoff_goal_z_m: float | None = None
        self.rtl_phase = "climb"
        self.flown = False  # left the ground since arming
        self.armed_at_s = 0.0
        self.landed_at_s: float | None = None
        self.rest_z_m: float | None = None  # height the land detector found the vehicle resting at
        self.land_still_s = 0.0  # how long a descent has not descended (land detector)
        self.flight_s = 0.0
        self.speed_limit_m_s = vehicle_cfg.max_speed_m_s
        self.counters: dict[str, int] = {"bad_setpoint": 0, "ignored_setpoint": 0, "fence": 0}
        self.setpoint_count = 0  # setpoints taken (lockstep gating)
        self.setpoints_since_arm = 0
        self._fence_text_s = -math.inf
        self._tilt_rad = (0.0, 0.0)
        self._last_vel: tuple[float, float] | None = None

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
        """Touching the floor (the vehicle model's flag or within 3 cm of home height), or resting
        where the land detector found it (a descent that stopped on furniture)."""
        s = self.vehicle.state
        if bool(getattr(s, "landed", False)) or s.z_m <= float(self.home_m[2]) + 0.03:
            return True
        return self.rest_z_m is not None and abs(s.z_m - self.rest_z_m) <= 0.03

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

    def handle(self, msg: mavlink.MAVLink_message) -> None:
        """Process one incoming message (anything malformed is dropped inside)."""
        dispatch(self, msg)

    # ----------------------------------------------------------------- modes and arming
    def set_mode(self, spec: ModeSpec, reason: str = "") -> tuple[bool, str]:
        """Switch flight mode; returns (accepted, refusal text)."""
        if spec.name == self.flavor.offboard_mode and self.flavor.offboard_needs_stream:
            fresh = self.time_boot_s - self.last_setpoint_s <= self.param("COM_OF_LOSS_T")
            if not fresh:
                return False, "Switching to Offboard is currently not available"
        if spec.behavior is Behavior.TAKEOFF and not self.armed:
            return False, "Takeoff denied: disarmed"
        prev = self.mode
        self.mode = spec
        self.hold_m = self._pos().copy()
        self.land_still_s = 0.0
        if spec.behavior is Behavior.RTL:
            self.rtl_phase = "climb"
        if spec.behavior is Behavior.TAKEOFF:
            self._start_takeoff(self.param("MIS_TAKEOFF_ALT"))
        elif prev.name != spec.name:
            self.takeoff_goal_z_m = None  # leaving the mode ends a takeoff in progress
        if spec.behavior is Behavior.OFFBOARD and self.flavor.name == "ardupilot":
            self.target = None  # GUIDED starts by holding where it is
        if prev.name != spec.name:
            logger.info("vehicle %d: mode %s -> %s %s", self.sysid, prev.name, spec.name, reason)
        return True, ""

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
        self.armed = False
        self.takeoff_goal_z_m = None
        self.statustext(M.MAV_SEVERITY_INFO, text)

    def _start_takeoff(self, alt_m: float) -> None:
        goal = float(self.home_m[2]) + alt_m
        ceiling = float(self.fence.max_m[2])
        if goal > ceiling:
            self.statustext(M.MAV_SEVERITY_WARNING, f"Takeoff altitude limited to fence {ceiling:.1f} m")
            goal = ceiling
        self.takeoff_goal_z_m = goal
        self.hold_m = self._pos().copy()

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
        v = step_modes(self, dt_s)
        cmd = np.array(v[:3], dtype=float)
        if self.armed:
            cmd, hit = self.fence.limit(self._pos(), cmd)
            if hit:
                self._fence_breach("limit reached")
        self.vehicle.command(float(cmd[0]), float(cmd[1]), float(cmd[2]), float(v[3]))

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
        vx, vy, vz = track_point(
            self.hold_m, self._pos(), self.speed_limit_m_s, self.vcfg.max_vz_m_s, self.cfg.pos_gain_1_s
        )
        return vx, vy, vz, 0.0

    def target_command(self) -> tuple[float, float, float, float]:
        """Velocity that follows :attr:`target` (or holds when there is none)."""
        if self.target is None:
            return self.hold_command()
        return track(
            self.target,
            self._pos(),
            self.state.yaw_rad,
            self.hold_m,
            self.cfg.pos_gain_1_s,
            self.cfg.yaw_gain_1_s,
        )
