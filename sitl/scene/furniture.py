"""Furniture built from primitives: one builder per category, real-world sizes, colour and material.

Every builder works in the item's local frame: origin at the centre of its footprint on the floor,
width ``w_m`` along local x, depth ``d_m`` along local y with the back at +y (the side that goes
against a wall) and the front at -y. Parts are boxes and cylinders (trimesh primitives). Sizes
are drawn from ranges of ordinary furniture; every draw comes from the injected Generator.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["BUILDERS", "PALETTE", "Item", "Part", "make_item"]

logger = logging.getLogger(__name__)

RGB = tuple[int, int, int]

# colour names are plain words a text matcher understands
PALETTE: dict[str, RGB] = {
    "red": (185, 40, 40),
    "blue": (45, 75, 175),
    "green": (50, 140, 60),
    "yellow": (225, 195, 45),
    "orange": (225, 120, 35),
    "white": (235, 235, 228),
    "black": (32, 32, 34),
    "grey": (128, 128, 130),
    "brown": (115, 72, 40),
    "beige": (214, 195, 160),
    "pink": (222, 135, 165),
    "purple": (112, 60, 145),
    "silver": (192, 192, 198),
    "gold": (205, 165, 55),
}
_WOOD: RGB = (140, 95, 55)
_DARK: RGB = (25, 25, 28)
_STEEL: RGB = (170, 172, 178)
_LEAF: RGB = (45, 125, 50)
_LEAF2: RGB = (70, 150, 60)
_GLASS: RGB = (175, 200, 215)
_PORCELAIN: RGB = (240, 240, 236)
_PAGES = ((150, 40, 40), (40, 80, 140), (200, 170, 60), (60, 110, 60), (90, 60, 110), (210, 210, 200))


@dataclass(frozen=True, slots=True)
class Part:
    """One primitive in the item frame: ``kind`` 'box' (centre, size) or 'cyl' (centre, radius, height), m."""

    kind: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    color: RGB


@dataclass(frozen=True, slots=True)
class Item:
    """A furniture item before placement: footprint ``w_m`` x ``d_m``, height ``h_m``, its parts."""

    category: str
    w_m: float
    d_m: float
    h_m: float
    parts: tuple[Part, ...]
    color_name: str
    color_rgb: RGB
    material: str
    description: str
    wall_mounted: bool = False


def _box(x0: float, y0: float, z0: float, x1: float, y1: float, z1: float, color: RGB) -> Part:
    """Axis-aligned box from its min and max corners (item frame, m)."""
    return Part(
        "box", (0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (z0 + z1)), (x1 - x0, y1 - y0, z1 - z0), color
    )


def _cyl(cx: float, cy: float, z0: float, radius: float, height: float, color: RGB) -> Part:
    """Vertical cylinder standing on z0 (item frame, m)."""
    return Part("cyl", (cx, cy, z0 + 0.5 * height), (radius, radius, height), color)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A size in [lo, hi] m rounded to 1 cm."""
    return round(float(rng.uniform(lo, hi)), 2)


def _pick(rng: np.random.Generator, options: tuple[str, ...]) -> str:
    return options[int(rng.integers(len(options)))]


def _legs(w: float, d: float, h: float, t: float, inset: float, color: RGB) -> list[Part]:
    """Four square legs of side t under a w x d top at height h."""
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            cx = sx * (w / 2 - inset - t / 2)
            cy = sy * (d / 2 - inset - t / 2)
            out.append(_box(cx - t / 2, cy - t / 2, 0.0, cx + t / 2, cy + t / 2, h, color))
    return out


Built = tuple[float, float, float, list[Part]]


def _chair(rng: np.random.Generator, c: RGB) -> Built:
    w, d = _u(rng, 0.42, 0.5), _u(rng, 0.44, 0.52)
    seat_h, back_h = _u(rng, 0.44, 0.48), _u(rng, 0.38, 0.5)
    leg = _DARK if rng.random() < 0.5 else _WOOD
    parts = _legs(w, d, seat_h - 0.04, 0.035, 0.01, leg)
    parts.append(_box(-w / 2, -d / 2, seat_h - 0.04, w / 2, d / 2, seat_h, c))
    parts.append(_box(-w / 2, d / 2 - 0.05, seat_h, w / 2, d / 2, seat_h + back_h, c))
    return w, d, seat_h + back_h, parts


