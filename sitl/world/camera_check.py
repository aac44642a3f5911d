"""Pixel agreement of two camera backends: test poses in a house and the comparison of two frames.

:func:`agreement_poses` gives poses that exercise what can differ between a raycast and a
rasterizer: views through doors and from inside door gaps, poses a few centimetres from walls
(facing them and along them), looking straight down and up, with pitch and roll throughout.
:func:`compare_frames` counts the pixels on which two frames agree (used by the agreement test and
by ``benchmarks/bench_render.py``'s ``render_backend_agreement``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.core.types import Pose
from sitl.config import SceneConfig
from sitl.scene.layout import make_layout
from sitl.scene.model import Scene
from sitl.world.camera import Frame

__all__ = ["Agreement", "agreement_poses", "compare_frames"]


@dataclass(frozen=True, slots=True)
class Agreement:
    """Pixel counts of a comparison; add them up over frames with ``+``."""

    pixels: int = 0
    both_valid: int = 0  # depth > 0 in both frames
    depth_close: int = 0  # both valid and within the tolerance
    validity_same: int = 0  # valid in both or in neither
    ids_same: int = 0
    rgb_same: int = 0

    def __add__(self, other: Agreement) -> Agreement:
        return Agreement(*(a + b for a, b in zip(self.counts(), other.counts(), strict=True)))

    def counts(self) -> tuple[int, int, int, int, int, int]:
        return (
            self.pixels,
            self.both_valid,
            self.depth_close,
            self.validity_same,
            self.ids_same,
            self.rgb_same,
        )

    @property
    def depth_frac(self) -> float:
        """Fraction of the mutually valid pixels whose depths agree (1 if none is valid)."""
        return self.depth_close / self.both_valid if self.both_valid else 1.0

    @property
    def ids_frac(self) -> float:
        """Fraction of all pixels with identical instance ids."""
        return self.ids_same / self.pixels if self.pixels else 1.0

    @property
    def rgb_frac(self) -> float:
        """Fraction of all pixels with identical colour."""
        return self.rgb_same / self.pixels if self.pixels else 1.0

    @property
    def validity_frac(self) -> float:
        """Fraction of all pixels valid in both frames or in neither."""
        return self.validity_same / self.pixels if self.pixels else 1.0


def compare_frames(a: Frame, b: Frame, tol_m: float = 0.01) -> Agreement:
    """Agreement of frames ``a`` and ``b`` (same size): depth within ``tol_m`` where both are valid,
    identical ids and colours everywhere."""
    va, vb = a.depth_m > 0, b.depth_m > 0
    both = va & vb
    close = both & (np.abs(a.depth_m.astype(np.float64) - b.depth_m) <= tol_m)
    return Agreement(
        pixels=int(a.depth_m.size),
        both_valid=int(both.sum()),
        depth_close=int(close.sum()),
        validity_same=int((va == vb).sum()),
        ids_same=int((a.instance_id == b.instance_id).sum()),
        rgb_same=int((a.rgb == b.rgb).all(axis=-1).sum()),
    )


def agreement_poses(
    scene: Scene, n: int, rng: np.random.Generator, cfg: SceneConfig | None = None
) -> list[Pose]:
    """``n`` poses in ``scene`` (a generated house: its doors are recomputed from ``scene.seed``),
    cycling through: in front of a door looking through it, inside a door gap looking along the
    passage, 0.2-0.3 m from a wall facing it (within 50 deg), beside a wall looking along it, and free in a room
    looking straight down or up; each with random height, pitch and roll."""
    if scene.seed is None or not scene.rooms:
        raise ValueError("agreement poses need a generated house (seed and rooms)")
    cfg = cfg or SceneConfig()
    doors = make_layout(cfg, np.random.default_rng(int(scene.seed)), cfg.min_room_side_m).doors
    out: list[Pose] = []
    for k in range(n):
        kind = k % 5
        z = float(rng.uniform(0.4, 2.0))
        pitch = float(rng.uniform(-0.6, 0.4))
        roll = float(rng.uniform(-0.4, 0.4))
        room = scene.rooms[int(rng.integers(len(scene.rooms)))]
        (x0, y0), (x1, y1) = room.min_xy, room.max_xy
        if kind in (0, 1) and doors:
            d = doors[int(rng.integers(len(doors)))]
            side = 1.0 if rng.random() < 0.5 else -1.0
            back = float(rng.uniform(0.6, 1.2)) if kind == 0 else 0.0
            across = d.c - side * back  # along the wall's normal
            along = d.center + float(rng.uniform(-0.2, 0.2))
            yaw = (0.0 if side > 0 else math.pi) + float(rng.uniform(-0.5, 0.5))
            x, y = (across, along) if d.axis == "x" else (along, across)
            if d.axis == "y":
                yaw += math.pi / 2
            out.append(Pose(x, y, z, yaw, roll, pitch, 0.0))
        elif kind in (2, 3):
            gap = float(rng.uniform(0.2, 0.3))
            wall = int(rng.integers(4))
            xs = (
                x0 + gap,
                x1 - gap,
                float(rng.uniform(x0 + 0.5, x1 - 0.5)),
                float(rng.uniform(x0 + 0.5, x1 - 0.5)),
            )
            ys = (
                float(rng.uniform(y0 + 0.5, y1 - 0.5)),
                float(rng.uniform(y0 + 0.5, y1 - 0.5)),
                y0 + gap,
                y1 - gap,
            )
            facing = (math.pi, 0.0, -math.pi / 2, math.pi / 2)[wall]  # towards the wall
            yaw = facing + (float(rng.uniform(-0.9, 0.9)) if kind == 2 else math.pi / 2)
            out.append(Pose(xs[wall], ys[wall], z, yaw, roll, pitch, 0.0))
        else:
            x = float(rng.uniform(x0 + 0.3, x1 - 0.3))
            y = float(rng.uniform(y0 + 0.3, y1 - 0.3))
            look = -math.pi / 2 if rng.random() < 0.6 else math.radians(30.0)
            yaw = float(rng.uniform(-math.pi, math.pi))
            out.append(Pose(x, y, z, yaw, roll, pitch * 0.2, look))
    return out
