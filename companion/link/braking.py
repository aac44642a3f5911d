"""How fast the vehicle itself brakes, from its own parameters (issue 17).

The safety filter (:mod:`companion.core.safety`) limits every setpoint to what the drone can stop
within: a reaction time, then a deceleration that ramps up at a jerk limit. ArduCopter's GUIDED
velocity control shapes every velocity change with the waypoint acceleration ``WPNAV_ACCEL``
(cm/s^2; 0 or less means its built-in 250) and the position controller's jerk limit
``PSC_JERK_XY`` (m/s^3, 1-20), so a zero setpoint at 1 m/s takes it about 0.6 m further. Read at
connect, these replace the config's ``safety.brake_accel_m_s2`` and ``safety.jerk_m_s3`` (with
``safety.brake_from_autopilot``). PX4's OFFBOARD velocity setpoints go to its velocity controller
without such shaping (its braking measured 0.35-0.43 m from 0.5-1.0 m/s, inside the config's
default model), so on PX4 nothing is read and the config's values stay.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from companion.link.mavlink_modes import Flavor

__all__ = [
    "ARDUCOPTER_BRAKING_PARAMS",
    "Braking",
    "ParamReader",
    "braking_from_params",
    "braking_param_names",
    "read_braking",
]

log = logging.getLogger(__name__)

ARDUCOPTER_BRAKING_PARAMS = ("WPNAV_ACCEL", "PSC_JERK_XY")
_ARDUCOPTER_DEFAULT_ACCEL_CM_S2 = 250.0  # AC_WPNav's WPNAV_ACCELERATION, used when WPNAV_ACCEL <= 0
_ACCEL_RANGE_M_S2 = (0.1, 20.0)
_JERK_RANGE_M_S3 = (0.1, 100.0)


@dataclass(frozen=True, slots=True)
class Braking:
    """The vehicle's braking: deceleration (m/s^2), jerk ramp (m/s^3; None = at once), and which
    parameters they came from (for the log)."""

    accel_m_s2: float
    jerk_m_s3: float | None
    source: str


class ParamReader(Protocol):
    """What :func:`read_braking` needs of the link (:meth:`AutopilotLink.read_params`)."""

    def read_params(self, names: Sequence[str], timeout_s: float) -> dict[str, float]: ...


def braking_param_names(flavor: Flavor) -> tuple[str, ...]:
    """The parameters that set the flavour's braking under velocity setpoints (none on PX4)."""
    return ARDUCOPTER_BRAKING_PARAMS if flavor is Flavor.ARDUPILOT else ()


def braking_from_params(flavor: Flavor, values: Mapping[str, float]) -> Braking | None:
    """The braking model from the parameters read; None when the flavour has none, a parameter is
    missing, or a value is outside what the autopilot accepts (then the config's model stays)."""
    if not braking_param_names(flavor):
        return None
    accel_cm, jerk = values.get("WPNAV_ACCEL"), values.get("PSC_JERK_XY")
    if accel_cm is None or jerk is None or not (math.isfinite(accel_cm) and math.isfinite(jerk)):
        return None
    accel = (accel_cm if accel_cm > 0 else _ARDUCOPTER_DEFAULT_ACCEL_CM_S2) / 100.0
    if not (_ACCEL_RANGE_M_S2[0] <= accel <= _ACCEL_RANGE_M_S2[1]) or not (
        _JERK_RANGE_M_S3[0] <= jerk <= _JERK_RANGE_M_S3[1]
    ):
        log.warning(
            "braking parameters out of range (WPNAV_ACCEL %s cm/s^2, PSC_JERK_XY %s m/s^3): ignored",
            accel_cm,
            jerk,
        )
        return None
    return Braking(accel, float(jerk), "WPNAV_ACCEL, PSC_JERK_XY")


def read_braking(link: ParamReader, flavor: Flavor, timeout_s: float) -> Braking | None:
    """Read the flavour's braking parameters over the link (up to ``timeout_s``) and model them."""
    names = braking_param_names(flavor)
    if not names:
        return None
    values = link.read_params(names, timeout_s)
    missing = [n for n in names if n not in values]
    if missing:
        log.warning("autopilot did not answer for %s within %.1f s", ", ".join(missing), timeout_s)
        return None
    return braking_from_params(flavor, values)
