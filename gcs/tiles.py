"""Changed-tile encoding of the rendered map for the browser (no full pictures every frame).

The W x W RGB picture is cut into ``tile_px`` squares. :class:`TileLayer` keeps the last picture,
and on :meth:`TileLayer.update` re-encodes only the tiles whose pixels changed, as PNG, bumping
their version. Each browser connection remembers the versions it holds and gets only newer tiles
(:meth:`TileLayer.pending`). :func:`pack_tiles` frames them for one binary WebSocket message.

Binary frame (little endian): ``b"GT"``, u8 format version (1), u8 layer id, u16 tile_px,
u16 image width, u16 tile count, then per tile u8 tile row, u8 tile col, u32 length, PNG bytes.
Tile row 0 is the picture's top (north).
"""

from __future__ import annotations

import logging
import struct

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["LAYERS", "TileLayer", "pack_tiles", "unpack_tiles"]

log = logging.getLogger(__name__)

LAYERS = {"map": 0, "heat": 1}
_HEAD = struct.Struct("<2sBBHHH")
_TILE = struct.Struct("<BBI")
FORMAT_VERSION = 1


class TileLayer:
    """One picture layer (``map`` or ``heat``) as versioned PNG tiles; ``width_px`` square."""

    def __init__(self, width_px: int, tile_px: int, fill_rgb: tuple[int, int, int]) -> None:
        if width_px < 1 or tile_px < 1:
            raise ValueError("width_px and tile_px must be positive")
        self.width_px = int(width_px)
        self.tile_px = int(tile_px)
        self.n_tiles = -(-self.width_px // self.tile_px)
        if self.n_tiles > 255:
            raise ValueError(f"{self.n_tiles} tiles a side do not fit the u8 tile index")
        self._img = np.empty((self.width_px, self.width_px, 3), np.uint8)
        self._img[:] = fill_rgb
        self.fill_rgb = fill_rgb
        self.version = np.zeros((self.n_tiles, self.n_tiles), np.int64)
        self._png: dict[tuple[int, int], bytes] = {}
        self._clock = 0

    def _slice(self, tr: int, tc: int) -> tuple[slice, slice]:
        t = self.tile_px
        return slice(tr * t, min((tr + 1) * t, self.width_px)), slice(
            tc * t, min((tc + 1) * t, self.width_px)
        )

    def update(self, img: NDArray[np.uint8]) -> int:
        """Take a new picture uint8 (W, W, 3) RGB; returns how many tiles changed (re-encoded)."""
        if img.shape != self._img.shape or img.dtype != np.uint8:
            raise ValueError(f"picture is {img.dtype}{img.shape}, layer is uint8{self._img.shape}")
        t, n = self.tile_px, self.n_tiles
        pad = n * t - self.width_px
        diff = np.any(img != self._img, axis=2)
        if pad:
            diff = np.pad(diff, ((0, pad), (0, pad)))
        changed = np.argwhere(diff.reshape(n, t, n, t).any(axis=(1, 3)))
        if changed.size == 0:
            return 0
        self._clock += 1
        for tr, tc in changed:
            rs, cs = self._slice(int(tr), int(tc))
            tile = np.ascontiguousarray(img[rs, cs])
            ok, buf = cv2.imencode(
                ".png", cv2.cvtColor(tile, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 6]
            )
            if not ok:  # cv2 only fails on absurd input; keep the old tile and say so
                log.warning("PNG encoding of tile %d,%d failed", tr, tc)
                continue
            self._png[(int(tr), int(tc))] = buf.tobytes()
            self.version[tr, tc] = self._clock
        self._img[:] = img
        return int(changed.shape[0])

    def pending(self, have: NDArray[np.int64]) -> list[tuple[int, int, bytes]]:
        """Tiles newer than the versions ``have`` (n, n) holds, and mark them held (updates ``have``)."""
        rows, cols = np.nonzero(self.version > have)
        out = [(int(r), int(c), self._png[(int(r), int(c))]) for r, c in zip(rows, cols, strict=True)]
        have[rows, cols] = self.version[rows, cols]
        return out

    def fresh_versions(self) -> NDArray[np.int64]:
        """Versions of a client that has nothing yet (it paints the fill colour itself)."""
        return np.zeros_like(self.version)

    def picture(self) -> NDArray[np.uint8]:
        """Copy of the current picture."""
        return self._img.copy()


def pack_tiles(layer_id: int, tile_px: int, width_px: int, tiles: list[tuple[int, int, bytes]]) -> bytes:
    """One binary WebSocket message carrying ``tiles`` (tile row, tile col, PNG) of a layer."""
    parts = [_HEAD.pack(b"GT", FORMAT_VERSION, layer_id, tile_px, width_px, len(tiles))]
    for tr, tc, png in tiles:
        parts.append(_TILE.pack(tr, tc, len(png)))
        parts.append(png)
    return b"".join(parts)


def unpack_tiles(data: bytes) -> tuple[int, int, int, list[tuple[int, int, bytes]]]:
    """Inverse of :func:`pack_tiles` (tests, tools); raises ValueError (one line) on a bad frame."""
    if len(data) < _HEAD.size:
        raise ValueError("tile frame shorter than its header")
    magic, ver, layer, tile_px, width, n = _HEAD.unpack_from(data, 0)
    if magic != b"GT" or ver != FORMAT_VERSION:
        raise ValueError(f"not a version-{FORMAT_VERSION} tile frame")
    off = _HEAD.size
    tiles = []
    for _ in range(n):
        if off + _TILE.size > len(data):
            raise ValueError("tile frame truncated in a tile header")
        tr, tc, ln = _TILE.unpack_from(data, off)
        off += _TILE.size
        if off + ln > len(data):
            raise ValueError("tile frame truncated in a tile body")
        tiles.append((tr, tc, data[off : off + ln]))
        off += ln
    return layer, tile_px, width, tiles
