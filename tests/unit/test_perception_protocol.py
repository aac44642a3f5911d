"""Detector wire format: RLE masks, request/reply round trips, malformed input, server error replies."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.perception.protocol import (
    Detection,
    DetectReply,
    DetectRequest,
    ProtocolError,
    box_from_mask,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
    rle_decode,
    rle_encode,
)
from sitl.detector.server import DetectorServer


def _rgb(h: int = 36, w: int = 64, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 12), st.integers(1, 12), st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_rle_round_trip(h: int, w: int, seed: int, p: float) -> None:
    """Row-major RLE decodes to the same mask, starts with a False run and sums to H*W."""
    mask = np.random.default_rng(seed).random((h, w)) < p
    counts = rle_encode(mask)
    assert sum(counts) == h * w
    assert np.array_equal(rle_decode(counts, h, w), mask)
    if mask.flat[0]:
        assert counts[0] == 0


def test_rle_is_row_major() -> None:
    """The first row's pixels come first: a mask with only pixel (0, 1) set is [1, 1, rest]."""
    mask = np.zeros((3, 4), dtype=bool)
    mask[0, 1] = True
    assert rle_encode(mask) == [1, 1, 10]


def test_rle_bad_counts_raise() -> None:
    """Counts that do not fill the image are a ProtocolError."""
    with pytest.raises(ProtocolError):
        rle_decode([3, 4], 3, 4)


def test_box_from_mask_exclusive_max() -> None:
    """Boxes are x0, y0 inclusive and x1, y1 exclusive."""
    mask = np.zeros((10, 10), dtype=bool)
    mask[2:5, 3:7] = True
    assert box_from_mask(mask) == (3, 2, 7, 5)
    assert box_from_mask(np.zeros((4, 4), dtype=bool)) == (0, 0, 0, 0)


def test_request_round_trip_png_with_arrays() -> None:
    """PNG keeps the image exactly; metadata arrays and JSON values arrive unchanged."""
    rgb = _rgb()
    ids = np.arange(36 * 64, dtype=np.int32).reshape(36, 64)
    depth = np.full((36, 64), 1.5, dtype=np.float32)
    req = DetectRequest(
        "red chair", 42, rgb, {"instance_id": ids, "depth_m": depth, "yaw_rad": 0.5}, req_id=7
    )
    got = decode_request(encode_request(req, "png"))
    assert got.prompt == "red chair" and got.frame_id == 42 and got.req_id == 7
    assert np.array_equal(got.rgb, rgb)
    assert np.array_equal(got.camera_meta["instance_id"], ids)
    assert got.camera_meta["depth_m"].dtype == np.float32
    assert got.camera_meta["yaw_rad"] == 0.5


def test_request_round_trip_jpeg_is_close() -> None:
    """JPEG keeps the size and roughly the colours (a smooth image)."""
    rgb = np.zeros((36, 64, 3), dtype=np.uint8)
    rgb[..., 0] = 200
    got = decode_request(encode_request(DetectRequest("tv", 1, rgb), "jpeg", 90))
    assert got.rgb.shape == rgb.shape
    assert np.abs(got.rgb.astype(int) - rgb).max() < 10


def _frames() -> list[bytes]:
    return encode_request(DetectRequest("tv", 1, _rgb()), "png")


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda f: [json.dumps({**json.loads(f[0]), "v": 2}).encode(), f[1]], "version"),
        (lambda f: [f[0], b"\x00garbage-not-an-image"], "could not be decoded"),
        (lambda f: [b"{not json", f[1]], "not JSON"),
        (lambda f: [f[0]], "at least 2 frames"),
        (lambda f: [json.dumps({**json.loads(f[0]), "prompt": ""}).encode(), f[1]], "prompt"),
        (lambda f: [json.dumps({**json.loads(f[0]), "width": 10}).encode(), f[1]], "header says"),
        (lambda f: [*f, b"extra"], "arrays"),
    ],
)
def test_malformed_request_is_one_line_error(mutate, needle: str) -> None:
    """Each kind of malformed request raises ProtocolError with a one-line message naming the problem."""
    with pytest.raises(ProtocolError) as info:
        decode_request(mutate(_frames()))
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_reply_round_trip() -> None:
    """Scores, boxes, labels, instance ids and masks survive encode/decode."""
    mask = np.zeros((36, 64), dtype=bool)
    mask[5:9, 10:20] = True
    det = Detection(0.8, box_from_mask(mask), mask, "tv", instance_id=5)
    frames = encode_reply(DetectReply([det], 3.5, None, req_id=9, frame_id=4), 36, 64)
    got = decode_reply(frames)
    assert got.error is None and got.req_id == 9 and got.frame_id == 4 and got.server_ms == 3.5
    (d,) = got.detections
    assert d.score == pytest.approx(0.8) and d.box_xyxy == (10, 5, 20, 9) and d.label == "tv"
    assert d.instance_id == 5 and np.array_equal(d.mask, mask)


