"""ENU world <-> MAVLink NED/FRD conversions and the flat-earth geodetic origin.

The SITL world is ENU (x east, y north, z up, yaw counter-clockwise from east). MAVLink LOCAL_NED
has x north = ENU y, y east = ENU x, z down = -ENU z, and yaw clockwise from north:
``yaw_ned = pi/2 - yaw_enu``; yaw rates change sign. These are the only conversions between the
two conventions on the SITL side.
"""

from __future__ import annotations

import math

from companion.core.types import wrap_angle

__all__ = [
    "GeoOrigin",
    "body_to_enu",
    "enu_to_ned",
    "ned_to_enu",
    "yaw_enu_to_ned",
    "yaw_ned_to_enu",
]

_EARTH_RADIUS_M = 6378137.0


def enu_to_ned(x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    """ENU vector -> NED vector (same for positions and velocities)."""
    return y_m, x_m, -z_m


def ned_to_enu(n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
    """NED vector -> ENU vector."""
    return e_m, n_m, -d_m


def yaw_enu_to_ned(yaw_enu_rad: float) -> float:
    """ENU yaw (CCW from east) -> NED yaw (CW from north), wrapped to [-pi, pi)."""
    return wrap_angle(math.pi / 2.0 - yaw_enu_rad)


def yaw_ned_to_enu(yaw_ned_rad: float) -> float:
    """NED yaw (CW from north) -> ENU yaw (CCW from east), wrapped to [-pi, pi)."""
    return wrap_angle(math.pi / 2.0 - yaw_ned_rad)


def body_to_enu(fwd: float, right: float, down: float, yaw_enu_rad: float) -> tuple[float, float, float]:
    """A vector in the yaw-aligned body frame (forward, right, down) -> ENU.

    Forward is along the heading (cos yaw, sin yaw) in ENU; right is the heading turned clockwise.
    """
    c, s = math.cos(yaw_enu_rad), math.sin(yaw_enu_rad)
    return fwd * c + right * s, fwd * s - right * c, -down


class GeoOrigin:
    """Flat-earth (equirectangular) mapping between world ENU metres and WGS84 degrees.

    World (0, 0, 0) is at (``lat_deg``, ``lon_deg``) with AMSL altitude ``alt_m``. Accurate to
    millimetres over the tens of metres of a house.
    """

    def __init__(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg
        self.alt_m = alt_m
        self._cos_lat = max(math.cos(math.radians(lat_deg)), 1e-6)

    def to_geodetic(self, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
        """World ENU -> (lat_deg, lon_deg, alt_amsl_m)."""
        lat = self.lat_deg + math.degrees(y_m / _EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(x_m / (_EARTH_RADIUS_M * self._cos_lat))
        return lat, lon, self.alt_m + z_m

    def to_enu(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> tuple[float, float, float]:
        """(lat_deg, lon_deg, alt_amsl_m) -> world ENU metres."""
        y = math.radians(lat_deg - self.lat_deg) * _EARTH_RADIUS_M
        x = math.radians(lon_deg - self.lon_deg) * _EARTH_RADIUS_M * self._cos_lat
        return x, y, alt_amsl_m - self.alt_m
