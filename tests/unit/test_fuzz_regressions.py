"""Regression tests of the bugs the fuzzer (``benchmarks/fuzz.py``) found, one per fix, on the crafted input.

Each input here is the minimal form of a crashing fuzz input: before the fix it raised something
other than the module's documented error, or left a value outside its documented range.
"""

from __future__ import annotations

import json
import math
import struct

import cv2
import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from companion.config import SwarmConfig
from companion.link.bus import InMemoryHub
from companion.link.codec import (
    FORMAT_VERSION,
    HEADER,
    MAGIC,
    CodecError,
    GeometryError,
    GoalFound,
    decode,
    encode,
)
from companion.link.mavlink_modes import Flavor
from companion.link.mavlink_state import TelemetryState
from companion.perception.protocol import (
    DetectRequest,
    ProtocolError,
    decode_reply,
    decode_request,
    encode_request,
    rle_decode,
)
from sitl.autopilot.flavor import ARDUPILOT, PX4
from sitl.detector.server import DetectorServer
from tests.unit.autopilot_helpers import GCS, _in, cmd, make

M = mavlink


# ----------------------------------------------------------------------- SITL autopilot
@pytest.mark.parametrize("flavor", [ARDUPILOT, PX4])
def test_set_home_far_above_the_origin_is_refused_and_home_still_reports(flavor) -> None:
    """DO_SET_HOME 1e30 m up: FAILED (ArduCopter: home within 50 km of the EKF origin), not a struct.error."""
    ap, _, out = make(flavor)
    before = ap.home_m.copy()
    lat, lon = ap.geo.lat_deg, ap.geo.lon_deg
    assert cmd(ap, out, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, 1e30) == M.MAV_RESULT_FAILED
    assert np.array_equal(ap.home_m, before)
    assert (
        cmd(ap, out, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, lat, lon, ap.geo.alt_m + 10.0)
        == M.MAV_RESULT_ACCEPTED
    )
    assert ap.home_m[2] == pytest.approx(10.0)  # world z of 10 m above the origin
    assert ap.send_built(M.MAVLINK_MSG_ID_HOME_POSITION)  # packs (the Outbox packs every message)


def test_message_interval_beyond_int32_is_denied_and_get_interval_answers() -> None:
    """SET_MESSAGE_INTERVAL of 1e30 us is DENIED: MESSAGE_INTERVAL.interval_us (int32) could not report it."""
    ap, _, out = make(ARDUPILOT)
    mid = M.MAVLINK_MSG_ID_ATTITUDE
    assert cmd(ap, out, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e30) == M.MAV_RESULT_DENIED
    assert cmd(ap, out, M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 2**31 - 1) == M.MAV_RESULT_ACCEPTED
    assert cmd(ap, out, M.MAV_CMD_GET_MESSAGE_INTERVAL, mid) == M.MAV_RESULT_ACCEPTED
    assert out.of("MESSAGE_INTERVAL")[-1].interval_us == 2**31 - 1


# ----------------------------------------------------------------------- companion MAVLink state
def _msg(m: mavlink.MAVLink_message) -> mavlink.MAVLink_message:
    return _in(m)


def test_non_finite_position_and_attitude_are_dropped_and_counted() -> None:
    """LOCAL_POSITION_NED / ATTITUDE with NaN or inf are dropped (counted in bad_messages); the pose stays finite."""
    tel = TelemetryState(flavor=Flavor.ARDUPILOT, system_id=1)
    tel.apply(_msg(GCS.local_position_ned_encode(0, 1.0, 2.0, -3.0, 0.1, 0.2, 0.0)), 1.0)
    tel.apply(_msg(GCS.attitude_encode(0, 0.0, 0.0, 0.5, 0, 0, 0)), 1.0)
    tel.apply(_msg(GCS.local_position_ned_encode(0, -math.inf, 1.0, math.nan, math.nan, -1.0, 0.0)), 2.0)
    tel.apply(_msg(GCS.attitude_encode(0, math.nan, 0.0, math.inf, 0, 0, 0)), 2.0)
    assert tel.bad_messages == 2
    st = tel.snapshot(2.0, 3.0)
    assert st.pose is not None and (st.pose.x_m, st.pose.y_m, st.pose.z_m) == (2.0, 1.0, 3.0)
    assert st.position_age_s == 1.0 and math.isfinite(st.pose.yaw_rad)
    assert all(math.isfinite(v) for v in st.velocity_enu_m_s)


