"""Helpers of the autopilot tests (sitl.autopilot without sockets): an outbox that collects what the
autopilot sends, a GCS encoder, a vehicle + autopilot factory, stepping, commands, mode switches and
setpoints. A helper module: tests/unit/test_autopilot.py and its neighbours import it."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import ARDUPILOT, PX4, Flavor
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState

M = mavlink
VEL_ONLY = 0b1101_1100_0111  # ignore position, acceleration, yaw, yaw rate
POS_ONLY = 0b1101_1111_1000  # ignore velocity, acceleration, yaw, yaw rate
DT = 0.05


class Outbox:
    """Collects what the autopilot sends."""

    def __init__(self, sysid: int) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.sent: list[M.MAVLink_message] = []

    def send(self, msg: M.MAVLink_message) -> None:
        msg.pack(self.mav)
        self.sent.append(msg)

    def of(self, name: str) -> list[M.MAVLink_message]:
        return [m for m in self.sent if m.get_type() == name]


GCS = M.MAVLink(None, srcSystem=255, srcComponent=190)


def _in(msg: M.MAVLink_message) -> M.MAVLink_message:
    msg.pack(GCS)  # gives it a header (source system/component) as if received
    return msg


def make(flavor: Flavor = ARDUPILOT, **cfg: float) -> tuple[Autopilot, Multirotor, Outbox]:
    vcfg = VehicleConfig()
    veh = Multirotor(vcfg, None, VehicleState(0.0, 0.0, 0.0))
    out = Outbox(1)
    ap = Autopilot(
        1, flavor, veh, out, AutopilotConfig(**cfg), vcfg, CameraConfig(), (-5.0, -5.0), (5.0, 5.0)
    )
    return ap, veh, out


def run(ap: Autopilot, veh: Multirotor, seconds: float) -> None:
    for _ in range(int(round(seconds / DT))):
        ap.update(DT)
        veh.step(DT)


def cmd(ap: Autopilot, out: Outbox, command: int, *p: float) -> int:
    params = list(p) + [0.0] * (7 - len(p))
    ap.handle(_in(GCS.command_long_encode(1, 1, command, 0, *params)))
    acks = [m for m in out.of("COMMAND_ACK") if m.command == command]
    assert acks, f"no ACK for {command}"
    return acks[-1].result


def set_mode(ap: Autopilot, out: Outbox, name: str) -> int:
    spec = ap.flavor.mode(name)
    if ap.flavor is PX4:
        main, sub = (spec.custom_mode >> 16) & 0xFF, spec.custom_mode >> 24
        return cmd(ap, out, M.MAV_CMD_DO_SET_MODE, 1, main, sub)
    return cmd(ap, out, M.MAV_CMD_DO_SET_MODE, 1, spec.custom_mode)


def setpoint(
    ap: Autopilot, frame: int, mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), yaw=0.0, yaw_rate=0.0
) -> None:
    ap.handle(
        _in(
            GCS.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *pos, *vel, 0, 0, 0, yaw, yaw_rate)
        )
    )


def airborne(flavor: Flavor = ARDUPILOT, alt_m: float = 1.5) -> tuple[Autopilot, Multirotor, Outbox]:
    ap, veh, out = make(flavor)
    run(ap, veh, 1.1)  # EKF start-up
    if flavor is ARDUPILOT:
        assert set_mode(ap, out, "GUIDED") == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    alt = alt_m if flavor is ARDUPILOT else ap.geo.alt_m + 0.1 + alt_m
    assert cmd(ap, out, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
    run(ap, veh, 4.0)
    assert abs(veh.state.z_m - (0.1 + alt_m)) < 0.15
    return ap, veh, out
