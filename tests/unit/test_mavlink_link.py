"""AutopilotLink and FlightController against a small in-test MAVLink autopilot on loopback.

The in-test autopilot follows the documented rules the link must respect (ArduPilot: takeoff
only armed in GUIDED, velocity setpoints only in GUIDED; PX4: OFFBOARD refused without a
setpoint stream) with trivial kinematics. The same checks against the real ``goalswarm sitl``
process are in tests/integration/test_companion_link.py.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as m2

from companion.core.types import VelocityCommand
from companion.link.mavlink import (
    HOLD_TYPE_MASK,
    VELOCITY_TYPE_MASK,
    AutopilotCommandError,
    AutopilotLink,
    AutopilotLinkError,
    MavResult,
    StreamPolicy,
)
from companion.link.mavlink_flight import FlightController
from companion.link.mavlink_modes import (
    Flavor,
    enu_to_ned_velocity,
    mode_name,
    ned_to_enu_position,
    ned_to_enu_yaw,
    px4_custom_mode,
)
from companion.link.mavlink_state import CURRENT_MODE_ID, TelemetryState
from companion.mission_config import LinkConfig
from tests.conftest import free_port
from tests.unit.mavlink_helpers import (
    FAST,
    FakeAutopilot,
)


def _connect(
    flavor: Flavor, mavlink2: bool = False, cfg: LinkConfig = FAST, **fake: Any
) -> tuple[FakeAutopilot, AutopilotLink]:
    if flavor is Flavor.ARDUPILOT:
        port = free_port()
        ap = FakeAutopilot(flavor, port, mavlink2, **fake)
        link = AutopilotLink(f"tcp:127.0.0.1:{port}", cfg, 20.0, source_system=1)
    else:
        port = free_port(__import__("socket").SOCK_DGRAM)
        link = AutopilotLink(f"udpin:127.0.0.1:{port}", cfg, 20.0, source_system=1)
        ap = FakeAutopilot(flavor, port, mavlink2, **fake)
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


@pytest.mark.parametrize("flavor", [Flavor.ARDUPILOT, Flavor.PX4], ids=["ardupilot", "px4"])
def test_px4_zero_velocity_holds_the_position_once_braked(flavor: Flavor) -> None:
    """PX4 drifts under a zero-velocity setpoint: once stopped, the link streams a horizontal
    position hold at the stop (velocity feed-forward and climb rate kept), a horizontal command
    ends it; ArduPilot (holds by itself) only ever gets velocities."""
    ap, link = _connect(flavor)
    try:
        link.connect()
        FlightController(link).takeoff(1.3)
        assert link.set_velocity(VelocityCommand(vx_m_s=0.5))
        time.sleep(0.3)
        assert ap.setpoints[-1][4] == VELOCITY_TYPE_MASK
        assert link.set_velocity(VelocityCommand(vz_m_s=0.2, yaw_rate_rad_s=0.3))
        time.sleep(0.4)  # the in-test vehicle stops at once
        vx, vy, vz, yaw_rate, mask = ap.setpoints[-1]
        assert (vx, vy, vz) == pytest.approx((0.0, 0.0, -0.2)) and yaw_rate == pytest.approx(-0.3)
        if flavor is Flavor.ARDUPILOT:
            assert all(sp[4] == VELOCITY_TYPE_MASK for sp in ap.setpoints)
            return
        assert mask == HOLD_TYPE_MASK  # x, y used; z, accelerations, yaw ignored
        hold = ap.positions[-1]
        assert hold == pytest.approx((ap.pos[0], ap.pos[1]), abs=0.05) and hold[1] > 0.1
        time.sleep(0.3)
        assert ap.positions[-1] == hold  # latched, not following the vehicle
        assert link.set_velocity(VelocityCommand(vy_m_s=0.5))
        assert ap.setpoints[-1][4] == VELOCITY_TYPE_MASK or _wait(
            lambda: ap.setpoints[-1][4] == VELOCITY_TYPE_MASK, 1.0
        )
    finally:
        link.close()
        ap.close()


def test_px4_hold_latches_on_time_when_the_drift_is_faster_than_the_speed_threshold() -> None:
    """A vehicle drifting at 0.3 m/s under zero velocity never gets below px4_hold_speed_m_s: the
    hold is latched px4_hold_after_s after the command became zero, and the drift stops."""
    ap, link = _connect(Flavor.PX4, drift_ned_m_s=(0.3, 0.0))
    try:
        link.connect()
        FlightController(link).takeoff(1.3)
        assert link.set_velocity(VelocityCommand(vx_m_s=0.5))
        time.sleep(0.3)
        t0 = time.monotonic()
        link.hover()
        assert _wait(lambda: ap.setpoints[-1][4] == HOLD_TYPE_MASK, 3.0)
        assert time.monotonic() - t0 >= 0.5 * FAST.px4_hold_after_s
        n0 = ap.pos[0]
        time.sleep(0.5)
        assert abs(ap.pos[0] - n0) < 0.02  # held: no more drift north
    finally:
        link.close()
        ap.close()


def test_px4_hold_can_be_switched_off() -> None:
    """``px4_hold_position: false``: zero velocity stays a plain velocity setpoint."""
    ap, link = _connect(Flavor.PX4, cfg=FAST.model_copy(update={"px4_hold_position": False}))
    try:
        link.connect()
        FlightController(link).takeoff(1.3)
        link.hover()
        time.sleep(0.4)
        assert all(sp[4] == VELOCITY_TYPE_MASK for sp in ap.setpoints)
    finally:
        link.close()
        ap.close()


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


@pytest.fixture(params=[Flavor.ARDUPILOT, Flavor.PX4], ids=["ardupilot", "px4"])
def flying_v2(request):
    """As ``flying``, the autopilot speaking MAVLink 2 (as real ones do)."""
    ap, link = _connect(request.param, mavlink2=True)
    try:
        assert link.connect() is request.param
        yield ap, link
    finally:
        link.close()
        ap.close()


def test_obstacle_distance_stream_from_the_writer_thread(flying_v2) -> None:
    """One set of sectors is repeated by the link's own thread as OBSTACLE_DISTANCE (72 x 5 deg,
    body FRD, cm, the given limits); both flavours. The caller never sends it itself."""
    ap, link = flying_v2
    link.enable_obstacles(10.0, 30.0)
    link.wait_until(lambda st: st.pose is not None, 5.0, "a position")
    d = np.full(72, 501, dtype=np.uint16)
    d[0], d[36] = 150, 65535
    assert link.set_obstacles(d, 50, 500)
    deadline = time.monotonic() + 10.0
    while len(ap.obstacles) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(ap.obstacles) >= 3
    msg = ap.obstacles[-1][1]
    assert msg.frame == m2.MAV_FRAME_BODY_FRD and msg.increment == 5 and msg.increment_f == 5.0
    assert (msg.min_distance, msg.max_distance) == (50, 500)
    assert msg.distances[0] <= 150 and msg.distances[36] == 65535 and msg.distances[18] == 501
    assert link.set_obstacles(np.zeros(10, dtype=np.uint16), 50, 500) is False  # wrong shape: dropped


def test_stale_obstacles_are_not_sent(flying_v2) -> None:
    """Sectors older than max_age_s are not repeated: the autopilot's own timeout then acts."""
    ap, link = flying_v2
    link.enable_obstacles(20.0, 0.2)
    link.wait_until(lambda st: st.pose is not None, 5.0, "a position")
    assert link.set_obstacles(np.full(72, 300, dtype=np.uint16), 50, 500)
    time.sleep(0.6)
    n = len(ap.obstacles)
    time.sleep(0.5)
    assert len(ap.obstacles) == n


