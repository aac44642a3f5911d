"""Parameter sets of the emulated autopilots and the MAVLink parameter protocol values.

Each flavour gets a realistic subset of its real parameters, with values taken from the
:class:`~sitl.config.AutopilotConfig` and :class:`~sitl.config.VehicleConfig` (indoor defaults),
so a client that reads e.g. ``RTL_ALT`` or ``MIS_TAKEOFF_ALT`` sees what the emulation uses. The
emulation reads its behaviour back from the store, so a PARAM_SET changes it.

Wire encoding: ArduPilot sends every parameter as a float cast of its value; PX4 packs INT32
parameters bytewise into the float field (MAVSDK and QGroundControl know both conventions).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.flavor import Flavor
from sitl.config import AutopilotConfig, VehicleConfig

__all__ = ["Param", "ParamStore", "default_params"]

_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
_INT32 = mavlink.MAV_PARAM_TYPE_INT32
_INT8 = mavlink.MAV_PARAM_TYPE_INT8
_INT16 = mavlink.MAV_PARAM_TYPE_INT16

_INT_LIMITS: dict[int, tuple[int, int]] = {
    mavlink.MAV_PARAM_TYPE_UINT8: (0, 255),
    _INT8: (-128, 127),
    mavlink.MAV_PARAM_TYPE_UINT16: (0, 65535),
    _INT16: (-32768, 32767),
    mavlink.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    _INT32: (-(2**31), 2**31 - 1),
}


@dataclass(slots=True)
class Param:
    """One parameter: name (<= 16 chars), value and MAV_PARAM_TYPE."""

    name: str
    value: float
    mav_type: int


def _ardupilot(sysid: int, ap: AutopilotConfig, veh: VehicleConfig) -> list[Param]:
    cm = 100.0
    return [
        Param("SYSID_THISMAV", sysid, _INT16),
        Param("SYSID_MYGCS", 255, _INT16),
        Param("FRAME_CLASS", 1, _INT8),
        Param("FRAME_TYPE", 1, _INT8),
        Param("ARMING_CHECK", 1, _INT32),
        Param("DISARM_DELAY", ap.preflight_disarm_s, _INT8),
        Param("GUID_TIMEOUT", ap.guided_timeout_s, _REAL32),
        Param("PILOT_TKOFF_ALT", ap.takeoff_alt_m * cm, _REAL32),
        Param("RTL_ALT", ap.rtl_alt_m * cm, _INT32),
        Param("RTL_ALT_FINAL", 0, _INT16),
        Param("RTL_SPEED", 0, _INT16),
        Param("RTL_LOIT_TIME", 0, _INT32),
        Param("WPNAV_SPEED", veh.max_speed_m_s * cm, _REAL32),
        Param("WPNAV_SPEED_UP", veh.max_vz_m_s * cm, _REAL32),
        Param("WPNAV_SPEED_DN", ap.land_speed_m_s * cm, _REAL32),
        Param("WPNAV_ACCEL", veh.max_accel_m_s2 * cm, _REAL32),
        # the vehicle model brakes without a jerk ramp: the highest jerk limit ArduCopter accepts (1-20)
        Param("PSC_JERK_XY", 20.0, _REAL32),
        Param("LAND_SPEED", ap.land_speed_m_s * cm, _INT16),
        Param("ANGLE_MAX", 3000, _INT16),
        Param("FENCE_ENABLE", 1, _INT8),
        Param("FENCE_TYPE", 7, _INT8),
        Param("FENCE_ACTION", 1, _INT8),
        Param("FENCE_ALT_MAX", ap.max_alt_m, _REAL32),
        Param("FENCE_MARGIN", ap.geofence_margin_m, _REAL32),
        Param("BATT_MONITOR", 4, _INT8),
        Param("BATT_CAPACITY", 3300, _INT32),
        Param("BATT_LOW_VOLT", 14.0, _REAL32),
        Param("BATT_CRT_VOLT", 13.2, _REAL32),
        Param("FS_GCS_ENABLE", 0, _INT8),
        Param("FS_THR_ENABLE", 0, _INT8),
        Param("GPS_TYPE", 1 if ap.gps_enabled else 0, _INT8),
        Param("EK3_SRC1_POSXY", 3 if ap.gps_enabled else 6, _INT8),
        Param("EK3_SRC1_VELXY", 3 if ap.gps_enabled else 6, _INT8),
        Param("EK3_SRC1_POSZ", 1, _INT8),
        Param("VISO_TYPE", 0 if ap.gps_enabled else 1, _INT8),
        Param("PRX1_TYPE", 0, _INT8),  # 2 = MAVLink (OBSTACLE_DISTANCE); 0 = none (ArduPilot default)
        Param("AVOID_ENABLE", 3, _INT8),  # bit 0 fence, bit 1 proximity (ArduPilot default 3)
        Param("AVOID_MARGIN", 2.0, _REAL32),  # m kept from obstacles (ArduPilot default 2)
        Param("AVOID_BEHAVE", 0, _INT8),  # 0 slide, 1 stop (Copter default slide)
        Param("AVOID_ACCEL_MAX", min(3.0, veh.max_accel_m_s2), _REAL32),  # m/s^2 (ArduPilot default 3)
        Param("MNT1_TYPE", 1, _INT8),
        Param("MNT1_PITCH_MIN", -90, _INT16),
        Param("MNT1_PITCH_MAX", 30, _INT16),
        Param("SERIAL0_PROTOCOL", 2, _INT8),
        Param("SR0_POSITION", 4, _INT16),
        Param("SR0_EXTRA1", 4, _INT16),
        Param("SR0_EXTRA2", 4, _INT16),
        Param("SR0_EXTRA3", 2, _INT16),
        Param("SR0_EXT_STAT", 2, _INT16),
        Param("FLTMODE1", 0, _INT8),
        Param("FLTMODE2", 2, _INT8),
        Param("FLTMODE3", 5, _INT8),
        Param("FLTMODE4", 4, _INT8),
        Param("FLTMODE5", 9, _INT8),
        Param("FLTMODE6", 6, _INT8),
    ]


def _px4(sysid: int, ap: AutopilotConfig, veh: VehicleConfig) -> list[Param]:
    return [
        Param("MAV_SYS_ID", sysid, _INT32),
        Param("MAV_COMP_ID", 1, _INT32),
        Param("MAV_TYPE", mavlink.MAV_TYPE_QUADROTOR, _INT32),
        Param("SYS_AUTOSTART", 4001, _INT32),
        Param("SYS_HAS_GPS", 1 if ap.gps_enabled else 0, _INT32),
        Param("EKF2_GPS_CTRL", 7 if ap.gps_enabled else 0, _INT32),
        Param("EKF2_EV_CTRL", 0 if ap.gps_enabled else 15, _INT32),
        Param("COM_RC_IN_MODE", 4, _INT32),
        Param("COM_OF_LOSS_T", ap.setpoint_timeout_s, _REAL32),
        Param("COM_OBL_RC_ACT", 0, _INT32),
        Param("COM_DISARM_LAND", ap.land_disarm_s, _REAL32),
        Param("COM_DISARM_PRFLT", ap.preflight_disarm_s, _REAL32),
        Param("COM_ARM_WO_GPS", 1, _INT32),
        Param("NAV_DLL_ACT", 0, _INT32),
        Param("NAV_RCL_ACT", 0, _INT32),
        Param("MIS_TAKEOFF_ALT", ap.takeoff_alt_m, _REAL32),
        Param("RTL_RETURN_ALT", ap.rtl_alt_m, _REAL32),
        Param("RTL_DESCEND_ALT", ap.rtl_alt_m, _REAL32),
        Param("RTL_LAND_DELAY", 0.0, _REAL32),
        Param("MPC_XY_VEL_MAX", veh.max_speed_m_s, _REAL32),
        Param("MPC_XY_CRUISE", veh.max_speed_m_s, _REAL32),
        Param("MPC_Z_VEL_MAX_UP", veh.max_vz_m_s, _REAL32),
        Param("MPC_Z_VEL_MAX_DN", veh.max_vz_m_s, _REAL32),
        Param("MPC_TKO_SPEED", veh.max_vz_m_s, _REAL32),
        Param("MPC_LAND_SPEED", ap.land_speed_m_s, _REAL32),
        Param("MPC_ACC_HOR", veh.max_accel_m_s2, _REAL32),
        Param("MPC_YAWRAUTO_MAX", math.degrees(veh.max_yaw_rate_rad_s), _REAL32),
        Param("GF_ACTION", 1, _INT32),
        Param("GF_MAX_VER_DIST", ap.max_alt_m, _REAL32),
        Param("GF_MAX_HOR_DIST", 0.0, _REAL32),
        Param("BAT1_N_CELLS", 4, _INT32),
        Param("BAT1_CAPACITY", 3300.0, _REAL32),
        Param("BAT_LOW_THR", 0.15, _REAL32),
        Param("BAT_CRIT_THR", 0.07, _REAL32),
        Param("CP_DIST", -1.0, _REAL32),  # m; < 0 = Collision Prevention off (PX4 default)
        Param("CP_DELAY", 0.4, _REAL32),  # s sensor + tracking delay (PX4 default)
        Param("CP_GUIDE_ANG", 30.0, _REAL32),  # deg (PX4 default; the emulation does not steer)
        Param("CP_GO_NO_DATA", 0, _INT32),  # 1 = may move where no data (PX4 default 0)
        Param("MNT_MODE_IN", 4, _INT32),
        Param("MNT_MODE_OUT", 0, _INT32),
        Param("MNT_RANGE_PITCH", 120.0, _REAL32),
        Param("SDLOG_MODE", 0, _INT32),
    ]


def default_params(flavor: Flavor, sysid: int, ap: AutopilotConfig, veh: VehicleConfig) -> list[Param]:
    """The flavour's parameter set for vehicle ``sysid``, values from the configs."""
    return _px4(sysid, ap, veh) if flavor.name == "px4" else _ardupilot(sysid, ap, veh)


