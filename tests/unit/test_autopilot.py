"""Autopilot emulation without sockets: modes, arming, setpoint semantics, failsafes, fence, RTL, params."""

from __future__ import annotations

import math
import struct

import pytest

from sitl.autopilot.flavor import ARDUPILOT, PX4, px4_custom_mode
from sitl.autopilot.frames import body_to_enu, enu_to_ned, ned_to_enu, yaw_enu_to_ned, yaw_ned_to_enu
from tests.unit.autopilot_helpers import (
    DT,
    GCS,
    POS_ONLY,
    VEL_ONLY,
    M,
    _in,
    airborne,
    cmd,
    make,
    run,
    set_mode,
    setpoint,
)


def test_frames_roundtrip() -> None:
    """ENU <-> NED: x north = ENU y, y east = ENU x, z down = -ENU z; yaw_ned = pi/2 - yaw_enu."""
    assert enu_to_ned(1.0, 2.0, 3.0) == (2.0, 1.0, -3.0)
    assert ned_to_enu(*enu_to_ned(1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east
    assert yaw_ned_to_enu(yaw_enu_to_ned(0.3)) == pytest.approx(0.3)
    fwd = body_to_enu(1.0, 0.0, 0.0, math.pi / 2)  # facing north
    assert fwd[0] == pytest.approx(0.0, abs=1e-9) and fwd[1] == pytest.approx(1.0)
    right = body_to_enu(0.0, 1.0, 0.0, math.pi / 2)  # right of north is east
    assert right[0] == pytest.approx(1.0) and right[1] == pytest.approx(0.0, abs=1e-9)


def test_heartbeat_encodings() -> None:
    """custom_mode per flavour (ArduPilot GUIDED 4; PX4 main mode in bits 16-23, sub mode 24-31) and armed flag."""
    ap, veh, out = airborne(ARDUPILOT)
    ap.send_built(M.MAVLINK_MSG_ID_HEARTBEAT)
    hb = out.of("HEARTBEAT")[-1]
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 4)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.system_status == M.MAV_STATE_ACTIVE
    px, _, pout = airborne(PX4)
    px.send_built(M.MAVLINK_MSG_ID_HEARTBEAT)
    hb = pout.of("HEARTBEAT")[-1]
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4 and hb.custom_mode == px4_custom_mode(
        4, 3
    )  # AUTO_LOITER after takeoff
    assert PX4.mode("OFFBOARD").custom_mode == 6 << 16 and PX4.mode("AUTO_TAKEOFF").custom_mode == (
        4 << 16
    ) | (2 << 24)


def test_arming_checks() -> None:
    """Arming is refused (with a reason) before the position estimate is ready; disarm in air needs force."""
    ap, veh, out = make(ARDUPILOT)
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED
    assert "PreArm" in out.of("STATUSTEXT")[-1].text
    run(ap, veh, 1.1)
    assert set_mode(ap, out, "RTL") == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_FAILED  # RTL is not armable
    ap, veh, out = airborne(ARDUPILOT)
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_FAILED
    assert "not landed" in out.of("STATUSTEXT")[-1].text
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196) == M.MAV_RESULT_ACCEPTED
    assert not ap.armed


def test_takeoff_preconditions() -> None:
    """ArduPilot NAV_TAKEOFF needs GUIDED and armed; PX4 takes NaN altitude as MIS_TAKEOFF_ALT."""
    ap, veh, out = make(ARDUPILOT)
    run(ap, veh, 1.1)
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_FAILED  # STABILIZE
    px, pveh, pout = make(PX4)
    run(px, pveh, 1.1)
    assert cmd(px, pout, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert cmd(px, pout, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan) == 0
    assert px.mode.name == "AUTO_TAKEOFF"
    run(px, pveh, 4.0)
    assert px.mode.name == "AUTO_LOITER" and abs(pveh.state.z_m - (0.1 + 1.31)) < 0.12


def test_velocity_setpoint_local_and_body() -> None:
    """LOCAL_NED velocity north moves +y (ENU); BODY_NED forward follows the heading."""
    ap, veh, out = airborne(ARDUPILOT)
    y0 = veh.state.y_m
    for _ in range(20):
        setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(0.5, 0.0, 0.0))
        run(ap, veh, 0.1)
    assert veh.state.y_m - y0 > 0.7 and abs(veh.state.x_m) < 0.05
    x0 = veh.state.x_m  # heading is east (yaw 0): body forward = +x
    for _ in range(20):
        setpoint(ap, M.MAV_FRAME_BODY_NED, VEL_ONLY, vel=(0.5, 0.0, 0.0))
        run(ap, veh, 0.1)
    assert veh.state.x_m - x0 > 0.7


