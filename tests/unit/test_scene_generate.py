"""Procedural houses: determinism, the issue's size/room/door limits, annotations, furniture."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.config import DEFAULT_CATEGORIES, SceneConfig
from sitl.scene.furniture import BUILDERS, PALETTE, make_item
from sitl.scene.generate import DEFAULT_HOUSE_SEED, MAP_SIZE_M, default_house, generate_house
from sitl.scene.layout import LayoutError, make_layout, wall_segments
from sitl.world.camera import RaycastCamera

SEEDS = range(0, 50, 7)


@cache
def _house(seed: int):
    """Default-config house of a seed, generated once per test session."""
    return generate_house(seed)


def _same(a, b) -> bool:
    return (
        all(
            np.asarray(getattr(a, k)).tobytes() == np.asarray(getattr(b, k)).tobytes()
            for k in ("vertices", "faces", "face_instance", "face_color")
        )
        and a.instances == b.instances
        and a.rooms == b.rooms
        and a.start_xy == b.start_xy
    )


def test_same_seed_gives_byte_identical_scene_and_depth() -> None:
    """Two generations of one seed agree byte for byte (mesh arrays, annotations) and render the
    same depth image; another seed gives another house."""
    a, b = generate_house(11), generate_house(11)
    assert _same(a, b)
    assert not _same(a, generate_house(12))
    pose = Pose(a.start_xy[0], a.start_xy[1], 1.3, 0.7, cam_pitch_rad=-0.3)
    da = RaycastCamera(a, CameraConfig(), threads=1).render(pose).depth_m
    db = RaycastCamera(b, CameraConfig(), threads=2).render(pose).depth_m
    assert da.tobytes() == db.tobytes() and (da > 0).mean() > 0.5


@pytest.mark.parametrize("seed", list(SEEDS))
def test_house_within_limits(seed: int) -> None:
    """4-12 rooms, a footprint of 10-22 m on its longer side that fits the 24 m map, a ceiling of
    2.5-3 m, floor at z = 0, rooms covering the footprint, start inside a room."""
    cfg = SceneConfig()
    s = _house(seed)
    assert cfg.rooms_min <= len(s.rooms) <= cfg.rooms_max
    lo = np.array([min(r.min_xy[k] for r in s.rooms) for k in (0, 1)])
    hi = np.array([max(r.max_xy[k] for r in s.rooms) for k in (0, 1)])
    ext = hi - lo
    assert cfg.extent_min_m - 1e-6 <= ext.max() <= cfg.extent_max_m + 1e-6
    b_lo, b_hi = s.bounds()
    assert (b_hi[:2] - b_lo[:2]).max() < MAP_SIZE_M
    assert b_lo[2] == pytest.approx(-0.05, abs=1e-6)
    assert sum(np.prod(r.size_xy) for r in s.rooms) == pytest.approx(float(np.prod(ext)), rel=1e-6)
    for r in s.rooms:
        assert cfg.wall_height_min_m <= r.ceiling_m <= cfg.wall_height_max_m
        assert min(r.size_xy) >= cfg.min_room_side_m - 1e-6
        assert r.kind in {"kitchen", "bathroom", "bedroom", "living room", "hallway", "office"}
    assert s.room_at(*s.start_xy) is not None
    assert {"living room", "kitchen", "bedroom", "bathroom"} <= {r.kind for r in s.rooms}


@pytest.mark.parametrize("seed", list(SEEDS))
def test_doors_and_walls(seed: int) -> None:
    """Every split wall has a door gap >= 0.9 m clear of the wall ends; outer walls are closed."""
    cfg = SceneConfig()
    lay = make_layout(cfg, np.random.default_rng(seed), cfg.min_room_side_m)
    assert len(lay.doors) == len(lay.rooms) - 1
    for d in lay.doors:
        assert d.width_m >= 0.9
    for line in lay.walls:
        segs = wall_segments(line, cfg.wall_thickness_m)
        gaps = [b0 - a1 for (_, a1), (b0, _) in zip(segs[:-1], segs[1:], strict=True)]
        assert all(g >= 0.9 - 1e-9 for g in gaps)
        assert len(gaps) == len(line.doors)


@pytest.mark.parametrize("seed", list(SEEDS))
def test_instances_are_annotated_consistently(seed: int) -> None:
    """Ids 1..N, contiguous triangle ranges that match face_instance, bboxes that hold the triangles,
    categories from the config, descriptions naming a real colour word and the object."""
    s = _house(seed)
    assert [i.id for i in s.instances] == list(range(1, len(s.instances) + 1))
    assert len(s.instances) >= 12
    assert (s.face_instance[: s.instances[0].tri_start] == 0).all()
    end = s.instances[0].tri_start
    for inst in s.instances:
        assert inst.tri_start == end and inst.tri_count > 0
        end = inst.tri_start + inst.tri_count
        assert (s.face_instance[inst.tri_start : end] == inst.id).all()
        v = s.vertices[s.faces[inst.tri_start : end]].reshape(-1, 3)
        assert np.allclose(v.min(axis=0), inst.bbox_min) and np.allclose(v.max(axis=0), inst.bbox_max)
        assert inst.category in DEFAULT_CATEGORIES
        words = inst.description.split()
        assert any(w in PALETTE for w in words)
        noun = {"tv": "tv", "refrigerator": "refrigerator", "lamp": "lamp"}.get(inst.category, inst.category)
        assert noun in words
        assert inst.room in {r.name for r in s.rooms}
        assert s.room_at(*inst.center_xyz[:2]) is not None
    assert end == s.n_triangles


def test_all_categories_appear_and_default_house_has_a_chair() -> None:
    """Across seeds every one of the 16 categories is furnished; the demo house has a chair."""
    seen: set[str] = set()
    for seed in range(6):
        seen |= set(_house(seed).category_counts())
    assert seen == set(DEFAULT_CATEGORIES)
    house = default_house()
    assert house.seed == DEFAULT_HOUSE_SEED
    assert house.instances_of("chair")


def test_category_subset_is_respected() -> None:
    """With a smaller category list only those categories are furnished."""
    s = generate_house(3, SceneConfig(categories=["chair", "table", "bed"]))
    assert set(s.category_counts()) <= {"chair", "table", "bed"} and s.instances


@pytest.mark.parametrize("category", sorted(BUILDERS))
def test_furniture_shapes_have_real_sizes(category: str) -> None:
    """Each builder makes several primitives inside its footprint with a plausible real-world size."""
    item = make_item(category, np.random.default_rng(0))
    assert len(item.parts) >= 2
    assert 0.02 <= item.d_m <= 2.2 and 0.2 <= item.w_m <= 2.4 and 0.3 <= item.h_m <= 2.2
    for p in item.parts:
        if p.kind == "box":
            lo = np.array(p.center) - np.array(p.size) / 2
            hi = np.array(p.center) + np.array(p.size) / 2
        else:
            r = p.size[0]
            lo = np.array(p.center) - np.array([r, r, p.size[2] / 2])
            hi = np.array(p.center) + np.array([r, r, p.size[2] / 2])
        assert lo[0] >= -item.w_m / 2 - 0.05 and hi[0] <= item.w_m / 2 + 0.05
        assert lo[1] >= -item.d_m / 2 - 0.05 and hi[1] <= item.d_m / 2 + 0.05
        assert lo[2] >= -1e-9 and hi[2] <= item.h_m + 1e-6


def test_small_and_impossible_configs() -> None:
    """A one-room config gives a furnished living room; an impossible one is a one-line LayoutError."""
    s = generate_house(0, SceneConfig(rooms_min=1, rooms_max=1, extent_min_m=6.0, extent_max_m=6.0))
    assert [r.kind for r in s.rooms] == ["living room"] and s.instances
    with pytest.raises(LayoutError) as err:
        generate_house(0, SceneConfig(rooms_min=9, rooms_max=12, extent_min_m=6.0, extent_max_m=7.0))
    assert "\n" not in str(err.value) and "no floor plan" in str(err.value)
