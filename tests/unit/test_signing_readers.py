"""MAVLink 2 signing on the two pymavlink readers outside the companion's link: the ground
station's telemetry listener (gcs.telemetry) and the camera-only SITL's autopilot followers
(sitl.world.camera_only). With a key each uses only frames signed with it, and the follower signs what it
sends; real UDP sockets on loopback, no timed assertions (bounded waits only)."""

from __future__ import annotations

import hashlib
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core.types import Pose
from companion.link.signing import Verdict, check_frame, signing_timestamp
from gcs.telemetry import MavlinkTelemetry
from sitl.world.camera_only import ExternalPose
from tests.conftest import free_port

M = mavlink
KEY = hashlib.sha256(b"right").digest()
WRONG = hashlib.sha256(b"wrong").digest()


def _encoder(sysid: int, key: bytes | None) -> M.MAVLink:
    enc = M.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        enc.signing.secret_key, enc.signing.sign_outgoing = key, True
        enc.signing.timestamp, enc.signing.link_id = signing_timestamp(time.time()), 0
    return enc


def _heartbeat(enc: M.MAVLink) -> bytes:
    return enc.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 3).pack(enc)


def _until(pred: Callable[[], bool], step: Callable[[], None], what: str, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        step()
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_gcs_telemetry_with_a_key_uses_only_signed_frames() -> None:
    """Heartbeats of drone 5 signed with the key are shown; drone 6 unsigned and drone 7 signed
    with another key are dropped and counted."""
    port = free_port(socket.SOCK_DGRAM)
    tel = MavlinkTelemetry(f"udpin:127.0.0.1:{port}", signing_key=KEY)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    encs = {5: _encoder(5, KEY), 6: _encoder(6, None), 7: _encoder(7, WRONG)}
    seen: set[int] = set()
    try:

        def send() -> None:
            for enc in encs.values():
                out.sendto(_heartbeat(enc), ("127.0.0.1", port))
            seen.update(u[0] for u in tel.poll())

        _until(lambda: 5 in seen and tel.rejected >= 4, send, "a signed heartbeat and two refusals each")
        assert seen == {5}
    finally:
        out.close()
        tel.close()


def test_camera_only_follower_signs_and_uses_only_signed_poses() -> None:
    """With a key the follower's own heartbeats carry a valid signature; a signed
    LOCAL_POSITION_NED moves its pose, an unsigned one (a forged position) is dropped and counted."""
    port = free_port(socket.SOCK_DGRAM)
    follower = ExternalPose(f"udpin:127.0.0.1:{port}", Pose(1.0, 2.0, 0.1, 0.0), signing_key=KEY)
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap.bind(("127.0.0.1", 0))
    ap.settimeout(0.05)
    signed, unsigned = _encoder(1, KEY), _encoder(1, None)
    verdicts: list[Verdict] = []
    try:

        def exchange() -> None:
            ap.sendto(_heartbeat(signed), ("127.0.0.1", port))
            follower.poll()
            try:
                data = ap.recv(4096)
            except TimeoutError:
                return
            for msg in M.MAVLink(None).parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    v, _ = check_frame(KEY, msg.get_msgbuf(), 245, msg.get_srcComponent(), {}, 0)
                    verdicts.append(v)

        _until(lambda: follower.target_system == 1 and bool(verdicts), exchange, "the follower's heartbeat")
        assert set(verdicts) == {Verdict.OK}
        ap.sendto(
            unsigned.local_position_ned_encode(0, 50.0, 50.0, -5.0, 0, 0, 0).pack(unsigned),
            ("127.0.0.1", port),
        )
        _until(lambda: follower.rejected >= 1, follower.poll, "the unsigned position dropped")
        assert follower.received == 0
        ap.sendto(
            signed.local_position_ned_encode(0, 0.5, 0.0, -1.0, 0, 0, 0).pack(signed), ("127.0.0.1", port)
        )
        _until(lambda: follower.received == 1, follower.poll, "the signed position")
        p = follower.pose()
        assert (round(p.x_m, 3), round(p.y_m, 3), round(p.z_m, 3)) == (
            1.0,
            2.5,
            1.1,
        )  # ENU of NED (0.5, 0, -1)
    finally:
        ap.close()
        follower.close()
