"""Fuzz target (b): bytes into the companion's MAVLink receive path, pymavlink to the link state.

Each input is the byte stream an autopilot sends the companion, after the HEARTBEAT that
:meth:`companion.link.mavlink.AutopilotLink.connect` waits for (ArduPilot in GUIDED or PX4 in
OFFBOARD, by the input's CRC32). A fresh :class:`AutopilotLink` (setpoint stream GUARDED, an
injected clock advancing 10 ms per message) reads it through :class:`MemoryConnection`, a
pymavlink ``mavfile`` whose ``recv`` returns the input's bytes as a serial / TCP stream would:
``recv_match`` runs pymavlink's own parsing and bookkeeping (``parse_char``, ``post_message``),
exactly as the link's reader thread does, and every message goes to the reader's handler
``AutopilotLink._handle`` (private: the fuzzer stands in for the reader thread; the connection
is attached as ``connect`` would attach its own).

Fine: BAD_DATA (counted in ``bad_messages``), messages of other systems (ignored), an
``OSError`` / ``ValueError`` out of ``recv_match`` (the reader logs it and reads on; counted).
A crash: any other exception out of ``recv_match`` or the handler (it would end the reader
thread, i.e. the link), and these invariants after every message:

- the :class:`~companion.link.mavlink_state.LinkState` snapshot holds only finite numbers (pose,
  velocity, camera pitch) and a battery of None or 0..100 %;
- the autopilot's flavour and system id never change;
- a message from another system changes nothing in the telemetry state;
- after an autopilot HEARTBEAT outside GUIDED / OFFBOARD the companion has stopped commanding,
  and after one in it (link up) it commands again.
"""

from __future__ import annotations

import dataclasses
import math
import os
import zlib
from collections import Counter

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from benchmarks.fuzzing.engine import InvariantError, Target
from benchmarks.fuzzing.mavframes import mutate_frames, random_message
from companion.link.mavlink import AutopilotLink, StreamPolicy
from companion.link.mavlink_modes import Flavor, control_mode_name, mode_name, px4_custom_mode
from companion.mission_config import LinkConfig

__all__ = ["HANDLED", "MemoryConnection", "make_target"]

M = mavlink
AUTOPILOT_SYSID = 1
STEP_S = 0.01
SETPOINT_RATE_HZ = 10.0
HANDLED = [
    "HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE", "EXTENDED_SYS_STATE", "EKF_STATUS_REPORT",
    "HOME_POSITION", "GPS_RAW_INT", "SYS_STATUS", "MOUNT_STATUS", "GIMBAL_DEVICE_ATTITUDE_STATUS",
    "STATUSTEXT", "COMMAND_ACK", "TIMESYNC", "PARAM_VALUE", "HIGH_LATENCY2",
]  # fmt: skip
"""Types the link's state or pymavlink's ``post_message`` act on."""
_HANDLED_IDS = [getattr(M, f"MAVLINK_MSG_ID_{n}") for n in HANDLED]
_ACK_COMMANDS = [400, 176, 22, 21, 511, 512, 1000, 0, 65535]


class MemoryConnection(mavutil.mavfile):
    """A pymavlink connection whose input is a byte string (handed out as a stream) and whose output is counted."""

    def __init__(self, data: bytes, source_system: int, source_component: int) -> None:
        self._data = data
        self._pos = 0
        self.bytes_written = 0
        mavutil.mavfile.__init__(
            self, None, "memory", source_system=source_system, source_component=source_component, input=False
        )

    def recv(self, n: int | None = None) -> bytes:
        """The next ``n`` input bytes (fewer at the end, b'' when all are read)."""
        k = len(self._data) - self._pos if n is None else max(1, int(n))
        chunk = self._data[self._pos : self._pos + k]
        self._pos += len(chunk)
        return chunk

    def write(self, buf: bytes) -> None:
        """Count what the link sends (TIMESYNC replies)."""
        self.bytes_written += len(buf)

    def close(self) -> None:
        """Nothing to release."""


class _Clock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def _heartbeat(flavor: Flavor, custom_mode: int, armed: bool) -> mavlink.MAVLink_message:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    ap = M.MAV_AUTOPILOT_ARDUPILOTMEGA if flavor is Flavor.ARDUPILOT else M.MAV_AUTOPILOT_PX4
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, ap, base, custom_mode, M.MAV_STATE_ACTIVE, 3)


