"""Detector wire format (version 1): ZMQ multipart request/reply, documented in docs/protocol.md.

Request frames::

    frame 0   JSON header {"v": 1, "prompt": str, "frame_id": int, "req_id": int,
              "encoding": "jpeg" | "png", "height": H, "width": W,
              "meta": {...JSON camera metadata...},
              "arrays": [{"name": str, "dtype": str, "shape": [..]}, ...],
              "stored": {"pose": [x, y, z, yaw, roll, pitch, cam_pitch], "time_s": t}  (optional)}
    frame 1   the RGB image, encoded by OpenCV as JPEG or PNG
    frame 2.. one raw C-order buffer per entry of "arrays" (numpy arrays of the camera metadata,
              e.g. the SITL backend's ``instance_id`` and ``depth_m``)

Reply frames::

    frame 0   JSON header {"v": 1, "req_id": int, "frame_id": int, "server_ms": float,
              "error": str | null, "height": H, "width": W,
              "detections": [{"score": float, "box_xyxy": [x0, y0, x1, y1], "label": str,
                              "instance_id": int, "mask": {"order": "row-major", "size": [H, W],
                              "counts": [int, ...]}}]}

A request with ``stored`` is about a remembered frame (the keyframe memory, issue 16), not a live
stream frame: it carries the pose (m, rad) and capture time (s) of that frame; its ``frame_id`` is the
client's own (negative) key and names no stream frame.

Masks are run-length encoded over the row-major (C-order) flattening of the H x W boolean mask;
``counts`` alternate runs of False and True pixels and always start with a (possibly zero) False run.
Boxes are pixel columns/rows: x0, y0 the first covered column/row, x1, y1 one past the last.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from companion.core.types import Pose

__all__ = [
    "PROTOCOL_VERSION",
    "StoredFrame",
    "DetectReply",
    "DetectRequest",
    "Detection",
    "ProtocolError",
    "box_from_mask",
    "decode_reply",
    "decode_request",
    "encode_reply",
    "encode_request",
    "rle_decode",
    "rle_encode",
]

log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
_ENCODINGS = {"jpeg": ".jpg", "png": ".png"}
_ARRAY_DTYPES = {"bool", "uint8", "uint16", "int16", "int32", "int64", "float32", "float64"}
_MAX_PIXELS = 4096 * 4096


class ProtocolError(ValueError):
    """A message does not follow the detector wire format; ``str()`` is one line."""


@dataclass(frozen=True, slots=True, eq=False)
class Detection:
    """One detected instance.

    ``score`` in [0, 1]; ``box_xyxy`` in pixels (x0, y0 inclusive, x1, y1 exclusive); ``mask`` a
    bool (H, W) image; ``label`` the prompt (or class) it answers; ``instance_id`` the ground-truth
    instance behind it where the backend knows one (SITL), -1 otherwise (SAM3, ghosts).
    Compared by identity (the mask is an array).
    """

    score: float
    box_xyxy: tuple[int, int, int, int]
    mask: np.ndarray
    label: str
    instance_id: int = -1

    @property
    def area_px(self) -> int:
        """Mask area |m| in pixels."""
        return int(np.count_nonzero(self.mask))


@dataclass(frozen=True, slots=True)
class StoredFrame:
    """What a request about a stored frame says of it: the pose it was taken at (m, rad; the
    drone's pose, as :class:`~companion.core.types.Pose`) and its capture time ``time_s`` (s)."""

    pose: Pose
    time_s: float

    def to_json(self) -> dict[str, Any]:
        """The header's ``stored`` object."""
        p = self.pose
        vals = [p.x_m, p.y_m, p.z_m, p.yaw_rad, p.roll_rad, p.pitch_rad, p.cam_pitch_rad]
        return {"pose": [float(v) for v in vals], "time_s": float(self.time_s)}

    @classmethod
    def from_json(cls, obj: Any) -> StoredFrame:
        """Parse the header's ``stored`` object; :class:`ProtocolError` (one line) when malformed."""
        if not isinstance(obj, dict):
            raise ProtocolError("header field 'stored' must be an object")
        pose, t = obj.get("pose"), obj.get("time_s")
        ok = (
            isinstance(pose, list)
            and len(pose) == 7
            and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in pose)
        )
        if not ok:
            raise ProtocolError(
                "header field 'stored.pose' must be 7 finite numbers (x y z yaw roll pitch cam_pitch)"
            )
        if isinstance(t, bool) or not isinstance(t, int | float) or not math.isfinite(t) or t < 0:
            raise ProtocolError("header field 'stored.time_s' must be a finite number >= 0")
        assert isinstance(pose, list)
        return cls(Pose(*(float(v) for v in pose)), float(t))


