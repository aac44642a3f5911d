"""Floor plans of the large split: offices and schools along a corridor, a warehouse hall.

The houses of :mod:`sitl.scene.layout` fit a 24 m map and one drone explores most of one in a
subtask. The large split's buildings are 30-45 m across with 300-1200 m^2 of free space, laid out
as such buildings are:

- **office** and **school**: a corridor (``corridor_width_m``) along the long axis, a row of rooms
  on each side. Every room on the corridor has a door onto it (rooms 8 m or wider have two); a
  row deeper than ``bay_depth_max_m`` is split into a room on the corridor and one behind it,
  joined by a door. Offices hold single offices, open-plan offices, meeting rooms, kitchens,
  restrooms and lounges; schools classrooms, a library, offices, kitchens and restrooms.
- **warehouse**: one hall (racks and pallets stand free on its floor) and a row of offices,
  restrooms and a kitchen along one long side, each with a door into the hall.

Coordinates are metres with the footprint centred on (0, 0); rooms are rectangles between wall
centre lines, as for houses, so :mod:`sitl.scene.generate` furnishes and checks them the same way.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sitl.config import SceneConfig
from sitl.scene.layout import Door, Layout, LayoutError, Rect, WallLine

__all__ = ["LARGE_KINDS", "BuildingPlan", "large_layout"]

logger = logging.getLogger(__name__)

LARGE_KINDS: tuple[str, ...] = ("office", "school", "warehouse")
"""The buildings of the large split; ``building: large`` draws one of them per seed."""

_SNAP_M = 0.1
_TWO_DOORS_M = 8.0  # rooms at least this wide get two doors onto the corridor or hall


@dataclass(frozen=True, slots=True)
class _RoomType:
    """A kind of room in a row: its width range along the row (m), draw weight, and whether a
    row deeper than ``bay_depth_max_m`` may put a second room behind it."""

    kind: str
    w_min_m: float
    w_max_m: float
    weight: float
    splittable: bool = True


_ROWS: dict[str, tuple[_RoomType, ...]] = {
    "office": (
        _RoomType("office", 3.0, 4.5, 0.40),
        _RoomType("open office", 8.0, 12.0, 0.20, splittable=False),
        _RoomType("meeting room", 4.0, 6.0, 0.15),
        _RoomType("kitchen", 4.0, 5.5, 0.08),
        _RoomType("restroom", 2.8, 3.6, 0.10),
        _RoomType("living room", 5.0, 7.0, 0.07),
    ),
    "school": (
        _RoomType("classroom", 7.0, 9.0, 0.55, splittable=False),
        _RoomType("library", 7.0, 10.0, 0.08, splittable=False),
        _RoomType("office", 3.0, 4.0, 0.15),
        _RoomType("kitchen", 4.0, 6.0, 0.08),
        _RoomType("restroom", 3.0, 4.0, 0.14),
    ),
    "warehouse": (
        _RoomType("office", 3.0, 4.5, 0.50),
        _RoomType("meeting room", 4.0, 5.5, 0.15),
        _RoomType("kitchen", 3.5, 5.0, 0.15),
        _RoomType("restroom", 2.8, 3.6, 0.20),
    ),
}


@dataclass(frozen=True, slots=True)
class BuildingPlan:
    """A large building's floor plan, the kind of each room and the room the drones start in."""

    layout: Layout
    kinds: list[str]
    start_index: int


def _snap(v: float) -> float:
    return round(round(v / _SNAP_M) * _SNAP_M, 6)


def _draw_type(types: tuple[_RoomType, ...], rng: np.random.Generator, splittable_only: bool) -> _RoomType:
    pool = [t for t in types if t.splittable or not splittable_only]
    p = np.array([t.weight for t in pool], dtype=np.float64)
    return pool[int(rng.choice(len(pool), p=p / p.sum()))]