def test_battery_above_100_percent_is_dropped_and_minus_one_means_not_sent() -> None:
    """SYS_STATUS battery_remaining 127 % is dropped and counted; -1 (not sent) gives None; 87 gives 87."""
    tel = TelemetryState()

    def sys_status(remaining: int) -> mavlink.MAVLink_message:
        return _msg(GCS.sys_status_encode(0, 0, 0, 0, 16000, 0, remaining, 0, 0, 0, 0, 0, 0))

    tel.apply(sys_status(87), 0.0)
    tel.apply(sys_status(127), 0.0)
    assert tel.battery_pct == 87.0 and tel.bad_messages == 1
    tel.apply(sys_status(-1), 0.0)
    assert tel.battery_pct is None


# ----------------------------------------------------------------------- swarm codec
def test_goal_confidence_outside_0_1_is_malformed() -> None:
    """A GoalFound with confidence 2**31 (a fuzzed JSON integer) is a CodecError, 1.0 still decodes."""
    good = encode(GoalFound(x_m=0.0, y_m=0.0, label="chair", confidence=1.0))
    assert decode(good).confidence == 1.0  # type: ignore[attr-defined]
    fields = list(HEADER.unpack_from(good))
    text = good[HEADER.size :].replace(b'"confidence":1.0', b'"confidence":2147483648')
    fields[-1] = len(text)
    with pytest.raises(CodecError, match="confidence"):
        decode(HEADER.pack(*fields) + text)


def _map_frame(w: int, c: int, n: int, body: bytes, geom_crc: int = 77) -> bytes:
    meta = {"w": w, "c": c, "snap": 1, "n": n, "ic": "u16", "ib": 2 * n, "nv": 0, "vc": "u16", "vb": 0}
    text = json.dumps(meta).encode()
    return HEADER.pack(MAGIC, FORMAT_VERSION, 4, 2, 1, geom_crc, 1, len(text)) + text + body


def test_map_message_of_another_shape_is_refused_before_decompression() -> None:
    """A 'map' claiming 8192 x 8192 cells is a GeometryError for a 6 x 32 map even with a body that is not
    zstd at all: the size is checked before the body is decompressed (a few kB of zstd can claim gigabytes)."""
    frame = _map_frame(8192, 1, 10**7, b"not zstd")
    with pytest.raises(CodecError, match="zstd"):
        decode(frame)  # without the receiver's shape the body is decompressed (and fails here)
    with pytest.raises(GeometryError):
        decode(frame, map_shape=(6, 32))
    hub = InMemoryHub(SwarmConfig(), 77, np.random.default_rng(0), 0.25, map_shape=(6, 32))
    ep = hub.endpoint(1)
    ep.inject(frame)
    hub.step()
    assert ep.receive() == [] and ep.stats["wrong_geometry"] == 1 and ep.stats["malformed"] == 0


def _zstd_frame(declared: int, payload: bytes) -> bytes:
    """A single-segment zstd frame of one raw block whose header declares ``declared`` content bytes."""
    header = struct.pack("<IB", 0xFD2FB528, 0xE0) + struct.pack("<Q", declared)  # 8-byte content size
    return header + ((len(payload) << 3) | 1).to_bytes(3, "little") + payload  # last block, raw


def test_zstd_body_declaring_a_huge_size_is_malformed_not_a_memory_error() -> None:
    """A map body whose zstd header declares 2**60 bytes is a CodecError: decompress() would first try
    to allocate what the header declares (MemoryError out of the bus before the fix; fuzz find)."""
    payload = bytes(2)  # one map cell: index gap 0 (u16), value 0
    assert (
        decode(_map_frame(32, 6, 1, _zstd_frame(3, payload + b"\x00")), map_shape=(6, 32)).map_index.size == 1
    )  # type: ignore[attr-defined]
    with pytest.raises(CodecError, match="declares"):
        decode(_map_frame(32, 6, 1, _zstd_frame(2**60, payload + b"\x00")), map_shape=(6, 32))


# ----------------------------------------------------------------------- detector protocol
def _reply(**det: object) -> list[bytes]:
    d = {"score": 0.5, "box_xyxy": [0, 0, 1, 1], "label": "chair", "instance_id": -1,
         "mask": {"order": "row-major", "size": [1, 2], "counts": [1, 1]}}  # fmt: skip
    d.update(det)
    head = {
        "v": 1,
        "req_id": 1,
        "frame_id": 1,
        "server_ms": 1.0,
        "error": None,
        "height": 1,
        "width": 2,
        "detections": [d],
    }
    return [json.dumps(head).encode()]


@pytest.mark.parametrize("score", ["NaN", "Infinity", "1e999", "18446744073709551616", "1.5", "-0.1", "true"])
def test_reply_score_outside_0_1_is_a_protocol_error(score: str) -> None:
    """Scores that are NaN, infinite, beyond float, outside [0, 1] or booleans are ProtocolErrors (docs: [0, 1])."""
    assert decode_reply(_reply()).detections[0].score == 0.5
    frame = _reply()[0].replace(b'"score": 0.5', b'"score": ' + score.encode())
    with pytest.raises(ProtocolError, match="score"):
        decode_reply([frame])


