"""Procedural furnished buildings, deterministic by seed: houses, and the large split's offices,
schools and warehouses (:mod:`sitl.scene.buildings`, chosen by ``SceneConfig.building``).

A footprint of ``extent_min_m``..``extent_max_m`` centred on (0, 0) is split into rooms
(:mod:`sitl.scene.layout`), each room gets a kind and furniture (:mod:`sitl.scene.furnish`), and
everything becomes one mesh: floors, walls with door gaps and the ceiling as instance 0, then one
instance per item. While furnishing, every item is checked on the ground-truth grid
(:mod:`sitl.scene.truth`): a disc of diameter ``min_passage_m`` (plus one check cell of margin) must be
able to get within ``reach_m`` of every item and through every door from the start area; an item
that breaks this is taken out again.
"""

from __future__ import annotations

import logging

import numpy as np
from numpy.typing import NDArray

from companion.core.grid import GridGeometry
from sitl.config import SceneConfig
from sitl.scene.buildings import LARGE_KINDS, large_layout
from sitl.scene.furnish import Placed, door_zones, furnish_room
from sitl.scene.furniture import BUILDERS
from sitl.scene.layout import Layout, Rect, make_layout, wall_segments
from sitl.scene.mesh import MeshBuilder, place_transform
from sitl.scene.model import STRUCTURE_ID, Instance, Room, Scene
from sitl.scene.truth import occupancy_of_triangles, reachable_instances

__all__ = ["DEFAULT_HOUSE_SEED", "MAP_SIZE_M", "check_geometry", "default_house", "generate_house"]

logger = logging.getLogger(__name__)

DEFAULT_HOUSE_SEED = 7
"""Seed of :func:`default_house`, the demo house: 11 rooms, 55 instances (11 chairs), 17.7 x 16.5 m."""

MAP_SIZE_M = 24.0
"""Side of the square map the houses must fit (DESIGN §3); ``SceneConfig.map_size_m`` is the one used."""

_Arrays = tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.int32], NDArray[np.uint8]]
_Kept = tuple[Placed, str, _Arrays, NDArray[np.bool_]]


_PAINT = ((236, 232, 222), (225, 228, 232), (238, 230, 214), (222, 232, 224), (240, 236, 236))
_CEILING = (246, 246, 244)
_TILE = (198, 200, 198)
_CONCRETE = (170, 170, 166)
_TILED_KINDS = ("kitchen", "bathroom", "restroom", "corridor")
_WOOD_FLOOR = ((150, 108, 70), (165, 125, 85), (128, 92, 60))


def check_geometry(cfg: SceneConfig, center_xy: tuple[float, float] = (0.0, 0.0)) -> GridGeometry:
    """The reachability-check grid: the ``map_size_m`` map at ``truth_cell_m``, centred on the building."""
    return GridGeometry(int(round(cfg.map_size_m / cfg.truth_cell_m)), cfg.truth_cell_m, *center_xy)


def _assign_kinds(rooms: list[Rect]) -> list[str]:
    """Room kinds: a long narrow room is the hallway (6+ rooms), the largest the living room, then
    the kitchen, bedrooms and an office, the smallest the bathroom(s)."""
    n = len(rooms)
    kinds = [""] * n
    order = sorted(range(n), key=lambda i: (-rooms[i].area, i))
    if n >= 6:
        aspect = [max(r.w, r.h) / min(r.w, r.h) for r in rooms]
        cand = [i for i in range(n) if aspect[i] >= 1.7 and min(rooms[i].w, rooms[i].h) <= 3.6]
        if cand:
            hall = max(cand, key=lambda i: (aspect[i], -i))
            kinds[hall] = "hallway"
            order.remove(hall)
    n_bath = 0 if n < 3 else 1 + (n >= 8)
    for i in order[len(order) - n_bath :] if n_bath else []:
        kinds[i] = "bathroom"
    cycle = ["living room", "kitchen", "bedroom", "office", "bedroom", "office", "bedroom", "bedroom"]
    for k, i in enumerate(order[: len(order) - n_bath]):
        kinds[i] = cycle[k] if k < len(cycle) else "bedroom"
    return kinds


