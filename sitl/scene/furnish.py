"""Furnishing rooms: which items each room kind gets and where they stand.

Items go against a wall (back flush with the wall face, front towards the room), into a corner,
into the room centre (a table, with chairs around it) or in front of another item (a coffee table
in front of the sofa, a chair at the desk). A placement is kept only if its footprint stays inside
the room, clear of door approaches, the start area and earlier items.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from sitl.scene.furniture import Item, make_item
from sitl.scene.layout import Door, Rect
from sitl.scene.mesh import quarter_turns_facing, rotated_footprint

__all__ = ["PROGRAMS", "Placed", "furnish_room"]

logger = logging.getLogger(__name__)

# (category[:variant], rule, probability); rules: wall, corner, center, front (of the sofa),
# at_desk (a chair at the desk), around (chairs around the table), over_sink (mirror above the sink),
# next (beside the previous item on the same wall: a kitchen counter run), facing (against the wall
# opposite the sofa, looking at it: the tv), free (anywhere on the floor with an aisle of _AISLE_M to
# other items, long side along the room's long axis: racks and pallets in a hall)
PROGRAMS: dict[str, list[tuple[str, str, float]]] = {
    "living room": [
        ("sofa", "wall", 1.0),
        ("table:coffee", "front", 0.9),
        ("tv", "facing", 0.9),
        ("chair", "wall", 0.6),
        ("plant", "corner", 0.8),
        ("lamp", "corner", 0.7),
        ("bookshelf", "wall", 0.5),
        ("statue", "corner", 0.35),
        ("cabinet", "wall", 0.4),
        ("plant", "corner", 0.3),
    ],
    "kitchen": [
        ("refrigerator", "wall", 1.0),
        ("cabinet", "next", 0.8),
        ("sink", "next", 1.0),
        ("oven", "next", 1.0),
        ("cabinet", "next", 0.5),
        ("table:dining", "center", 0.85),
        ("chair", "around", 1.0),
        ("cabinet", "wall", 0.3),
        ("plant", "corner", 0.3),
    ],
    "bathroom": [
        ("toilet", "wall", 1.0),
        ("sink", "wall", 1.0),
        ("bathtub", "corner", 0.8),
        ("mirror:high", "over_sink", 0.9),
        ("cabinet", "wall", 0.35),
        ("plant", "corner", 0.2),
    ],
    "bedroom": [
        ("bed", "wall", 1.0),
        ("cabinet", "next", 0.8),
        ("lamp", "corner", 0.6),
        ("mirror", "wall", 0.5),
        ("chair", "wall", 0.45),
        ("plant", "corner", 0.4),
        ("tv", "wall", 0.3),
        ("bookshelf", "wall", 0.3),
    ],
    "office": [
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("bookshelf", "wall", 0.9),
        ("lamp", "corner", 0.6),
        ("plant", "corner", 0.6),
        ("cabinet", "wall", 0.5),
        ("chair", "wall", 0.3),
        ("statue", "corner", 0.25),
    ],
    "hallway": [
        ("plant", "corner", 0.6),
        ("mirror", "wall", 0.6),
        ("cabinet", "wall", 0.45),
        ("statue", "wall", 0.4),
        ("lamp", "corner", 0.4),
        ("chair", "wall", 0.25),
    ],
    # the large split's rooms (sitl.scene.buildings)
    "restroom": [
        ("toilet", "wall", 1.0),
        ("toilet", "wall", 0.6),
        ("sink", "wall", 1.0),
        ("mirror:high", "over_sink", 0.9),
        ("cabinet", "wall", 0.2),
        ("plant", "corner", 0.2),
    ],
    "corridor": [
        ("plant", "corner", 0.8),
        ("chair", "wall", 0.5),
        ("cabinet", "wall", 0.4),
        ("statue", "wall", 0.35),
        ("plant", "wall", 0.5),
        ("sofa", "wall", 0.2),
        ("chair", "wall", 0.3),
        ("bookshelf", "wall", 0.25),
        ("lamp", "corner", 0.3),
        ("mirror", "wall", 0.2),
        ("plant", "corner", 0.4),
        ("statue", "corner", 0.2),
    ],
    "open office": [
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:dining", "center", 0.6),
        ("chair", "around", 1.0),
        ("plant", "corner", 0.8),
        ("cabinet", "wall", 0.6),
        ("bookshelf", "wall", 0.5),
        ("plant", "corner", 0.5),
        ("tv", "wall", 0.3),
        ("lamp", "corner", 0.3),
    ],
    "meeting room": [
        ("table:dining", "center", 1.0),
        ("chair", "around", 1.0),
        ("tv", "wall", 0.8),
        ("plant", "corner", 0.5),
        ("cabinet", "wall", 0.3),
        ("lamp", "corner", 0.2),
    ],
    "classroom": [
        ("tv", "wall", 0.9),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:desk", "wall", 1.0),
        ("chair", "at_desk", 1.0),
        ("table:dining", "center", 0.7),
        ("chair", "around", 1.0),
        ("bookshelf", "wall", 0.6),
        ("cabinet", "wall", 0.5),
        ("plant", "corner", 0.5),
        ("lamp", "corner", 0.2),
        ("statue", "corner", 0.15),
    ],
    "library": [
        ("bookshelf", "wall", 0.9),
        ("bookshelf", "wall", 0.9),
        ("bookshelf", "wall", 0.9),
        ("bookshelf", "wall", 0.9),
        ("bookshelf", "wall", 0.9),
        ("bookshelf", "wall", 0.9),
        ("table:dining", "center", 1.0),
        ("chair", "around", 1.0),
        ("chair", "wall", 0.4),
        ("sofa", "wall", 0.3),
        ("plant", "corner", 0.5),
        ("lamp", "corner", 0.4),
        ("statue", "corner", 0.2),
    ],
    "storage hall": [
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("bookshelf", "free", 1.0),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("cabinet", "free", 0.9),
        ("table", "free", 0.5),
        ("table", "free", 0.5),
        ("table", "free", 0.5),
        ("refrigerator", "wall", 0.3),
        ("chair", "wall", 0.4),
        ("sofa", "wall", 0.15),
        ("tv", "wall", 0.2),
        ("statue", "free", 0.2),
        ("plant", "corner", 0.3),
        ("lamp", "corner", 0.2),
    ],
}

_GAP_M = 0.05  # clearance kept between items
_TRIES = 14
_AISLE_M = 1.2  # "free" items keep this much floor to every other item (a drone's aisle)


@dataclass(frozen=True, slots=True)
class Placed:
    """An item in the world: centre of its footprint (m), quarter turns, world footprint rectangle."""

    item: Item
    x_m: float
    y_m: float
    turns: int
    rect: Rect


def _rect(x: float, y: float, w: float, d: float, turns: int) -> Rect:
    ex, ey = rotated_footprint(w, d, turns)
    return Rect(x - ex / 2, y - ey / 2, x + ex / 2, y + ey / 2)


def _overlap(a: Rect, b: Rect, gap: float) -> bool:
    return a.x0 < b.x1 + gap and b.x0 < a.x1 + gap and a.y0 < b.y1 + gap and b.y0 < a.y1 + gap


def _inside(r: Rect, box: Rect) -> bool:
    e = 1e-6
    return r.x0 >= box.x0 - e and r.y0 >= box.y0 - e and r.x1 <= box.x1 + e and r.y1 <= box.y1 + e


def door_zones(doors: list[Door], depth_m: float, extra_m: float) -> list[Rect]:
    """Keep-clear rectangles on both sides of every door gap."""
    out = []
    for d in doors:
        h = d.width_m / 2 + extra_m
        if d.axis == "x":
            out.append(Rect(d.c - depth_m, d.center - h, d.c + depth_m, d.center + h))
        else:
            out.append(Rect(d.center - h, d.c - depth_m, d.center + h, d.c + depth_m))
    return out


class _RoomState:
    def __init__(self, interior: Rect, blocked: list[Rect], placed: list[Placed]) -> None:
        self.interior = interior
        self.blocked = blocked
        self.placed = placed

    def free(self, r: Rect, ignore: Placed | None = None, gap_m: float = _GAP_M) -> bool:
        if not _inside(r, self.interior):
            return False
        if any(_overlap(r, b, 0.0) for b in self.blocked):
            return False
        return not any(p is not ignore and _overlap(r, p.rect, gap_m) for p in self.placed)


def _wall_spot(st: _RoomState, item: Item, rng: np.random.Generator, corner: bool) -> Placed | None:
    ir = st.interior
    for _ in range(_TRIES):
        side = int(rng.integers(4))  # 0 south, 1 north, 2 west, 3 east: the wall the back touches
        normal = [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)][side]
        turns = quarter_turns_facing(*normal)
        ex, ey = rotated_footprint(item.w_m, item.d_m, turns)
        if side in (0, 1):
            y = ir.y0 + ey / 2 if side == 0 else ir.y1 - ey / 2
            lo, hi = ir.x0 + ex / 2, ir.x1 - ex / 2
            if hi < lo:
                continue
            x = (lo if rng.random() < 0.5 else hi) if corner else float(rng.uniform(lo, hi))
        else:
            x = ir.x0 + ex / 2 if side == 2 else ir.x1 - ex / 2
            lo, hi = ir.y0 + ey / 2, ir.y1 - ey / 2
            if hi < lo:
                continue
            y = (lo if rng.random() < 0.5 else hi) if corner else float(rng.uniform(lo, hi))
        x, y = round(x, 3), round(y, 3)
        r = _rect(x, y, item.w_m, item.d_m, turns)
        if st.free(r):
            return Placed(item, x, y, turns, r)
    return None


def _floor_spot(st: _RoomState, item: Item, rng: np.random.Generator) -> Placed | None:
    """Anywhere on the floor, ``_AISLE_M`` clear of walls and other items, long side along the
    room's long axis (racks in rows, pallets)."""
    ir = st.interior
    turns = (0 if ir.w >= ir.h else 1) + 2 * int(rng.integers(2))
    ex, ey = rotated_footprint(item.w_m, item.d_m, turns)
    lo_x, hi_x = ir.x0 + _AISLE_M + ex / 2, ir.x1 - _AISLE_M - ex / 2
    lo_y, hi_y = ir.y0 + _AISLE_M + ey / 2, ir.y1 - _AISLE_M - ey / 2
    if hi_x < lo_x or hi_y < lo_y:
        return None
    for _ in range(_TRIES):
        x = round(float(rng.uniform(lo_x, hi_x)), 3)
        y = round(float(rng.uniform(lo_y, hi_y)), 3)
        r = _rect(x, y, item.w_m, item.d_m, turns)
        if st.free(r, gap_m=_AISLE_M):
            return Placed(item, x, y, turns, r)
    return None


