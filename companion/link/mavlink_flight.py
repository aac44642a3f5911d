"""Flight sequences over an :class:`~companion.link.mavlink.AutopilotLink`, per autopilot flavour.

Follows the autopilots' documented behaviour:

- ArduPilot Copter: switch to GUIDED, wait until the vehicle is ready (EKF_STATUS_REPORT shows
  attitude, horizontal velocity and a relative horizontal position - or, without EKF reports,
  LOCAL_POSITION_NED arriving - and a home position; a 3D GPS fix only when ``require_gps``; indoors
  without GPS the EKF origin can be set with SET_GPS_GLOBAL_ORIGIN), arm, MAV_CMD_NAV_TAKEOFF to the
  first altitude (param 7, metres above home), and only after the climb stream velocity setpoints
  (a velocity setpoint during the takeoff would end it). Landing: MAV_CMD_NAV_LAND.
- PX4: OFFBOARD is only accepted while setpoints arrive faster than 2 Hz, so stream (zero)
  velocity setpoints first for ``px4_prestream_s``, switch to OFFBOARD, arm, climb with a vz
  setpoint. Landing: mode AUTO.LAND.

Modes are set with MAV_CMD_DO_SET_MODE (base mode MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), which both
autopilots accept, and confirmed from the HEARTBEAT.
"""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.core.types import VelocityCommand
from companion.link.mavlink import AutopilotCommandError, AutopilotLink, AutopilotLinkError, StreamPolicy
from companion.link.mavlink_modes import (
    ARDUCOPTER_MODES,
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_MODES,
    Flavor,
    control_mode_name,
)
from companion.link.mavlink_state import LinkState

__all__ = ["FlightController"]

log = logging.getLogger(__name__)

_POSITION_FRESH_S = 1.0