def _room_names(kinds: list[str]) -> list[str]:
    total = {k: kinds.count(k) for k in kinds}
    seen: dict[str, int] = {}
    names = []
    for k in kinds:
        seen[k] = seen.get(k, 0) + 1
        base = k.replace(" ", "_")
        names.append(base if total[k] == 1 else f"{base}_{seen[k]}")
    return names


def _structure(
    lay: Layout, kinds: list[str], ceiling_m: float, cfg: SceneConfig, rng: np.random.Generator
) -> MeshBuilder:
    mb = MeshBuilder()
    fp, t = lay.footprint, cfg.wall_thickness_m
    for r, kind in zip(lay.rooms, kinds, strict=True):
        if kind in _TILED_KINDS:
            color = _TILE
        elif kind == "storage hall":
            color = _CONCRETE
        else:
            color = _WOOD_FLOOR[int(rng.integers(len(_WOOD_FLOOR)))]
        mb.add_box((r.x0, r.y0, -0.05), (r.x1, r.y1, 0.0), color, STRUCTURE_ID)
    paint = _PAINT[int(rng.integers(len(_PAINT)))]
    for line in lay.walls:
        for a, b in wall_segments(line, t):
            if line.axis == "x":
                mb.add_box((line.c - t / 2, a, 0.0), (line.c + t / 2, b, ceiling_m), paint, STRUCTURE_ID)
            else:
                mb.add_box((a, line.c - t / 2, 0.0), (b, line.c + t / 2, ceiling_m), paint, STRUCTURE_ID)
    mb.add_box(
        (fp.x0 - t / 2, fp.y0 - t / 2, ceiling_m),
        (fp.x1 + t / 2, fp.y1 + t / 2, ceiling_m + 0.05),
        _CEILING,
        STRUCTURE_ID,
    )
    return mb


def _item_mesh(p: Placed) -> _Arrays:
    """Mesh arrays of one placed item (instance id 1; renumbered when assembled)."""
    mb = MeshBuilder()
    tf = place_transform(p.x_m, p.y_m, p.turns)
    for part in p.item.parts:
        mb.add_part(part, tf, 1)
    return mb.arrays()


def _tris(v: NDArray[np.float32], f: NDArray[np.int32]) -> NDArray[np.float64]:
    return v.astype(np.float64)[f]


