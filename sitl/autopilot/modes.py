"""Flight-mode behaviours of the emulated autopilot, run once per physics step.

:func:`step_modes` returns the world-ENU velocity command for the current mode and handles the
transitions a real autopilot makes by itself: takeoff done -> hold (PX4) or stay in GUIDED
(ArduPilot); RTL climb -> return -> land; touchdown -> disarm; armed on the ground too long ->
disarm; setpoint loss in GUIDED (velocity target stops after GUID_TIMEOUT) or OFFBOARD (failsafe
after COM_OF_LOSS_T to the mode COM_OBL_RC_ACT names). Touchdown is decided as both autopilots'
land detectors do, not by height: a descent whose climb rate stays within
``land_detect_vz_m_s`` for ``land_detect_s`` has landed - on the floor or on furniture.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.control import track_point
from sitl.autopilot.flavor import Behavior
from sitl.autopilot.view import AutopilotView

__all__ = ["step_modes"]

M = mavlink
_ZERO = (0.0, 0.0, 0.0, 0.0)
# PX4 COM_OBL_RC_ACT -> failsafe mode (no RC fitted: the manual choices fall back to hold)
_PX4_OBL_ACTION = {0: "POSCTL", 1: "POSCTL", 2: "POSCTL", 3: "AUTO_RTL", 4: "AUTO_LAND", 5: "AUTO_LOITER"}


def _pos(ap: AutopilotView) -> np.ndarray:
    s = ap.state
    return np.array([s.x_m, s.y_m, s.z_m], dtype=float)


def _takeoff(ap: AutopilotView) -> tuple[float, float, float, float] | None:
    goal_z = ap.takeoff_goal_z_m
    if goal_z is None:
        return None
    p = _pos(ap)
    if abs(goal_z - p[2]) <= ap.cfg.arrive_radius_m:
        ap.takeoff_goal_z_m = None
        ap.hold_m = np.array([ap.hold_m[0], ap.hold_m[1], goal_z])
        if ap.flavor.takeoff_mode is not None and ap.mode.behavior is Behavior.TAKEOFF:
            ap.set_mode(ap.flavor.mode(ap.flavor.hold_mode), "(takeoff complete)")
        return None
    goal = np.array([ap.hold_m[0], ap.hold_m[1], goal_z])
    vx, vy, vz = track_point(goal, p, ap.speed_limit_m_s, ap.vcfg.max_vz_m_s, ap.cfg.pos_gain_1_s)
    # climb at full rate until close: a takeoff does not creep up exponentially
    vz = math.copysign(min(ap.vcfg.max_vz_m_s, max(abs(vz), 0.3)), vz)
    return vx, vy, vz, 0.0


def _land(ap: AutopilotView, dt_s: float) -> tuple[float, float, float, float]:
    p = _pos(ap)
    goal = np.array([ap.hold_m[0], ap.hold_m[1], p[2]])
    vx, vy, _ = track_point(goal, p, ap.speed_limit_m_s, ap.vcfg.max_vz_m_s, ap.cfg.pos_gain_1_s)
    if not ap.on_ground:
        # land detector: commanded down, yet the climb rate stays ~0 (something is underneath)
        still = abs(ap.state.vz_m_s) <= ap.cfg.land_detect_vz_m_s
        ap.land_still_s = ap.land_still_s + dt_s if still else 0.0
        if ap.land_still_s >= ap.cfg.land_detect_s:
            ap.rest_z_m = float(p[2])
    if ap.on_ground:
        ap.land_still_s = 0.0
        _touchdown(ap)
        return 0.0, 0.0, -0.1, 0.0
    return vx, vy, -ap.cfg.land_speed_m_s, 0.0


def _touchdown(ap: AutopilotView) -> None:
    if ap.landed_at_s is None:
        ap.landed_at_s = ap.time_boot_s
        ap.statustext(M.MAV_SEVERITY_INFO, "Landed")
    if ap.armed and ap.time_boot_s - ap.landed_at_s >= ap.cfg.land_disarm_s:
        ap.disarm("Disarming motors" if ap.flavor.name == "ardupilot" else "Disarmed by landing")


def _rtl(ap: AutopilotView, dt_s: float) -> tuple[float, float, float, float]:
    p = _pos(ap)
    rtl_alt = ap.param("RTL_ALT") / 100.0 if ap.flavor.name == "ardupilot" else ap.param("RTL_RETURN_ALT")
    cruise_z = min(max(float(ap.home_m[2]) + rtl_alt, p[2]), float(ap.fence.max_m[2]))
    if ap.rtl_phase == "climb":
        if ap.on_ground and not ap.armed:
            ap.rtl_phase = "land"
        elif p[2] >= cruise_z - ap.cfg.arrive_radius_m:
            ap.rtl_phase = "return"
            ap.hold_m = np.array([ap.home_m[0], ap.home_m[1], p[2]])
        else:
            return 0.0, 0.0, ap.vcfg.max_vz_m_s, 0.0
    if ap.rtl_phase == "return":
        goal = ap.hold_m
        if math.hypot(goal[0] - p[0], goal[1] - p[1]) <= ap.cfg.arrive_radius_m:
            ap.rtl_phase = "land"
        else:
            vx, vy, vz = track_point(goal, p, ap.speed_limit_m_s, ap.vcfg.max_vz_m_s, ap.cfg.pos_gain_1_s)
            return vx, vy, vz, 0.0
    return _land(ap, dt_s)


def _offboard(ap: AutopilotView) -> tuple[float, float, float, float]:
    now = ap.time_boot_s
    if ap.flavor.offboard_needs_stream:
        if now - ap.last_setpoint_s > ap.param("COM_OF_LOSS_T"):
            action = int(ap.param("COM_OBL_RC_ACT"))
            name = _PX4_OBL_ACTION.get(action, "AUTO_LOITER")
            ap.statustext(M.MAV_SEVERITY_CRITICAL, "Failsafe activated: offboard signal lost")
            ap.set_mode(ap.flavor.mode(name), "(offboard loss)")
            return ap.hold_command()
    elif ap.target is not None and ap.target.has_velocity_only:
        if now - ap.target.received_s > ap.param("GUID_TIMEOUT"):
            ap.target = ap.target.without_velocity(tuple(_pos(ap)))  # type: ignore[arg-type]
            ap.hold_m = _pos(ap)
    if ap.on_ground and ap.takeoff_goal_z_m is None:
        if ap.flavor.name == "ardupilot" or not ap.armed:
            return _ZERO  # ArduPilot GUIDED needs NAV_TAKEOFF to leave the ground
        cmd = ap.target_command()
        return cmd if cmd[2] > 0.05 else _ZERO  # PX4 offboard: climbs off the floor on an upward setpoint
    return ap.target_command()


def step_modes(ap: AutopilotView, dt_s: float) -> tuple[float, float, float, float]:
    """Velocity command for this step (world ENU) and the mode's own transitions."""
    if ap.rest_z_m is not None and not ap.on_ground:
        ap.rest_z_m = None  # it left the surface it had landed on
    if not ap.armed:
        # motors off: a vehicle in the air falls (descends at full rate) until it hits the floor
        return _ZERO if ap.on_ground else (0.0, 0.0, -ap.vcfg.max_vz_m_s, 0.0)
    if not ap.on_ground:
        ap.flown = True
        ap.landed_at_s = None
    takeoff = _takeoff(ap)
    if takeoff is not None:
        return takeoff
    behavior = ap.mode.behavior
    if behavior is Behavior.LAND:
        return _land(ap, dt_s)
    if behavior is Behavior.RTL:
        return _rtl(ap, dt_s)
    if ap.on_ground:
        preflight = ap.cfg.preflight_disarm_s
        since = ap.landed_at_s if ap.flown and ap.landed_at_s is not None else ap.armed_at_s
        if ap.flown and ap.landed_at_s is None:
            ap.landed_at_s = ap.time_boot_s
        if preflight > 0 and ap.time_boot_s - since >= preflight:
            ap.disarm(
                "Disarming motors: not flown"
                if ap.flavor.name == "ardupilot"
                else "Auto disarm: not taken off"
            )
            return _ZERO
    if behavior is Behavior.OFFBOARD:
        return _offboard(ap)
    if ap.on_ground:
        return _ZERO
    return ap.hold_command()