class FlightController:
    """Takeoff, landing and mode handling for one connected :class:`AutopilotLink` (its clock and sleep)."""

    def __init__(self, link: AutopilotLink) -> None:
        self.link = link
        self.cfg = link.cfg
        self._clock = link.clock
        self._sleep = link.sleep

    # ----------------------------------------------------------------- modes

    def set_mode(self, name: str, timeout_s: float | None = None) -> None:
        """Switch the flight mode by name (``GUIDED``, ``LAND``, ``OFFBOARD``, ``AUTO.LAND``...).

        Raises :class:`AutopilotLinkError` when the autopilot refuses or the heartbeat does not
        show the mode within ``timeout_s`` (default: ``command_timeout_s * (retries + 1)``).
        """
        flag = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.link.flavor is Flavor.ARDUPILOT:
            if name not in ARDUCOPTER_MODES:
                raise AutopilotLinkError(f"unknown ArduCopter mode {name!r}")
            params: tuple[float, ...] = (flag, ARDUCOPTER_MODES[name])
        else:
            main, _, sub = name.partition(".")
            if main not in PX4_MAIN_MODES or (sub and sub not in PX4_AUTO_SUB_MODES):
                raise AutopilotLinkError(f"unknown PX4 mode {name!r}")
            params = (flag, PX4_MAIN_MODES[main], PX4_AUTO_SUB_MODES[sub] if sub else 0)
        wait_s = timeout_s or self.cfg.command_timeout_s * (self.cfg.command_retries + 1)
        self.link.require_accepted(mavlink2.MAV_CMD_DO_SET_MODE, params, f"set mode {name}")
        self.link.wait_until(lambda s: s.mode == name, wait_s, f"mode {name}")

    def in_control(self, st: LinkState | None = None) -> bool:
        """Whether the autopilot is in GUIDED (ArduPilot) / OFFBOARD (PX4)."""
        st = st or self.link.state()
        return st.mode == control_mode_name(self.link.flavor)

    # ----------------------------------------------------------------- readiness and arming

    def wait_ready(self) -> LinkState:
        """Wait until the vehicle can fly GUIDED/OFFBOARD: local position (EKF), home, GPS if needed."""
        deadline = self._clock() + self.cfg.ready_timeout_s
        origin_sent = False
        start = self._clock()
        for msg_id in (mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, mavlink2.MAVLINK_MSG_ID_HOME_POSITION):
            self.link.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, (msg_id,), wait_ack=False)
        while True:
            st = self.link.state()
            problems = self._not_ready(st)
            if not problems:
                return st
            # a vehicle with a GPS receiver sets its own origin once the GPS has a fix: give it longer
            has_gps = st.gps_fix_type >= mavlink2.GPS_FIX_TYPE_NO_FIX
            wait_s = self.cfg.origin_wait_gps_s if has_gps else self.cfg.origin_wait_s
            if (
                "home" in problems
                and not origin_sent
                and self.cfg.set_origin
                and not self.cfg.require_gps
                and self._clock() - start > wait_s
            ):
                # the vehicle's own origin / home did not come in time: set what is missing
                self._send_origin(with_origin=not st.origin_set)
                origin_sent = True
            if self._clock() > deadline:
                raise AutopilotLinkError(
                    f"vehicle not ready after {self.cfg.ready_timeout_s:.0f} s: {problems}"
                )
            self._sleep(0.05)

    def _not_ready(self, st: LinkState) -> str:
        problems = []
        if st.pose is None or st.position_age_s > _POSITION_FRESH_S:
            problems.append("no local position")
        if st.ekf_ok is False:
            problems.append("EKF local position not ok")
        if self.link.flavor is Flavor.ARDUPILOT and not st.home_set:
            problems.append("home")
        if self.cfg.require_gps and st.gps_fix_type < mavlink2.GPS_FIX_TYPE_3D_FIX:
            problems.append("no 3D GPS fix")
        return ", ".join(problems)

    def _send_origin(self, with_origin: bool) -> None:
        """Indoors: give the EKF an origin (SET_GPS_GLOBAL_ORIGIN, only ``with_origin``: the vehicle
        reported none) and set home at the vehicle."""
        if with_origin:
            log.info("no origin, no home: sending SET_GPS_GLOBAL_ORIGIN and DO_SET_HOME (current position)")
            target = self.link.state().system_id
            lat = int(self.cfg.origin_lat_deg * 1e7)
            lon = int(self.cfg.origin_lon_deg * 1e7)
            alt = int(self.cfg.origin_alt_m * 1000)
            self.link.send_message(lambda m: m.set_gps_global_origin_send(target, lat, lon, alt, 0))
        else:
            log.info("the vehicle has an origin but no home: sending DO_SET_HOME (current position)")
        self.link.command_long(mavlink2.MAV_CMD_DO_SET_HOME, (1.0,), wait_ack=False)
        self.link.command_long(
            mavlink2.MAV_CMD_REQUEST_MESSAGE, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), wait_ack=False
        )

    def arm(self) -> None:
        """Arm (MAV_CMD_COMPONENT_ARM_DISARM), retrying while pre-arm checks refuse, until armed."""
        deadline = self._clock() + self.cfg.ready_timeout_s
        while not self.link.state().armed:
            result = self.link.command_long(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
            try:
                self.link.wait_until(lambda s: s.armed, self.cfg.command_timeout_s, "armed")
                return
            except AutopilotLinkError:
                if self._clock() > deadline:
                    shown = "None" if result is None else str(int(result))
                    raise AutopilotCommandError(
                        result,
                        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                        "arming",
                        f"arming refused (last MAV_RESULT {shown}, {self.link.state().status_text!r})",
                    ) from None

    # ----------------------------------------------------------------- takeoff

    def takeoff(self, alt_m: float) -> LinkState:
        """Full per-flavour sequence up to hovering at ``alt_m`` (world ENU z, metres).

        Afterwards setpoints stream GUARDED: only while the mode stays GUIDED / OFFBOARD.
        """
        st = self.wait_ready()
        assert st.pose is not None
        climb_m = alt_m - st.pose.z_m
        if self.link.flavor is Flavor.ARDUPILOT:
            self._takeoff_ardupilot(max(climb_m, self.cfg.takeoff_tolerance_m))
        else:
            self._takeoff_px4()
        st = self._climb_to(alt_m)
        self.link.set_stream(StreamPolicy.GUARDED)
        self.link.hover()
        log.info("takeoff done at z=%.2f m in %s", st.pose.z_m if st.pose else float("nan"), st.mode)
        return st

    def _takeoff_ardupilot(self, climb_m: float) -> None:
        self.link.set_stream(StreamPolicy.OFF)
        self.set_mode("GUIDED")
        self.arm()
        self.link.require_accepted(
            mavlink2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, float("nan"), 0, 0, climb_m), "NAV_TAKEOFF"
        )

    def _takeoff_px4(self) -> None:
        self.link.set_stream(StreamPolicy.ALWAYS)
        self.link.hover()
        self._sleep(self.cfg.px4_prestream_s)
        self.set_mode("OFFBOARD")
        self.arm()
        self.link.set_velocity(VelocityCommand(vz_m_s=self.cfg.climb_speed_m_s))

    def _climb_to(self, alt_m: float) -> LinkState:
        """Wait for the climb to ``alt_m``; PX4 climbs on a vz setpoint, ArduPilot by NAV_TAKEOFF."""
        target = alt_m - self.cfg.takeoff_tolerance_m

        def reached(s: LinkState) -> bool:
            if not s.armed:
                raise AutopilotLinkError("vehicle disarmed during takeoff")
            return s.pose is not None and s.pose.z_m >= target

        return self.link.wait_until(reached, self.cfg.takeoff_timeout_s, f"takeoff to {alt_m:.2f} m")

    # ----------------------------------------------------------------- landing

    def land(self, wait: bool = True) -> LinkState:
        """Stop streaming and land in place (NAV_LAND / AUTO.LAND); wait until on the ground."""
        self.link.hover()
        self.link.set_stream(StreamPolicy.OFF)
        if self.link.flavor is Flavor.ARDUPILOT:
            self.link.require_accepted(mavlink2.MAV_CMD_NAV_LAND, (0, 0, 0, float("nan")), "NAV_LAND")
        else:
            self.set_mode("AUTO.LAND")
        if not wait:
            return self.link.state()
        return self.wait_landed()

    def wait_landed(self) -> LinkState:
        """Wait until EXTENDED_SYS_STATE says on the ground or the vehicle disarms."""
        return self.link.wait_until(
            lambda s: s.landed is True or not s.armed, self.cfg.land_timeout_s, "landing"
        )