def _table(rng: np.random.Generator, c: RGB, kind: str = "dining") -> Built:
    if kind == "coffee":
        w, d, h = _u(rng, 0.9, 1.2), _u(rng, 0.5, 0.6), _u(rng, 0.4, 0.46)
    elif kind == "desk":
        w, d, h = _u(rng, 1.2, 1.6), _u(rng, 0.6, 0.75), 0.75
    else:
        w, d, h = _u(rng, 1.2, 1.7), _u(rng, 0.8, 0.95), _u(rng, 0.73, 0.77)
    parts = _legs(w, d, h - 0.04, 0.05, 0.04, c)
    parts.append(_box(-w / 2, -d / 2, h - 0.04, w / 2, d / 2, h, c))
    return w, d, h, parts


def _sofa(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = _u(rng, 1.8, 2.3), _u(rng, 0.85, 0.95), _u(rng, 0.78, 0.9)
    seat, arm_w, back_t = 0.42, 0.2, 0.22
    parts = [
        _box(-w / 2, -d / 2, 0.0, w / 2, d / 2, 0.1, _DARK),
        _box(-w / 2 + arm_w, -d / 2, 0.1, w / 2 - arm_w, d / 2 - back_t, seat, c),
        _box(-w / 2, d / 2 - back_t, 0.1, w / 2, d / 2, h, c),
        _box(-w / 2, -d / 2, 0.1, -w / 2 + arm_w, d / 2 - back_t, 0.62, c),
        _box(w / 2 - arm_w, -d / 2, 0.1, w / 2, d / 2 - back_t, 0.62, c),
    ]
    return w, d, h, parts


def _bed(rng: np.random.Generator, c: RGB) -> Built:
    w = _u(rng, 1.4, 1.8) if rng.random() < 0.7 else _u(rng, 0.9, 1.0)
    d, head_h = _u(rng, 2.0, 2.1), _u(rng, 0.9, 1.1)
    frame = _WOOD
    parts = [
        _box(-w / 2, -d / 2, 0.0, w / 2, d / 2 - 0.08, 0.3, frame),
        _box(-w / 2 + 0.03, -d / 2 + 0.03, 0.3, w / 2 - 0.03, d / 2 - 0.1, 0.52, c),
        _box(-w / 2, d / 2 - 0.08, 0.0, w / 2, d / 2, head_h, frame),
        _box(-w / 2 + 0.15, d / 2 - 0.5, 0.52, w / 2 - 0.15, d / 2 - 0.12, 0.62, PALETTE["white"]),
    ]
    return w, d, head_h, parts


def _toilet(rng: np.random.Generator, c: RGB) -> Built:
    w, d = 0.4, _u(rng, 0.64, 0.7)
    r = 0.18
    parts = [
        _box(-0.12, -d / 2 + 0.2, 0.0, 0.12, d / 2 - 0.1, 0.3, c),
        _cyl(0.0, -d / 2 + r + 0.02, 0.18, r, 0.22, c),
        _box(-w / 2, d / 2 - 0.2, 0.4, w / 2, d / 2, 0.8, c),
        _box(-0.04, d / 2 - 0.14, 0.8, 0.04, d / 2 - 0.06, 0.83, _STEEL),
    ]
    return w, d, 0.83, parts


def _tv(rng: np.random.Generator, c: RGB) -> Built:
    w, d, stand_h = _u(rng, 1.2, 1.6), _u(rng, 0.38, 0.45), _u(rng, 0.45, 0.55)
    sw = min(w - 0.1, _u(rng, 1.0, 1.4))
    sh = round(sw * 9 / 16, 2)
    z0 = stand_h + 0.12
    parts = [
        _box(-w / 2, -d / 2, 0.0, w / 2, d / 2, stand_h, _WOOD if rng.random() < 0.5 else _DARK),
        _box(-0.12, -0.1, stand_h, 0.12, 0.1, stand_h + 0.02, c),
        _box(-0.03, 0.0, stand_h + 0.02, 0.03, 0.04, z0, c),
        _box(-sw / 2, -0.03, z0, sw / 2, 0.03, z0 + sh, c),
        _box(-sw / 2 + 0.03, -0.035, z0 + 0.03, sw / 2 - 0.03, -0.03, z0 + sh - 0.03, _DARK),
    ]
    return w, d, z0 + sh, parts


def _plant(rng: np.random.Generator, c: RGB) -> Built:
    pot_r, pot_h = _u(rng, 0.14, 0.22), _u(rng, 0.28, 0.42)
    leaf_r, leaf_h = _u(rng, pot_r + 0.1, pot_r + 0.22), _u(rng, 0.45, 0.9)
    parts = [
        _cyl(0.0, 0.0, 0.0, pot_r, pot_h, c),
        _cyl(0.0, 0.0, pot_h, 0.025, 0.15, _WOOD),
        _cyl(0.0, 0.0, pot_h + 0.12, leaf_r * 0.8, leaf_h * 0.45, _LEAF),
        _cyl(0.0, 0.0, pot_h + 0.12 + leaf_h * 0.25, leaf_r, leaf_h * 0.45, _LEAF2),
        _cyl(0.0, 0.0, pot_h + 0.12 + leaf_h * 0.6, leaf_r * 0.6, leaf_h * 0.4, _LEAF),
    ]
    s = 2 * leaf_r
    return s, s, pot_h + 0.12 + leaf_h, parts


def _refrigerator(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = _u(rng, 0.6, 0.9), _u(rng, 0.65, 0.75), _u(rng, 1.7, 1.9)
    split = round(h * 0.62, 2)
    parts = [
        _box(-w / 2, -d / 2 + 0.05, 0.0, w / 2, d / 2, h, c),
        _box(-w / 2, -d / 2, 0.02, w / 2, -d / 2 + 0.05, split - 0.01, c),
        _box(-w / 2, -d / 2, split + 0.01, w / 2, -d / 2 + 0.05, h - 0.02, c),
        _box(w / 2 - 0.08, -d / 2 - 0.03, split - 0.45, w / 2 - 0.05, -d / 2, split - 0.1, _STEEL),
        _box(w / 2 - 0.08, -d / 2 - 0.03, split + 0.1, w / 2 - 0.05, -d / 2, split + 0.4, _STEEL),
    ]
    return w, d, h, parts


def _sink(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = _u(rng, 0.6, 0.9), _u(rng, 0.48, 0.58), 0.85
    cab = PALETTE["white"] if rng.random() < 0.5 else _WOOD
    bw, bd = w - 0.16, d - 0.2
    parts = [
        _box(-w / 2, -d / 2, 0.0, w / 2, d / 2, h - 0.03, cab),
        _box(-w / 2, -d / 2, h - 0.03, w / 2, d / 2, h, _box_top(cab)),
        _box(-bw / 2, -d / 2 + 0.05, h, bw / 2, -d / 2 + 0.05 + bd, h + 0.06, c),
        _cyl(0.0, d / 2 - 0.08, h, 0.02, 0.25, _STEEL),
        _box(-0.02, d / 2 - 0.25, h + 0.21, 0.02, d / 2 - 0.08, h + 0.25, _STEEL),
    ]
    return w, d, h + 0.25, parts


def _box_top(cab: RGB) -> RGB:
    return (90, 90, 95) if cab == PALETTE["white"] else PALETTE["white"]


def _bathtub(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = _u(rng, 1.5, 1.8), _u(rng, 0.7, 0.8), _u(rng, 0.52, 0.6)
    t = 0.08
    parts = [
        _box(-w / 2, -d / 2, 0.0, w / 2, d / 2, 0.15, c),
        _box(-w / 2, -d / 2, 0.15, w / 2, -d / 2 + t, h, c),
        _box(-w / 2, d / 2 - t, 0.15, w / 2, d / 2, h, c),
        _box(-w / 2, -d / 2 + t, 0.15, -w / 2 + t, d / 2 - t, h, c),
        _box(w / 2 - t, -d / 2 + t, 0.15, w / 2, d / 2 - t, h, c),
        _cyl(w / 2 - 0.15, d / 2 - 0.04, h, 0.02, 0.2, _STEEL),
    ]
    return w, d, h + 0.2, parts


def _mirror(rng: np.random.Generator, c: RGB, high: bool = False) -> Built:
    """A framed mirror on a wall; ``high`` hangs it over a sink (bottom 1.2-1.3 m, at most 0.8 m tall)."""
    w, mh = _u(rng, 0.5, 1.0), _u(rng, 0.7, 1.1)
    z0 = _u(rng, 0.95, 1.15)
    if high:
        z0, mh = _u(rng, 1.2, 1.3), min(mh, 0.8)
    d = 0.04
    parts = [
        _box(-w / 2, 0.0, z0, w / 2, d / 2, z0 + mh, c),
        _box(-w / 2 + 0.04, -d / 2, z0 + 0.04, w / 2 - 0.04, 0.0, z0 + mh - 0.04, _GLASS),
    ]
    return w, d, z0 + mh, parts


def _statue(rng: np.random.Generator, c: RGB) -> Built:
    s, ph = _u(rng, 0.38, 0.5), _u(rng, 0.8, 1.0)
    plinth = PALETTE["white"] if c != PALETTE["white"] else (150, 150, 150)
    body_h = _u(rng, 0.35, 0.5)
    parts = [
        _box(-s / 2, -s / 2, 0.0, s / 2, s / 2, ph, plinth),
        _box(-0.12, -0.08, ph, 0.12, 0.08, ph + 0.04, c),
        _cyl(0.0, 0.0, ph + 0.04, 0.09, body_h, c),
        _box(-0.16, -0.04, ph + 0.04 + body_h * 0.55, 0.16, 0.04, ph + 0.04 + body_h * 0.75, c),
        _cyl(0.0, 0.0, ph + 0.04 + body_h, 0.07, 0.16, c),
    ]
    return s, s, ph + 0.24 + body_h, parts


def _bookshelf(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = _u(rng, 0.8, 1.2), _u(rng, 0.3, 0.36), _u(rng, 1.8, 2.0)
    t = 0.025
    n_shelves = int(rng.integers(4, 6))
    parts = [
        _box(-w / 2, -d / 2, 0.0, -w / 2 + t, d / 2, h, c),
        _box(w / 2 - t, -d / 2, 0.0, w / 2, d / 2, h, c),
        _box(-w / 2 + t, d / 2 - 0.01, 0.0, w / 2 - t, d / 2, h, c),
        _box(-w / 2 + t, -d / 2, h - t, w / 2 - t, d / 2, h, c),
    ]
    gap = (h - t) / n_shelves
    for k in range(n_shelves):
        z = round(k * gap, 3)
        parts.append(_box(-w / 2 + t, -d / 2, z, w / 2 - t, d / 2 - 0.01, z + t, c))
        x = -w / 2 + t + 0.02
        while x < w / 2 - t - 0.12 and rng.random() < 0.85:
            bw = _u(rng, 0.03, 0.07)
            bh = min(gap - t - 0.03, _u(rng, 0.18, 0.3))
            col = _PAGES[int(rng.integers(len(_PAGES)))]
            parts.append(_box(x, -d / 2 + 0.04, z + t, x + bw, d / 2 - 0.03, z + t + bh, col))
            x += bw + 0.005
    return w, d, h, parts


def _cabinet(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = _u(rng, 0.6, 1.2), _u(rng, 0.4, 0.55), _u(rng, 0.8, 1.2)
    parts = [
        _box(-w / 2, -d / 2 + 0.02, 0.08, w / 2, d / 2, h, c),
        _box(-w / 2 + 0.02, -d / 2 + 0.02, 0.0, w / 2 - 0.02, d / 2 - 0.02, 0.08, _DARK),
        _box(-w / 2 + 0.01, -d / 2, 0.1, -0.005, -d / 2 + 0.02, h - 0.02, c),
        _box(0.005, -d / 2, 0.1, w / 2 - 0.01, -d / 2 + 0.02, h - 0.02, c),
        _box(-0.05, -d / 2 - 0.02, h * 0.6, -0.03, -d / 2, h * 0.6 + 0.12, _STEEL),
        _box(0.03, -d / 2 - 0.02, h * 0.6, 0.05, -d / 2, h * 0.6 + 0.12, _STEEL),
    ]
    return w, d, h, parts


def _lamp(rng: np.random.Generator, c: RGB) -> Built:
    pole_h, shade_r, shade_h = _u(rng, 1.25, 1.5), _u(rng, 0.17, 0.24), _u(rng, 0.22, 0.3)
    base = _DARK if rng.random() < 0.5 else _STEEL
    parts = [
        _cyl(0.0, 0.0, 0.0, 0.15, 0.03, base),
        _cyl(0.0, 0.0, 0.03, 0.015, pole_h, base),
        _cyl(0.0, 0.0, 0.03 + pole_h - shade_h * 0.6, shade_r, shade_h, c),
    ]
    s = 2 * max(shade_r, 0.15)
    return s, s, 0.03 + pole_h + shade_h * 0.4, parts


def _oven(rng: np.random.Generator, c: RGB) -> Built:
    w, d, h = 0.6, _u(rng, 0.58, 0.62), _u(rng, 0.85, 0.9)
    parts = [
        _box(-w / 2, -d / 2 + 0.03, 0.0, w / 2, d / 2, h - 0.02, c),
        _box(-w / 2, -d / 2 + 0.03, h - 0.02, w / 2, d / 2, h, _DARK),
        _box(-w / 2 + 0.03, -d / 2, 0.1, w / 2 - 0.03, -d / 2 + 0.03, h - 0.2, c),
        _box(-w / 2 + 0.1, -d / 2 - 0.005, 0.2, w / 2 - 0.1, -d / 2, h - 0.3, _DARK),
        _box(-w / 2 + 0.08, -d / 2 - 0.04, h - 0.25, w / 2 - 0.08, -d / 2 - 0.01, h - 0.22, _STEEL),
    ]
    for k in range(4):
        parts.append(_cyl(-0.2 + k * 0.13, -d / 2 + 0.1, h, 0.08, 0.01, (60, 60, 60)))
    return w, d, h + 0.01, parts


# category -> (builder, colour names, materials, description template)
Builder = Callable[..., Built]
BUILDERS: dict[str, tuple[Builder, tuple[str, ...], tuple[str, ...], str]] = {
    "chair": (
        _chair,
        ("red", "blue", "green", "black", "white", "brown", "yellow", "grey"),
        ("wooden", "plastic", "metal", "upholstered"),
        "{c} {m} chair",
    ),
    "table": (
        _table,
        ("brown", "white", "black", "beige", "grey"),
        ("wooden", "glass", "metal", "marble"),
        "{c} {m} table",
    ),
    "sofa": (
        _sofa,
        ("red", "blue", "grey", "beige", "green", "brown", "black", "purple"),
        ("fabric", "leather", "velvet"),
        "{c} {m} sofa",
    ),
    "bed": (
        _bed,
        ("white", "blue", "grey", "beige", "pink", "green"),
        ("cotton", "linen", "wool"),
        "bed with {c} {m} bedding",
    ),
    "toilet": (_toilet, ("white", "black", "beige"), ("porcelain", "ceramic"), "{c} {m} toilet"),
    "tv": (_tv, ("black", "silver", "white", "grey"), ("plastic", "metal"), "{c} flat screen tv"),
    "plant": (
        _plant,
        ("red", "white", "brown", "black", "blue", "orange", "grey"),
        ("ceramic", "terracotta", "plastic"),
        "green plant in a {c} {m} pot",
    ),
    "refrigerator": (
        _refrigerator,
        ("white", "silver", "black", "grey", "red"),
        ("steel", "metal"),
        "{c} {m} refrigerator",
    ),
    "sink": (_sink, ("white", "grey", "black"), ("porcelain", "ceramic", "steel"), "{c} {m} sink"),
    "bathtub": (_bathtub, ("white", "beige", "grey"), ("acrylic", "porcelain", "enamel"), "{c} {m} bathtub"),
    "mirror": (
        _mirror,
        ("black", "white", "brown", "silver", "gold"),
        ("glass",),
        "wall mirror with a {c} frame",
    ),
    "statue": (
        _statue,
        ("white", "grey", "black", "gold", "brown"),
        ("stone", "marble", "bronze", "plaster"),
        "{c} {m} statue",
    ),
    "bookshelf": (_bookshelf, ("brown", "white", "black", "beige"), ("wooden",), "{c} {m} bookshelf"),
    "cabinet": (
        _cabinet,
        ("brown", "white", "grey", "black", "blue", "beige"),
        ("wooden", "metal"),
        "{c} {m} cabinet",
    ),
    "lamp": (
        _lamp,
        ("white", "beige", "yellow", "red", "black", "blue", "green"),
        ("fabric", "paper", "metal"),
        "{c} {m} floor lamp",
    ),
    "oven": (_oven, ("black", "silver", "white", "grey"), ("steel", "metal"), "{c} {m} oven"),
}


def make_item(category: str, rng: np.random.Generator, variant: str | None = None) -> Item:
    """Draw one item of ``category`` (a key of :data:`BUILDERS`); ``variant`` picks a table kind
    ('dining', 'coffee', 'desk') or a mirror to hang over a sink ('high'). Raises KeyError (one
    line) for an unknown category."""
    if category not in BUILDERS:
        raise KeyError(f"no furniture builder for category {category!r}")
    builder, colours, materials, template = BUILDERS[category]
    color_name = _pick(rng, colours)
    material = _pick(rng, materials)
    rgb = PALETTE[color_name]
    if category == "table" and variant is not None:
        w, d, h, parts = _table(rng, rgb, variant)
    elif category == "mirror" and variant == "high":
        w, d, h, parts = _mirror(rng, rgb, high=True)
    else:
        w, d, h, parts = builder(rng, rgb)
    desc = template.format(c=color_name, m=material)
    return Item(category, w, d, h, tuple(parts), color_name, rgb, material, desc, category == "mirror")