@dataclass(frozen=True, slots=True)
class DetectRequest:
    """A query: ``prompt`` (goal text), ``frame_id`` (camera frame counter), ``rgb`` uint8 (H, W, 3).

    ``camera_meta`` holds optional JSON-able values and numpy arrays (sent as raw frames);
    ``stored`` is set when the request is about a stored frame (its pose and capture time).
    """

    prompt: str
    frame_id: int
    rgb: np.ndarray
    camera_meta: dict[str, Any] = field(default_factory=dict)
    req_id: int = 0
    stored: StoredFrame | None = None


@dataclass(frozen=True, slots=True)
class DetectReply:
    """The answer: detections, time the server spent (ms) and an error message (None when fine)."""

    detections: list[Detection]
    server_ms: float
    error: str | None = None
    req_id: int = 0
    frame_id: int = -1


def rle_encode(mask: np.ndarray) -> list[int]:
    """Row-major run lengths of a bool mask, starting with the (possibly empty) run of False."""
    flat = np.ascontiguousarray(mask, dtype=bool).ravel()
    if flat.size == 0:
        return []
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate(([0], change, [flat.size]))
    counts = np.diff(bounds).tolist()
    if flat[0]:
        counts.insert(0, 0)
    return [int(c) for c in counts]


def rle_decode(counts: list[int], height_px: int, width_px: int) -> np.ndarray:
    """Inverse of :func:`rle_encode`; raises :class:`ProtocolError` if the runs do not fill H x W."""
    n = height_px * width_px
    if not isinstance(counts, list | tuple) or not all(_is_int(c) for c in counts):
        raise ProtocolError("mask counts must be a list of integers")
    if len(counts) > n + 1 or any(not 0 <= c <= n for c in counts) or sum(counts) != n:
        raise ProtocolError(f"mask counts do not sum to {height_px}x{width_px} pixels")
    runs = np.asarray(counts, dtype=np.int64)
    values = np.zeros(runs.size, dtype=bool)
    values[1::2] = True
    return np.repeat(values, runs).reshape(height_px, width_px)


def box_from_mask(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight pixel box (x0, y0, x1, y1) of a mask (x1, y1 exclusive); (0, 0, 0, 0) when empty."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return (0, 0, 0, 0)
    cols = np.flatnonzero(mask.any(axis=0))
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def _json_header(frame: bytes) -> dict[str, Any]:
    try:
        header = json.loads(frame)
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ProtocolError("header frame is not JSON") from None
    if not isinstance(header, dict):
        raise ProtocolError("header must be a JSON object")
    if header.get("v") != PROTOCOL_VERSION:
        raise ProtocolError(f"unsupported protocol version {header.get('v')!r} (expected {PROTOCOL_VERSION})")
    return header


def _is_int(value: Any) -> bool:
    """A JSON integer (``bool`` is an ``int`` in Python but not one here)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _finite(value: Any) -> float | None:
    """A JSON number as a finite float, else None (NaN / Infinity literals, integers beyond float)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:
        return None
    return number if math.isfinite(number) else None


def _int_field(header: dict[str, Any], key: str, default: int | None = None) -> int:
    value = header.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"header field {key!r} must be an integer")
    return value