def test_position_and_yaw_setpoint() -> None:
    """A LOCAL_NED position target with yaw is reached (NED north 2, east -1 = ENU (-1, 2)); offset frame is relative."""
    ap, veh, out = airborne(ARDUPILOT)
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, POS_ONLY & ~1024, pos=(2.0, -1.0, -1.6), yaw=math.pi)  # yaw south
    run(ap, veh, 8.0)
    s = veh.state
    assert (s.x_m, s.y_m, s.z_m) == pytest.approx((-1.0, 2.0, 1.6), abs=0.05)
    assert yaw_enu_to_ned(s.yaw_rad) == pytest.approx(-math.pi, abs=0.05) or yaw_enu_to_ned(
        s.yaw_rad
    ) == pytest.approx(math.pi, abs=0.05)
    setpoint(ap, M.MAV_FRAME_LOCAL_OFFSET_NED, POS_ONLY, pos=(0.0, 1.0, 0.0))
    run(ap, veh, 6.0)
    assert veh.state.x_m == pytest.approx(0.0, abs=0.05)


def test_setpoints_ignored_outside_guided_and_bad_dropped() -> None:
    """ArduPilot ignores setpoints outside GUIDED; NaN / absurd / acceleration-only setpoints are dropped and counted."""
    ap, veh, out = airborne(ARDUPILOT)
    assert set_mode(ap, out, "LOITER") == M.MAV_RESULT_ACCEPTED
    y0 = veh.state.y_m
    for _ in range(10):
        setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(1.0, 0.0, 0.0))
        run(ap, veh, 0.1)
    assert abs(veh.state.y_m - y0) < 0.02 and ap.counters["ignored_setpoint"] == 10
    set_mode(ap, out, "GUIDED")
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(math.nan, 0.0, 0.0))
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, POS_ONLY, pos=(1e9, 0.0, 0.0))
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, 0b1100_0011_1111)  # acceleration only
    setpoint(ap, 99, VEL_ONLY, vel=(1.0, 0.0, 0.0))
    assert ap.counters["bad_setpoint"] == 4


def test_guided_velocity_timeout_stops() -> None:
    """ArduPilot GUIDED: a velocity target stops after GUID_TIMEOUT (3 s) without updates."""
    ap, veh, out = airborne(ARDUPILOT)
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(0.5, 0.0, 0.0))
    run(ap, veh, 2.5)
    assert veh.state.vy_m_s > 0.4
    run(ap, veh, 2.0)
    assert abs(veh.state.vy_m_s) < 0.1 and ap.mode.name == "GUIDED"


def test_px4_offboard_needs_stream_and_loss_failsafe() -> None:
    """PX4 refuses OFFBOARD without a recent setpoint; losing the stream for COM_OF_LOSS_T switches to hold."""
    ap, veh, out = airborne(PX4)
    run(ap, veh, 1.5)
    assert set_mode(ap, out, "OFFBOARD") == M.MAV_RESULT_DENIED
    assert "Offboard" in out.of("STATUSTEXT")[-1].text
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(0.0, 0.0, 0.0))
    assert set_mode(ap, out, "OFFBOARD") == M.MAV_RESULT_ACCEPTED
    run(ap, veh, 1.2)
    assert ap.mode.name == "POSCTL"  # COM_OBL_RC_ACT = 0
    assert "offboard signal lost" in out.of("STATUSTEXT")[-1].text


def test_geofence_ceiling() -> None:
    """Climbing past the fence ceiling (max_alt_m above the floor) is stopped, with a STATUSTEXT."""
    ap, veh, out = airborne(ARDUPILOT)
    for _ in range(60):
        setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(0.0, 0.0, -1.0))
        run(ap, veh, 0.1)
    assert veh.state.z_m <= ap.cfg.max_alt_m + 0.02
    assert any("Fence" in m.text for m in out.of("STATUSTEXT"))


