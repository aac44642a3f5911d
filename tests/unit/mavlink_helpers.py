"""The in-test MAVLink autopilot of the link and app tests: a fast LinkConfig and FakeAutopilot
(ArduPilot or PX4 flavour on TCP/UDP loopback). A helper module."""

from __future__ import annotations

import math
import threading
import time

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as m2
from pymavlink.dialects.v20 import development as mavlink2_dev

from companion.link.mavlink_modes import (
    ARDUCOPTER_MODES,
    Flavor,
    mode_name,
    px4_custom_mode,
)
from companion.mission_config import LinkConfig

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

    def __init__(
        self,
        flavor: Flavor,
        port: int,
        mavlink2: bool = False,
        mount: bool = True,
        home: bool = True,
        origin: bool = False,
        gps_no_fix: bool = False,
        heartbeat_period_s: float = 0.1,
        current_mode: bool = False,
        drift_ned_m_s: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.drift_ned_m_s = drift_ned_m_s  # added under a velocity setpoint (PX4 drifts), not a hold
        self.flavor = flavor
        self.heartbeat_period_s = heartbeat_period_s  # a real PX4 1.15: 1 s, whatever is asked
        self.current_mode = current_mode  # send CURRENT_MODE on every mode change (as PX4 1.15)
        self._mode_sent: str | None = None
        self.last_heartbeat_s = -math.inf
        self.gps_no_fix = gps_no_fix  # sends GPS_RAW_INT: a receiver without a fix yet
        self.mount = mount  # False: gimbal commands answered FAILED (ArduPilot) / UNSUPPORTED (PX4)
        self.home = home  # sends HOME_POSITION
        self.origin = origin  # sends GPS_GLOBAL_ORIGIN
        self.origins_received = 0  # SET_GPS_GLOBAL_ORIGIN messages
        self.commands: list[tuple[int, tuple[float, ...]]] = []
        url = f"tcpin:127.0.0.1:{port}" if flavor is Flavor.ARDUPILOT else f"udpout:127.0.0.1:{port}"
        self.conn = mavutil.mavlink_connection(
            url, source_system=1, source_component=1, dialect="ardupilotmega"
        )
        if mavlink2:  # real autopilots speak MAVLink 2 (OBSTACLE_DISTANCE, id 330, needs it)
            self.conn.auto_mavlink_version(bytes([253]))
        self.mode = "STABILIZE" if flavor is Flavor.ARDUPILOT else "POSCTL"
        self.armed = False
        self.pos = [0.0, 0.0, 0.0]  # NED
        self.vel = [0.0, 0.0, 0.0]
        self.yaw = 0.0
        self.takeoff_alt: float | None = None
        self.last_sp = -math.inf
        self.setpoints: list[tuple[float, ...]] = []
        self.positions: list[tuple[float, float]] = []  # the setpoints' x, y (NED; used by a hold)
        self.mount_pitch_deg: float | None = None
        self.gimbal_controller: tuple[int, int] | None = None
        self.timesync_replies = 0
        self.obstacles: list[tuple[float, object]] = []  # (receive time, OBSTACLE_DISTANCE)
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
        next_tel = 0.0
        last = time.monotonic()
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                self._heartbeat()
                self.last_heartbeat_s = now
                next_hb = now + self.heartbeat_period_s
            if now >= next_tel:
                self._telemetry()
                next_tel = now + 0.1
            if self.current_mode and self.mode != self._mode_sent:
                self._mode_sent = self.mode
                try:
                    self.conn.mav.send(
                        mavlink2_dev.MAVLink_current_mode_message(0, self.custom_mode(), self.custom_mode())
                    )
                except OSError:
                    pass
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            while msg is not None:
                self._handle(msg, now)
                msg = self.conn.recv_match(blocking=False)
            dt = time.monotonic() - last
            last = time.monotonic()
            self._step(dt, now)

    def _heartbeat(self) -> None:
        ap = m2.MAV_AUTOPILOT_ARDUPILOTMEGA if self.flavor is Flavor.ARDUPILOT else m2.MAV_AUTOPILOT_PX4
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        try:
            self.conn.mav.heartbeat_send(
                m2.MAV_TYPE_QUADROTOR, ap, base, self.custom_mode(), m2.MAV_STATE_ACTIVE
            )
        except OSError:
            pass

    def _telemetry(self) -> None:
        mav = self.conn.mav
        try:
            mav.local_position_ned_send(0, *self.pos, *self.vel)
            mav.attitude_send(0, 0.0, 0.0, self.yaw, 0.0, 0.0, 0.0)
            landed = m2.MAV_LANDED_STATE_IN_AIR if self.pos[2] < -0.05 else m2.MAV_LANDED_STATE_ON_GROUND
            mav.extended_sys_state_send(0, landed)
            if self.home:
                mav.home_position_send(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
            if self.origin:
                mav.gps_global_origin_send(473977420, 85455940, 488000)
            if self.gps_no_fix:
                mav.gps_raw_int_send(0, m2.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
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
        elif kind == "SET_GPS_GLOBAL_ORIGIN":
            self.origins_received += 1
            self.origin = True
        elif kind == "OBSTACLE_DISTANCE":
            self.obstacles.append((now, msg))
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.last_sp = now
            self.setpoints.append((msg.vx, msg.vy, msg.vz, msg.yaw_rate, msg.type_mask))
            self.positions.append((msg.x, msg.y))
            if self.mode in ("GUIDED", "OFFBOARD") and self.takeoff_alt is None:
                drift = self.drift_ned_m_s if msg.type_mask & m2.POSITION_TARGET_TYPEMASK_X_IGNORE else (0, 0)
                self.vel = [msg.vx + drift[0], msg.vy + drift[1], msg.vz]
        elif kind == "COMMAND_LONG":
            c = msg.command
            self.commands.append((c, (msg.param1, msg.param2, msg.param3)))
            ok, no = m2.MAV_RESULT_ACCEPTED, m2.MAV_RESULT_DENIED
            gimbal = (m2.MAV_CMD_DO_MOUNT_CONTROL, m2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW)
            if c in gimbal and not self.mount:
                self._ack(
                    c, m2.MAV_RESULT_FAILED if self.flavor is Flavor.ARDUPILOT else m2.MAV_RESULT_UNSUPPORTED
                )
                return
            if c == m2.MAV_CMD_DO_SET_HOME:
                self.home = True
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
                # as PX4 1.15: ids >= 0 name the primary, -1 leaves it, -2 is the manager itself
                own = (1, 1)
                sysid, compid = int(msg.param1), int(msg.param2)
                if sysid != -1:
                    cur = self.gimbal_controller or (0, 0)
                    self.gimbal_controller = (
                        own[0] if sysid == -2 else sysid,
                        {-1: cur[1], -2: own[1]}.get(compid, compid),
                    )
                self._ack(c, ok)
            elif c == m2.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
                # gimbal v2: only the component in primary control moves the gimbal (PX4: DENIED)
                if self.gimbal_controller != (msg.get_srcSystem(), msg.get_srcComponent()):
                    self._ack(c, no)
                    return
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