def _row_widths(
    length_m: float, types: tuple[_RoomType, ...], min_side_m: float, rng: np.random.Generator
) -> list[tuple[_RoomType, float]]:
    """Rooms along a row of ``length_m``: (type, width) from one end to the other, widths summing to it."""
    out: list[tuple[_RoomType, float]] = []
    left = length_m
    while left > 1e-6:
        t = _draw_type(types, rng, splittable_only=False)
        w = _snap(float(rng.uniform(t.w_min_m, t.w_max_m)))
        if left - w < min_side_m:
            w = left  # the last room takes what is left
        out.append((t, w))
        left = round(left - w, 6)
    return out


def _doors_along(
    x0: float, x1: float, cfg: SceneConfig, rng: np.random.Generator
) -> list[tuple[float, float]]:
    """Door gaps (centre, width) in a wall stretch x0..x1 that bounds one room: one, or two in a wide room."""
    margin = cfg.wall_thickness_m / 2 + 0.15
    half = cfg.door_width_m / 2
    lo, hi = x0 + margin + half, x1 - margin - half
    if hi < lo:
        raise LayoutError(f"a room {x1 - x0:.2f} m wide has no space for a {cfg.door_width_m} m door")
    if x1 - x0 < _TWO_DOORS_M:
        return [(round(float(rng.uniform(lo, hi)), 2), cfg.door_width_m)]
    mid = 0.5 * (x0 + x1)
    a = round(float(rng.uniform(lo, min(hi, mid - half - 0.2))), 2)
    b = round(float(rng.uniform(max(lo, mid + half + 0.2), hi)), 2)
    return [(a, cfg.door_width_m), (b, cfg.door_width_m)]


def _row(
    band: Rect,
    open_side: str,
    types: tuple[_RoomType, ...],
    cfg: SceneConfig,
    rng: np.random.Generator,
    rooms: list[Rect],
    kinds: list[str],
    walls: list[WallLine],
) -> list[Door]:
    """Fill ``band`` (a row of rooms along x) and return the doors of its rooms onto the wall on
    ``open_side`` ('south' or 'north': the corridor or hall side). Rooms, room kinds and the walls
    inside the band (dividers, depth splits with their doors) are appended to the given lists."""
    depth_m = band.h
    on_wall: list[Door] = []
    wall_c = band.y0 if open_side == "south" else band.y1
    pos = band.x0
    for t, w in _row_widths(band.w, types, cfg.min_room_side_m, rng):
        x0, x1 = pos, round(pos + w, 6)
        pos = x1
        if x1 < band.x1 - 1e-6:
            walls.append(WallLine("x", x1, band.y0, band.y1))
        split = t.splittable and depth_m > cfg.bay_depth_max_m
        if split:
            inner_m = _snap(float(rng.uniform(0.45, 0.6)) * depth_m)
            inner_m = min(max(inner_m, cfg.min_room_side_m), depth_m - cfg.min_room_side_m)
            c = round(band.y0 + inner_m, 6) if open_side == "south" else round(band.y1 - inner_m, 6)
            near = Rect(x0, band.y0, x1, c) if open_side == "south" else Rect(x0, c, x1, band.y1)
            far = Rect(x0, c, x1, band.y1) if open_side == "south" else Rect(x0, band.y0, x1, c)
            back = _draw_type(types, rng, splittable_only=True)
            (center, width), *_ = _doors_along(x0, x1, cfg, rng)
            door = Door("y", c, center, width)
            walls.append(WallLine("y", c, x0, x1, [door]))
            rooms += [near, far]
            kinds += [t.kind, back.kind]
        else:
            rooms.append(Rect(x0, band.y0, x1, band.y1))
            kinds.append(t.kind)
        on_wall += [Door("y", wall_c, c, wd) for c, wd in _doors_along(x0, x1, cfg, rng)]
    return on_wall


