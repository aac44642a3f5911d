"""Wire format of the SITL camera stream (ZMQ multipart), shared by ``sitl`` and the companion.

One frame is a 5-part ZMQ message (docs/protocol.md):

0. topic ``b"cam"`` (subscribers filter on it),
1. header: UTF-8 JSON ``{"v": 1, "vehicle_id", "frame_id", "time_s", "wall_time_s", "pose": {...},
   "height_px", "width_px", "compression": "none" | "zstd"}``; ``pose`` has the
   :class:`~companion.core.types.Pose` fields (ENU metres and radians),
2. rgb: uint8 (H, W, 3) row-major,
3. depth: float32 (H, W) little-endian metres, 0 = no valid return,
4. instance ids: int32 (H, W) little-endian (0 = structure).

With ``compression == "zstd"`` each of the three arrays is a zstandard frame of those bytes.
:func:`decode_frame` checks the version, the sizes and the values it can and raises
:class:`CameraCodecError` with a one-line message on anything malformed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
import zstandard

from companion.core.types import Pose

__all__ = ["TOPIC", "VERSION", "CameraCodecError", "CameraMessage", "decode_frame", "encode_frame"]

TOPIC = b"cam"
VERSION = 1
_MAX_PIXELS = 4096 * 4096
_POSE_FIELDS = ("x_m", "y_m", "z_m", "yaw_rad", "roll_rad", "pitch_rad", "cam_pitch_rad")


class CameraCodecError(ValueError):
    """A camera-stream message could not be decoded; ``str()`` is one line."""


@dataclass(frozen=True, slots=True)
class CameraMessage:
    """One decoded camera frame: images, the pose they were rendered from, and identifiers.

    ``time_s`` is simulated seconds since the SITL started; ``wall_time_s`` the Unix time of rendering.
    """

    vehicle_id: int
    frame_id: int
    time_s: float
    wall_time_s: float
    pose: Pose
    rgb: np.ndarray
    depth_m: np.ndarray
    instance_id: np.ndarray


def encode_frame(msg: CameraMessage, compress: bool = False) -> list[bytes]:
    """The multipart ZMQ message for ``msg``."""
    h, w = msg.depth_m.shape
    if msg.rgb.shape != (h, w, 3) or msg.instance_id.shape != (h, w):
        raise CameraCodecError(
            f"image shapes disagree: rgb {msg.rgb.shape}, depth {msg.depth_m.shape}, ids {msg.instance_id.shape}"
        )
    header = {
        "v": VERSION,
        "vehicle_id": int(msg.vehicle_id),
        "frame_id": int(msg.frame_id),
        "time_s": float(msg.time_s),
        "wall_time_s": float(msg.wall_time_s),
        "pose": {f: float(getattr(msg.pose, f)) for f in _POSE_FIELDS},
        "height_px": int(h),
        "width_px": int(w),
        "compression": "zstd" if compress else "none",
    }
    arrays = [
        np.ascontiguousarray(msg.rgb, dtype=np.uint8).tobytes(),
        np.ascontiguousarray(msg.depth_m, dtype="<f4").tobytes(),
        np.ascontiguousarray(msg.instance_id, dtype="<i4").tobytes(),
    ]
    if compress:
        c = zstandard.ZstdCompressor(level=1)
        arrays = [c.compress(a) for a in arrays]
    return [TOPIC, json.dumps(header).encode(), *arrays]


def _int(header: dict, key: str, lo: int, hi: int) -> int:
    v = header.get(key)
    if not isinstance(v, int) or isinstance(v, bool) or not lo <= v <= hi:
        raise CameraCodecError(f"header field {key!r} missing or out of range: {v!r}")
    return v


def _float(header: dict, key: str) -> float:
    v = header.get(key)
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
        raise CameraCodecError(f"header field {key!r} missing or not a finite number: {v!r}")
    return float(v)


def decode_frame(parts: list[bytes]) -> CameraMessage:
    """Parse a multipart camera message; raises :class:`CameraCodecError` if malformed."""
    if len(parts) != 5:
        raise CameraCodecError(f"expected 5 message parts, got {len(parts)}")
    if bytes(parts[0]) != TOPIC:
        raise CameraCodecError(f"unexpected topic {bytes(parts[0])[:16]!r}")
    try:
        header = json.loads(bytes(parts[1]).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CameraCodecError(f"header is not JSON: {err}") from None
    if not isinstance(header, dict):
        raise CameraCodecError("header is not a JSON object")
    if header.get("v") != VERSION:
        raise CameraCodecError(f"unsupported camera stream version {header.get('v')!r} (expected {VERSION})")
    h = _int(header, "height_px", 1, 65535)
    w = _int(header, "width_px", 1, 65535)
    if h * w > _MAX_PIXELS:
        raise CameraCodecError(f"image too large: {h}x{w}")
    pose_d = header.get("pose")
    if not isinstance(pose_d, dict):
        raise CameraCodecError("header field 'pose' missing")
    pose = Pose(**{f: _float(pose_d, f) for f in _POSE_FIELDS})
    comp = header.get("compression", "none")
    blobs = [bytes(p) for p in parts[2:]]
    sizes = (h * w * 3, h * w * 4, h * w * 4)
    if comp == "zstd":
        d = zstandard.ZstdDecompressor()
        try:
            blobs = [d.decompress(b, max_output_size=n) for b, n in zip(blobs, sizes, strict=True)]
        except zstandard.ZstdError as err:
            raise CameraCodecError(f"bad zstd payload: {err}") from None
    elif comp != "none":
        raise CameraCodecError(f"unknown compression {comp!r}")
    for name, b, n in zip(("rgb", "depth", "instance"), blobs, sizes, strict=True):
        if len(b) != n:
            raise CameraCodecError(f"{name} payload has {len(b)} bytes, expected {n} for {h}x{w}")
    depth = np.frombuffer(blobs[1], dtype="<f4").reshape(h, w).astype(np.float32)
    if not np.all(np.isfinite(depth)) or float(depth.min(initial=0.0)) < 0.0:
        raise CameraCodecError("depth has negative or non-finite values")
    return CameraMessage(
        vehicle_id=_int(header, "vehicle_id", 0, 255),
        frame_id=_int(header, "frame_id", 0, 2**63 - 1),
        time_s=_float(header, "time_s"),
        wall_time_s=_float(header, "wall_time_s"),
        pose=pose,
        rgb=np.frombuffer(blobs[0], dtype=np.uint8).reshape(h, w, 3),
        depth_m=depth,
        instance_id=np.frombuffer(blobs[2], dtype="<i4").reshape(h, w).astype(np.int32),
    )
