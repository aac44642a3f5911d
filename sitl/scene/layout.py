"""House floor plans: a rectangle split recursively into rooms, one door in every split wall.

Splitting a rectangle in two and putting one door in the dividing wall keeps the house connected
(the rooms form a tree of doors). Coordinates are metres, the footprint is centred on (0, 0).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from sitl.config import SceneConfig

__all__ = ["Door", "Layout", "LayoutError", "Rect", "WallLine", "make_layout"]

logger = logging.getLogger(__name__)

_SNAP_M = 0.1
_EPS = 1e-6


class LayoutError(ValueError):
    """No floor plan could be drawn for these settings."""


@dataclass(frozen=True, slots=True)
class Rect:
    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def w(self) -> float:
        return self.x1 - self.x0

    @property
    def h(self) -> float:
        return self.y1 - self.y0

    @property
    def area(self) -> float:
        return self.w * self.h


@dataclass(frozen=True, slots=True)
class Door:
    """A gap in a wall line: ``axis`` 'x' = the wall is the line x = c (the gap spans y), 'y' = line y = c."""

    axis: str
    c: float
    center: float
    width_m: float


@dataclass(slots=True)
class WallLine:
    """A straight wall on the line ``axis`` = c from ``lo`` to ``hi`` along the other axis, with doors."""

    axis: str
    c: float
    lo: float
    hi: float
    doors: list[Door] = field(default_factory=list)


@dataclass(slots=True)
class _Node:
    rect: Rect
    children: tuple[int, int] | None = None
    axis: str = ""
    c: float = 0.0


@dataclass(slots=True)
class Layout:
    """Rooms (leaf rectangles between wall centre lines), wall lines and doors of one house."""

    footprint: Rect
    rooms: list[Rect]
    walls: list[WallLine]
    doors: list[Door]


def _snap(v: float) -> float:
    return round(round(v / _SNAP_M) * _SNAP_M, 6)


def _leaves(nodes: list[_Node], i: int) -> list[int]:
    n = nodes[i]
    if n.children is None:
        return [i]
    return _leaves(nodes, n.children[0]) + _leaves(nodes, n.children[1])


def _touching(nodes: list[_Node], subtree: int, axis: str, c: float) -> list[tuple[float, float]]:
    """Intervals (along the line) of the subtree's leaves that border the line axis = c."""
    out = []
    for leaf in _leaves(nodes, subtree):
        r = nodes[leaf].rect
        if axis == "x" and (abs(r.x0 - c) < _EPS or abs(r.x1 - c) < _EPS):
            out.append((r.y0, r.y1))
        elif axis == "y" and (abs(r.y0 - c) < _EPS or abs(r.y1 - c) < _EPS):
            out.append((r.x0, r.x1))
    return out


def _try_layout(cfg: SceneConfig, rng: np.random.Generator, min_side_m: float) -> Layout | None:
    long_m = _snap(float(rng.uniform(cfg.extent_min_m, cfg.extent_max_m)) / 2) * 2
    short_lo = min(max(min(cfg.extent_min_m, long_m) * 0.6, 2 * min_side_m), long_m)
    short_m = _snap(float(rng.uniform(short_lo, long_m)) / 2) * 2
    if rng.random() < 0.5:
        long_m, short_m = short_m, long_m
    fp = Rect(-long_m / 2, -short_m / 2, long_m / 2, short_m / 2)
    max_rooms = int(fp.area // 9.0)
    hi = max(cfg.rooms_min, min(cfg.rooms_max, max_rooms))
    n_rooms = int(rng.integers(cfg.rooms_min, hi + 1))
    nodes = [_Node(fp)]
    leaves = [0]
    while len(leaves) < n_rooms:
        splittable = [i for i in leaves if max(nodes[i].rect.w, nodes[i].rect.h) >= 2 * min_side_m + _EPS]
        if not splittable:
            break
        i = max(splittable, key=lambda k: (nodes[k].rect.area, -k))
        r = nodes[i].rect
        axis = "x" if r.w >= r.h else "y"
        lo, hi_c = (r.x0, r.x1) if axis == "x" else (r.y0, r.y1)
        f = float(rng.uniform(0.35, 0.65))
        c = _snap(lo + f * (hi_c - lo))
        c = min(max(c, _snap(lo + min_side_m + 0.05)), _snap(hi_c - min_side_m - 0.05))
        if axis == "x":
            a, b = Rect(r.x0, r.y0, c, r.y1), Rect(c, r.y0, r.x1, r.y1)
        else:
            a, b = Rect(r.x0, r.y0, r.x1, c), Rect(r.x0, c, r.x1, r.y1)
        nodes.append(_Node(a))
        nodes.append(_Node(b))
        nodes[i].children = (len(nodes) - 2, len(nodes) - 1)
        nodes[i].axis, nodes[i].c = axis, c
        leaves.remove(i)
        leaves += [len(nodes) - 2, len(nodes) - 1]
    if len(leaves) < cfg.rooms_min:
        return None
    margin = cfg.wall_thickness_m / 2 + 0.15
    walls = [
        WallLine("y", fp.y0, fp.x0, fp.x1),
        WallLine("y", fp.y1, fp.x0, fp.x1),
        WallLine("x", fp.x0, fp.y0, fp.y1),
        WallLine("x", fp.x1, fp.y0, fp.y1),
    ]
    doors: list[Door] = []
    for node in nodes:
        if node.children is None:
            continue
        r = node.rect
        lo, hi_c = (r.y0, r.y1) if node.axis == "x" else (r.x0, r.x1)
        cands = []
        for a0, a1 in _touching(nodes, node.children[0], node.axis, node.c):
            for b0, b1 in _touching(nodes, node.children[1], node.axis, node.c):
                s0, s1 = max(a0, b0) + margin, min(a1, b1) - margin
                if s1 - s0 >= cfg.door_width_m:
                    cands.append((s0, s1))
        if not cands:
            return None
        s0, s1 = cands[int(rng.integers(len(cands)))]
        half = cfg.door_width_m / 2
        center = round(float(rng.uniform(s0 + half, s1 - half)), 2)
        door = Door(node.axis, node.c, center, cfg.door_width_m)
        doors.append(door)
        walls.append(WallLine(node.axis, node.c, lo, hi_c, [door]))
    rooms = [nodes[i].rect for i in sorted(leaves)]
    return Layout(fp, rooms, walls, doors)


def make_layout(cfg: SceneConfig, rng: np.random.Generator, min_side_m: float, attempts: int = 50) -> Layout:
    """A floor plan within the configured extents and room counts; LayoutError after ``attempts`` tries."""
    for _ in range(attempts):
        lay = _try_layout(cfg, rng, min_side_m)
        if lay is not None:
            return lay
    raise LayoutError(
        f"no floor plan with {cfg.rooms_min}-{cfg.rooms_max} rooms of side >= {min_side_m} m "
        f"fits {cfg.extent_min_m}-{cfg.extent_max_m} m"
    )


def wall_segments(line: WallLine, thickness_m: float) -> list[tuple[float, float]]:
    """Intervals (along the line) that are solid wall: the line minus its door gaps, ends extended
    by half a thickness so corners close."""
    t2 = thickness_m / 2
    cuts = sorted((d.center - d.width_m / 2, d.center + d.width_m / 2) for d in line.doors)
    segs = []
    pos = line.lo - t2
    for a, b in cuts:
        if a > pos + _EPS:
            segs.append((pos, a))
        pos = b
    if line.hi + t2 > pos + _EPS:
        segs.append((pos, line.hi + t2))
    return segs
