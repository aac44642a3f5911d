"""The command channel of :class:`~companion.link.mavlink.AutopilotLink` (a member, ``link.commands``):
COMMAND_LONG with retries and the wait for its COMMAND_ACK, telemetry requests
(MAV_CMD_SET_MESSAGE_INTERVAL) and the camera gimbal (MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW on PX4,
MAV_CMD_DO_MOUNT_CONTROL on ArduPilot).

The channel owns the acks it waits for (the link's reader hands each COMMAND_ACK to
:meth:`CommandChannel.on_ack`) and the gimbal state; it sends through the link's writer function and
reads time from the clock it is given. A refused or unanswered command raises
:class:`AutopilotCommandError`, whose ``result`` is the :class:`MavResult` (None: no ack).
"""

from __future__ import annotations

import enum
import math
import threading
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.link.mavlink_modes import Flavor
from companion.link.mavlink_state import CURRENT_MODE_ID
from companion.mission_config import LinkConfig

__all__ = [
    "PX4_UNUSED_MESSAGES",
    "AutopilotCommandError",
    "AutopilotLinkError",
    "CommandChannel",
    "MavResult",
]

_STATUS_MESSAGES = ("EXTENDED_SYS_STATE", "SYS_STATUS", "HEARTBEAT", "EKF_STATUS_REPORT", "HOME_POSITION")
_FAST_MESSAGES = ("LOCAL_POSITION_NED", "ATTITUDE")
# What a PX4 streams unasked on its onboard (API/offboard) link and the link never reads: about
# 250 of its ~320 messages a second (PX4 1.15 SIH). Each costs the reader thread a pure-Python
# parse: muted, 68 messages/s arrive and the link's threads take 4.2 % of a core instead of 6.6 %.
# A companion process starved of CPU fell seconds behind that stream (PX4: "RTT too high for
# timesync"), its heartbeats were read late, the link counted as lost and the setpoints paused.
PX4_UNUSED_MESSAGES = (
    "HIGHRES_IMU",
    "ODOMETRY",
    "ATTITUDE_QUATERNION",
    "ATTITUDE_TARGET",
    "POSITION_TARGET_LOCAL_NED",
    "SERVO_OUTPUT_RAW",
    "ALTITUDE",
    "DISTANCE_SENSOR",
    "VFR_HUD",
    "GLOBAL_POSITION_INT",
    "ESTIMATOR_STATUS",
    "VIBRATION",
    "SCALED_PRESSURE",
)
_MSG_IDS = {
    **{n: getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in PX4_UNUSED_MESSAGES + ("GPS_RAW_INT",)},
    **{n: getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in _STATUS_MESSAGES + _FAST_MESSAGES},
    "CURRENT_MODE": CURRENT_MODE_ID,  # common.xml; not in this pymavlink's ardupilotmega dialect
}


class AutopilotLinkError(RuntimeError):
    """The autopilot link failed (no heartbeat, command refused, timeout); ``str()`` is one line."""


class MavResult(enum.IntEnum):
    """MAV_RESULT of a COMMAND_ACK (common.xml)."""

    ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = mavlink2.MAV_RESULT_DENIED
    UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
    FAILED = mavlink2.MAV_RESULT_FAILED
    IN_PROGRESS = mavlink2.MAV_RESULT_IN_PROGRESS
    CANCELLED = 6  # not in this pymavlink's dialect
    COMMAND_LONG_ONLY = mavlink2.MAV_RESULT_COMMAND_LONG_ONLY
    COMMAND_INT_ONLY = mavlink2.MAV_RESULT_COMMAND_INT_ONLY

    @classmethod
    def of(cls, value: int | None) -> MavResult | int | None:
        """``value`` as a MavResult; an unknown number stays an int, None stays None."""
        if value is None:
            return None
        try:
            return cls(int(value))
        except ValueError:
            return int(value)