def _footprint(cfg: SceneConfig, rng: np.random.Generator) -> Rect:
    long_m = _snap(float(rng.uniform(cfg.extent_min_m, cfg.extent_max_m)) / 2) * 2
    short_m = _snap(float(rng.uniform(0.45, 0.7)) * long_m / 2) * 2
    short_m = max(short_m, 2 * (2 * cfg.min_room_side_m) + cfg.corridor_width_m)
    return Rect(-long_m / 2, -short_m / 2, long_m / 2, short_m / 2)


def _outer_walls(fp: Rect) -> list[WallLine]:
    return [
        WallLine("y", fp.y0, fp.x0, fp.x1),
        WallLine("y", fp.y1, fp.x0, fp.x1),
        WallLine("x", fp.x0, fp.y0, fp.y1),
        WallLine("x", fp.x1, fp.y0, fp.y1),
    ]


def _corridor_building(kind: str, cfg: SceneConfig, rng: np.random.Generator) -> BuildingPlan:
    fp = _footprint(cfg, rng)
    half_cw = cfg.corridor_width_m / 2
    room_m = cfg.min_room_side_m
    yc = _snap(float(rng.uniform(-0.1, 0.1)) * fp.h)
    yc = min(max(yc, fp.y0 + room_m + half_cw), fp.y1 - room_m - half_cw)
    south_c, north_c = round(yc - half_cw, 6), round(yc + half_cw, 6)
    rooms: list[Rect] = [Rect(fp.x0, south_c, fp.x1, north_c)]
    kinds = ["corridor"]
    walls = _outer_walls(fp)
    types = _ROWS[kind]
    north_doors = _row(Rect(fp.x0, north_c, fp.x1, fp.y1), "south", types, cfg, rng, rooms, kinds, walls)
    south_doors = _row(Rect(fp.x0, fp.y0, fp.x1, south_c), "north", types, cfg, rng, rooms, kinds, walls)
    walls.append(WallLine("y", north_c, fp.x0, fp.x1, north_doors))
    walls.append(WallLine("y", south_c, fp.x0, fp.x1, south_doors))
    doors = [d for w in walls for d in w.doors]
    return BuildingPlan(Layout(fp, rooms, walls, doors), kinds, 0)


def _warehouse(cfg: SceneConfig, rng: np.random.Generator) -> BuildingPlan:
    fp = _footprint(cfg, rng)
    band_m = _snap(float(rng.uniform(4.5, 6.0)))
    c = round(fp.y0 + band_m, 6)
    rooms: list[Rect] = [Rect(fp.x0, c, fp.x1, fp.y1)]
    kinds = ["storage hall"]
    walls = _outer_walls(fp)
    band_doors = _row(
        Rect(fp.x0, fp.y0, fp.x1, c), "north", _ROWS["warehouse"], cfg, rng, rooms, kinds, walls
    )
    walls.append(WallLine("y", c, fp.x0, fp.x1, band_doors))
    doors = [d for w in walls for d in w.doors]
    return BuildingPlan(Layout(fp, rooms, walls, doors), kinds, 0)


def large_layout(kind: str, cfg: SceneConfig, rng: np.random.Generator) -> BuildingPlan:
    """The floor plan of a large building of ``kind`` (one of :data:`LARGE_KINDS`).

    Room 0 is the corridor or hall, where the drones start; every room is connected to it through
    doors of ``cfg.door_width_m``. Raises :class:`LayoutError` when the settings leave no room for
    the rows (a footprint shorter than two rooms and a corridor)."""
    if kind not in LARGE_KINDS:
        raise LayoutError(f"unknown large building '{kind}' (one of {', '.join(LARGE_KINDS)})")
    plan = _warehouse(cfg, rng) if kind == "warehouse" else _corridor_building(kind, cfg, rng)
    fp = plan.layout.footprint
    logger.debug("%s: %.1f x %.1f m, %d rooms", kind, fp.w, fp.h, len(plan.layout.rooms))
    return plan
