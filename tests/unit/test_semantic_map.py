"""Semantic map: max fusion laws, deltas, label slots, goal prompt changes and to_image."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis.extra.numpy import arrays

from companion.config import CameraConfig, MapConfig, ValueMapConfig
from companion.core.grid import GridGeometry
from companion.core.projection import project_depth, project_mask
from companion.core.render import OBSTACLE, SLOT_COLOURS, to_image
from companion.core.semantic_map import SemanticMap
from companion.core.types import Pose
from companion.core.value_map import ValueMap
from tests.unit.projection_scenes import Box, render_depth

SMALL = MapConfig(size_m=0.4, cell_m=0.05, n_semantic=3)
SMALL_GEOM = GridGeometry(SMALL.width_cells, SMALL.cell_m)
SHAPE = (SMALL.n_channels, SMALL.width_cells, SMALL.width_cells)
maps = arrays(np.uint8, SHAPE)


def _map(data: np.ndarray | None = None) -> SemanticMap:
    m = SemanticMap(SMALL, SMALL_GEOM)
    if data is not None:
        m.data[:] = data
    return m


def _fused(*datas: np.ndarray) -> np.ndarray:
    m = _map(datas[0])
    for d in datas[1:]:
        m.fuse(d)
    return m.data


@settings(max_examples=50, deadline=None)
@given(maps, maps, maps)
def test_max_fusion_laws(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> None:
    """fuse is commutative, associative and idempotent, and equals the element-wise max."""
    assert np.array_equal(_fused(a, b), _fused(b, a))
    assert np.array_equal(_fused(_fused(a, b), c), _fused(a, _fused(b, c)))
    assert np.array_equal(_fused(a, a), a)
    assert np.array_equal(_fused(a, b), np.maximum(a, b))


@settings(max_examples=50, deadline=None)
@given(maps, maps)
def test_delta_fusion_equals_full_fusion(a: np.ndarray, b: np.ndarray) -> None:
    """Fusing the cells where b differs from zero as a (flat index, value) delta equals fusing all of b."""
    idx = np.flatnonzero(b)
    m = _map(a)
    m.fuse((np.concatenate([idx, idx]), np.concatenate([b.ravel()[idx] // 2, b.ravel()[idx]])))
    assert np.array_equal(m.data, np.maximum(a, b))


def test_bad_peer_maps_are_rejected_or_dropped() -> None:
    """A wrongly shaped or typed peer map is one clear error; out-of-range delta indices are dropped and counted."""
    m = _map()
    with pytest.raises(ValueError, match="peer map"):
        m.fuse(np.zeros((2, 8, 8), np.uint8))
    with pytest.raises(ValueError, match="peer map"):
        m.fuse(np.zeros(SHAPE, np.float32))
    m.fuse((np.array([-1, 10**9, 3]), np.array([9, 9, 9], np.uint8)))
    assert m.n_dropped == 2 and m.data.ravel()[3] == 9


def test_integrate_projected_frame() -> None:
    """A frame of a wall lands in the obstacle and explored channels at full strength; nothing else is written."""
    cam, cfg = CameraConfig(), MapConfig()
    geom = GridGeometry(cfg.width_cells, cfg.cell_m)
    pose = Pose(0.01, 0.012, 1.5)
    obs = project_depth(
        render_depth([Box((2.0, -3.0, 0.0), (2.1, 3.0, 3.0))], pose, cam), pose, cam, cfg, geom
    )
    m = SemanticMap(cfg, geom)
    m.integrate(obs)
    assert m.obstacle().sum() == obs.obstacle_rc.shape[0] > 0
    assert m.explored().sum() == obs.explored_rc.shape[0]
    assert set(np.unique(m.data[:2])) == {0, 255} and not m.data[2:].any()
    before = m.data.copy()
    m.integrate(obs)
    assert np.array_equal(m.data, before)


def test_goal_mask_goes_to_slot_zero() -> None:
    """A detection mask projected through depth marks the goal channel at the object's cells."""
    cam, cfg = CameraConfig(), MapConfig()
    geom = GridGeometry(cfg.width_cells, cfg.cell_m)
    box = Box((1.5, -0.3, 0.0), (1.9, 0.3, 1.0))
    pose = Pose(0.01, 0.012, 1.5, cam_pitch_rad=math.radians(-30))
    depth = render_depth([box], pose, cam)
    rc = project_mask(render_depth([box], pose, cam, floor=False) > 0, depth, pose, cam, cfg, geom)
    m = SemanticMap(cfg, geom)
    m.set_goal("chair")
    m.integrate_cells(2 + m.slot_for("chair"), rc, 200)
    assert m.slot_for("chair") == 0
    assert np.count_nonzero(m.semantic(0)) == rc.shape[0] and m.semantic(0).max() == 200
    m.integrate_cells(2, np.array([[-5, 3], [1, 10**6]]), 255)
    assert m.n_dropped == 2