class AutopilotCommandError(AutopilotLinkError):
    """A command the autopilot refused (``result`` its MAV_RESULT) or did not answer (``result`` None).

    ``command`` is the MAV_CMD number, ``what`` the caller's name for it; ``str()`` is one line."""

    def __init__(
        self, result: MavResult | int | None, command: int, what: str, text: str | None = None
    ) -> None:
        self.result = result
        self.command = int(command)
        self.what = what
        if text is None:
            text = (
                f"{what}: no COMMAND_ACK from the autopilot"
                if result is None
                else f"{what}: refused by the autopilot (MAV_RESULT {int(result)})"
            )
        super().__init__(text)


Send = Callable[[Callable[[Any], None]], bool]


class CommandChannel:
    """COMMAND_LONG to the autopilot ``target()`` (system, component) of a link.

    ``send(build)`` writes one message (False on failure); ``lock`` is the link's state lock (the
    reader holds it when it calls :meth:`on_ack`); ``flavor()`` the connected autopilot's flavour;
    ``clock()`` monotonic seconds; ``source`` the link's own (system, component), which takes primary
    gimbal control on PX4.
    """

    def __init__(
        self,
        cfg: LinkConfig,
        send: Send,
        target: Callable[[], tuple[int, int]],
        flavor: Callable[[], Flavor],
        lock: threading.RLock,
        clock: Callable[[], float],
        source: tuple[int, int] | None = None,
    ) -> None:
        self.cfg = cfg
        self._source = source  # the link's own (system, component): who takes gimbal control
        self._send = send
        self._target = target
        self._flavor = flavor
        self._lock = lock
        self._clock = clock
        self._acks: dict[int, int] = {}
        self._ack_cond = threading.Condition(lock)
        self._cam_pitch_cmd_rad: float | None = None
        self._gimbal_configured = False
        self._gimbal_command: int | None = None  # the gimbal command whose ack is awaited
        self._gimbal_sent_s = -math.inf
        self._gimbal_answered = False
        self.fixed_camera_reason: str | None = None  # set once the vehicle has shown it has no gimbal

    def on_ack(self, command: int, result: int) -> None:
        """A COMMAND_ACK arrived (called by the link's reader with ``lock`` held)."""
        with self._ack_cond:
            self._acks[int(command)] = int(result)
            self._ack_cond.notify_all()

    def command_long(
        self, command: int, params: tuple[float, ...] = (), wait_ack: bool = True
    ) -> MavResult | int | None:
        """Send COMMAND_LONG with up to 7 params; the MAV_RESULT (None when not waited / no ack)."""
        p = list(params) + [0.0] * (7 - len(params))
        attempts = 1 + (self.cfg.command_retries if wait_ack else 0)
        system, component = self._target()
        for confirmation in range(attempts):
            with self._lock:
                self._acks.pop(int(command), None)
            self._send(lambda m, c=confirmation: m.command_long_send(system, component, command, c, *p))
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
            if result is not None:
                return MavResult.of(result)
        return None

    def require_accepted(self, command: int, params: tuple[float, ...], what: str) -> None:
        """Send a command; :class:`AutopilotCommandError` unless it is accepted (or in progress)."""
        result = self.command_long(command, params)
        if result not in (MavResult.ACCEPTED, MavResult.IN_PROGRESS):
            raise AutopilotCommandError(result, command, what)

    def request_telemetry(self) -> None:
        """Ask for the messages the companion reads (MAV_CMD_SET_MESSAGE_INTERVAL, no ack wait)."""
        fast_us = 1e6 / self.cfg.telemetry_rate_hz
        slow_us = 1e6 / self.cfg.status_rate_hz
        # PX4 can fail safe out of OFFBOARD and back within a second. A real PX4 (1.15) sends its
        # HEARTBEAT at a fixed 1 Hz (it answers FAILED to a faster interval) and CURRENT_MODE when
        # its status changes, at most at the interval asked for: both are asked for at the
        # telemetry rate, so a mode change is seen within 1/rate s (HEARTBEAT for autopilots that
        # take the interval, as the emulated SITL)
        px4 = self._flavor() is Flavor.PX4
        fast = _FAST_MESSAGES + (("HEARTBEAT", "CURRENT_MODE") if px4 else ())
        names = _FAST_MESSAGES + _STATUS_MESSAGES + (("CURRENT_MODE",) if px4 else ())
        if px4 and self.cfg.px4_mute_unused:
            names += ("GPS_RAW_INT",)  # read (the fix type) but streamed at 8 Hz: the status rate
        for name in names:
            msg_id = _MSG_IDS[name]
            interval = fast_us if name in fast else slow_us
            self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval), wait_ack=False)
        if px4 and self.cfg.px4_mute_unused:
            for name in PX4_UNUSED_MESSAGES:  # interval -1: stop sending it
                self.command_long(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, (_MSG_IDS[name], -1), wait_ack=False)
        self.command_long(
            mavlink2.MAV_CMD_REQUEST_MESSAGE, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), wait_ack=False
        )

    def check_gimbal(self) -> str | None:
        """The reason the camera is fixed (None while a gimbal may be there), from the gimbal
        command's ack: FAILED / UNSUPPORTED / DENIED (ArduPilot without a mount, ``MNT1_TYPE`` 0,
        answers FAILED), or no ack within the command timeout times the attempts."""
        if self.fixed_camera_reason is not None or self._gimbal_command is None or self._gimbal_answered:
            return self.fixed_camera_reason
        with self._lock:
            result = self._acks.get(self._gimbal_command)
        if result is not None:
            r = MavResult.of(result)
            if r in (MavResult.FAILED, MavResult.UNSUPPORTED, MavResult.DENIED):
                name = r.name if isinstance(r, MavResult) else str(r)
                self.fixed_camera_reason = f"gimbal command refused ({name})"
            else:
                self._gimbal_answered = True
                self._request_gimbal_attitude()
        elif self._clock() - self._gimbal_sent_s > self.cfg.command_timeout_s * (
            1 + self.cfg.command_retries
        ):
            self.fixed_camera_reason = "gimbal command not answered"
        return self.fixed_camera_reason

    def _request_gimbal_attitude(self) -> None:
        """Once a gimbal has accepted a command, ask for its attitude at the telemetry rate, so the
        vehicle state's camera pitch is the gimbal's own (ArduCopter 4.5 streams
        GIMBAL_DEVICE_ATTITUDE_STATUS only in EXTRA3, which nobody asks for by default; a vehicle
        without a mount is not asked, since it answers each request with a STATUSTEXT)."""
        self.command_long(
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            (mavlink2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS, 1e6 / self.cfg.telemetry_rate_hz),
            wait_ack=False,
        )

    def set_camera_pitch(self, pitch_rad: float) -> None:
        """Point the camera gimbal (positive = up); sent only when it changes, no ack wait (the ack
        is read on later calls, :meth:`check_gimbal`); nothing once the camera is known fixed."""
        if self.check_gimbal() is not None:
            return
        if self._cam_pitch_cmd_rad is not None and abs(self._cam_pitch_cmd_rad - pitch_rad) < 1e-4:
            return
        self._cam_pitch_cmd_rad = float(pitch_rad)
        first = self._gimbal_command is None
        deg = math.degrees(pitch_rad)
        if self._flavor() is Flavor.PX4:
            if not self._gimbal_configured:
                # gimbal protocol v2: take primary control first, naming our own system and
                # component. (-2, -2), "set itself", makes the gimbal manager's own system the
                # primary: PX4 1.15 then gave control to itself (1/1) and denied our PITCHYAW.
                sysid, compid = self._source if self._source is not None else (-2, -2)
                self.command_long(
                    mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
                    (sysid, compid, -1, -1, 0, 0, 0),
                    wait_ack=False,
                )
                self._gimbal_configured = True
            command = mavlink2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
            params: tuple[float, ...] = (deg, 0.0, math.nan, math.nan, 0, 0, 0)
        else:
            command = mavlink2.MAV_CMD_DO_MOUNT_CONTROL
            params = (deg, 0.0, 0.0, 0, 0, 0, mavlink2.MAV_MOUNT_MODE_MAVLINK_TARGETING)
        self.command_long(command, params, wait_ack=False)
        if first or not self._gimbal_answered:
            self._gimbal_command = command
            self._gimbal_sent_s = self._clock() if first else self._gimbal_sent_s
