"""Autopilot flavours, flight-mode tables and NED <-> ENU conversion for the MAVLink link.

ArduCopter reports its flight mode as a plain number in HEARTBEAT.custom_mode (GUIDED = 4,
LAND = 9, ...). PX4 packs a main mode and a sub mode into custom_mode as
``main << 16 | sub << 24`` (OFFBOARD = main 6; AUTO.LAND = main 4, sub 6). Only this module and
:mod:`companion.link.mavlink` know about NED: everything they hand out is ENU (x east, y north,
z up, yaw counter-clockwise from east) as the rest of the code base uses.
"""

from __future__ import annotations

import enum
import math

from companion.core.types import wrap_angle

__all__ = [
    "ARDUCOPTER_MODES",
    "PX4_MAIN_MODES",
    "Flavor",
    "control_mode_name",
    "enu_to_ned_velocity",
    "mode_name",
    "ned_to_enu_position",
    "ned_to_enu_yaw",
    "px4_custom_mode",
]


class Flavor(enum.Enum):
    """Which autopilot firmware is on the other end (from HEARTBEAT.autopilot)."""

    ARDUPILOT = "ardupilot"
    PX4 = "px4"


# ArduCopter flight modes (HEARTBEAT.custom_mode), the ones the companion names or reports.
ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ACRO": 1,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "CIRCLE": 7,
    "LAND": 9,
    "DRIFT": 11,
    "SPORT": 13,
    "FLIP": 14,
    "AUTOTUNE": 15,
    "POSHOLD": 16,
    "BRAKE": 17,
    "THROW": 18,
    "AVOID_ADSB": 19,
    "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
}
_ARDU_BY_NUMBER = {v: k for k, v in ARDUCOPTER_MODES.items()}

# PX4 main modes and AUTO sub modes (px4_custom_mode.h).
PX4_MAIN_MODES: dict[str, int] = {
    "MANUAL": 1,
    "ALTCTL": 2,
    "POSCTL": 3,
    "AUTO": 4,
    "ACRO": 5,
    "OFFBOARD": 6,
    "STABILIZED": 7,
    "RATTITUDE": 8,
}
_PX4_MAIN_BY_NUMBER = {v: k for k, v in PX4_MAIN_MODES.items()}
PX4_AUTO_SUB_MODES: dict[str, int] = {
    "READY": 1,
    "TAKEOFF": 2,
    "LOITER": 3,
    "MISSION": 4,
    "RTL": 5,
    "LAND": 6,
    "FOLLOW_TARGET": 8,
    "PRECLAND": 9,
}
_PX4_SUB_BY_NUMBER = {v: k for k, v in PX4_AUTO_SUB_MODES.items()}


def px4_custom_mode(main: str, sub: str | None = None) -> int:
    """PX4 HEARTBEAT.custom_mode for a main mode (and AUTO sub mode), e.g. ``("AUTO", "LAND")``."""
    value = PX4_MAIN_MODES[main] << 16
    if sub is not None:
        value |= PX4_AUTO_SUB_MODES[sub] << 24
    return value


def mode_name(flavor: Flavor, custom_mode: int) -> str:
    """Human-readable flight mode: ``GUIDED``, ``OFFBOARD``, ``AUTO.LAND``; ``MODE(n)`` if unknown."""
    if flavor is Flavor.ARDUPILOT:
        return _ARDU_BY_NUMBER.get(int(custom_mode), f"MODE({int(custom_mode)})")
    main = (int(custom_mode) >> 16) & 0xFF
    sub = (int(custom_mode) >> 24) & 0xFF
    main_name = _PX4_MAIN_BY_NUMBER.get(main, f"MODE({main})")
    if main_name == "AUTO" and sub:
        return f"AUTO.{_PX4_SUB_BY_NUMBER.get(sub, str(sub))}"
    return main_name


def control_mode_name(flavor: Flavor) -> str:
    """The mode in which the companion may command velocities: GUIDED (ArduPilot) or OFFBOARD (PX4)."""
    return "GUIDED" if flavor is Flavor.ARDUPILOT else "OFFBOARD"


def ned_to_enu_position(x_ned_m: float, y_ned_m: float, z_ned_m: float) -> tuple[float, float, float]:
    """LOCAL_NED (north, east, down) to ENU (east, north, up), metres."""
    return float(y_ned_m), float(x_ned_m), float(-z_ned_m)


def ned_to_enu_yaw(yaw_ned_rad: float) -> float:
    """Heading clockwise from north (NED) to yaw counter-clockwise from east (ENU), wrapped."""
    return wrap_angle(math.pi / 2.0 - float(yaw_ned_rad))


def enu_to_ned_velocity(
    vx_enu_m_s: float, vy_enu_m_s: float, vz_enu_m_s: float, yaw_rate_enu_rad_s: float
) -> tuple[float, float, float, float]:
    """ENU velocity and yaw rate to NED: (v_north, v_east, v_down, yaw rate clockwise)."""
    return float(vy_enu_m_s), float(vx_enu_m_s), float(-vz_enu_m_s), float(-yaw_rate_enu_rad_s)