def generate_house(seed: int, cfg: SceneConfig | None = None) -> Scene:
    """A furnished building for ``seed``: the same seed and config give a byte-identical scene.

    ``cfg.building`` says what: a house (default), an office, school or warehouse of the large
    split, or ``large`` = those three in turn (office, school, warehouse for seed mod 3 = 0, 1, 2)."""
    cfg = cfg or SceneConfig()
    rng = np.random.default_rng(int(seed))
    if cfg.building == "house":
        lay = make_layout(cfg, rng, cfg.min_room_side_m)
        ceiling_m = round(float(rng.uniform(cfg.wall_height_min_m, cfg.wall_height_max_m)), 2)
        kinds = _assign_kinds(lay.rooms)
        start_i = next(
            (kinds.index(k) for k in ("hallway", "living room") if k in kinds),
            max(range(len(kinds)), key=lambda i: (lay.rooms[i].area, -i)),
        )
    else:
        kind = cfg.building
        if kind == "large":  # seed mod 3, so any run of consecutive seeds is balanced between the three
            kind = LARGE_KINDS[int(seed) % len(LARGE_KINDS)]
        plan = large_layout(kind, cfg, rng)
        lay, kinds, start_i = plan.layout, plan.kinds, plan.start_index
        ceiling_m = round(float(rng.uniform(cfg.wall_height_min_m, cfg.wall_height_max_m)), 2)
    names = _room_names(kinds)
    sr = lay.rooms[start_i]
    start_xy = (round(0.5 * (sr.x0 + sr.x1), 2), round(0.5 * (sr.y0 + sr.y1), 2))
    half = cfg.start_clear_m / 2
    start_zone = Rect(start_xy[0] - half, start_xy[1] - half, start_xy[0] + half, start_xy[1] + half)
    structure = _structure(lay, kinds, ceiling_m, cfg, rng)
    sv, sf, sinst, scol = structure.arrays()
    geo = check_geometry(cfg)
    band = (cfg.truth_z_min_m, cfg.truth_z_max_m)
    occ_struct = occupancy_of_triangles(_tris(sv, sf), geo, *band)
    door_rc = []
    for d in lay.doors:
        x, y = (d.c, d.center) if d.axis == "x" else (d.center, d.c)
        r, c = geo.world_to_cell(x, y)
        door_rc.append((int(r), int(c)))
    blocked = door_zones(lay.doors, cfg.door_clear_m, 0.15) + [start_zone]
    cats = set(cfg.categories)
    unknown = sorted(cats - set(BUILDERS))
    if unknown:
        logger.warning("no furniture builder for categories %s: they get no instances", ", ".join(unknown))
    passage = cfg.min_passage_m + cfg.truth_cell_m  # one cell of margin over what the test demands
    kept: list[_Kept] = []
    t2 = cfg.wall_thickness_m / 2 + 0.01
    for ri in range(len(lay.rooms)):
        r = lay.rooms[ri]
        interior = Rect(r.x0 + t2, r.y0 + t2, r.x1 - t2, r.y1 - t2)
        new: list[_Kept] = []
        for p in furnish_room(kinds[ri], interior, blocked, cats, rng):
            arrays = _item_mesh(p)
            new.append(
                (p, names[ri], arrays, occupancy_of_triangles(_tris(arrays[0], arrays[1]), geo, *band))
            )
        while True:
            masks = [k[3] for k in kept] + [k[3] for k in new]
            _, flags = reachable_instances(occ_struct, masks, geo, start_xy, passage, cfg.reach_m, door_rc)
            n_items = len(masks)
            items_ok = all(flags[:n_items])
            doors_ok = all(flags[n_items:])
            if (items_ok and doors_ok) or not new:
                break
            dropped = new.pop()
            logger.debug(
                "seed %d: dropped %s in %s (blocks a path)", seed, dropped[0].item.category, dropped[1]
            )
        kept += new
    return _assemble(seed, cfg, lay, kinds, names, ceiling_m, start_xy, (sv, sf, sinst, scol), kept)


def _assemble(
    seed: int,
    cfg: SceneConfig,
    lay: Layout,
    kinds: list[str],
    names: list[str],
    ceiling_m: float,
    start_xy: tuple[float, float],
    structure: _Arrays,
    kept: list[_Kept],
) -> Scene:
    """One mesh: the structure (instance 0) first, then every kept item as instances 1..N."""
    sv, sf, sinst, scol = structure
    verts, faces, finst, fcol = [sv], [sf], [sinst], [scol]
    n_v, n_f = sv.shape[0], sf.shape[0]
    instances = []
    for k, (p, room, (v, f, _, col), _) in enumerate(kept):
        iid = k + 1
        verts.append(v)
        faces.append(f + n_v)
        finst.append(np.full(f.shape[0], iid, dtype=np.int32))
        fcol.append(col)
        lo, hi = v.min(axis=0), v.max(axis=0)
        it = p.item
        instances.append(
            Instance(
                id=iid,
                category=it.category,
                description=it.description,
                color_rgb=it.color_rgb,
                material=it.material,
                bbox_min=(float(lo[0]), float(lo[1]), float(lo[2])),
                bbox_max=(float(hi[0]), float(hi[1]), float(hi[2])),
                tri_start=n_f,
                tri_count=int(f.shape[0]),
                room=room,
            )
        )
        n_v += v.shape[0]
        n_f += f.shape[0]
    rooms = [
        Room(name, kind, (r.x0, r.y0), (r.x1, r.y1), ceiling_m)
        for r, kind, name in zip(lay.rooms, kinds, names, strict=True)
    ]
    return Scene(
        vertices=np.concatenate(verts),
        faces=np.concatenate(faces),
        face_instance=np.concatenate(finst),
        face_color=np.concatenate(fcol),
        instances=instances,
        rooms=rooms,
        start_xy=start_xy,
        seed=int(seed),
        categories=list(cfg.categories),
    )


def default_house(cfg: SceneConfig | None = None) -> Scene:
    """The demo's built-in house: :data:`DEFAULT_HOUSE_SEED` with the default (or given) config."""
    return generate_house(DEFAULT_HOUSE_SEED, cfg)
