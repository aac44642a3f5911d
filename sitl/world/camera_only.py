"""Camera-only SITL: render our scenes for vehicles flown by an external autopilot (real ArduPilot/PX4 SITL).

No autopilot is emulated. For each vehicle a pymavlink connection to its autopilot (``--autopilot
URL``, one per vehicle) asks for LOCAL_POSITION_NED and ATTITUDE at ``stream_hz`` (both
SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM, so PX4 and ArduPilot both answer) and sends a GCS
heartbeat at 1 Hz; it also asks for the gimbal's attitude (MOUNT_STATUS, MOUNT_ORIENTATION and
GIMBAL_DEVICE_ATTITUDE_STATUS by SET_MESSAGE_INTERVAL, and ArduPilot Copter's EXTRA3 stream group,
which carries it there). The reported pose is placed in the world relative to the vehicle's start pose:
the autopilot's LOCAL_NED origin (where its EKF started, on the floor) is the start position, so
``world = start + ENU(local)``. The camera pitch is the one the autopilot reports (MOUNT_STATUS or
MOUNT_ORIENTATION from ArduPilot, GIMBAL_DEVICE_ATTITUDE_STATUS from either); without any report
the camera is level (a vehicle without a mount: what a fixed camera sees). Frames go out on the normal camera streams.

With a MAVLink 2 signing key (``goalswarm sitl --camera-only --signing-key FILE``, or the config's
``signing.key_file``) each connection signs what it sends (heartbeats, stream requests) and uses
only frames signed with that key (:class:`~companion.link.mavlink_signing.LinkSigner`, as the
companion's link does): an autopilot that requires signing accepts it, and a forged or unsigned
pose is dropped and counted (``rejected``).
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.core.types import Pose
from companion.link.mavlink_signing import LinkSigner
from sitl.autopilot.frames import ned_to_enu, yaw_ned_to_enu
from sitl.world.camera_stream import CameraStreams

__all__ = ["GIMBAL_MESSAGES", "ExternalPose", "run_camera_only"]

logger = logging.getLogger(__name__)
M = mavutil.mavlink

MAX_INTERVAL_REQUESTS = 3
"""SET_MESSAGE_INTERVAL is sent for a message at most this many times (1 s apart) until it arrives:
ArduCopter 4.5 answers a request for a message it does not have (MOUNT_STATUS, MOUNT_ORIENTATION)
with a STATUSTEXT to every link, so asking every second flooded the operator's GCS."""

# the messages that carry the gimbal's attitude (ArduPilot: the first two, both: the last)
GIMBAL_MESSAGES = (
    mavlink2.MAVLINK_MSG_ID_MOUNT_STATUS,
    mavlink2.MAVLINK_MSG_ID_MOUNT_ORIENTATION,
    mavlink2.MAVLINK_MSG_ID_GIMBAL_DEVICE_ATTITUDE_STATUS,
)


def _open(url: str, connect_timeout_s: float) -> Any:
    """pymavlink connection to ``url``; a refused or unreachable endpoint is retried every second
    for ``connect_timeout_s`` (ArduCopter SITL opens its 5762/5763 only once a client is on 5760).
    ValueError (one line) when it cannot be opened."""
    deadline = time.monotonic() + connect_timeout_s
    told = False
    while True:
        try:
            return mavutil.mavlink_connection(
                url, source_system=245, source_component=M.MAV_COMP_ID_CAMERA, autoreconnect=True
            )
        except OSError as err:
            if time.monotonic() >= deadline:
                raise ValueError(f"cannot open autopilot connection {url!r}: {err}") from None
            if not told:
                told = True
                logger.warning(
                    "%s: %s; retrying for %.0f s (ArduCopter opens its second port only after a "
                    "client connects to the first)", url, err, connect_timeout_s,
                )  # fmt: skip
            time.sleep(1.0)
        except Exception as err:  # pymavlink raises SerialException / ValueError on a bad URL
            raise ValueError(f"cannot open autopilot connection {url!r}: {err}") from None


