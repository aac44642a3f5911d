"""The large split's buildings (sitl/scene/buildings.py): size, free space, connectivity, determinism.

Checked on the grids the evaluation scores on (``GroundTruth`` on the 48 m map of 5 cm cells of
configs/eval/large.yaml), for each kind of building over several seeds.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from companion.config import ConfigError, load_config
from companion.core.grid import GridGeometry
from sitl.config import SceneConfig
from sitl.eval.config import EvalConfig
from sitl.eval.groundtruth import GroundTruth
from sitl.scene.buildings import LARGE_KINDS
from sitl.scene.generate import generate_house
from sitl.scene.model import Scene

ROOT = Path(__file__).resolve().parents[2]
LARGE_YAML = ROOT / "configs" / "eval" / "large.yaml"


@lru_cache(maxsize=1)
def _eval_cfg() -> EvalConfig:
    return load_config(LARGE_YAML, EvalConfig)


def _scene_cfg(building: str) -> SceneConfig:
    cfg = _eval_cfg().sitl_config().scene
    return cfg.model_copy(update={"building": building})


@lru_cache(maxsize=16)
def _building(building: str, seed: int) -> tuple[Scene, GroundTruth]:
    eval_cfg = _eval_cfg()
    comp = eval_cfg.companion_config(eval_cfg.baseline)
    scene = generate_house(seed, _scene_cfg(building))
    geo = GridGeometry(comp.map.width_cells, comp.map.cell_m, *scene.center_xy())
    truth = GroundTruth.from_scene(
        scene,
        geo,
        radius_m=comp.planner.airframe_radius_m,
        z_m=comp.altitude.inspect_m,
        viewpoint_radius_m=eval_cfg.viewpoint_radius_m,
        success_radius_m=eval_cfg.success_radius_m,
    )
    return scene, truth


CASES = [(kind, seed) for kind in LARGE_KINDS for seed in (0, 1)]


@pytest.mark.parametrize(("kind", "seed"), CASES)
def test_large_building_size_and_free_space(kind: str, seed: int) -> None:
    """30-45 m across, inside the 48 m map, 300-1200 m^2 of free space reachable from the start."""
    scene, truth = _building(kind, seed)
    cfg = _scene_cfg(kind)
    lo, hi = scene.vertices.min(axis=0), scene.vertices.max(axis=0)
    extent = hi[:2] - lo[:2]
    assert 30.0 - 0.2 <= extent.max() <= 45.0 + 0.2, extent
    assert extent.max() <= cfg.map_size_m
    assert 300.0 <= truth.free_area_m2 <= 1200.0, truth.free_area_m2
    r, c = truth.geometry.world_to_cell(*scene.start_xy)
    assert truth.free[int(r), int(c)], "the start must be in the reachable free space"


@pytest.mark.parametrize(("kind", "seed"), CASES)
def test_every_category_present_has_a_reachable_viewpoint(kind: str, seed: int) -> None:
    """Every furnished category can be scored: some free cell reachable from the start sees it."""
    scene, truth = _building(kind, seed)
    cats = {i.category for i in scene.instances}
    assert len(cats) >= 8, cats
    assert len(scene.instances) >= 40
    for cat in cats:
        assert truth.viewpoints(cat).any(), f"{kind} seed {seed}: no viewpoint of {cat}"
        assert np.isfinite(truth.shortest_m(cat, [scene.start_xy])), cat


@pytest.mark.parametrize("kind", LARGE_KINDS)
def test_room_kinds_and_start(kind: str) -> None:
    """Offices and schools start in their corridor, the warehouse in its hall; rooms are of the kind's types."""
    scene, _ = _building(kind, 0)
    kinds = [r.kind for r in scene.rooms]
    start_room = next(r for r in scene.rooms if r.contains(*scene.start_xy))
    if kind == "warehouse":
        assert start_room.kind == "storage hall"
        assert kinds.count("storage hall") == 1
    else:
        assert start_room.kind == "corridor"
        assert len(scene.rooms) >= 10
    expect = {"office": "office", "school": "classroom", "warehouse": "office"}[kind]
    assert expect in kinds


def test_large_building_is_deterministic_and_seeds_differ() -> None:
    """Same seed and config, same bytes; another seed, another building."""
    cfg = _scene_cfg("office")
    a, b, c = generate_house(5, cfg), generate_house(5, cfg), generate_house(6, cfg)
    assert a.vertices.tobytes() == b.vertices.tobytes()
    assert a.faces.tobytes() == b.faces.tobytes()
    assert [i.description for i in a.instances] == [i.description for i in b.instances]
    assert a.vertices.shape != c.vertices.shape or a.vertices.tobytes() != c.vertices.tobytes()


def test_large_draws_the_three_kinds_in_turn() -> None:
    """``building: large`` is office, school, warehouse for seed mod 3 = 0, 1, 2."""
    cfg = _scene_cfg("large")
    for seed, kind in zip((9, 10, 11), LARGE_KINDS, strict=True):
        s = generate_house(seed, cfg)
        direct = generate_house(seed, _scene_cfg(kind))
        assert s.vertices.tobytes() == direct.vertices.tobytes(), (seed, kind)


def test_building_must_fit_the_map() -> None:
    """A footprint longer than the map, or an eval whose map and buildings disagree, is refused."""
    with pytest.raises(ValueError, match="does not fit"):
        SceneConfig(extent_min_m=30.0, extent_max_m=45.0)  # default 24 m map
    data = _eval_cfg().model_dump()
    data["companion"] = {}
    with pytest.raises(ValueError, match="map.size_m 24 m but sitl scene.map_size_m 48 m"):
        EvalConfig.model_validate(data)


def test_bad_building_kind_is_a_config_error(tmp_path: Path) -> None:
    """An unknown building kind in a YAML file is one line naming the key."""
    f = tmp_path / "sitl.yaml"
    f.write_text("scene:\n  building: castle\n")
    from sitl.config import SitlConfig

    with pytest.raises(ConfigError, match="building"):
        load_config(f, SitlConfig)
