"""Fuzz target (a): bytes into the SITL autopilot, from the per-peer parser to the message handlers.

Each input is the byte stream one client sends a vehicle. It runs against a fresh autopilot (EKF
ready, on the floor, no scene) of the ArduPilot or the PX4 flavour (by the input's CRC32, so half
the inputs each), split in two reads at a point derived from the input, parsed by
:meth:`sitl.autopilot.link.VehicleLink.ingest` (the path of ``on_readable``: robust pymavlink parsing,
bad frames dropped and counted, own echoes filtered), the stale partial frame flushed
(:meth:`VehicleLink.ingest_stale`), and every message handed to
:meth:`sitl.autopilot.Autopilot.handle`, each followed by one autopilot + vehicle step;
afterwards the vehicle flies on for ``SETTLE_STEPS`` steps, the due telemetry streams are sent
and every message the emulation can build is built and packed. The autopilot's outbox is the
real ``VehicleLink`` (every reply is packed).

Fine: a frame dropped by the parser (``bad_frames``), a message a handler drops and counts
(``bad_setpoint``, ``bad_message``), a refused command. A crash: any exception out of the link,
the handlers, the step or the telemetry, and these invariants:

- every delivered message of a known id carries a correct CRC (independent X.25 check; pymavlink
  hands unknown ids over unchecked as ``UNKNOWN_<id>``) and is not an own echo;
- the parser keeps at most one MAVLink frame (280 bytes) pending;
- the autopilot arms only on a delivered COMPONENT_ARM_DISARM with param1 >= 0.5;
- the vehicle state stays finite, within its speed limits, above the floor and inside the fence;
- a vehicle never armed during the input has not moved.
"""

from __future__ import annotations

import math
import selectors
import zlib
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks.fuzzing.engine import InvariantError, Target
from benchmarks.fuzzing.mavframes import crc_ok, mutate_frames, random_message
from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import ARDUPILOT, PX4, Flavor
from sitl.autopilot.link import Peer, VehicleLink
from sitl.autopilot.telemetry import BUILDERS
from sitl.config import AutopilotConfig, CameraConfig, VehicleConfig
from sitl.world.vehicle import Multirotor, VehicleState

__all__ = ["HANDLED", "make_target"]

M = mavlink
SYSID = 1
DT_S = 0.05
SETTLE_STEPS = 4
FENCE_HALF_M = 5.0
MAX_PENDING_BYTES = 280  # MAVLink 2: 10 header + 255 payload + 2 CRC + 13 signature
_TOL = 1e-6

HANDLED = [
    "COMMAND_LONG", "COMMAND_INT", "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT",
    "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "MISSION_REQUEST_LIST", "MISSION_COUNT",
    "MISSION_CLEAR_ALL", "MISSION_REQUEST_INT", "MISSION_REQUEST", "TIMESYNC", "PING", "SET_MODE",
    "REQUEST_DATA_STREAM", "GIMBAL_MANAGER_SET_PITCHYAW", "SET_GPS_GLOBAL_ORIGIN",
]  # fmt: skip
"""Message types :func:`sitl.autopilot.messages.dispatch` handles."""
_HANDLED_IDS = [getattr(M, f"MAVLINK_MSG_ID_{n}") for n in HANDLED] + [M.MAVLINK_MSG_ID_HEARTBEAT]
_COMMANDS = [
    M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE, M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_DO_CHANGE_SPEED,
    M.MAV_CMD_DO_SET_HOME, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_DO_MOUNT_CONTROL,
    M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, 1000, 65535,
]  # fmt: skip
_VEL_ONLY = 0b1101_1100_0111
_POS_ONLY = 0b1101_1111_1000


