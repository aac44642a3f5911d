"""What a message or command handler of the emulated autopilot asks the autopilot to do.

Handlers (:mod:`sitl.autopilot.messages`, :mod:`sitl.autopilot.commands`) return a list of effects
instead of assigning into the autopilot; :meth:`sitl.autopilot.core.Autopilot.apply` carries them
out in order (so a reply built from state, e.g. HOME_POSITION after DO_SET_HOME, sees the effects
before it). The autopilot's own operations with a result (arm, takeoff, set_mode, accept_setpoint)
are still called directly: the handler needs their answer for its COMMAND_ACK.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = [
    "Count",
    "Effect",
    "Send",
    "SendBuilt",
    "SetGimbalPitch",
    "SetHome",
    "SetSpeedLimit",
    "SetStreamInterval",
    "Status",
]


@dataclass(frozen=True)
class Send:
    """Send this message (already encoded by the autopilot's encoder)."""

    msg: mavlink.MAVLink_message


@dataclass(frozen=True)
class SendBuilt:
    """Build telemetry message ``msg_id`` from the state now and send it."""

    msg_id: int


@dataclass(frozen=True)
class Status:
    """A STATUSTEXT."""

    severity: int
    text: str


@dataclass(frozen=True)
class Count:
    """Count one ``name`` in the autopilot's counters (dropped setpoints, malformed messages)."""

    name: str


@dataclass(frozen=True, eq=False)
class SetHome:
    """Home is now ``home_m`` (world ENU, m)."""

    home_m: np.ndarray


@dataclass(frozen=True)
class SetSpeedLimit:
    """Horizontal speed limit, m/s (DO_CHANGE_SPEED)."""

    speed_m_s: float


@dataclass(frozen=True)
class SetStreamInterval:
    """Stream ``msg_id`` every ``interval_s`` s (None = its default, <= 0 = off)."""

    msg_id: int
    interval_s: float | None


@dataclass(frozen=True)
class SetGimbalPitch:
    """Point the camera gimbal at ``pitch_rad`` (positive up, already clipped to the camera's range)."""

    pitch_rad: float


Effect = Send | SendBuilt | Status | Count | SetHome | SetSpeedLimit | SetStreamInterval | SetGimbalPitch


@dataclass(frozen=True, eq=False)
class SetProximity:
    """Keep the latest OBSTACLE_DISTANCE (:class:`sitl.autopilot.avoidance.Proximity`)."""

    proximity: object