def test_rtl_climbs_returns_lands_disarms() -> None:
    """RTL: climb to RTL_ALT, fly home, land, disarm."""
    ap, veh, out = airborne(ARDUPILOT, alt_m=1.0)
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, POS_ONLY, pos=(2.0, 2.0, -1.1))
    run(ap, veh, 6.0)
    assert cmd(ap, out, M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
    peak = 0.0
    for _ in range(400):
        run(ap, veh, DT)
        peak = max(peak, veh.state.z_m)
        if not ap.armed:
            break
    assert peak >= 0.1 + 2.0 - 0.12  # RTL_ALT 200 cm above home
    assert not ap.armed and math.hypot(veh.state.x_m, veh.state.y_m) < 0.15


def test_params_protocol() -> None:
    """PARAM_REQUEST_LIST sends every parameter with count/index; PX4 INT32 is bytewise; bad PARAM_SET is ignored."""
    ap, veh, out = make(PX4)
    ap.handle(_in(GCS.param_request_list_encode(1, 1)))
    values = out.of("PARAM_VALUE")
    assert len(values) == len(ap.params) and [v.param_index for v in values] == list(range(len(ap.params)))
    sysid = next(v for v in values if v.param_id == "MAV_SYS_ID")
    assert sysid.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    ap.handle(_in(GCS.param_set_encode(1, 1, b"COM_OF_LOSS_T", 2.5, M.MAV_PARAM_TYPE_REAL32)))
    assert ap.param("COM_OF_LOSS_T") == 2.5 and out.of("PARAM_VALUE")[-1].param_value == 2.5
    ap.handle(_in(GCS.param_set_encode(1, 1, b"COM_OF_LOSS_T", math.nan, M.MAV_PARAM_TYPE_REAL32)))
    assert ap.param("COM_OF_LOSS_T") == 2.5
    n = len(out.sent)
    ap.handle(_in(GCS.param_set_encode(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)))
    assert len(out.sent) == n
    ap.handle(_in(GCS.param_request_read_encode(1, 1, b"", 3)))
    assert out.of("PARAM_VALUE")[-1].param_index == 3


def test_requests_mission_gimbal_unknown() -> None:
    """REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, MISSION_COUNT 0, gimbal pitch, and UNSUPPORTED for unknown commands."""
    ap, veh, out = make(ARDUPILOT)
    assert (
        cmd(ap, out, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == M.MAV_RESULT_ACCEPTED
    )
    av = out.of("AUTOPILOT_VERSION")[-1]
    assert (
        av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    )
    assert (
        cmd(ap, out, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 50_000)
        == M.MAV_RESULT_ACCEPTED
    )
    assert ap.streams.interval(M.MAVLINK_MSG_ID_ATTITUDE) == pytest.approx(0.05)
    for mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE):
        ap.handle(_in(GCS.mission_request_list_encode(1, 1, mtype)))
        mc = out.of("MISSION_COUNT")[-1]
        assert mc.count == 0 and mc.mission_type == mtype
    assert cmd(ap, out, M.MAV_CMD_DO_MOUNT_CONTROL, -45.0, 0, 0, 0, 0, 0, 2) == M.MAV_RESULT_ACCEPTED
    run(ap, veh, 1.0)
    assert veh.state.cam_pitch_rad == pytest.approx(math.radians(-45.0), abs=1e-3)
    assert cmd(ap, out, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -200.0) == M.MAV_RESULT_ACCEPTED  # clipped
    run(ap, veh, 1.0)
    assert veh.state.cam_pitch_rad == pytest.approx(math.radians(-90.0), abs=1e-3)
    assert cmd(ap, out, 31999) == M.MAV_RESULT_UNSUPPORTED
    ap.handle(_in(GCS.timesync_encode(0, 12345)))
    assert out.of("TIMESYNC")[-1].ts1 == 12345
    ap.handle(_in(GCS.set_gps_global_origin_encode(1, 0, 0, 0, 0)))  # origin already set: reported back
    assert out.of("GPS_GLOBAL_ORIGIN")[-1].latitude == int(ap.geo.lat_deg * 1e7)


def test_command_int_and_global_setpoint() -> None:
    """COMMAND_INT reaches the same handlers; SET_POSITION_TARGET_GLOBAL_INT (relative alt) flies to lat/lon."""
    ap, veh, out = airborne(ARDUPILOT)
    lat, lon, _ = ap.geo.to_geodetic(1.0, -1.0, 0.0)
    mask = POS_ONLY
    msg = GCS.set_position_target_global_int_encode(
        0,
        1,
        1,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mask,
        int(lat * 1e7),
        int(lon * 1e7),
        1.2,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    ap.handle(_in(msg))
    run(ap, veh, 8.0)
    assert (veh.state.x_m, veh.state.y_m, veh.state.z_m) == pytest.approx((1.0, -1.0, 0.1 + 1.2), abs=0.05)
    ap.handle(
        _in(GCS.command_int_encode(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    )
    assert out.of("COMMAND_ACK")[-1].result == M.MAV_RESULT_ACCEPTED and ap.mode.name == "LAND"


def test_setpoint_during_guided_takeoff_ends_it() -> None:
    """ArduPilot: once airborne, a GUIDED setpoint replaces the takeoff (Copter switches sub mode)."""
    ap, veh, out = make(ARDUPILOT)
    run(ap, veh, 1.1)
    set_mode(ap, out, "GUIDED")
    cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert cmd(ap, out, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == M.MAV_RESULT_ACCEPTED
    run(ap, veh, 0.8)
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(0.0, 0.0, 0.0))
    run(ap, veh, 3.0)
    assert ap.takeoff_goal_z_m is None and veh.state.z_m < 1.2


def test_attitude_tilts_with_acceleration() -> None:
    """ATTITUDE pitch is nose-down while accelerating forward (FRD), level when hovering."""
    ap, veh, out = airborne(ARDUPILOT)  # facing east
    assert ap.roll_pitch_rad == pytest.approx((0.0, 0.0), abs=0.01)
    setpoint(ap, M.MAV_FRAME_BODY_NED, VEL_ONLY, vel=(1.0, 0.0, 0.0))
    run(ap, veh, 0.2)
    roll, pitch = ap.roll_pitch_rad
    assert pitch < -0.05 and abs(roll) < 0.01


def test_stream_rates() -> None:
    """REQUEST_DATA_STREAM speeds up (never slows) and stops stream groups; SET_MESSAGE_INTERVAL -1 stops one, HEARTBEAT stays."""
    ap, veh, out = make(ARDUPILOT)
    ap.handle(_in(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 20, 1)))
    assert ap.streams.interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == pytest.approx(0.05)
    ap.handle(_in(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_POSITION, 4, 1)))  # a slower GCS
    assert ap.streams.interval(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED) == pytest.approx(0.05)
    ap.handle(_in(GCS.request_data_stream_encode(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0)))
    assert ap.streams.interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT) == 0.0
    assert (
        cmd(ap, out, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, -1) == M.MAV_RESULT_ACCEPTED
    )
    assert cmd(ap, out, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0) == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000) == M.MAV_RESULT_DENIED
    out.sent.clear()
    for k in range(31):
        ap.telemetry(k * 0.1)
    counts = {n: len(out.of(n)) for n in ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED")}
    assert counts["HEARTBEAT"] == 4 and counts["LOCAL_POSITION_NED"] == 0 and 25 <= counts["ATTITUDE"] <= 31


def test_px4_offboard_takeoff_from_ground() -> None:
    """PX4: stream setpoints, OFFBOARD while disarmed, arm, climb by an upward velocity setpoint."""
    ap, veh, out = make(PX4)
    run(ap, veh, 1.1)
    setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY)
    assert set_mode(ap, out, "OFFBOARD") == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    for _ in range(20):
        setpoint(ap, M.MAV_FRAME_LOCAL_NED, VEL_ONLY, vel=(0.0, 0.0, -0.5))
        run(ap, veh, 0.1)
    assert ap.mode.name == "OFFBOARD" and veh.state.z_m > 0.6
    ap.send_built(M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE)
    assert out.of("EXTENDED_SYS_STATE")[-1].landed_state == M.MAV_LANDED_STATE_IN_AIR


def test_no_mount_answers_failed() -> None:
    """ArduPilot without a mount (MNT1_TYPE 0, stock SITL) answers DO_MOUNT_CONTROL with FAILED."""
    ap, _veh, out = make(ARDUPILOT)
    ap.params.set_from_wire("MNT1_TYPE", 0.0, M.MAV_PARAM_TYPE_INT8)
    assert cmd(ap, out, M.MAV_CMD_DO_MOUNT_CONTROL, -30.0, 0, 0, 0, 0, 0, 2) == M.MAV_RESULT_FAILED
