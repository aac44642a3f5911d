"""Compact coding of sparse map cells for the swarm wire format (pure numpy, no I/O).

Two pieces, both versioned with the bus format (``companion.link.codec.FORMAT_VERSION``):

* **Index coding.** A sorted set of flat cell indices is sent as its first value followed by the
  gaps between neighbours (``np.diff``). The gaps are written in whichever of three layouts is
  smallest: little-endian ``uint16`` (all gaps < 65536), ``uint32``, or LEB128 varints
  (7 bits per byte, high bit = "more bytes follow"; at most 5 bytes per value).
* **Value-layer quantisation.** The value map's mean lies in [0, 1] and is quantised linearly,
  ``q = round(255 * mean)`` (step 1/255 = 0.0039). The variance is used as a precision
  (1 / var) when peers' layers are fused, so its *relative* error is what matters; it is quantised
  on a log scale between ``VAR_MIN`` = 1e-6 and ``VAR_MAX`` = 1:
  ``q = round(255 * ln(var / VAR_MIN) / ln(VAR_MAX / VAR_MIN))``, a step of 5.6 % in var.
  Values outside the ranges are clipped.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "INDEX_CODECS",
    "VAR_MAX",
    "VAR_MIN",
    "CellCodeError",
    "decode_indices",
    "dequantise_mean",
    "dequantise_var",
    "encode_indices",
    "quantise_mean",
    "quantise_var",
    "varint_decode",
    "varint_encode",
]

VAR_MIN = 1e-6
VAR_MAX = 1.0
_LOG_SPAN = math.log(VAR_MAX / VAR_MIN)
_MAX_VARINT_BYTES = 5

INDEX_CODECS = ("u16", "u32", "var")


class CellCodeError(ValueError):
    """Bytes that do not decode to a valid index list; ``str()`` is one line."""


def varint_encode(values: NDArray[np.integer]) -> bytes:
    """LEB128 bytes of non-negative integers < 2**35 (vectorised)."""
    v = np.asarray(values, dtype=np.uint64).ravel()
    if v.size == 0:
        return b""
    if int(v.max()) >= 1 << (7 * _MAX_VARINT_BYTES):
        raise CellCodeError("varint value too large")
    nbytes = np.ones(v.size, dtype=np.int64)
    for k in range(1, _MAX_VARINT_BYTES):
        nbytes += (v >= np.uint64(1 << (7 * k))).astype(np.int64)
    total = int(nbytes.sum())
    out = np.empty(total, dtype=np.uint8)
    starts = np.concatenate(([0], np.cumsum(nbytes)[:-1]))
    for k in range(_MAX_VARINT_BYTES):
        has = nbytes > k
        if not has.any():
            break
        chunk = ((v[has] >> np.uint64(7 * k)) & np.uint64(0x7F)).astype(np.uint8)
        more = (nbytes[has] > k + 1).astype(np.uint8) << 7
        out[starts[has] + k] = chunk | more
    return out.tobytes()


def varint_decode(data: bytes, count: int) -> NDArray[np.int64]:
    """Decode exactly ``count`` LEB128 values from ``data`` (which must hold nothing else)."""
    b = np.frombuffer(data, dtype=np.uint8)
    if count == 0:
        if b.size:
            raise CellCodeError("varint: trailing bytes")
        return np.zeros(0, dtype=np.int64)
    if b.size == 0 or b[-1] & 0x80:
        raise CellCodeError("varint: truncated value")
    ends = np.flatnonzero((b & 0x80) == 0)
    if ends.size != count:
        raise CellCodeError(f"varint: {ends.size} values, expected {count}")
    starts = np.concatenate(([0], ends[:-1] + 1))
    lengths = ends - starts + 1
    if int(lengths.max()) > _MAX_VARINT_BYTES:
        raise CellCodeError("varint: value longer than 5 bytes")
    group = np.repeat(np.arange(count), lengths)
    pos = np.arange(b.size) - starts[group]
    parts = (b & 0x7F).astype(np.int64) << (7 * pos)
    return np.add.reduceat(parts, starts).astype(np.int64)


def encode_indices(indices: NDArray[np.integer]) -> tuple[str, bytes]:
    """(codec name, bytes) of a strictly increasing index array, in the smallest layout."""
    idx = np.asarray(indices, dtype=np.int64).ravel()
    if idx.size == 0:
        return "u16", b""
    gaps = np.diff(idx, prepend=np.int64(0))
    if idx[0] < 0 or (idx.size > 1 and int(gaps[1:].min()) <= 0):
        raise CellCodeError("indices must be non-negative and strictly increasing")
    options: list[tuple[str, bytes]] = [("var", varint_encode(gaps))]
    top = int(gaps.max())
    if top < 1 << 16:
        options.append(("u16", gaps.astype("<u2").tobytes()))
    if top < 1 << 32:
        options.append(("u32", gaps.astype("<u4").tobytes()))
    return min(options, key=lambda o: len(o[1]))


def decode_indices(codec: str, data: bytes, count: int, limit: int) -> NDArray[np.int64]:
    """Indices from :func:`encode_indices`; checks strict increase and ``0 <= i < limit``."""
    if codec == "var":
        gaps = varint_decode(data, count)
    elif codec in ("u16", "u32"):
        dtype = "<u2" if codec == "u16" else "<u4"
        width = np.dtype(dtype).itemsize
        if len(data) != count * width:
            raise CellCodeError(f"{codec}: {len(data)} bytes for {count} indices")
        gaps = np.frombuffer(data, dtype=dtype).astype(np.int64)
    else:
        raise CellCodeError(f"unknown index codec {codec!r}")
    if count == 0:
        return gaps
    if count > 1 and int(gaps[1:].min()) <= 0:
        raise CellCodeError("indices not strictly increasing")
    idx = np.cumsum(gaps)
    if int(idx[-1]) >= limit:
        raise CellCodeError(f"index {int(idx[-1])} out of range (< {limit})")
    return idx


def quantise_mean(mean: NDArray[np.floating]) -> NDArray[np.uint8]:
    """uint8 code of value-map means in [0, 1] (linear, step 1/255)."""
    m = np.clip(np.asarray(mean, dtype=np.float32), 0.0, 1.0)
    return np.rint(m * 255.0).astype(np.uint8)


def dequantise_mean(q: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Mean in [0, 1] of a :func:`quantise_mean` code."""
    return (np.asarray(q, dtype=np.float32) / np.float32(255.0)).astype(np.float32)


def quantise_var(var: NDArray[np.floating]) -> NDArray[np.uint8]:
    """uint8 code of value-map variances (log scale between VAR_MIN and VAR_MAX)."""
    v = np.clip(np.asarray(var, dtype=np.float64), VAR_MIN, VAR_MAX)
    return np.rint(255.0 * np.log(v / VAR_MIN) / _LOG_SPAN).astype(np.uint8)


def dequantise_var(q: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Variance of a :func:`quantise_var` code."""
    return (VAR_MIN * np.exp(np.asarray(q, dtype=np.float64) * (_LOG_SPAN / 255.0))).astype(np.float32)