def test_prompt_change_moves_and_clears_the_goal_channel() -> None:
    """A new prompt clears slot 0; the old goal keeps its cells in a slot of its own; an earlier label comes back to slot 0."""
    m = _map()
    m.set_goal("chair")
    m.integrate_cells(2, np.array([[1, 1]]), 255)
    m.set_goal("bed")
    assert not m.semantic(0).any()
    chair = m.labels["chair"]
    assert chair > 0 and m.semantic(chair)[1, 1] == 255
    assert m.labels["bed"] == 0
    m.set_goal("chair")
    assert m.semantic(0)[1, 1] == 255 and m.labels["chair"] == 0
    m.clear_channel(2)
    assert not m.semantic(0).any()
    with pytest.raises(ValueError, match="channel"):
        m.clear_channel(99)


def test_slots_are_reused_least_recently_used_first() -> None:
    """With all K-1 free slots taken, a new label takes the least recently used slot, whose channel is cleared."""
    m = _map()
    a, b = m.slot_for("a"), m.slot_for("b")
    assert {a, b} == {1, 2}
    m.integrate_cells(2 + a, np.array([[0, 0]]), 255)
    m.slot_for("b")
    c = m.slot_for("c")
    assert c == a and "a" not in m.labels and not m.semantic(c).any()
    with pytest.raises(ValueError, match="label"):
        m.slot_for("")


def test_peer_labels_remap_semantic_slots() -> None:
    """A peer's slot for 'sofa' is written into this map's slot for 'sofa', whatever the two slot numbers are."""
    mine = _map()
    mine.set_goal("chair")
    mine.slot_for("tv")
    peer = _map()
    peer.set_goal("sofa")
    peer.slot_for("chair")
    peer.integrate_cells(2 + peer.slot_for("sofa"), np.array([[3, 4]]), 255)
    peer.integrate_cells(2 + peer.slot_for("chair"), np.array([[5, 5]]), 128)
    mine.fuse(peer.data, peer_labels=peer.labels)
    assert mine.semantic(mine.slot_for("sofa"))[3, 4] == 255
    assert mine.semantic(0)[5, 5] == 128
    assert not mine.semantic(mine.slot_for("tv")).any()
    mine.fuse((np.array([2 * 64 + 7]), np.array([77], np.uint8)), peer_labels={"chair": 0})
    assert mine.semantic(0).ravel()[7] == 77


def test_to_image_layers() -> None:
    """to_image is uint8 (W, W, 3), north up, with obstacles, goal colour, value heat, frontiers and agents drawn."""
    cfg = MapConfig(size_m=6.0)
    geom = GridGeometry(cfg.width_cells, cfg.cell_m)
    m = SemanticMap(cfg, geom)
    w = cfg.width_cells
    m.data[1] = 255
    m.integrate_cells(0, np.array([[w - 1, 0]]), 255)
    m.integrate_cells(2, np.array([[0, 0]]), 255)
    plain = to_image(m)
    assert plain.shape == (w, w, 3) and plain.dtype == np.uint8
    assert tuple(plain[0, 0]) == OBSTACLE  # the northern-most row is drawn at the top
    assert tuple(plain[w - 1, 0]) == SLOT_COLOURS[0]
    vm = ValueMap(ValueMapConfig(), w)
    vm.mean[:] = 1.0
    assert not np.array_equal(to_image(m, value_map=vm)[50, 50], plain[50, 50])
    agent = Pose(0.0, 0.0, 1.5, yaw_rad=0.0)
    img = to_image(m, agents=[agent], frontiers=[np.array([[10, 10]])])
    assert not np.array_equal(img[w // 2, w // 2], plain[w // 2, w // 2])
    assert not np.array_equal(img[w - 1 - 10, 10], plain[w - 1 - 10, 10])
    with pytest.raises(ValueError, match="value map"):
        to_image(m, value_map=np.zeros((3, 3)))
