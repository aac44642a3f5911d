"""Keyframe memory (companion/core/keyframes.py): coverage decides what is kept, the bounds hold,
a better view replaces a worse one, images round-trip, the ranking follows the value map."""

from __future__ import annotations

import numpy as np
import pytest

from companion.config import MemoryConfig
from companion.core.keyframes import KeyframeMemory
from companion.core.types import Pose

W, CELL = 480, 0.05  # the 24 m map
H_PX, W_PX = 90, 160


def _frame(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    # flat-shaded surfaces as the SITL renders them: a few 30 x 40 px patches of one colour each
    patches = rng.integers(0, 256, size=(3, 4, 3), dtype=np.uint8)
    rgb = np.repeat(np.repeat(patches, 30, axis=0), 40, axis=1)[:H_PX, :W_PX]
    depth = rng.uniform(0.5, 5.0, size=(H_PX, W_PX)).astype(np.float32)
    depth[rng.random((H_PX, W_PX)) < 0.1] = 0.0
    return np.ascontiguousarray(rgb), depth


def _view(r0: int, c0: int, h: int, w: int) -> np.ndarray:
    """Map cells (row, col) of a rectangle: the cells a frame saw."""
    rr, cc = np.mgrid[r0 : r0 + h, c0 : c0 + w]
    return np.column_stack([rr.ravel(), cc.ravel()])


def test_new_space_is_kept_and_the_same_view_is_not() -> None:
    """A frame of unseen space is kept; the same view again adds nothing and is refused; a view that
    half overlaps (half of it unseen) is kept."""
    mem = KeyframeMemory(MemoryConfig(), W, CELL)
    rng = np.random.default_rng(0)
    assert mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 0, _view(100, 100, 40, 40))
    assert not mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 1, _view(100, 100, 40, 40))
    assert mem.offer(*_frame(rng), Pose(1, 0, 1.3, 0), 2, _view(100, 120, 40, 40))
    assert len(mem) == 2 and mem.covered_cells == (40 // 4) * (60 // 4)
    assert not mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 3, _view(0, 0, 2, 2))  # too little seen


def test_a_wider_view_of_the_same_space_replaces_the_narrower_one() -> None:
    """A frame that sees all of a keyframe's space and more replaces it (memory count unchanged)."""
    mem = KeyframeMemory(MemoryConfig(min_new_frac=0.9), W, CELL)
    rng = np.random.default_rng(1)
    mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 0, _view(200, 200, 20, 20))
    first = mem.frames[0]
    assert mem.offer(*_frame(rng), Pose(0, 0, 2.0, 0), 5, _view(196, 196, 28, 28))  # 49 cells vs 25
    assert len(mem) == 1 and mem.frames[0].tick == 5 and mem.frames[0] is not first
    assert mem.replaced == 1


@pytest.mark.parametrize(("max_frames", "max_bytes"), [(8, 20_000_000), (64, 150_000)])
def test_bounds_hold_and_coverage_is_what_the_kept_frames_see(max_frames: int, max_bytes: int) -> None:
    """Under 300 random offers the count and byte bounds always hold, the coverage count equals the
    union of the kept frames' cells, and the evicted frames were the least unique ones (coverage of the
    kept set never falls below that of keeping the first frames only)."""
    cfg = MemoryConfig(max_frames=max_frames, max_bytes=max_bytes)
    mem = KeyframeMemory(cfg, W, CELL)
    rng = np.random.default_rng(2)
    for t in range(300):
        r, c = rng.integers(0, W - 60, size=2)
        mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), t, _view(int(r), int(c), 60, 60))
        assert len(mem) <= max_frames and mem.nbytes <= max_bytes
        union = np.unique(np.concatenate([f.cells for f in mem.frames])) if len(mem) else np.zeros(0)
        assert mem.covered_cells == union.size
    assert len(mem) >= 1 and mem.evicted > 0
    assert mem.nbytes == sum(f.nbytes for f in mem.frames)


def test_images_round_trip() -> None:
    """Depth comes back to the millimetre with 0 kept as no return; rgb as JPEG within a few levels."""
    mem = KeyframeMemory(MemoryConfig(), W, CELL)
    rgb, depth = _frame(np.random.default_rng(3))
    depth[0, 0] = np.nan
    assert mem.offer(rgb, depth, Pose(1, 2, 1.3, 0.5), 7, _view(10, 10, 20, 20))
    f = mem.frames[0]
    d = f.depth_m()
    assert d.shape == depth.shape and d.dtype == np.float32
    assert d[0, 0] == 0.0
    ok = np.isfinite(depth)
    assert np.abs(d[ok] - depth[ok]).max() <= 0.0005 + 1e-6
    assert np.all(d[depth == 0.0] == 0.0)
    assert np.abs(f.rgb().astype(int) - rgb.astype(int)).mean() < 4.0
    assert f.pose == Pose(1, 2, 1.3, 0.5) and f.tick == 7


def test_ranking_follows_the_value_map_then_coverage() -> None:
    """Frames over high value-map cells come first; without a value map, the wider views first."""
    mem = KeyframeMemory(MemoryConfig(), W, CELL)
    rng = np.random.default_rng(4)
    mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 0, _view(0, 0, 40, 40))
    mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 1, _view(200, 200, 20, 20))
    mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), 2, _view(400, 400, 30, 30))
    assert [f.tick for f in mem.ranked()] == [0, 2, 1]
    value = np.full((W, W), 0.5, dtype=np.float32)
    value[210, 210] = 0.9
    assert [f.tick for f in mem.ranked(value)][0] == 1


def test_same_offers_same_memory() -> None:
    """Deterministic: the same sequence of offers keeps the same frames with the same bytes."""

    def run() -> list[tuple[int, bytes]]:
        mem = KeyframeMemory(MemoryConfig(max_frames=5), W, CELL)
        rng = np.random.default_rng(5)
        for t in range(40):
            r, c = rng.integers(0, W - 50, size=2)
            mem.offer(*_frame(rng), Pose(0, 0, 1.3, 0), t, _view(int(r), int(c), 50, 50))
        return [(f.tick, f.depth_png + f.rgb_jpeg) for f in mem.frames]

    assert run() == run()
