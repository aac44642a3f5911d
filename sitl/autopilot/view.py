"""What the message handlers, the command handlers and the telemetry builders see of an autopilot.

:class:`AutopilotView` is the protocol :class:`~sitl.autopilot.core.Autopilot` implements; the
modules below the autopilot (:mod:`~sitl.autopilot.messages`, :mod:`~sitl.autopilot.commands`,
:mod:`~sitl.autopilot.telemetry`) are typed against it, so they never import the autopilot and the
package has no import cycle. :class:`Outbox` and :class:`VehicleLike` are the autopilot's two edges.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot.control import Target
from sitl.autopilot.effects import Effect
from sitl.autopilot.flavor import Flavor, ModeSpec
from sitl.autopilot.frames import GeoOrigin
from sitl.autopilot.params import ParamStore
from sitl.autopilot.signing import VehicleSigning
from sitl.autopilot.streams import StreamScheduler
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.world.vehicle import VehicleState

__all__ = ["AutopilotView", "Outbox", "VehicleLike"]


class VehicleLike(Protocol):
    """What the autopilot needs of :class:`sitl.world.vehicle.Multirotor`."""

    @property
    def state(self) -> VehicleState:
        """Current :class:`sitl.world.vehicle.VehicleState` (world ENU)."""
        ...

    def command(self, vx_m_s: float, vy_m_s: float, vz_m_s: float, yaw_rate_rad_s: float) -> None:
        """World-ENU velocity and yaw-rate setpoint."""
        ...

    def set_gimbal_pitch(self, rad: float) -> None:
        """Camera gimbal pitch target, radians, positive up."""
        ...


class Outbox(Protocol):
    """Where the autopilot's messages go: a pymavlink encoder and a send function."""

    mav: mavlink.MAVLink

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack and send to every connected client (and the tlog)."""
        ...


class AutopilotView(Protocol):
    """The autopilot as its handlers and telemetry builders use it (see :class:`~sitl.autopilot.core.Autopilot`)."""

    sysid: int
    flavor: Flavor
    vehicle: VehicleLike
    out: Outbox
    cfg: AutopilotConfig
    vcfg: VehicleConfig
    ccfg: CameraConfig
    params: ParamStore
    geo: GeoOrigin
    streams: StreamScheduler
    signing: VehicleSigning | None
    counters: dict[str, int]
    time_boot_s: float
    armed: bool
    mode: ModeSpec
    home_m: np.ndarray
    speed_limit_m_s: float

    @property
    def mav(self) -> mavlink.MAVLink: ...

    @property
    def state(self) -> VehicleState: ...

    @property
    def roll_pitch_rad(self) -> tuple[float, float]: ...

    @property
    def position_ok(self) -> bool: ...

    @property
    def battery_remaining_pct(self) -> int: ...

    @property
    def battery_voltage_mv(self) -> int: ...

    @property
    def battery_time_left_s(self) -> float: ...

    @property
    def armable(self) -> bool: ...

    @property
    def landed_state(self) -> int: ...

    def param(self, name: str) -> float: ...

    def statustext(self, severity: int, text: str) -> None: ...

    def send_built(self, msg_id: int) -> bool: ...

    def set_mode(self, spec: ModeSpec, reason: str = "") -> tuple[bool, str]: ...

    def arm(self, arm: bool, force: bool) -> tuple[int, str]: ...

    def takeoff(self, alt_m: float) -> tuple[int, str]: ...

    def accept_setpoint(self, target: Target) -> None: ...

    def apply(self, effects: list[Effect]) -> None: ...
