"""The camera-only follower asks the autopilot for each message a bounded number of times: ArduCopter
4.5 answers a SET_MESSAGE_INTERVAL for a message it lacks with a STATUSTEXT on every link, and asking
every second flooded the ground station (found flying a real ArduCopter 4.5.7 SITL)."""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.core.types import Pose
from sitl.world.camera_only import GIMBAL_MESSAGES, MAX_INTERVAL_REQUESTS, ExternalPose
from tests.conftest import free_port

M = mavlink


def _decoded(msg: object, enc: M.MAVLink) -> object:
    return M.MAVLink(None).parse_buffer(msg.pack(enc))[0]  # type: ignore[attr-defined]


def test_interval_requests_stop_once_a_message_arrives_or_after_a_few_tries() -> None:
    """Position and attitude are asked for until they arrive; the gimbal's three messages until one of
    them arrives, none of them more than MAX_INTERVAL_REQUESTS times; the legacy stream requests go on."""
    follower = ExternalPose(f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", Pose(0.0, 0.0, 0.1, 0.0))
    sent: list[int] = []
    follower.conn.mav.command_long_send = lambda *a: sent.append(int(a[4]))  # param1: the message id
    follower.target_system = 1
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        follower._send_requests()
        assert sorted(sent) == sorted(
            [M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE, *GIMBAL_MESSAGES]
        )
        follower._take(_decoded(enc.local_position_ned_encode(0, 0.0, 0.0, -1.0, 0, 0, 0), enc))
        sent.clear()
        for _ in range(2 * MAX_INTERVAL_REQUESTS):
            follower._send_requests()
        assert M.MAVLINK_MSG_ID_LOCAL_POSITION_NED not in sent  # it arrived
        for mid in (M.MAVLINK_MSG_ID_ATTITUDE, *GIMBAL_MESSAGES):
            assert sent.count(mid) == MAX_INTERVAL_REQUESTS - 1  # one was sent before
        follower._asked.clear()  # as if new: one gimbal message arriving ends the requests for all three
        follower._take(
            _decoded(enc.gimbal_device_attitude_status_encode(1, 1, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0), enc)
        )
        sent.clear()
        follower._send_requests()
        assert sent == [M.MAVLINK_MSG_ID_ATTITUDE]
    finally:
        follower.conn.close()