def _center_spot(st: _RoomState, item: Item, rng: np.random.Generator) -> Placed | None:
    ir = st.interior
    cx, cy = 0.5 * (ir.x0 + ir.x1), 0.5 * (ir.y0 + ir.y1)
    turns = 0 if ir.w >= ir.h else 1
    for k in range(_TRIES):
        jit = 0.0 if k == 0 else 0.6
        x = round(cx + float(rng.uniform(-jit, jit)) * ir.w / 4, 3)
        y = round(cy + float(rng.uniform(-jit, jit)) * ir.h / 4, 3)
        r = _rect(x, y, item.w_m, item.d_m, turns)
        if st.free(r):
            return Placed(item, x, y, turns, r)
    return None


def _in_front(st: _RoomState, item: Item, anchor: Placed, gap_m: float, face_back: bool) -> Placed | None:
    """Place ``item`` in front of ``anchor`` (along the anchor's facing direction), same or opposite facing."""
    fx, fy = [(0, -1), (1, 0), (0, 1), (-1, 0)][anchor.turns % 4]
    reach = rotated_footprint(anchor.item.w_m, anchor.item.d_m, anchor.turns)
    half_a = (reach[1] if fy else reach[0]) / 2
    turns = (anchor.turns + 2) % 4 if face_back else anchor.turns
    ex, ey = rotated_footprint(item.w_m, item.d_m, turns)
    half_b = (ey if fy else ex) / 2
    dist = half_a + gap_m + half_b
    x, y = round(anchor.x_m + fx * dist, 3), round(anchor.y_m + fy * dist, 3)
    r = _rect(x, y, item.w_m, item.d_m, turns)
    return Placed(item, x, y, turns, r) if st.free(r, ignore=anchor) else None


