"""COMMAND_LONG helpers of :class:`~companion.link.mavlink.AutopilotLink`: send with retries and wait
for the COMMAND_ACK, telemetry requests (MAV_CMD_SET_MESSAGE_INTERVAL), the camera gimbal
(MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW on PX4, MAV_CMD_DO_MOUNT_CONTROL on ArduPilot) and waiting on
the telemetry state. A mixin: it uses the link's lock, acks, telemetry, config and clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link.mavlink_modes import Flavor
from companion.link.mavlink_state import LinkState, TelemetryState
from companion.mission_config import LinkConfig

__all__ = ["AutopilotLinkError", "CommandMixin"]

_STATUS_MESSAGES = ("EXTENDED_SYS_STATE", "SYS_STATUS", "HEARTBEAT", "EKF_STATUS_REPORT", "HOME_POSITION")
_FAST_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE")


class AutopilotLinkError(RuntimeError):
    """The autopilot link failed (no heartbeat, command refused, timeout); ``str()`` is one line."""


class CommandMixin:
    """Commands over the link; the host class provides the attributes declared here."""

    cfg: LinkConfig
    _lock: threading.RLock
    _ack_cond: threading.Condition
    _acks: dict[int, int]
    _telemetry: TelemetryState
    _clock: Callable[[], float]
    _cam_pitch_cmd_rad: float | None
    _gimbal_configured: bool

    # provided by AutopilotLink (annotations only; no behaviour here)
    _send: Callable[[Callable[[Any], None]], bool]
    state: Callable[[], LinkState]
    flavor: Flavor

    def command_long(self, command: int, params: tuple[float, ...] = (), wait_ack: bool = True) -> int | None:
        """Send COMMAND_LONG with up to 7 params; the MAV_RESULT (None when not waited / no ack)."""
        p = list(params) + [0.0] * (7 - len(params))
        tel = self._telemetry
        attempts = 1 + (self.cfg.command_retries if wait_ack else 0)
        for confirmation in range(attempts):
            with self._lock:
                self._acks.pop(int(command), None)
            self._send(
                lambda m, c=confirmation: m.command_long_send(tel.system_id, tel.component_id, command, c, *p)
            )
            if not wait_ack:
                return None
            deadline = self._clock() + self.cfg.command_timeout_s
            with self._ack_cond:
                while int(command) not in self._acks:
                    left = deadline - self._clock()
                    if left <= 0:
                        break
                    self._ack_cond.wait(timeout=min(left, 0.1))
                result = self._acks.get(int(command))
            if result is not None and result != mavlink2.MAV_RESULT_IN_PROGRESS:
                return result
            if result == mavlink2.MAV_RESULT_IN_PROGRESS:
                return result
        return None

    def require_accepted(self, command: int, params: tuple[float, ...], what: str) -> None:
        """Send a command and raise :class:`AutopilotLinkError` unless it is accepted."""
        result = self.command_long(command, params)
        if result is None:
            raise AutopilotLinkError(f"{what}: no COMMAND_ACK from the autopilot")
        if result not in (mavlink2.MAV_RESULT_ACCEPTED, mavlink2.MAV_RESULT_IN_PROGRESS):
            raise AutopilotLinkError(f"{what}: refused by the autopilot (MAV_RESULT {result})")

    def request_telemetry(self) -> None:
        """Ask for the messages the companion reads (MAV_CMD_SET_MESSAGE_INTERVAL, no ack wait)."""
        fast_us = 1e6 / self.cfg.telemetry_rate_hz
        slow_us = 1e6 / self.cfg.status_rate_hz
        for name in _FAST_MESSAGES + _STATUS_MESSAGES:
            msg_id = getattr(mavlink2, f"MAVLINK_MSG_ID_{name}")
            interval = fast_us if name in _FAST_MESSAGES else slow_us
            self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval), wait_ack=False)
        self.command_long(
            mavlink2.MAV_CMD_REQUEST_MESSAGE, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), wait_ack=False
        )

    def set_camera_pitch(self, pitch_rad: float) -> None:
        """Point the camera gimbal (positive = up); sent only when it changes, no ack wait."""
        if self._cam_pitch_cmd_rad is not None and abs(self._cam_pitch_cmd_rad - pitch_rad) < 1e-4:
            return
        self._cam_pitch_cmd_rad = float(pitch_rad)
        deg = math.degrees(pitch_rad)
        if self.flavor is Flavor.PX4:
            if not self._gimbal_configured:
                # gimbal protocol v2: take primary control (-2 = "set itself in control") first
                self.command_long(
                    mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, (-2, -2, -1, -1, 0, 0, 0), wait_ack=False
                )
                self._gimbal_configured = True
            self.command_long(
                mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                (deg, 0.0, math.nan, math.nan, 0, 0, 0),
                wait_ack=False,
            )
        else:
            self.command_long(
                mavlink2.MAV_CMD_DO_MOUNT_CONTROL,
                (deg, 0.0, 0.0, 0, 0, 0, mavlink2.MAV_MOUNT_MODE_MAVLINK_TARGETING),
                wait_ack=False,
            )

    def send_message(self, build: Callable[[Any], None]) -> bool:
        """Send any message: ``build(mav)`` calls one ``mav.<name>_send(...)``; False on failure."""
        return self._send(build)

    def wait_until(self, predicate: Callable[[LinkState], bool], timeout_s: float, what: str) -> LinkState:
        """Poll the state until ``predicate`` holds; raise :class:`AutopilotLinkError` after timeout."""
        deadline = self._clock() + timeout_s
        while True:
            st = self.state()
            if predicate(st):
                return st
            if self._clock() >= deadline:
                raise AutopilotLinkError(
                    f"timed out after {timeout_s:.0f} s waiting for {what} (mode {st.mode})"
                )
            time.sleep(0.02)