class ParamStore:
    """Ordered parameters with index lookup and the flavour's float wire encoding."""

    def __init__(self, params: list[Param], int_bytewise: bool) -> None:
        self._params = list(params)
        self._index = {p.name: i for i, p in enumerate(self._params)}
        self._bytewise = int_bytewise

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def get(self, name: str) -> float:
        """Current value of ``name`` (KeyError if unknown)."""
        return self._params[self._index[name]].value

    def by_index(self, index: int) -> Param | None:
        """Parameter at ``index``, or None outside 0..len-1."""
        return self._params[index] if 0 <= index < len(self._params) else None

    def index_of(self, name: str) -> int:
        """Index of ``name``, -1 if unknown."""
        return self._index.get(name, -1)

    def wire_value(self, p: Param) -> float:
        """The float that goes into PARAM_VALUE.param_value."""
        if p.mav_type != _REAL32 and self._bytewise:
            return struct.unpack("<f", struct.pack("<i", int(p.value)))[0]
        return float(p.value)

    def set_from_wire(self, name: str, wire: float, mav_type: int) -> Param | None:
        """Apply a PARAM_SET; returns the (possibly unchanged) parameter, None if ``name`` is unknown.

        A non-finite value or an integer outside its type's range leaves the value unchanged.
        """
        i = self._index.get(name)
        if i is None:
            return None
        p = self._params[i]
        if p.mav_type == _REAL32:
            if math.isfinite(wire):
                p.value = float(wire)
            return p
        if self._bytewise and mav_type != _REAL32:
            value = float(struct.unpack("<i", struct.pack("<f", wire))[0])
        else:
            if not math.isfinite(wire):
                return p
            value = float(round(wire))
        lo, hi = _INT_LIMITS.get(p.mav_type, (-(2**31), 2**31 - 1))
        if lo <= value <= hi:
            p.value = value
        return p
