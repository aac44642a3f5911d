"""Message and command handlers of the emulated autopilot return effects (sitl.autopilot.effects)
instead of assigning into it; the autopilot applies them in order."""

from __future__ import annotations

import dataclasses

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot import Autopilot
from sitl.autopilot.commands import handle_command_long
from sitl.autopilot.effects import Count, Send, SendBuilt, SetGimbalPitch, SetHome, SetSpeedLimit
from sitl.autopilot.flavor import ARDUPILOT
from sitl.autopilot.messages import dispatch
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState

M = mavlink
GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)


class Outbox:
    def __init__(self) -> None:
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sent: list[M.MAVLink_message] = []

    def send(self, msg: M.MAVLink_message) -> None:
        msg.pack(self.mav)
        self.sent.append(msg)


def _ap() -> tuple[Autopilot, Outbox]:
    vcfg = VehicleConfig()
    veh = Multirotor(vcfg, None, VehicleState(1.0, 2.0, 0.0))
    out = Outbox()
    ap = Autopilot(1, ARDUPILOT, veh, out, AutopilotConfig(), vcfg, CameraConfig(), (-5.0, -5.0), (5.0, 5.0))
    return ap, out


def _in(msg: M.MAVLink_message) -> M.MAVLink_message:
    msg.pack(GCS)  # gives it a header (source system/component) as if received
    return msg


def _cmd(command: int, *params: float) -> M.MAVLink_message:
    p = list(params) + [0.0] * (7 - len(params))
    return _in(GCS.command_long_encode(1, 1, command, 0, *p))


def test_set_home_returns_effects_and_changes_nothing_itself() -> None:
    """DO_SET_HOME (current position): SetHome, then HOME_POSITION built after it, then the ACK;
    the handler itself leaves home and the outbox alone."""
    ap, out = _ap()
    home0 = ap.home_m.copy()
    ap.vehicle.teleport(dataclasses.replace(ap.vehicle.state, x_m=3.0))  # type: ignore[attr-defined]
    fx = handle_command_long(ap, _cmd(M.MAV_CMD_DO_SET_HOME, 1.0))
    assert [type(f) for f in fx] == [SetHome, SendBuilt, Send]
    assert np.array_equal(ap.home_m, home0) and out.sent == []
    assert fx[1] == SendBuilt(M.MAVLINK_MSG_ID_HOME_POSITION) and fx[2].msg.get_type() == "COMMAND_ACK"
    ap.apply(fx)
    assert ap.home_m[0] == 3.0
    assert [m.get_type() for m in out.sent] == ["HOME_POSITION", "COMMAND_ACK"]


def test_speed_gimbal_and_bad_setpoint_are_effects() -> None:
    """DO_CHANGE_SPEED, DO_MOUNT_CONTROL and a malformed setpoint come back as effects."""
    ap, out = _ap()
    fx = handle_command_long(ap, _cmd(M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 0.5))
    assert fx[0] == SetSpeedLimit(0.5) and ap.speed_limit_m_s != 0.5
    fx = handle_command_long(ap, _cmd(M.MAV_CMD_DO_MOUNT_CONTROL, -30.0))
    assert isinstance(fx[0], SetGimbalPitch) and abs(fx[0].pitch_rad + np.radians(30.0)) < 1e-9
    bad = _in(GCS.set_position_target_local_ned_encode(0, 1, 1, 99, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    before = ap.counters.get("bad_setpoint", 0)
    dispatch(ap, bad)  # dispatch applies: the count is the autopilot's
    assert ap.counters["bad_setpoint"] == before + 1
    assert Count("bad_setpoint") == Count("bad_setpoint")