def _seed_messages(rng: np.random.Generator) -> list[list[mavlink.MAVLink_message]]:
    """Valid message sequences a GCS / companion sends: flights of both flavours, params, missions, ..."""
    f = M.MAVLink_command_long_message
    ci = M.MAVLink_command_int_message
    lp = M.MAVLink_set_position_target_local_ned_message
    alt = float(rng.uniform(0.5, 2.0))
    guided = M.MAVLink_set_mode_message(SYSID, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    offboard = f(SYSID, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
    arm = f(SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    vel = lp(100, SYSID, 1, M.MAV_FRAME_LOCAL_NED, _VEL_ONLY, 0, 0, 0, 0.5, -0.3, 0.0, 0, 0, 0, 0, 0.2)
    pos = lp(100, SYSID, 1, M.MAV_FRAME_BODY_OFFSET_NED, _POS_ONLY, 1.0, 0.5, -0.2, 0, 0, 0, 0, 0, 0, 0.5, 0)
    glob = M.MAVLink_set_position_target_global_int_message(
        100, SYSID, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, _POS_ONLY, 473977420, 85455940, 1.5,
        0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    seqs = [
        [guided, arm, f(SYSID, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, alt), vel, pos, glob],
        [vel, vel, offboard, arm, vel, f(SYSID, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)],
        [arm, f(SYSID, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, math.nan, math.nan, 500.0 + alt)],
        [guided, arm, f(SYSID, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0),
         f(SYSID, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)],
        [M.MAVLink_param_request_list_message(SYSID, 1),
         M.MAVLink_param_request_read_message(SYSID, 1, b"RTL_ALT", -1),
         M.MAVLink_param_request_read_message(SYSID, 1, b"", 3),
         M.MAVLink_param_set_message(SYSID, 1, b"MIS_TAKEOFF_ALT", 2.5, M.MAV_PARAM_TYPE_REAL32),
         M.MAVLink_param_set_message(SYSID, 1, b"RTL_ALT", 300.0, M.MAV_PARAM_TYPE_INT32)],
        [M.MAVLink_mission_request_list_message(SYSID, 1, 0), M.MAVLink_mission_count_message(SYSID, 1, 0, 0),
         M.MAVLink_mission_count_message(SYSID, 1, 3, 0), M.MAVLink_mission_clear_all_message(SYSID, 1, 0),
         M.MAVLink_mission_request_int_message(SYSID, 1, 0, 0), M.MAVLink_mission_request_message(SYSID, 1, 1, 0)],
        [M.MAVLink_timesync_message(0, 123456789), M.MAVLink_ping_message(1000, 7, 0, 0),
         M.MAVLink_request_data_stream_message(SYSID, 1, M.MAV_DATA_STREAM_ALL, 4, 1),
         M.MAVLink_request_data_stream_message(SYSID, 1, M.MAV_DATA_STREAM_POSITION, 0, 0)],
        [f(SYSID, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 50000, 0, 0, 0, 0, 0),
         f(SYSID, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 32, 0, 0, 0, 0, 0, 0),
         f(SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0),
         f(SYSID, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)],
        [f(SYSID, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 0.5, -1, 0, 0, 0, 0),
         f(SYSID, 1, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 47.3977, 8.5456, 488.0),
         ci(SYSID, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 0,
            473977420, 85455940, 1.0),
         f(SYSID, 1, M.MAV_CMD_DO_SET_HOME, 0, 1, 0, 0, 0, 0, 0, 0)],
        [f(SYSID, 1, M.MAV_CMD_DO_MOUNT_CONTROL, 0, -45, 0, 0, 0, 0, 0, 0),
         f(SYSID, M.MAV_COMP_ID_GIMBAL, M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, 0, -30, 0, 0, 0, 0, 0, 0),
         M.MAVLink_gimbal_manager_set_pitchyaw_message(SYSID, 1, 0, 0, -0.5, 0.0, math.nan, math.nan),
         M.MAVLink_set_gps_global_origin_message(SYSID, 473977420, 85455940, 488000, 0)],
        [M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3), arm,
         M.MAVLink_set_mode_message(SYSID, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 9)],
    ]  # fmt: skip
    for _ in range(24):  # random field values of every handled type (NaN, inf, extremes, odd targets)
        seqs.append(
            [
                random_message(rng, str(rng.choice(HANDLED)), _COMMANDS, SYSID)
                for _ in range(int(rng.integers(1, 4)))
            ]
        )
    return seqs


class SitlTarget:
    """State shared by the inputs (encoders, configs); every input gets fresh autopilots."""

    def __init__(self) -> None:
        self.acfg = AutopilotConfig()
        self.vcfg = VehicleConfig()
        self.ccfg = CameraConfig()
        self._selector = selectors.DefaultSelector()  # never gets a socket registered
        self._gcs = M.MAVLink(None, srcSystem=255, srcComponent=190)
        self._companion = M.MAVLink(None, srcSystem=SYSID, srcComponent=191)
        self._own = M.MAVLink(None, srcSystem=SYSID, srcComponent=1)
        self.stats: Counter[str] = Counter()
        self._fresh: list[bytes] = []

    def close(self) -> None:
        """Release the selector."""
        self._selector.close()

    # ---------------------------------------------------------------- inputs
    def _pack(self, msg: mavlink.MAVLink_message, rng: np.random.Generator) -> bytes:
        r = rng.random()
        enc = self._gcs if r < 0.6 else (self._companion if r < 0.95 else self._own)
        return bytes(msg.pack(enc, force_mavlink1=bool(msg.id < 256 and rng.random() < 0.05)))

    def seeds(self, rng: np.random.Generator) -> list[bytes]:
        """Valid byte streams (MAVLink 2 mostly, some MAVLink 1), senders a GCS, the companion, an echo."""
        seqs = _seed_messages(rng)
        out = [b"".join(self._pack(m, rng) for m in seq) for seq in seqs]
        self._fresh = [self._pack(m, rng) for seq in seqs for m in seq]
        return out

    def mutate(self, data: bytes, rng: np.random.Generator) -> bytes:
        """Structure-aware: one frame's fields / ids / length / flags mutated with a valid CRC, or frames reordered."""
        return mutate_frames(data, rng, _HANDLED_IDS, self._fresh, SYSID)

    # ---------------------------------------------------------------- the target
    def run(self, data: bytes) -> None:
        """Feed ``data`` to a fresh autopilot (ArduPilot or PX4, by the input's CRC32); raise on a crash."""
        self._run_one(PX4 if zlib.crc32(data) & 1 else ARDUPILOT, data)

    def _run_one(self, flavor: Flavor, data: bytes) -> None:
        link = VehicleLink(SYSID, self._selector, None)
        veh = Multirotor(self.vcfg, None, VehicleState(0.0, 0.0, 0.0))
        ap = Autopilot(
            SYSID, flavor, veh, link, self.acfg, self.vcfg, self.ccfg,
            (-FENCE_HALF_M, -FENCE_HALF_M), (FENCE_HALF_M, FENCE_HALF_M),
        )  # fmt: skip
        ap.update(self.acfg.ekf_init_s)  # the position estimate is ready: arming is possible
        s0 = veh.state
        start = (s0.x_m, s0.y_m, s0.z_m)
        peer = Peer()
        cut = (zlib.crc32(data) >> 1) % (len(data) + 1)
        msgs = link.ingest(peer, data[:cut])
        msgs += link.ingest(peer, data[cut:])
        if peer.parser.buf_len() > MAX_PENDING_BYTES:
            raise InvariantError(f"parser holds {peer.parser.buf_len()} pending bytes")
        msgs += link.ingest_stale(peer, math.inf, 0.0)
        self.stats["bad_frames"] += link.counters["bad_frames"]
        ever_armed = False
        for m in msgs:
            if m.get_msgId() in M.mavlink_map and not crc_ok(m.get_msgbuf()):
                raise InvariantError(f"{m.get_type()} delivered with a wrong CRC")
            if (m.get_srcSystem(), m.get_srcComponent()) == (SYSID, 1):
                raise InvariantError("own echo delivered to the autopilot")
            self.stats["delivered"] += 1
            was_armed = ap.armed
            ap.handle(m)
            if ap.armed and not was_armed and not _is_arm(m):
                raise InvariantError(f"armed by {m.get_type()}")
            ever_armed |= ap.armed
            self._step(ap, veh)
        for _ in range(SETTLE_STEPS):
            self._step(ap, veh)
        ap.telemetry(ap.time_boot_s)  # the scheduled streams (intervals may have been changed)
        for mid in BUILDERS:  # and every message the emulation can build, from the final state
            ap.send_built(mid)
        s = veh.state
        if not ever_armed and math.dist((s.x_m, s.y_m, s.z_m), start) > _TOL:
            raise InvariantError(f"vehicle moved while disarmed: {start} -> {s}")
        self.stats["armed_inputs"] += ever_armed
        self.stats["airborne_inputs"] += s.z_m > start[2] + _TOL
        for k, v in ap.counters.items():
            self.stats[f"ap_{k}"] += v

    def _step(self, ap: Autopilot, veh: Multirotor) -> None:
        """One autopilot + vehicle step, then the invariants of the vehicle state."""
        ap.update(DT_S)
        veh.step(DT_S)
        s = veh.state
        values = (
            s.x_m,
            s.y_m,
            s.z_m,
            s.vx_m_s,
            s.vy_m_s,
            s.vz_m_s,
            s.yaw_rad,
            s.yaw_rate_rad_s,
            s.cam_pitch_rad,
        )
        if not all(math.isfinite(v) for v in values):
            raise InvariantError(f"non-finite vehicle state {s}")
        v = self.vcfg
        if math.hypot(s.vx_m_s, s.vy_m_s) > v.max_speed_m_s + _TOL or abs(s.vz_m_s) > v.max_vz_m_s + _TOL:
            raise InvariantError(f"speed limit exceeded: {s}")
        if s.z_m < 0.5 * v.height_m - _TOL:
            raise InvariantError(f"below the floor: z = {s.z_m}")
        lo, hi = ap.fence.min_m, ap.fence.max_m
        p = (s.x_m, s.y_m, s.z_m)
        if any(p[k] < lo[k] - _TOL or p[k] > hi[k] + _TOL for k in range(3)):
            raise InvariantError(f"outside the fence: {p}")


def _is_arm(m: mavlink.MAVLink_message) -> bool:
    return (
        m.get_type() in ("COMMAND_LONG", "COMMAND_INT")
        and m.command == M.MAV_CMD_COMPONENT_ARM_DISARM
        and math.isfinite(m.param1)
        and m.param1 >= 0.5
    )


def make_target() -> Target:
    """The SITL autopilot MAVLink input target."""
    t = SitlTarget()
    return Target("sitl_mavlink", t.run, t.seeds, t.mutate, max_len=2048, stats=t.stats, close=t.close)