class _EchoBackend:
    """Returns one detection covering the whole frame; raises for the prompt 'boom'."""

    latency_ms = 0.0

    def detect_request(self, req: DetectRequest) -> list[Detection]:
        if req.prompt == "boom":
            raise RuntimeError("exploded")
        mask = np.ones(req.rgb.shape[:2], dtype=bool)
        return [Detection(0.9, box_from_mask(mask), mask, req.prompt)]


def test_server_handle_answers_errors_and_keeps_going() -> None:
    """Corrupt image, unknown version and a backend exception give error replies; a good request still works."""
    server = DetectorServer(_EchoBackend(), "inproc://unused")
    bad_image = decode_reply(server.handle([_frames()[0], b"\xff\xd8 broken jpeg"]))
    assert bad_image.error is not None and "decoded" in bad_image.error and bad_image.detections == []
    head = json.loads(_frames()[0])
    bad_version = decode_reply(server.handle([json.dumps({**head, "v": 99}).encode(), _frames()[1]]))
    assert bad_version.error is not None and "version" in bad_version.error
    boom = decode_reply(server.handle(encode_request(DetectRequest("boom", 1, _rgb()), "png")))
    assert boom.error is not None and "exploded" in boom.error
    assert decode_reply(server.handle([])).error is not None
    good = decode_reply(server.handle(encode_request(DetectRequest("tv", 3, _rgb(), req_id=11), "png")))
    assert good.error is None and good.req_id == 11 and len(good.detections) == 1
    assert server.stats.requests == 5 and server.stats.errors == 4
    server.close()


_json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**40), 2**40)
    | st.floats(allow_nan=False)
    | st.text(max_size=8),
    lambda children: (
        st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=6), children, max_size=3)
    ),
    max_leaves=8,
)


@settings(max_examples=150, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(
            ["v", "prompt", "frame_id", "req_id", "encoding", "height", "width", "meta", "arrays"]
        ),
        _json_values,
    ),
    st.lists(st.binary(max_size=64), max_size=3),
)
def test_fuzzed_requests_only_raise_protocol_error(header: dict, blobs: list[bytes]) -> None:
    """Random headers and frames are either decoded or rejected with ProtocolError, never another exception."""
    base = json.loads(_frames()[0])
    frames = [json.dumps({**base, **header}).encode(), *(blobs or [b""])]
    try:
        decode_request(frames)
    except ProtocolError as err:
        assert "\n" not in str(err)


@settings(max_examples=150, deadline=None)
@given(st.dictionaries(st.text(max_size=10), _json_values), _json_values)
def test_fuzzed_replies_only_raise_protocol_error(header: dict, detection: object) -> None:
    """Random reply headers and detections are decoded or rejected with ProtocolError."""
    frame = json.dumps({"v": 1, **header, "detections": [detection]}).encode()
    try:
        decode_reply([frame])
    except ProtocolError as err:
        assert "\n" not in str(err)


def test_array_frame_with_wrong_byte_count_is_protocol_error() -> None:
    """An array frame whose byte count does not fit its dtype and shape is rejected, not a numpy error."""
    frames = encode_request(
        DetectRequest("tv", 1, _rgb(), {"instance_id": np.zeros((36, 64), dtype=np.int32)}), "png"
    )
    with pytest.raises(ProtocolError, match="bytes"):
        decode_request([*frames[:2], frames[2][:-3]])


def test_stored_frame_request_round_trip_and_malformed() -> None:
    """A request about a stored frame carries its pose and capture time through the wire; a live
    request has none; a malformed ``stored`` header is a one-line ProtocolError naming it."""
    from companion.core.types import Pose
    from companion.perception.protocol import StoredFrame

    rgb = np.zeros((8, 12, 3), np.uint8)
    pose = Pose(1.0, -2.5, 1.2, 0.3, 0.0, 0.01, -0.2)
    req = DetectRequest("chair", -4, rgb, {"vehicle_id": 2}, req_id=3, stored=StoredFrame(pose, 7.25))
    back = decode_request(encode_request(req, "png"))
    assert back.stored == StoredFrame(pose, 7.25) and back.frame_id == -4
    assert decode_request(encode_request(DetectRequest("chair", 4, rgb), "png")).stored is None
    for bad in ({"pose": [1, 2, 3], "time_s": 0}, {"pose": [True] * 7, "time_s": 0}, {"pose": [0] * 7}, [1]):
        frames = encode_request(DetectRequest("chair", -1, rgb), "png")
        header = json.loads(frames[0])
        header["stored"] = bad
        frames[0] = json.dumps(header).encode()
        with pytest.raises(ProtocolError, match="stored"):
            decode_request(frames)
