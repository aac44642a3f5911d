"""Camera stream wire format: round trip (plain and zstd) and one-line errors on malformed messages."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.core.types import Pose
from companion.link.camera_codec import CameraCodecError, CameraMessage, decode_frame, encode_frame


def _msg() -> CameraMessage:
    rng = np.random.default_rng(0)
    return CameraMessage(
        vehicle_id=2,
        frame_id=41,
        time_s=10.25,
        wall_time_s=1.7e9,
        pose=Pose(1.0, 2.0, 1.31, 0.5, 0.0, 0.0, -0.52),
        rgb=rng.integers(0, 256, (6, 8, 3), dtype=np.uint8),
        depth_m=rng.uniform(0, 5, (6, 8)).astype(np.float32),
        instance_id=rng.integers(0, 9, (6, 8)).astype(np.int32),
    )


@pytest.mark.parametrize("compress", [False, True])
def test_roundtrip(compress: bool) -> None:
    """Every field and array survives encode/decode bit for bit."""
    m = _msg()
    d = decode_frame(encode_frame(m, compress))
    assert (d.vehicle_id, d.frame_id, d.time_s, d.pose) == (m.vehicle_id, m.frame_id, m.time_s, m.pose)
    assert (
        np.array_equal(d.rgb, m.rgb)
        and np.array_equal(d.depth_m, m.depth_m)
        and np.array_equal(d.instance_id, m.instance_id)
    )
    assert d.depth_m.dtype == np.float32 and d.instance_id.dtype == np.int32


def test_malformed_is_one_line_error() -> None:
    """Wrong part count, version, sizes, header types and bad zstd all raise CameraCodecError with one line."""
    good = encode_frame(_msg())
    header = json.loads(good[1])
    cases = [
        good[:3],
        [b"xyz", *good[1:]],
        [good[0], b"{not json", *good[2:]],
        [good[0], json.dumps({**header, "v": 99}).encode(), *good[2:]],
        [good[0], json.dumps({**header, "height_px": "6"}).encode(), *good[2:]],
        [good[0], json.dumps({**header, "pose": {"x_m": 1}}).encode(), *good[2:]],
        [*good[:3], good[3][:-4], good[4]],
        [good[0], json.dumps({**header, "compression": "zstd"}).encode(), *good[2:]],
        [good[0], json.dumps({**header, "compression": "lz4"}).encode(), *good[2:]],
        [*good[:3], np.full((6, 8), -1.0, np.float32).tobytes(), good[4]],
    ]
    for parts in cases:
        with pytest.raises(CameraCodecError) as err:
            decode_frame(parts)
        assert "\n" not in str(err.value)