@pytest.mark.parametrize("server_ms", ["NaN", "1e999", str(10**400)])
def test_reply_non_finite_server_ms_is_a_protocol_error(server_ms: str) -> None:
    """A server_ms that is not a finite number is a ProtocolError (an OverflowError before)."""
    frame = _reply()[0].replace(b'"server_ms": 1.0', b'"server_ms": ' + server_ms.encode())
    with pytest.raises(ProtocolError, match="server_ms"):
        decode_reply([frame])


@pytest.mark.parametrize(
    "counts", [[1, 2**63], [10**400], [1.0, 1.0], [True, True], [2**62, 2**62, 2**62, 2**62 + 2], "11"]
)
def test_mask_counts_must_be_integers_summing_to_the_size(counts: object) -> None:
    """Huge, float, boolean, overflowing or non-list counts are ProtocolErrors (OverflowError / wrap-around before)."""
    with pytest.raises(ProtocolError, match="counts"):
        rle_decode(counts, 1, 2)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError):
        decode_reply(_reply(mask={"order": "row-major", "size": [1, 2], "counts": counts}))


def _request_frames() -> list[bytes]:
    rgb = np.zeros((6, 8, 3), np.uint8)
    ids = np.zeros((6, 8), np.int32)
    return encode_request(DetectRequest("chair", 1, rgb, {"instance_id": ids}, req_id=3), "png")


@pytest.mark.parametrize(
    "spec",
    [None, [], "x", {"dtype": "int32", "shape": [6, 8]}, {"name": 3, "dtype": "int32", "shape": [6, 8]},
     {"name": "instance_id", "dtype": "int32", "shape": [6, 8, True]},
     {"name": "instance_id", "dtype": "int32", "shape": [6, 8, 10**400]},
     {"name": "instance_id", "dtype": "int32", "shape": [6, 8] + [1] * 100}],
)  # fmt: skip
def test_bad_array_specs_are_protocol_errors_and_error_replies(spec: object) -> None:
    """Array specs that are not objects, lack a string name, or have a boolean / huge / 100-D shape raise
    ProtocolError (AttributeError, KeyError, TypeError, OverflowError or ValueError before), and the server
    answers them as a bad request, not as a backend failure."""
    frames = _request_frames()
    head = json.loads(frames[0])
    head["arrays"] = [spec]
    frames[0] = json.dumps(head).encode()
    with pytest.raises(ProtocolError):
        decode_request(frames)

    class NoBackend:
        latency_ms = 0.0

        def detect_request(self, req: DetectRequest) -> list:
            raise AssertionError("a bad request must not reach the backend")

    reply = decode_reply(DetectorServer(NoBackend(), "inproc://unused", context=_Ctx()).handle(frames))  # type: ignore[arg-type]
    assert reply.error is not None and "backend failure" not in reply.error and reply.req_id == 3


class _Ctx:
    """Stands in for the zmq.Context the server never uses here (handle() opens no socket)."""


def _png_request(image: bytes) -> list[bytes]:
    frames = _request_frames()
    return [frames[0], image, *frames[2:]]


def test_image_whose_container_claims_gigabytes_is_refused_before_opencv(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A PNG whose last chunk claims 4 GB (fuzz find: OpenCV allocated 4 GB for a 200-byte request), and a
    JPEG whose frame header says 30000 x 30000 while the request says 8 x 6, are ProtocolErrors raised
    before the image is decoded."""
    import companion.perception.protocol as protocol

    frames = _png_request(_request_frames()[1])
    assert decode_request(frames).rgb.shape == (6, 8, 3)
    png = bytearray(frames[1])
    iend = png.rindex(b"IEND") - 4
    png[iend : iend + 4] = (4_076_863_488).to_bytes(4, "big")
    ok, jpg = cv2.imencode(".jpg", np.zeros((6, 8, 3), np.uint8))
    jpeg = bytearray(jpg.tobytes())
    sof = jpeg.index(b"\xff\xc0")
    jpeg[sof + 5 : sof + 9] = (30000).to_bytes(2, "big") * 2

    def no_decoding(*args: object) -> None:
        raise AssertionError("the image must be refused before it is decoded")

    monkeypatch.setattr(protocol.cv2, "imdecode", no_decoding)
    with pytest.raises(ProtocolError, match="not a well-formed png"):
        decode_request(_png_request(bytes(png)))
    head = json.loads(frames[0])
    head["encoding"] = "jpeg"
    with pytest.raises(ProtocolError, match="30000x30000, header says 8x6"):
        decode_request([json.dumps(head).encode(), bytes(jpeg), *frames[2:]])