def _beside(st: _RoomState, item: Item, anchor: Placed, rng: np.random.Generator) -> Placed | None:
    """Put ``item`` beside ``anchor`` on the same wall (backs flush), on a random free side."""
    k = anchor.turns % 4
    ax, ay = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]  # the anchor's local +x in the world
    bx, by = [(0, 1), (-1, 0), (0, -1), (1, 0)][k]  # its back direction
    along = anchor.item.w_m / 2 + 0.02 + item.w_m / 2
    back = (anchor.item.d_m - item.d_m) / 2
    sides = (1, -1) if rng.random() < 0.5 else (-1, 1)
    for side in sides:
        x = round(anchor.x_m + side * along * ax + back * bx, 3)
        y = round(anchor.y_m + side * along * ay + back * by, 3)
        r = _rect(x, y, item.w_m, item.d_m, anchor.turns)
        if st.free(r, ignore=anchor):
            return Placed(item, x, y, anchor.turns, r)
    return None


def _facing(st: _RoomState, item: Item, anchor: Placed) -> Placed | None:
    """Put ``item`` against the wall in front of ``anchor``, turned towards it, on the anchor's axis."""
    k = anchor.turns % 4
    fx, fy = [(0, -1), (1, 0), (0, 1), (-1, 0)][k]
    turns = (k + 2) % 4
    ex, ey = rotated_footprint(item.w_m, item.d_m, turns)
    ir = st.interior
    if fx:
        x = ir.x1 - ex / 2 if fx > 0 else ir.x0 + ex / 2
        y = anchor.y_m
    else:
        x = anchor.x_m
        y = ir.y1 - ey / 2 if fy > 0 else ir.y0 + ey / 2
    x, y = round(x, 3), round(y, 3)
    r = _rect(x, y, item.w_m, item.d_m, turns)
    return Placed(item, x, y, turns, r) if st.free(r) else None