_CONTROL_MODE = {Flavor.ARDUPILOT: 4, Flavor.PX4: px4_custom_mode("OFFBOARD")}


def _seed_messages(rng: np.random.Generator) -> list[list[tuple[int, mavlink.MAVLink_message]]]:
    """(source system, message) sequences: an autopilot's telemetry, mode changes, acks, other systems."""
    a = AUTOPILOT_SYSID
    q = [1.0, 0.0, 0.0, 0.0]
    tel = [
        M.MAVLink_local_position_ned_message(1000, 1.0, -2.0, -1.2, 0.3, 0.1, -0.05),
        M.MAVLink_attitude_message(1000, 0.01, -0.02, 1.2, 0.0, 0.0, 0.1),
        M.MAVLink_extended_sys_state_message(0, M.MAV_LANDED_STATE_IN_AIR),
        M.MAVLink_ekf_status_report_message(0x3FF, 0.01, 0.01, 0.01, 0.01, 0.0, 0.0),
        M.MAVLink_home_position_message(473977420, 85455940, 488000, 0.0, 0.0, 0.0, q, 0, 0, 0, 0),
        M.MAVLink_gps_raw_int_message(0, 3, 473977420, 85455940, 488000, 80, 120, 0, 65535, 12, 0, 0, 0, 0, 0, 0),
        M.MAVLink_sys_status_message(0, 0, 0, 150, 16000, 800, 87, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_mount_status_message(0, 0, -4500, 0, 0, 3),
        M.MAVLink_gimbal_device_attitude_status_message(0, 0, 0, 0, [0.97, 0.0, -0.26, 0.0], 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_statustext_message(6, b"Arming motors", 0, 0),
        M.MAVLink_command_ack_message(400, 0, 0, 0, 1, 191),
        M.MAVLink_timesync_message(0, 123456789),
        M.MAVLink_param_value_message(b"RTL_ALT", 300.0, M.MAV_PARAM_TYPE_INT32, 40, 8),
        M.MAVLink_high_latency2_message(0, 2, 3, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
    ]  # fmt: skip
    seqs: list[list[tuple[int, mavlink.MAVLink_message]]] = [[(a, m) for m in tel]]
    for flavor in Flavor:
        ctrl = _CONTROL_MODE[flavor]
        other = 9 if flavor is Flavor.ARDUPILOT else px4_custom_mode("AUTO", "LAND")
        seqs.append([(a, _heartbeat(flavor, other, True)), (a, tel[0]), (a, _heartbeat(flavor, ctrl, True))])
    seqs.append([(2, _heartbeat(Flavor.ARDUPILOT, 9, True)), (2, tel[0]), (255, tel[6]), (a, tel[1])])
    seqs.append(
        [(a, M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)), (a, tel[3])]
    )
    for _ in range(24):
        seqs.append(
            [
                (
                    a if rng.random() < 0.9 else int(rng.choice([2, 255])),
                    random_message(rng, str(rng.choice(HANDLED)), _ACK_COMMANDS, a),
                )
                for _ in range(int(rng.integers(1, 5)))
            ]
        )
    return seqs


class CompanionTarget:
    """Encoders and configuration shared by the inputs; every input gets a fresh link and connection."""

    def __init__(self) -> None:
        self.cfg = LinkConfig()
        self.stats: Counter[str] = Counter()
        self._encoders = {s: M.MAVLink(None, srcSystem=s, srcComponent=1) for s in (AUTOPILOT_SYSID, 2, 255)}
        self._fresh: list[bytes] = []
        self._hb = {
            f: bytes(_heartbeat(f, _CONTROL_MODE[f], True).pack(self._encoders[AUTOPILOT_SYSID]))
            for f in Flavor
        }

    def seeds(self, rng: np.random.Generator) -> list[bytes]:
        """Valid autopilot byte streams (MAVLink 2, some MAVLink 1 frames)."""
        seqs = _seed_messages(rng)
        packed = [
            [
                bytes(m.pack(self._encoders[s], force_mavlink1=bool(m.id < 256 and rng.random() < 0.05)))
                for s, m in seq
            ]
            for seq in seqs
        ]
        self._fresh = [f for seq in packed for f in seq]
        return [b"".join(seq) for seq in packed]

    def mutate(self, data: bytes, rng: np.random.Generator) -> bytes:
        """Structure-aware: one frame's fields / ids / length / flags mutated with a valid CRC, or frames reordered."""
        return mutate_frames(data, rng, _HANDLED_IDS, self._fresh, AUTOPILOT_SYSID)

    def run(self, data: bytes) -> None:
        """Feed ``data`` to a fresh link after its autopilot's heartbeat; raise on a crash."""
        saved = os.environ.get("MAVLINK20")
        try:
            mavutil.set_dialect("ardupilotmega")  # as mavlink_connection(dialect=...) does
            self._run_one(Flavor.PX4 if zlib.crc32(data) & 1 else Flavor.ARDUPILOT, data)
        finally:  # pymavlink switches the process to MAVLink 2 on the first v2 byte: undo for the next input
            if saved is None:
                os.environ.pop("MAVLINK20", None)
            else:
                os.environ["MAVLINK20"] = saved

    def _run_one(self, flavor: Flavor, data: bytes) -> None:
        clock = _Clock()
        link = AutopilotLink("memory", self.cfg, SETPOINT_RATE_HZ, AUTOPILOT_SYSID, clock=clock)
        conn = MemoryConnection(self._hb[flavor] + data, AUTOPILOT_SYSID, self.cfg.source_component)
        link._conn = conn  # what connect() would have opened
        hb = conn.recv_match(type="HEARTBEAT", blocking=False)
        if hb is None or not link._accept_autopilot(hb):
            raise InvariantError("the autopilot heartbeat before the input was not accepted")
        link.set_stream(StreamPolicy.GUARDED)
        tel = link._telemetry
        control = control_mode_name(flavor)
        read_errors = 0
        while True:
            try:
                msg = conn.recv_match(blocking=False)
            except (OSError, ValueError):  # the reader thread logs these and reads on
                read_errors += 1
                self.stats["read_errors"] += 1
                if read_errors > len(data) + 1:
                    raise InvariantError("recv_match keeps failing without consuming input") from None
                continue
            if msg is None:
                break
            clock.t += STEP_S
            kind = msg.get_type()
            foreign = kind != "BAD_DATA" and msg.get_srcSystem() != tel.system_id
            before = dataclasses.astuple(tel) if foreign else None
            link._handle(msg, clock.t)
            self.stats["messages"] += 1
            if foreign and dataclasses.astuple(tel) != before:
                raise InvariantError(f"{kind} from system {msg.get_srcSystem()} changed the telemetry state")
            self._check(link, flavor)
            if kind == "HEARTBEAT" and not foreign and not (
                msg.autopilot == M.MAV_AUTOPILOT_INVALID or msg.type in (M.MAV_TYPE_GCS, M.MAV_TYPE_ONBOARD_CONTROLLER,
                                                                         M.MAV_TYPE_GIMBAL, M.MAV_TYPE_CAMERA, M.MAV_TYPE_ADSB)
            ):  # fmt: skip
                in_control = mode_name(flavor, int(msg.custom_mode)) == control
                if in_control != link.commanding():
                    raise InvariantError(
                        f"mode {mode_name(flavor, int(msg.custom_mode))}: commanding() is {link.commanding()}"
                    )
        self.stats["bad_messages"] += tel.bad_messages

    def _check(self, link: AutopilotLink, flavor: Flavor) -> None:
        st = link.state()
        if st.flavor is not flavor or st.system_id != AUTOPILOT_SYSID:
            raise InvariantError(f"autopilot changed to {st.flavor} / system {st.system_id}")
        numbers = list(st.velocity_enu_m_s)
        if st.pose is not None:
            p = st.pose
            numbers += [p.x_m, p.y_m, p.z_m, p.yaw_rad, p.roll_rad, p.pitch_rad, p.cam_pitch_rad]
        if not all(math.isfinite(v) for v in numbers):
            raise InvariantError(f"non-finite link state: pose {st.pose}, velocity {st.velocity_enu_m_s}")
        if st.battery_pct is not None and not (0.0 <= st.battery_pct <= 100.0):
            raise InvariantError(f"battery {st.battery_pct} %")


def make_target() -> Target:
    """The companion MAVLink input target."""
    t = CompanionTarget()
    return Target("companion_mavlink", t.run, t.seeds, t.mutate, max_len=2048, stats=t.stats)
