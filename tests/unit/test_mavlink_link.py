"""AutopilotLink and FlightController against a small in-test MAVLink autopilot on loopback.

The in-test autopilot follows the documented rules the link must respect (ArduPilot: takeoff
only armed in GUIDED, velocity setpoints only in GUIDED; PX4: OFFBOARD refused without a
setpoint stream) with trivial kinematics. The same checks against the real ``goalswarm sitl``
process are in tests/integration/test_companion_link.py.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as m2

from companion.core.types import VelocityCommand
from companion.link.mavlink import (
    AutopilotCommandError,
    AutopilotLink,
    AutopilotLinkError,
    MavResult,
    StreamPolicy,
)
from companion.link.mavlink_flight import FlightController
from companion.link.mavlink_modes import (
    ARDUCOPTER_MODES,
    Flavor,
    enu_to_ned_velocity,
    mode_name,
    ned_to_enu_position,
    ned_to_enu_yaw,
    px4_custom_mode,
)
from companion.mission_config import LinkConfig
from tests.conftest import free_port

FAST = LinkConfig(
    connect_timeout_s=5,
    ready_timeout_s=5,
    takeoff_timeout_s=10,
    land_timeout_s=10,
    command_timeout_s=0.3,
    px4_prestream_s=0.3,
    climb_speed_m_s=2.0,
)


class FakeAutopilot:
    """Minimal autopilot: heartbeat, local position, modes, arming, takeoff, velocity, land."""

    def __init__(self, flavor: Flavor, port: int) -> None:
        self.flavor = flavor
        url = f"tcpin:127.0.0.1:{port}" if flavor is Flavor.ARDUPILOT else f"udpout:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(
            url, source_system=1, source_component=1, dialect="ardupilotmega"
        )
        self.mode = "STABILIZE" if flavor is Flavor.ARDUPILOT else "POSCTL"
        self.armed = False
        self.pos = [0.0, 0.0, 0.0]  # NED
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.takeoff_alt: float | None = None
        self.last_sp = -math.inf
        self.setpoints: list[tuple[float, ...]] = []
        self.mount_pitch_deg: float | None = None
        self.gimbal_controller: tuple[int, int] | None = None
        self.timesync_replies = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def custom_mode(self) -> int:
        if self.flavor is Flavor.ARDUPILOT:
            return ARDUCOPTER_MODES[self.mode]
        main, _, sub = self.mode.partition(".")
        return px4_custom_mode(main, sub or None)

    def _run(self) -> None:
        next_hb = 0.0
        last = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._telemetry()
                next_hb = now + 0.1
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            while msg is not None:
                self._handle(msg, now)
                msg = self.conn.recv_match(blocking=False)
            dt = time.monotonic() - last
            last = time.monotonic()
            self._step(dt, now)

    def _telemetry(self) -> None:
        mav = self.conn.mav
        ap = m2.MAV_AUTOPILOT_ARDUPILOTMEGA if self.flavor is Flavor.ARDUPILOT else m2.MAV_AUTOPILOT_PX4
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        try:
            mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode(), m2.MAV_STATE_ACTIVE)
            mav.local_position_ned_send(0, *self.pos, *self.vel)
            mav.attitude_send(0, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0)
            landed = m2.MAV_LANDED_STATE_IN_AIR if self.pos[2] < -0.05 else m2.MAV_LANDED_STATE_ON_GROUND
            mav.extended_sys_state_send(0, landed)
            mav.home_position_send(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            if self.flavor is Flavor.ARDUPILOT:
                mav.ekf_status_report_send(
                    m2.EKF_ATTITUDE | m2.EKF_VELOCITY_HORIZ | m2.EKF_POS_HORIZ_REL, 0, 0, 0, 0, 0
                )
            mav.timesync_send(0, 123)
        except OSError:
            pass

    def _ack(self, cmd: int, result: int) -> None:
        self.conn.mav.command_ack_send(cmd, result)

    def _handle(self, msg, now: float) -> None:  # noqa: C901 - a small dispatcher
        kind = msg.get_type()
        if kind == "TIMESYNC" and msg.tc1 != 0 and msg.ts1 == 123:
            self.timesync_replies += 1
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.last_sp = now
            self.setpoints.append((msg.vx, msg.vy, msg.vz, msg.yaw_rate, msg.type_mask))
            if self.mode in ("GUIDED", "OFFBOARD") and self.takeoff_alt is None:
                self.vel = [msg.vx, msg.vy, msg.vz]
        elif kind == "COMMAND_LONG":
            c = msg.command
            ok, no = m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_DENIED
            if c == m2.MAV_CMD_DO_SET_MODE:
                if self.flavor is Flavor.ARDUPILOT:
                    name = mode_name(Flavor.ARDUPILOT, int(msg.param2))
                else:
                    name = mode_name(Flavor.PX4, (int(msg.param2) << 16) | (int(msg.param3) << 24))
                if name == "OFFBOARD" and now - self.last_sp > 0.5:
                    self._ack(c, no)
                    return
                self.mode = name
                self._ack(c, ok)
            elif c == m2.MAV_CMD_COMPONENT_ARM_DISARM:
                self.armed = msg.param1 == 1
                self._ack(c, ok)
            elif c == m2.MAV_CMD_NAV_TAKEOFF:
                good = self.armed and self.mode == "GUIDED"
                if good:
                    self.takeoff_alt = msg.param7
                self._ack(c, ok if good else no)
            elif c == m2.MAV_CMD_NAV_LAND:
                self.mode = "LAND"
                self._ack(c, ok)
            elif c == m2.MAV_CMD_DO_MOUNT_CONTROL:
                self.mount_pitch_deg = msg.param1
                self._ack(c, ok)
            elif c == m2.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
                self.gimbal_controller = (
                    (msg.get_srcSystem(), msg.get_srcComponent()) if msg.param1 == -2 else None
                )
                self._ack(c, ok)
            elif c == m2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                # gimbal v2: only the component in primary control moves the gimbal
                if self.gimbal_controller == (msg.get_srcSystem(), msg.get_srcComponent()):
                    self.mount_pitch_deg = msg.param1
                self._ack(c, ok)
            else:
                self._ack(c, ok)

    def _step(self, dt: float, now: float) -> None:
        if not self.armed:
            self.vel = [0.0, 0.0, 0.0]
        elif self.takeoff_alt is not None:
            self.vel = [0.0, 0.0, -2.0]
            if -self.pos[2] >= self.takeoff_alt:
                self.takeoff_alt = None
                self.vel = [0.0, 0.0, 0.0]
        elif self.mode in ("LAND", "AUTO.LAND"):
            self.vel = [0.0, 0.0, 2.0]
        elif self.mode not in ("GUIDED", "OFFBOARD") or now - self.last_sp > 0.5:
            self.vel = [0.0, 0.0, 0.0]
        for i in range(3):
            self.pos[i] += self.vel[i] * dt
        if self.pos[2] > 0.0:
            self.pos[2] = 0.0
            if self.mode in ("LAND", "AUTO.LAND"):
                self.armed = False

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=2)
        self.conn.close()


def _connect(flavor: Flavor) -> tuple[FakeAutopilot, AutopilotLink]:
    if flavor is Flavor.ARDUPILOT:
        port = free_port()
        ap = FakeAutopilot(flavor, port)
        link = AutopilotLink(f"tcp:127.0.0.1:{port}", FAST, 20.0, source_system=1)
    else:
        port = free_port(__import__("socket").SOCK_DGRAM)
        link = AutopilotLink(f"udpin:127.0.0.1:{port}", FAST, 20.0, source_system=1)
        ap = FakeAutopilot(flavor, port)
    return ap, link


@pytest.fixture(params=[Flavor.ARDUPILOT, Flavor.PX4], ids=["ardupilot", "px4"])
def flying(request):
    ap, link = _connect(request.param)
    try:
        assert link.connect() is request.param
        yield ap, link
    finally:
        link.close()
        ap.close()


def test_frames_ned_enu() -> None:
    """NED north/east/down maps to ENU east/north/up; yaw 0 (north) is ENU pi/2; yaw rate flips."""
    assert ned_to_enu_position(1.0, 2.0, -3.0) == (2.0, 1.0, 3.0)
    assert ned_to_enu_yaw(0.0) == pytest.approx(math.pi / 2)
    assert ned_to_enu_yaw(math.pi / 2) == pytest.approx(0.0)
    assert enu_to_ned_velocity(1.0, 2.0, 0.5, 0.3) == (2.0, 1.0, -0.5, -0.3)
    assert mode_name(Flavor.PX4, px4_custom_mode("AUTO", "LAND")) == "AUTO.LAND"
    assert mode_name(Flavor.ARDUPILOT, 4) == "GUIDED"


def test_connect_timeout_is_one_line_error() -> None:
    """No autopilot on the port: AutopilotLinkError with a one-line message, not a hang."""
    port = free_port(__import__("socket").SOCK_DGRAM)
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", LinkConfig(connect_timeout_s=0.5), 10.0, 1)
    with pytest.raises(AutopilotLinkError, match="no autopilot heartbeat") as err:
        link.connect()
    assert "\n" not in str(err.value)


def test_takeoff_velocity_takeover_land(flying) -> None:
    """Per-flavour takeoff, ENU velocity reaches the autopilot as NED, a mode change away from
    GUIDED/OFFBOARD stops commanding at once, its return resumes, landing ends disarmed."""
    ap, link = flying
    fc = FlightController(link)
    st = fc.takeoff(1.3)
    assert st.pose is not None and st.pose.z_m >= 1.1
    assert link.commanding()
    assert ap.mode in ("GUIDED", "OFFBOARD") and ap.armed
    # velocity: ENU +x (east) = NED +y
    assert link.set_velocity(VelocityCommand(vx_m_s=0.5, yaw_rate_rad_s=0.2))
    time.sleep(0.5)
    vx, vy, vz, yaw_rate, mask = ap.setpoints[-1]
    assert (vx, vy, vz) == pytest.approx((0.0, 0.5, 0.0)) and yaw_rate == pytest.approx(-0.2)
    assert mask == 0x05C7
    assert link.state().pose.x_m > 0.05
    # the stream keeps going at >= 10 Hz
    n0 = len(ap.setpoints)
    time.sleep(0.5)
    assert len(ap.setpoints) - n0 >= 5
    # pilot takes over
    ap.mode = "LOITER" if ap.flavor is Flavor.ARDUPILOT else "POSCTL"
    link.wait_until(lambda s: s.mode == ap.mode, 2.0, "takeover")
    assert not link.commanding() and link.taken_over()
    assert not link.set_velocity(VelocityCommand(vx_m_s=1.0))
    n0 = len(ap.setpoints)
    time.sleep(0.4)
    if ap.flavor is Flavor.ARDUPILOT:
        assert len(ap.setpoints) == n0
    else:  # PX4 keep-alive so OFFBOARD can be selected again: zero velocity only
        assert all(sp[:4] == (0.0, 0.0, 0.0, 0.0) for sp in ap.setpoints[n0:])
    # mode given back
    ap.mode = "GUIDED" if ap.flavor is Flavor.ARDUPILOT else "OFFBOARD"
    link.wait_until(lambda s: s.mode == ap.mode, 2.0, "mode back")
    assert link.commanding()
    # gimbal and timesync
    link.set_camera_pitch(math.radians(-30))
    time.sleep(0.3)
    assert ap.mount_pitch_deg == pytest.approx(-30.0)
    assert ap.timesync_replies > 0
    st = fc.land()
    assert not st.armed or st.landed
    assert link.state().mode in ("LAND", "AUTO.LAND")
    assert not link.commanding()


def test_ardupilot_takeoff_refused_outside_guided() -> None:
    """A command the autopilot refuses becomes an AutopilotCommandError naming it, its MAV_RESULT a field."""
    ap, link = _connect(Flavor.ARDUPILOT)
    try:
        link.connect()
        with pytest.raises(AutopilotCommandError, match="NAV_TAKEOFF") as info:
            link.require_accepted(m2.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 1.0), "NAV_TAKEOFF")
        err = info.value
        assert isinstance(err, AutopilotLinkError) and err.command == m2.MAV_CMD_NAV_TAKEOFF
        assert err.result is MavResult.DENIED
        assert f"(MAV_RESULT {int(err.result)})" in str(err)
    finally:
        link.close()
        ap.close()


def test_stream_policy_off_sends_nothing(flying) -> None:
    """Before takeoff (policy OFF) no setpoint leaves the link."""
    ap, link = flying
    link.set_stream(StreamPolicy.OFF)
    assert not link.set_velocity(VelocityCommand(vx_m_s=1.0))
    time.sleep(0.3)
    assert ap.setpoints == []
    with pytest.raises(AutopilotLinkError, match="non-finite"):
        link.set_velocity(VelocityCommand(vx_m_s=math.nan))


@pytest.mark.slow
def test_tcp_link_lost_and_reconnected() -> None:
    """The autopilot's TCP end goes away: the link reports lost, commanding stops, and when an
    autopilot listens again on the port the link reopens, connects and commands again."""
    port = free_port()
    ap = FakeAutopilot(Flavor.ARDUPILOT, port)
    cfg = FAST.model_copy(update={"link_lost_s": 0.5})
    link = AutopilotLink(f"tcp:127.0.0.1:{port}", cfg, 20.0, source_system=1)
    try:
        link.connect()
        FlightController(link).takeoff(1.0)
        ap.close()
        link.wait_until(lambda s: not s.connected, 3.0, "link lost")
        assert not link.commanding()
        ap = FakeAutopilot(Flavor.ARDUPILOT, port)
        ap.mode, ap.armed, ap.pos = "GUIDED", True, [0.0, 0.0, -1.0]
        st = link.wait_until(lambda s: s.connected, 10.0, "link back")
        assert st.reconnects >= 1 and st.mode == "GUIDED"
        assert link.set_velocity(VelocityCommand(vx_m_s=0.2))
    finally:
        link.close()
        ap.close()
