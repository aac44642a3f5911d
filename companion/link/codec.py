"""Swarm bus wire format: message types, ``encode`` / ``decode``, and map-delta coding.

Every message is one ZMQ frame: a fixed 26-byte little-endian header, a compact JSON object with
the message's fields, then (map messages only) a zstd-compressed binary body::

    magic "GS" | version u8 | type u8 | sender u16 | epoch u32 | geom_crc u32 | seq u64 | json_len u32
    JSON (UTF-8, json_len bytes) | body (rest of the frame)

A map body is one zstd frame (level 19) of: map-cell indices (see :mod:`cellcode`), their values,
value-cell indices, quantised means, quantised variances; each value stream is sent as byte-wise
differences mod 256 between consecutive cells, which zstd packs ~20 % tighter than raw values.

``sender`` is the drone id (0 = ground station), ``seq`` a per-sender counter that grows by one per
message, ``epoch`` a per-process random number (a restarted sender starts a new sequence) and
``geom_crc`` the CRC32 of the map geometry (:func:`geometry_checksum`), so that peers whose maps
have another origin, size, resolution or channel count are rejected. The bus stamps these four;
code that builds messages leaves them 0. The full description is ``docs/protocol.md``.
:func:`decode` raises :class:`CodecError` (one line) for anything that is not a valid message.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from typing import Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from companion.link import cellcode
from companion.link.cellcode import CellCodeError
from companion.link.mapsync import MapDeltaEncoder, PeerValueLayers, fuse_map
from companion.link.messages import (
    GCS_COMMANDS,
    Claim,
    FullMap,
    GcsCommand,
    GoalFound,
    Heartbeat,
    LabelTable,
    MapDelta,
    MapRequest,
    Message,
    geometry_checksum,
)

__all__ = [
    "FORMAT_VERSION",
    "MapDeltaEncoder",
    "PeerValueLayers",
    "fuse_map",
    "MAX_FRAME_BYTES",
    "Claim",
    "CodecError",
    "FullMap",
    "GcsCommand",
    "GeometryError",
    "GoalFound",
    "Heartbeat",
    "LabelTable",
    "MapDelta",
    "MapRequest",
    "Message",
    "VersionError",
    "decode",
    "encode",
    "geometry_checksum",
]

FORMAT_VERSION = 1
MAGIC = b"GS"
HEADER = struct.Struct("<2sBBHIIQI")
MAX_FRAME_BYTES = 32 * 1024 * 1024
MAX_WIDTH_CELLS = 8192
MAX_CHANNELS = 255
ZSTD_LEVEL = 19


class CodecError(ValueError):
    """Bytes that are not a valid swarm message; ``str()`` is one line."""


class VersionError(CodecError):
    """A well-formed header with a format version this build does not speak."""


class GeometryError(CodecError):
    """A map message whose own size fields (channels, width) are not the receiver's map shape."""


_TYPES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (Heartbeat, Claim, GoalFound, MapDelta, FullMap, MapRequest, GcsCommand, LabelTable)
}
_BASE_FIELDS = frozenset(f.name for f in dataclasses.fields(Message))
_MAP_FIELDS = ("map_index", "map_value", "value_index", "mean_q", "var_q")


def _check_value(name: str, hint: str, value: Any) -> Any:
    """Validate one JSON field against its annotation string; returns the value to store."""
    optional = hint.endswith(" | None")
    base = hint.removesuffix(" | None")
    if value is None:
        if optional:
            return None
        raise CodecError(f"field {name!r} is null")
    if base == "float":
        try:
            number = (
                float(value) if isinstance(value, int | float) and not isinstance(value, bool) else math.nan
            )
        except OverflowError:
            number = math.nan
        if not math.isfinite(number):
            raise CodecError(f"field {name!r} is not a finite number")
        return number
    if base == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise CodecError(f"field {name!r} is not an integer")
        return value
    if base == "str":
        if not isinstance(value, str):
            raise CodecError(f"field {name!r} is not a string")
        return value
    if base == "bool":
        if not isinstance(value, bool):
            raise CodecError(f"field {name!r} is not a boolean")
        return value
    if base == "dict[str, int]":
        if not isinstance(value, dict) or not all(
            isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) for k, v in value.items()
        ):
            raise CodecError(f"field {name!r} is not a str -> int table")
        return dict(value)
    raise CodecError(f"field {name!r} has unsupported type {hint}")