def _wait(pred, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.02)
    return pred()


@pytest.mark.parametrize("flavor", [Flavor.ARDUPILOT, Flavor.PX4], ids=["ardupilot", "px4"])
def test_gimbal_refused_means_fixed_camera(flavor: Flavor, caplog) -> None:
    """A vehicle without a mount answers the gimbal command FAILED / UNSUPPORTED: the companion
    treats the camera as fixed (pitch = fixed_camera_pitch_deg in the pose), says so once, and
    sends no more gimbal commands."""
    cfg = FAST.model_copy(update={"fixed_camera_pitch_deg": -20.0})
    ap, link = _connect(flavor, cfg=cfg, mount=False)
    gimbal = (m2.MAV_CMD_DO_MOUNT_CONTROL, m2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW)
    try:
        link.connect()
        assert link.fixed_camera_pitch_rad is None  # nothing known yet
        link.set_camera_pitch(math.radians(-30))
        assert _wait(lambda: any(c in gimbal for c, _ in ap.commands))
        with caplog.at_level("WARNING"):
            assert _wait(lambda: link.fixed_camera_pitch_rad is not None)
        assert link.fixed_camera_pitch_rad == pytest.approx(math.radians(-20.0))
        sent = sum(c in gimbal for c, _ in ap.commands)
        link.set_camera_pitch(math.radians(0))
        link.set_camera_pitch(math.radians(-60))
        time.sleep(0.3)
        assert sum(c in gimbal for c, _ in ap.commands) == sent  # no more gimbal commands
        assert link.state().pose.cam_pitch_rad == pytest.approx(math.radians(-20.0))
        assert sum("fixed camera" in r.getMessage() for r in caplog.records) == 1
        # a vehicle without a mount is never asked for a gimbal attitude (it would answer in STATUSTEXT)
        assert not _interval_requested(ap, m2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS)
    finally:
        link.close()
        ap.close()


