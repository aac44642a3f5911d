"""Autopilot flavours: what differs between the emulated ArduPilot Copter and PX4.

A :class:`Flavor` names the MAVLink autopilot type, the flight modes with their ``custom_mode``
encodings, which mode plays which role (offboard control, hold, takeoff, land, return), the
parameter set, the timing of the setpoint-loss failsafe and the MAVLink signing exceptions.
Everything else in the emulation is shared. Mode behaviours are one of :class:`Behavior`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["ARDUPILOT", "FLAVORS", "PX4", "Behavior", "Flavor", "ModeSpec", "px4_custom_mode"]


class Behavior(enum.Enum):
    """What the internal controller does in a mode."""

    OFFBOARD = "offboard"  # follows SET_POSITION_TARGET_* (ArduPilot GUIDED, PX4 OFFBOARD)
    HOLD = "hold"  # holds the position where the mode was entered
    TAKEOFF = "takeoff"  # climbs to the takeoff altitude, then hands over (PX4 AUTO_TAKEOFF)
    LAND = "land"  # descends and disarms on the ground
    RTL = "rtl"  # climbs to the return altitude, flies home, lands


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 ``custom_mode``: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main << 16) | (sub << 24)


@dataclass(frozen=True, slots=True)
class ModeSpec:
    """One flight mode: its name, ``custom_mode`` value, behaviour and whether arming is allowed in it."""

    name: str
    custom_mode: int
    behavior: Behavior
    armable: bool = True


@dataclass(frozen=True)
class Flavor:
    """Everything flavour-specific of the emulated autopilot."""

    name: str
    mav_autopilot: int
    modes: tuple[ModeSpec, ...]
    boot_mode: str
    offboard_mode: str  # accepts position targets (GUIDED / OFFBOARD)
    hold_mode: str  # where a finished takeoff or a failsafe goes
    takeoff_mode: str | None  # None: NAV_TAKEOFF climbs within the offboard mode (ArduPilot GUIDED)
    land_mode: str
    rtl_mode: str
    takeoff_needs_offboard_mode: bool  # ArduPilot: NAV_TAKEOFF only in GUIDED
    offboard_needs_stream: bool  # PX4: refuses OFFBOARD without a recent setpoint
    int_params_bytewise: bool  # PX4 packs INT32 parameters bytewise into the float field
    flight_sw_version: int
    # MAVLink signing: message ids accepted unsigned while a key is installed, and whether
    # SETUP_SIGNING is refused while armed (ArduPilot GCS_Signing.cpp; PX4 mavlink_sign_control.cpp)
    unsigned_ok_msgs: frozenset[int] = frozenset()
    setup_signing_disarmed_only: bool = False
    by_name: dict[str, ModeSpec] = field(init=False, repr=False, compare=False)
    by_custom: dict[int, ModeSpec] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "by_name", {m.name: m for m in self.modes})
        object.__setattr__(self, "by_custom", {m.custom_mode: m for m in self.modes})

    def mode(self, name: str) -> ModeSpec:
        """The mode called ``name`` (KeyError if the flavour has none)."""
        return self.by_name[name]

    def decode_custom_mode(self, custom_mode: int, sub_mode: int | None = None) -> ModeSpec | None:
        """The mode a ``custom_mode`` value (and PX4 sub mode of DO_SET_MODE param3) selects, or None."""
        if self.mav_autopilot == mavlink.MAV_AUTOPILOT_PX4:
            if sub_mode is not None and custom_mode < (1 << 8):
                # DO_SET_MODE: param2 = main mode, param3 = sub mode
                custom_mode = px4_custom_mode(custom_mode, sub_mode)
            spec = self.by_custom.get(custom_mode)
            if spec is None:
                # AUTO without a valid sub mode means hold (PX4 goes to AUTO_LOITER)
                main = (custom_mode >> 16) & 0xFF
                if main == 4 and (custom_mode >> 24) == 0:
                    spec = self.by_name["AUTO_LOITER"]
            return spec
        return self.by_custom.get(custom_mode)


_AP_MODES = (
    ModeSpec("STABILIZE", 0, Behavior.HOLD),
    ModeSpec("ALT_HOLD", 2, Behavior.HOLD),
    ModeSpec("AUTO", 3, Behavior.HOLD, armable=False),
    ModeSpec("GUIDED", 4, Behavior.OFFBOARD),
    ModeSpec("LOITER", 5, Behavior.HOLD),
    ModeSpec("RTL", 6, Behavior.RTL, armable=False),
    ModeSpec("LAND", 9, Behavior.LAND, armable=False),
    ModeSpec("POSHOLD", 16, Behavior.HOLD),
    ModeSpec("BRAKE", 17, Behavior.HOLD),
    ModeSpec("SMART_RTL", 21, Behavior.RTL, armable=False),
)

ARDUPILOT = Flavor(
    name="ardupilot",
    mav_autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_AP_MODES,
    boot_mode="STABILIZE",
    offboard_mode="GUIDED",
    hold_mode="BRAKE",
    takeoff_mode=None,
    land_mode="LAND",
    rtl_mode="RTL",
    takeoff_needs_offboard_mode=True,
    offboard_needs_stream=False,
    int_params_bytewise=False,
    flight_sw_version=(4 << 24) | (5 << 16) | (7 << 8) | 255,  # 4.5.7 official
    unsigned_ok_msgs=frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO}),
    setup_signing_disarmed_only=True,  # "ERROR: Won't setup signing when armed"
)

_PX4_MODES = (
    ModeSpec("MANUAL", px4_custom_mode(1), Behavior.HOLD),
    ModeSpec("ALTCTL", px4_custom_mode(2), Behavior.HOLD),
    ModeSpec("POSCTL", px4_custom_mode(3), Behavior.HOLD),
    ModeSpec("AUTO_READY", px4_custom_mode(4, 1), Behavior.HOLD),
    ModeSpec("AUTO_TAKEOFF", px4_custom_mode(4, 2), Behavior.TAKEOFF),
    ModeSpec("AUTO_LOITER", px4_custom_mode(4, 3), Behavior.HOLD),
    ModeSpec("AUTO_MISSION", px4_custom_mode(4, 4), Behavior.HOLD),
    ModeSpec("AUTO_RTL", px4_custom_mode(4, 5), Behavior.RTL, armable=False),
    ModeSpec("AUTO_LAND", px4_custom_mode(4, 6), Behavior.LAND, armable=False),
    ModeSpec("OFFBOARD", px4_custom_mode(6), Behavior.OFFBOARD),
    ModeSpec("STABILIZED", px4_custom_mode(7), Behavior.HOLD),
)

PX4 = Flavor(
    name="px4",
    mav_autopilot=mavlink.MAV_AUTOPILOT_PX4,
    modes=_PX4_MODES,
    boot_mode="POSCTL",
    offboard_mode="OFFBOARD",
    hold_mode="AUTO_LOITER",
    takeoff_mode="AUTO_TAKEOFF",
    land_mode="AUTO_LAND",
    rtl_mode="AUTO_RTL",
    takeoff_needs_offboard_mode=False,
    offboard_needs_stream=True,
    int_params_bytewise=True,
    flight_sw_version=(1 << 24) | (15 << 16) | (0 << 8) | 255,  # v1.15.0 release
    unsigned_ok_msgs=frozenset(
        {
            mavlink.MAVLINK_MSG_ID_RADIO_STATUS,
            mavlink.MAVLINK_MSG_ID_ADSB_VEHICLE,
            mavlink.MAVLINK_MSG_ID_COLLISION,
        }
    ),
)

FLAVORS: dict[str, Flavor] = {"ardupilot": ARDUPILOT, "px4": PX4}
