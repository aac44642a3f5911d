"""Changed-tile encoding of the map picture (gcs/tiles.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from gcs.tiles import TileLayer, pack_tiles, unpack_tiles

FILL = (40, 40, 46)


def _paint(layer: TileLayer, frames: list[tuple[int, int, bytes]], canvas: np.ndarray) -> None:
    t = layer.tile_px
    for tr, tc, png in frames:
        tile = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        canvas[tr * t : tr * t + tile.shape[0], tc * t : tc * t + tile.shape[1]] = tile


def test_only_changed_tiles_are_encoded_and_sent_once() -> None:
    """A change inside one tile re-encodes that tile only; a client gets each new version exactly once."""
    layer = TileLayer(100, 32, FILL)  # 4 x 4 tiles, the last row/column partial
    img = layer.picture()
    assert layer.update(img) == 0
    img[40, 70] = (255, 0, 0)  # tile (1, 2)
    img[99, 99] = (0, 255, 0)  # tile (3, 3), partial
    assert layer.update(img) == 2
    have = layer.fresh_versions()
    sent = layer.pending(have)
    assert sorted((r, c) for r, c, _ in sent) == [(1, 2), (3, 3)]
    assert layer.pending(have) == []
    img[5, 5] = (0, 0, 255)
    layer.update(img)
    assert [(r, c) for r, c, _ in layer.pending(have)] == [(0, 0)]


def test_client_reconstructs_the_picture_exactly() -> None:
    """Painting the received PNG tiles over the fill colour gives the server's picture, pixel for pixel."""
    rng = np.random.default_rng(4)
    layer = TileLayer(96, 32, FILL)
    canvas = np.empty((96, 96, 3), np.uint8)
    canvas[:] = FILL
    have = layer.fresh_versions()
    img = layer.picture()
    for _ in range(5):
        r, c = rng.integers(0, 90, 2)
        img[r : r + 6, c : c + 6] = rng.integers(0, 256, 3)
        layer.update(img)
        _, _, _, tiles = unpack_tiles(pack_tiles(0, 32, 96, layer.pending(have)))
        _paint(layer, tiles, canvas)
        assert np.array_equal(canvas, img)


def test_pack_round_trip_and_bad_frames() -> None:
    """pack/unpack are inverse; short, foreign or truncated frames raise a one-line ValueError."""
    tiles = [(0, 1, b"abc"), (2, 3, b"")]
    data = pack_tiles(1, 32, 480, tiles)
    assert unpack_tiles(data) == (1, 32, 480, tiles)
    for bad in (b"", b"XX" + data[2:], data[:-2], data[:14]):
        with pytest.raises(ValueError) as info:
            unpack_tiles(bad)
        assert "\n" not in str(info.value)


def test_wrong_picture_shape_is_refused() -> None:
    """A picture of another size is an error, not a silent resize."""
    layer = TileLayer(64, 32, FILL)
    with pytest.raises(ValueError, match="picture is"):
        layer.update(np.zeros((32, 32, 3), np.uint8))