def test_gimbal_accepted_keeps_the_gimbal(flying) -> None:
    ap, link = flying
    link.set_camera_pitch(math.radians(-30))
    assert _wait(lambda: ap.mount_pitch_deg is not None or ap.gimbal_controller is not None)
    time.sleep(0.3)
    link.set_camera_pitch(math.radians(-30))
    assert link.fixed_camera_pitch_rad is None
    # a gimbal that answered is asked for its attitude (ArduCopter streams it only in EXTRA3)
    assert _wait(lambda: _interval_requested(ap, m2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS))


def test_px4_gimbal_control_is_taken_with_the_links_own_ids() -> None:
    """Gimbal protocol v2 on PX4: DO_GIMBAL_MANAGER_CONFIGURE names the link's own system and
    component as the primary (-2, "set itself", would make PX4's own 1/1 the primary: PX4 1.15
    then denies the link's PITCHYAW), so the pitch command moves the gimbal."""
    ap, link = _connect(Flavor.PX4)
    try:
        link.connect()
        link.set_camera_pitch(math.radians(-30))
        assert _wait(lambda: ap.mount_pitch_deg is not None)
        assert ap.gimbal_controller == (link.source_system, FAST.source_component)
        assert ap.mount_pitch_deg == pytest.approx(-30.0)
        time.sleep(0.2)
        assert link.fixed_camera_pitch_rad is None
    finally:
        link.close()
        ap.close()


def _interval_requested(ap, msg_id: int) -> bool:
    return any(c == m2.MAV_CMD_SET_MESSAGE_INTERVAL and int(p[0]) == msg_id for c, p in ap.commands)


def test_origin_only_when_the_vehicle_has_none() -> None:
    """SET_GPS_GLOBAL_ORIGIN is sent only after origin_wait_s without the vehicle's own origin or
    home; a vehicle that reports its GPS_GLOBAL_ORIGIN gets none (only DO_SET_HOME)."""
    cfg = FAST.model_copy(update={"origin_wait_s": 0.5})
    for has_origin, expect in ((True, 0), (False, 1)):
        ap, link = _connect(Flavor.ARDUPILOT, cfg=cfg, home=False, origin=has_origin)
        try:
            link.connect()
            FlightController(link).wait_ready()
            assert ap.origins_received == expect, has_origin
            assert any(c == m2.MAV_CMD_DO_SET_HOME for c, _ in ap.commands)
        finally:
            link.close()
            ap.close()


def test_a_vehicle_with_a_gps_receiver_gets_longer_to_set_its_own_origin() -> None:
    """A vehicle reporting a GPS receiver without a fix (ArduCopter SITL sets its origin from GPS ~19 s
    after boot) is not given an origin after origin_wait_s, only after origin_wait_gps_s."""
    cfg = FAST.model_copy(update={"origin_wait_s": 0.2, "origin_wait_gps_s": 1.5, "ready_timeout_s": 10.0})
    ap, link = _connect(Flavor.ARDUPILOT, cfg=cfg, home=False, gps_no_fix=True)
    try:
        link.connect()
        t0 = time.monotonic()
        FlightController(link).wait_ready()
        assert ap.origins_received == 1
        assert (
            time.monotonic() - t0 >= 1.5
        )  # not at origin_wait_s (a lower bound only: never a timing upper bound)
    finally:
        link.close()
        ap.close()


def test_home_in_time_means_no_origin_sent() -> None:
    ap, link = _connect(Flavor.ARDUPILOT, cfg=FAST.model_copy(update={"origin_wait_s": 0.5}))
    try:
        link.connect()
        FlightController(link).wait_ready()
        time.sleep(0.6)
        assert ap.origins_received == 0
        assert not any(c == m2.MAV_CMD_DO_SET_HOME for c, _ in ap.commands)
    finally:
        link.close()
        ap.close()