def _plain_fields(cls: type[Message]) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.name not in _BASE_FIELDS and f.name not in _MAP_FIELDS]


def _diff_bytes(values: NDArray[np.uint8]) -> bytes:
    """Byte-wise differences mod 256 (first value kept): neighbouring cells are alike, so zstd gains."""
    return np.diff(np.asarray(values, np.uint8), prepend=np.uint8(0)).astype(np.uint8).tobytes()


def _undiff(data: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """Inverse of :func:`_diff_bytes`: a running sum mod 256."""
    return np.cumsum(data, dtype=np.uint8)


def _encode_map(msg: MapDelta) -> tuple[dict[str, Any], bytes]:
    n = int(msg.map_index.size)
    nv = int(msg.value_index.size)
    if msg.map_value.size != n or msg.mean_q.size != nv or msg.var_q.size != nv:
        raise CodecError("map message arrays have mismatched lengths")
    try:
        ic, ib = cellcode.encode_indices(msg.map_index)
        vc, vb = cellcode.encode_indices(msg.value_index)
    except CellCodeError as err:
        raise CodecError(f"map message: {err}") from None
    raw = b"".join(
        (
            ib,
            _diff_bytes(msg.map_value),
            vb,
            _diff_bytes(msg.mean_q),
            _diff_bytes(msg.var_q),
        )
    )
    meta = {
        "w": msg.width_cells,
        "c": msg.n_channels,
        "snap": msg.snapshot,
        "n": n,
        "ic": ic,
        "ib": len(ib),
        "nv": nv,
        "vc": vc,
        "vb": len(vb),
    }
    if msg.labels:
        meta["labels"] = msg.labels
    return meta, zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(raw)


def encode(msg: Message) -> bytes:
    """The wire bytes of a message (header + JSON + optional zstd body); raises :class:`CodecError`."""
    cls = type(msg)
    if cls not in _TYPES.values():
        raise CodecError(f"not a swarm message: {cls.__name__}")
    body = b""
    if isinstance(msg, MapDelta):
        meta, body = _encode_map(msg)
    else:
        meta = {f.name: getattr(msg, f.name) for f in _plain_fields(cls)}
    try:
        text = json.dumps(meta, separators=(",", ":"), allow_nan=False).encode("utf-8")
        header = HEADER.pack(
            MAGIC, FORMAT_VERSION, cls.TYPE, msg.sender, msg.epoch, msg.geom_crc, msg.seq, len(text)
        )
    except (ValueError, TypeError, struct.error) as err:
        raise CodecError(f"cannot encode {cls.__name__}: {err}") from None
    return header + text + body


def _decode_map(
    cls: type[Message],
    meta: dict[str, Any],
    body: bytes,
    base: dict[str, int],
    map_shape: tuple[int, int] | None,
) -> MapDelta:
    try:
        w, c, n, nv = (int(meta[k]) for k in ("w", "c", "n", "nv"))
        ib, vb, snap = int(meta["ib"]), int(meta["vb"]), int(meta["snap"])
        ic, vc = str(meta["ic"]), str(meta["vc"])
    except (KeyError, TypeError, ValueError, OverflowError):
        raise CodecError("map message: bad or missing header fields") from None
    labels = _check_value("labels", "dict[str, int]", meta.get("labels", {}))
    if not (1 <= w <= MAX_WIDTH_CELLS and 1 <= c <= MAX_CHANNELS):
        raise CodecError(f"map message: geometry {c}x{w}x{w} out of range")
    if map_shape is not None and (c, w) != tuple(map_shape):
        # before the body is decompressed: a few kB of zstd can claim gigabytes of cells
        raise GeometryError(
            f"map message of {c}x{w}x{w} cells, the map is {map_shape[0]}x{map_shape[1]}x{map_shape[1]}"
        )
    if not (0 <= n <= c * w * w and 0 <= nv <= w * w and 0 <= ib <= 5 * n and 0 <= vb <= 5 * nv):
        raise CodecError("map message: counts out of range")
    expected = ib + n + vb + 2 * nv
    try:
        # a zstd frame header may declare any size, and decompress() allocates what it declares
        declared = zstandard.frame_content_size(body) if body else 0
        if declared > expected:
            raise CodecError(f"map message: body declares {declared} bytes, expected {expected}")
        raw = zstandard.ZstdDecompressor().decompress(body, max_output_size=expected) if body else b""
    except zstandard.ZstdError as err:
        raise CodecError(f"map message: bad zstd body: {err}") from None
    if len(raw) != expected:
        raise CodecError(f"map message: body is {len(raw)} bytes, expected {expected}")
    try:
        map_index = cellcode.decode_indices(ic, raw[:ib], n, c * w * w)
        o = ib + n
        value_index = cellcode.decode_indices(vc, raw[o : o + vb], nv, w * w)
    except CellCodeError as err:
        raise CodecError(f"map message: {err}") from None
    buf = np.frombuffer(raw, dtype=np.uint8)
    o = ib + n + vb
    return cls(  # type: ignore[return-value]
        **base,
        width_cells=w,
        n_channels=c,
        snapshot=snap,
        labels=labels,
        map_index=map_index,
        map_value=_undiff(buf[ib : ib + n]),
        value_index=value_index,
        mean_q=_undiff(buf[o : o + nv]),
        var_q=_undiff(buf[o + nv : o + 2 * nv]),
    )


def decode(data: bytes, map_shape: tuple[int, int] | None = None) -> Message:
    """Parse wire bytes into a message; raises :class:`CodecError` (or :class:`VersionError`).

    With ``map_shape`` = (n_channels, width_cells), a map message of another shape raises
    :class:`GeometryError` before its body is decompressed (receivers should always pass it).
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise CodecError(f"expected bytes, got {type(data).__name__}")
    data = bytes(data)
    if len(data) > MAX_FRAME_BYTES:
        raise CodecError(f"frame of {len(data)} bytes exceeds {MAX_FRAME_BYTES}")
    if len(data) < HEADER.size:
        raise CodecError(f"frame of {len(data)} bytes is shorter than the header")
    magic, version, mtype, sender, epoch, geom, seq, jlen = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise CodecError("bad magic")
    if version != FORMAT_VERSION:
        raise VersionError(f"format version {version}, this build speaks {FORMAT_VERSION}")
    cls = _TYPES.get(mtype)
    if cls is None:
        raise CodecError(f"unknown message type {mtype}")
    if HEADER.size + jlen > len(data):
        raise CodecError("JSON section runs past the end of the frame")
    try:
        meta = json.loads(data[HEADER.size : HEADER.size + jlen].decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise CodecError("JSON section is not valid UTF-8 JSON") from None
    if not isinstance(meta, dict):
        raise CodecError("JSON section is not an object")
    body = data[HEADER.size + jlen :]
    base = {"sender": sender, "seq": seq, "epoch": epoch, "geom_crc": geom}
    if issubclass(cls, MapDelta):
        return _decode_map(cls, meta, body, base, map_shape)
    if body:
        raise CodecError(f"{cls.__name__} has trailing bytes")
    fields = _plain_fields(cls)
    names = {f.name for f in fields}
    unknown = set(meta) - names
    if unknown:
        raise CodecError(f"{cls.__name__}: unknown field {sorted(unknown)[0]!r}")
    kwargs: dict[str, Any] = {}
    for f in fields:
        if f.name in meta:
            kwargs[f.name] = _check_value(f.name, str(f.type), meta[f.name])
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise CodecError(f"{cls.__name__}: missing field {f.name!r}")
    if cls is GcsCommand and kwargs["command"] not in GCS_COMMANDS:
        raise CodecError(f"unknown ground-station command {kwargs['command']!r}")
    if cls is GoalFound and not 0.0 <= kwargs["confidence"] <= 1.0:
        raise CodecError(f"goal confidence {kwargs['confidence']} outside [0, 1]")
    return cls(**base, **kwargs)