class ExternalPose:
    """Follows one external autopilot's reported pose; thread-safe :meth:`pose`."""

    def __init__(
        self,
        url: str,
        start: Pose,
        stream_hz: float = 20.0,
        signing_key: bytes | None = None,
        connect_timeout_s: float = 0.0,
    ) -> None:
        self.conn = _open(url, connect_timeout_s)
        self.url = url
        self.start = start
        self.stream_hz = stream_hz
        self._lock = threading.Lock()
        self._local_enu = (0.0, 0.0, 0.0)
        self._yaw_rad = start.yaw_rad
        self._cam_pitch_rad = 0.0
        self.target_system = 0
        self.received = 0
        self._asked: dict[int, int] = {}  # SET_MESSAGE_INTERVAL requests sent per message id
        self._seen: set[int] = set()  # message ids that arrived
        self._next_hb = 0.0
        self._write_lock = threading.Lock()
        self.signer: LinkSigner | None = None
        if signing_key is not None:
            self.signer = LinkSigner(signing_key, 0, self._write_lock)
            self.signer.attach(self.conn)

    @property
    def rejected(self) -> int:
        """Frames dropped for a missing or bad signature (0 without a key)."""
        return self.signer.rejected if self.signer is not None else 0

    def _request_streams(self) -> None:
        with self._write_lock:
            if self.signer is not None:
                self.signer.stamp(self.conn.mav)
            self._send_requests()

    def _send_requests(self) -> None:
        """Ask for each message not yet seen, at most MAX_INTERVAL_REQUESTS times (the gimbal's
        attitude only until one of its messages arrives), and for the legacy streams."""
        ts, tc = self.target_system, 1
        gimbal = () if self._seen.intersection(GIMBAL_MESSAGES) else GIMBAL_MESSAGES
        for mid in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE, *gimbal):
            if mid in self._seen or self._asked.get(mid, 0) >= MAX_INTERVAL_REQUESTS:
                continue
            self._asked[mid] = self._asked.get(mid, 0) + 1
            self.conn.mav.command_long_send(
                ts, tc, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mid, 1e6 / self.stream_hz, 0, 0, 0, 0, 0
            )
        for sid in (M.MAV_DATA_STREAM_POSITION, M.MAV_DATA_STREAM_EXTRA1, M.MAV_DATA_STREAM_EXTRA3):
            self.conn.mav.request_data_stream_send(ts, tc, sid, int(self.stream_hz), 1)

    def poll(self) -> None:
        """Read whatever arrived (non-blocking) and keep the GCS heartbeat going."""
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            with self._write_lock:
                if self.signer is not None:
                    self.signer.stamp(self.conn.mav)
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if self.target_system:
                self._request_streams()
        for _ in range(200):
            m = self.conn.recv_match(blocking=False)
            if m is None:
                break
            if (
                self.signer is not None
                and m.get_type() != "BAD_DATA"
                and not self.signer.admit(m, self.conn.mav)
            ):
                continue
            self._take(m)

    def _take(self, m: Any) -> None:
        t = m.get_type()
        if t != "BAD_DATA":
            self._seen.add(int(m.get_msgId()))
        if t == "HEARTBEAT" and m.autopilot != M.MAV_AUTOPILOT_INVALID and not self.target_system:
            self.target_system = m.get_srcSystem()
            logger.info("%s: autopilot system %d found", self.url, self.target_system)
            self._request_streams()
        elif t == "LOCAL_POSITION_NED" and all(math.isfinite(v) for v in (m.x, m.y, m.z)):
            with self._lock:
                self._local_enu = ned_to_enu(m.x, m.y, m.z)
            self.received += 1
        elif t == "ATTITUDE" and math.isfinite(m.yaw):
            with self._lock:
                self._yaw_rad = yaw_ned_to_enu(m.yaw)
        elif t == "MOUNT_STATUS":
            with self._lock:
                self._cam_pitch_rad = math.radians(m.pointing_a / 100.0)
        elif t == "MOUNT_ORIENTATION" and math.isfinite(m.pitch):
            with self._lock:
                self._cam_pitch_rad = math.radians(m.pitch)
        elif t == "GIMBAL_DEVICE_ATTITUDE_STATUS":
            w, x, y, z = m.q
            pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
            if math.isfinite(pitch):
                with self._lock:
                    self._cam_pitch_rad = pitch

    def pose(self) -> Pose:
        """World-ENU pose: start position plus the reported local position."""
        with self._lock:
            dx, dy, dz = self._local_enu
            yaw, cam = self._yaw_rad, self._cam_pitch_rad
        s = self.start
        return Pose(s.x_m + dx, s.y_m + dy, s.z_m + dz, yaw, 0.0, 0.0, cam)

    def close(self) -> None:
        """Close the connection."""
        self.conn.close()


def run_camera_only(
    world: Any,
    starts: list[Pose],
    urls: list[str],
    cameras: CameraStreams,
    rate_hz: float,
    duration_s: float | None,
    announce: Callable[[str], None],
    signing_key: bytes | None = None,
    connect_timeout_s: float = 0.0,
) -> int:
    """Follow the external autopilots and publish their camera frames until interrupted.

    ``announce`` receives the human-readable endpoint lines and finally ``"ready"``;
    ``signing_key`` (32 bytes) signs and checks every autopilot connection; an autopilot that
    refuses the connection is retried for ``connect_timeout_s`` (``ready`` comes after).
    """
    if len(urls) != world.n_vehicles:
        raise ValueError(
            f"--camera-only needs one --autopilot URL per vehicle ({world.n_vehicles}), got {len(urls)}"
        )
    # the floor-resting start position of each vehicle (z = airframe half height)
    origins = []
    for i, p in enumerate(starts, start=1):
        s = world.vehicle(i).state
        origins.append(Pose(s.x_m, s.y_m, s.z_m, p.yaw_rad))
    followers = [
        ExternalPose(u, o, signing_key=signing_key, connect_timeout_s=connect_timeout_s)
        for u, o in zip(urls, origins, strict=True)
    ]
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())

    def render(i: int) -> Any:
        return world.camera.render(followers[i - 1].pose())

    cameras.set_renderer(render)
    for i, f in enumerate(followers, start=1):
        announce(f"vehicle {i}: following {f.url}; camera {cameras.endpoints[i - 1]}")
    announce("ready")
    t0 = time.monotonic()
    period = 1.0 / rate_hz
    nxt = t0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            for f in followers:
                f.poll()
            if now >= nxt:
                nxt = max(nxt + period, now)
                for i, f in enumerate(followers, start=1):
                    if f.received:
                        cameras.publish_now(i, now - t0)
            stop.wait(0.01)
    finally:
        for f in followers:
            f.close()
        cameras.close()
    return 0