def test_px4_heartbeat_at_telemetry_rate_and_mode_changes_logged(caplog) -> None:
    """PX4: HEARTBEAT (the only carrier of the mode) is asked for at the telemetry rate; every
    mode change the heartbeats show is counted and logged, a failsafe out of OFFBOARD and back too."""
    ap, link = _connect(Flavor.PX4)
    try:
        link.connect()
        assert _wait(
            lambda: any(
                p[0] == m2.MAVLINK_MSG_ID_HEARTBEAT
                for c, p in ap.commands
                if c == m2.MAV_CMD_SET_MESSAGE_INTERVAL
            )
        )
        hb = [
            p
            for c, p in ap.commands
            if c == m2.MAV_CMD_SET_MESSAGE_INTERVAL and p[0] == m2.MAVLINK_MSG_ID_HEARTBEAT
        ]
        assert hb[-1][1] == pytest.approx(1e6 / FAST.telemetry_rate_hz)
        # a real PX4 keeps HEARTBEAT at 1 Hz: CURRENT_MODE (sent on every change) at the same rate; its
        # request follows the heartbeat's in the same burst, so wait for it too
        assert _wait(lambda: _interval_requested(ap, CURRENT_MODE_ID))
        cm = [p for c, p in ap.commands if c == m2.MAV_CMD_SET_MESSAGE_INTERVAL and p[0] == CURRENT_MODE_ID]
        assert cm and cm[-1][1] == pytest.approx(1e6 / FAST.telemetry_rate_hz)
        with caplog.at_level("INFO"):
            n = link.mode_changes
            ap.mode = "OFFBOARD"
            assert _wait(lambda: link.mode_changes == n + 1)
            ap.mode = "POSCTL"
            assert _wait(lambda: link.mode_changes == n + 2)
        assert any("OFFBOARD -> POSCTL" in r.getMessage() for r in caplog.records)
    finally:
        link.close()
        ap.close()


def test_px4_current_mode_shows_a_failsafe_before_the_next_heartbeat() -> None:
    """A real PX4 sends HEARTBEAT at 1 Hz whatever is asked, and CURRENT_MODE at once when its mode
    changes: a failsafe out of OFFBOARD stops the commanding without waiting for the heartbeat."""
    cfg = FAST.model_copy(update={"link_lost_s": 5.0})
    ap, link = _connect(Flavor.PX4, mavlink2=True, cfg=cfg, heartbeat_period_s=3.0, current_mode=True)
    try:
        link.connect()
        ap.mode = "OFFBOARD"
        assert _wait(lambda: link.state().mode == "OFFBOARD")
        link.set_stream(StreamPolicy.GUARDED)
        assert link.commanding()
        hb = ap.last_heartbeat_s
        assert _wait(lambda: ap.last_heartbeat_s > hb)  # just after a heartbeat: the next in 3 s
        t0 = time.monotonic()
        ap.mode = "POSCTL"
        assert _wait(link.taken_over, timeout_s=1.0)
        assert time.monotonic() - t0 < 0.5
        assert link.state().mode == "POSCTL" and not link.commanding()
        assert ap.last_heartbeat_s < t0  # seen from CURRENT_MODE, not from a heartbeat
    finally:
        link.close()
        ap.close()


def test_current_mode_message_sets_the_mode() -> None:
    """CURRENT_MODE (id 436, registered into the link's dialect) carries PX4's custom mode; a zero
    custom mode (an autopilot with standard modes only) leaves the mode as the heartbeat said."""
    tel = TelemetryState(flavor=Flavor.PX4)
    msg = m2.mavlink_map[CURRENT_MODE_ID](0, px4_custom_mode("AUTO", "LAND"), 0)
    assert msg.get_type() == "CURRENT_MODE"
    tel.apply(msg, 1.0)
    assert tel.snapshot(1.0, 3.0).mode == "AUTO.LAND"
    tel.apply(m2.mavlink_map[CURRENT_MODE_ID](0, 0, 0), 1.1)
    assert tel.snapshot(1.1, 3.0).mode == "AUTO.LAND"


def test_setpoint_stream_does_not_wait_for_a_busy_tick(flying_v2) -> None:
    """The writer thread streams setpoints and OBSTACLE_DISTANCE while the caller's thread is busy
    computing (a long tick holding the interpreter) and sends nothing itself."""
    ap, link = flying_v2
    link.set_stream(StreamPolicy.ALWAYS)
    link.enable_obstacles(10.0, 30.0)
    link.wait_until(lambda st: st.pose is not None, 5.0, "a position")
    assert link.set_velocity(VelocityCommand(vx_m_s=0.1))
    assert link.set_obstacles(np.full(72, 300, dtype=np.uint16), 50, 500)
    n_sp, n_ob = len(ap.setpoints), len(ap.obstacles)
    t_end = time.monotonic() + 1.0
    x = 0
    while time.monotonic() < t_end:  # pure-Python work, as an agent tick
        x += sum(i * i for i in range(1000))
    assert len(ap.setpoints) - n_sp >= 5 and len(ap.obstacles) - n_ob >= 3