def encode_request(req: DetectRequest, encoding: str = "jpeg", jpeg_quality: int = 90) -> list[bytes]:
    """Frames of a request; the image is encoded by OpenCV (``jpeg`` or ``png``)."""
    if encoding not in _ENCODINGS:
        raise ProtocolError(f"unknown image encoding {encoding!r} (jpeg or png)")
    rgb = np.asarray(req.rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ProtocolError(f"rgb must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if encoding == "jpeg" else []
    ok, buf = cv2.imencode(_ENCODINGS[encoding], cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ProtocolError("OpenCV could not encode the image")
    meta: dict[str, Any] = {}
    arrays: list[dict[str, Any]] = []
    blobs: list[bytes] = []
    for key, value in req.camera_meta.items():
        if isinstance(value, np.ndarray):
            arr = np.ascontiguousarray(value)
            if arr.dtype.name not in _ARRAY_DTYPES:
                raise ProtocolError(f"camera_meta array {key!r} has unsupported dtype {arr.dtype}")
            arrays.append({"name": key, "dtype": arr.dtype.name, "shape": list(arr.shape)})
            blobs.append(arr.tobytes())
        else:
            meta[key] = value
    header = {
        "v": PROTOCOL_VERSION,
        "prompt": req.prompt,
        "frame_id": int(req.frame_id),
        "req_id": int(req.req_id),
        "encoding": encoding,
        "height": int(rgb.shape[0]),
        "width": int(rgb.shape[1]),
        "meta": meta,
        "arrays": arrays,
    }
    if req.stored is not None:
        header["stored"] = req.stored.to_json()
    try:
        head = json.dumps(header, separators=(",", ":")).encode()
    except (TypeError, ValueError):
        raise ProtocolError("camera_meta values must be JSON-serialisable or numpy arrays") from None
    return [head, buf.tobytes(), *blobs]


def decode_request(frames: list[bytes]) -> DetectRequest:
    """Parse request frames; raises :class:`ProtocolError` (one line) on anything malformed."""
    if len(frames) < 2:
        raise ProtocolError(f"request needs at least 2 frames, got {len(frames)}")
    header = _json_header(frames[0])
    prompt = header.get("prompt")
    if not isinstance(prompt, str) or not prompt.strip():
        raise ProtocolError("header field 'prompt' must be a non-empty string")
    frame_id = _int_field(header, "frame_id")
    req_id = _int_field(header, "req_id", 0)
    height, width = _int_field(header, "height"), _int_field(header, "width")
    if height <= 0 or width <= 0 or height * width > _MAX_PIXELS:
        raise ProtocolError(f"bad image size {height}x{width}")
    encoding = header.get("encoding")
    if not isinstance(encoding, str) or encoding not in _ENCODINGS:
        raise ProtocolError(f"unknown image encoding {encoding!r}")
    # checked before OpenCV sees the image: a 200-byte PNG whose chunk claimed 4 GB made it allocate 4 GB
    declared = _image_size(frames[1], encoding)
    if declared is None:
        raise ProtocolError(f"image frame could not be decoded: not a well-formed {encoding}")
    if declared != (height, width):
        raise ProtocolError(f"image is {declared[1]}x{declared[0]}, header says {width}x{height}")
    try:
        bgr = cv2.imdecode(np.frombuffer(frames[1], dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error:
        bgr = None
    if bgr is None:
        raise ProtocolError("image frame could not be decoded")
    if bgr.shape[:2] != (height, width):
        raise ProtocolError(f"image is {bgr.shape[1]}x{bgr.shape[0]}, header says {width}x{height}")
    meta = header.get("meta", {})
    arrays = header.get("arrays", [])
    if not isinstance(meta, dict) or not isinstance(arrays, list):
        raise ProtocolError("header fields 'meta' must be an object and 'arrays' a list")
    if len(frames) != 2 + len(arrays):
        raise ProtocolError(f"header lists {len(arrays)} arrays but {len(frames) - 2} frames follow")
    camera_meta: dict[str, Any] = dict(meta)
    for spec, blob in zip(arrays, frames[2:], strict=True):
        name = _array_name(spec)
        camera_meta[name] = _decode_array(name, spec, blob)
    stored = StoredFrame.from_json(header["stored"]) if header.get("stored") is not None else None
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    return DetectRequest(
        prompt=prompt, frame_id=frame_id, rgb=rgb, camera_meta=camera_meta, req_id=req_id, stored=stored
    )


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_JPEG_NO_LENGTH = {0x01, *range(0xD0, 0xD8)}  # TEM, RST0-7: markers without a length field


def _image_size(buf: bytes, encoding: str) -> tuple[int, int] | None:
    """(height, width) from a PNG's IHDR or a JPEG's frame header, None unless the container is sound.

    PNG: the signature, IHDR first, and every chunk up to IEND within the buffer. JPEG: SOI, then
    segments within the buffer up to the first SOFn (before any SOS). Decoders allocate what these
    headers declare, so they are checked against the frame before the image is decoded.
    """
    if encoding == "png":
        if buf[:8] != _PNG_SIGNATURE or buf[12:16] != b"IHDR" or len(buf) < 33:
            return None
        size = (int.from_bytes(buf[20:24], "big"), int.from_bytes(buf[16:20], "big"))
        at = 8
        while at + 12 <= len(buf):
            n = int.from_bytes(buf[at : at + 4], "big")
            if at + 12 + n > len(buf):
                return None
            if buf[at + 4 : at + 8] == b"IEND":
                return size
            at += 12 + n
        return None
    if buf[:2] != b"\xff\xd8":
        return None
    at = 2
    while at + 4 <= len(buf):
        if buf[at] != 0xFF:
            return None
        marker = buf[at + 1]
        if marker == 0xFF:  # fill byte
            at += 1
            continue
        if marker in _JPEG_NO_LENGTH:
            at += 2
            continue
        n = int.from_bytes(buf[at + 2 : at + 4], "big")
        if n < 2 or at + 2 + n > len(buf) or marker == 0xDA:  # SOS before any frame header
            return None
        if marker in _JPEG_SOF:
            return (
                (int.from_bytes(buf[at + 5 : at + 7], "big"), int.from_bytes(buf[at + 7 : at + 9], "big"))
                if n >= 7
                else None
            )
        at += 2 + n
    return None


def _array_name(spec: Any) -> str:
    if not isinstance(spec, dict) or not isinstance(spec.get("name"), str):
        raise ProtocolError("array spec needs a string 'name'")
    return str(spec["name"])


def _decode_array(name: str, spec: dict[str, Any], blob: bytes) -> np.ndarray:
    dtype, shape = spec.get("dtype"), spec.get("shape")
    if not isinstance(dtype, str) or dtype not in _ARRAY_DTYPES:
        raise ProtocolError(f"array {name!r} has unsupported dtype {dtype!r}")
    if not isinstance(shape, list) or not all(_is_int(s) and s >= 0 for s in shape):
        raise ProtocolError(f"array {name!r} has a bad shape")
    dt = np.dtype(dtype)
    n = math.prod(shape)  # exact: a huge shape must not overflow into a small byte count
    if len(blob) != n * dt.itemsize:
        raise ProtocolError(f"array {name!r}: {len(blob)} bytes for {dtype} of shape {shape}")
    try:
        return np.frombuffer(blob, dtype=dt).reshape(shape)
    except ValueError as err:  # more dimensions than numpy supports
        raise ProtocolError(f"array {name!r}: {err}") from None


def encode_reply(reply: DetectReply, height_px: int, width_px: int) -> list[bytes]:
    """Frames of a reply (one JSON frame); masks must be (height_px, width_px)."""
    dets = []
    for d in reply.detections:
        if d.mask.shape != (height_px, width_px):
            raise ProtocolError(f"mask shape {d.mask.shape} differs from the image {height_px}x{width_px}")
        dets.append(
            {
                "score": float(d.score),
                "box_xyxy": [int(v) for v in d.box_xyxy],
                "label": d.label,
                "instance_id": int(d.instance_id),
                "mask": {"order": "row-major", "size": [height_px, width_px], "counts": rle_encode(d.mask)},
            }
        )
    header = {
        "v": PROTOCOL_VERSION,
        "req_id": int(reply.req_id),
        "frame_id": int(reply.frame_id),
        "server_ms": float(reply.server_ms),
        "error": reply.error,
        "height": int(height_px),
        "width": int(width_px),
        "detections": dets,
    }
    return [json.dumps(header, separators=(",", ":")).encode()]


def decode_reply(frames: list[bytes]) -> DetectReply:
    """Parse reply frames; raises :class:`ProtocolError` (one line) on anything malformed."""
    if len(frames) != 1:
        raise ProtocolError(f"reply must be 1 frame, got {len(frames)}")
    header = _json_header(frames[0])
    error = header.get("error")
    if error is not None and not isinstance(error, str):
        raise ProtocolError("reply field 'error' must be a string or null")
    server_ms = _finite(header.get("server_ms", 0.0))
    if server_ms is None:
        raise ProtocolError("reply field 'server_ms' must be a finite number")
    raw = header.get("detections", [])
    if not isinstance(raw, list):
        raise ProtocolError("reply field 'detections' must be a list")
    dets = [_decode_detection(d) for d in raw]
    return DetectReply(
        detections=dets,
        server_ms=server_ms,
        error=error,
        req_id=_int_field(header, "req_id", 0),
        frame_id=_int_field(header, "frame_id", -1),
    )


def _decode_detection(d: Any) -> Detection:
    if not isinstance(d, dict) or not isinstance(d.get("mask"), dict):
        raise ProtocolError("a detection must be an object with a 'mask' object")
    m = d["mask"]
    if m.get("order") != "row-major":
        raise ProtocolError(f"unsupported mask order {m.get('order')!r}")
    size = m.get("size")
    if not (isinstance(size, list) and len(size) == 2 and all(_is_int(s) and s > 0 for s in size)):
        raise ProtocolError("mask 'size' must be [H, W]")
    if size[0] * size[1] > _MAX_PIXELS:
        raise ProtocolError(f"mask size {size[0]}x{size[1]} is too large")
    box = d.get("box_xyxy")
    if not (isinstance(box, list) and len(box) == 4 and all(isinstance(v, int) for v in box)):
        raise ProtocolError("'box_xyxy' must be 4 integers")
    score = _finite(d.get("score"))
    if score is None or not 0.0 <= score <= 1.0:
        raise ProtocolError("'score' must be a number in [0, 1]")
    label = d.get("label", "")
    inst = d.get("instance_id", -1)
    if not isinstance(label, str) or not isinstance(inst, int):
        raise ProtocolError("'label' must be a string and 'instance_id' an integer")
    mask = rle_decode(m.get("counts", []), size[0], size[1])
    return Detection(
        score=score,
        box_xyxy=(box[0], box[1], box[2], box[3]),
        mask=mask,
        label=label,
        instance_id=inst,
    )