def _on_wall_over(st: _RoomState, item: Item, anchor: Placed) -> Placed | None:
    """Hang a wall item on the wall behind ``anchor`` (same facing, centred on it, above it)."""
    bx, by = [(0, 1), (-1, 0), (0, -1), (1, 0)][anchor.turns % 4]  # the anchor's back direction
    off = (anchor.item.d_m - item.d_m) / 2
    x, y = round(anchor.x_m + bx * off, 3), round(anchor.y_m + by * off, 3)
    r = _rect(x, y, item.w_m, item.d_m, anchor.turns)
    return Placed(item, x, y, anchor.turns, r) if st.free(r, ignore=anchor) else None


def _around(st: _RoomState, table: Placed, rng: np.random.Generator, category: str) -> list[Placed]:
    """Chairs around a table, each facing it, at a small gap; as many as fit (1-6)."""
    out: list[Placed] = []
    t = table.rect
    sides = [(0.0, -1.0), (0.0, 1.0), (-1.0, 0.0), (1.0, 0.0)]
    for sx, sy in sides:
        length = t.w if sy else t.h
        n = 2 if length >= 1.4 else 1
        for k in range(n):
            item = make_item(category, rng)
            turns = quarter_turns_facing(-sx, -sy)
            ex, ey = rotated_footprint(item.w_m, item.d_m, turns)
            off = (k + 0.5) / n - 0.5
            if sy:
                x = 0.5 * (t.x0 + t.x1) + off * length
                y = (t.y0 - 0.08 - ey / 2) if sy < 0 else (t.y1 + 0.08 + ey / 2)
            else:
                y = 0.5 * (t.y0 + t.y1) + off * length
                x = (t.x0 - 0.08 - ex / 2) if sx < 0 else (t.x1 + 0.08 + ex / 2)
            r = _rect(round(x, 3), round(y, 3), item.w_m, item.d_m, turns)
            p = Placed(item, round(x, 3), round(y, 3), turns, r)
            if st.free(r, ignore=table):
                st.placed.append(p)
                out.append(p)
    return out


def furnish_room(
    kind: str,
    interior: Rect,
    blocked: list[Rect],
    categories: set[str],
    rng: np.random.Generator,
) -> list[Placed]:
    """Items for one room of ``kind`` inside ``interior``, avoiding ``blocked`` rectangles.

    Returns them in placement order; categories not in ``categories`` are skipped."""
    st = _RoomState(interior, blocked, [])
    last: dict[str, Placed] = {}
    prev: Placed | None = None
    for entry, rule, prob in PROGRAMS.get(kind, []):
        cat, _, variant = entry.partition(":")
        if rng.random() >= prob or cat not in categories:
            continue
        if rule == "around":
            table = last.get("table")
            if table is None:
                continue
            _around(st, table, rng, cat)
            continue
        item = make_item(cat, rng, variant or None)
        if rule == "front":
            anchor = last.get("sofa")
            spot = _in_front(st, item, anchor, 0.45, face_back=False) if anchor else None
        elif rule == "next":
            spot = _beside(st, item, prev, rng) if prev is not None else None
            if spot is None:
                spot = _wall_spot(st, item, rng, corner=False)
        elif rule == "facing":
            anchor = last.get("sofa")
            spot = _facing(st, item, anchor) if anchor else None
            if spot is None:
                spot = _wall_spot(st, item, rng, corner=False)
        elif rule == "over_sink":
            anchor = last.get("sink")
            spot = _on_wall_over(st, item, anchor) if anchor else None
            if spot is None:
                spot = _wall_spot(st, make_item(cat, rng), rng, corner=False)
        elif rule == "at_desk":
            anchor = last.get("table")
            spot = _in_front(st, item, anchor, -0.15, face_back=True) if anchor else None
        elif rule == "center":
            spot = _center_spot(st, item, rng)
        elif rule == "free":
            spot = _floor_spot(st, item, rng)
        else:
            spot = _wall_spot(st, item, rng, corner=rule == "corner")
        if spot is not None:
            st.placed.append(spot)
            last[cat] = spot
            prev = spot
    return st.placed
