"""Assembling the scene mesh from primitives: one vertex/face array with per-face instance id and colour."""

from __future__ import annotations

import logging
import math
from functools import lru_cache

import numpy as np
import trimesh
from numpy.typing import NDArray

from sitl.scene.furniture import Part

__all__ = ["CYL_SECTIONS", "MeshBuilder", "place_transform", "quarter_turns_facing", "rotated_footprint"]

logger = logging.getLogger(__name__)

CYL_SECTIONS = 12


@lru_cache(maxsize=1)
def _unit_box() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


@lru_cache(maxsize=1)
def _unit_cylinder() -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    m = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=CYL_SECTIONS)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def place_transform(x_m: float, y_m: float, yaw_quarter_turns: int) -> NDArray[np.float64]:
    """3x4 transform of the item frame into the world: a multiple of 90 degrees about z, then a shift."""
    k = int(yaw_quarter_turns) % 4
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
    return np.array([[c, -s, 0, x_m], [s, c, 0, y_m], [0, 0, 1, 0]], dtype=np.float64)


class MeshBuilder:
    """Accumulates primitives; :meth:`arrays` concatenates them in insertion order."""

    def __init__(self) -> None:
        self._verts: list[NDArray[np.float64]] = []
        self._faces: list[NDArray[np.int64]] = []
        self._inst: list[NDArray[np.int32]] = []
        self._color: list[NDArray[np.uint8]] = []
        self._n_verts = 0
        self._n_faces = 0

    @property
    def n_faces(self) -> int:
        return self._n_faces

    def add(
        self,
        verts: NDArray[np.float64],
        faces: NDArray[np.int64],
        color: tuple[int, int, int],
        instance_id: int,
    ) -> None:
        """Append a triangle mesh (world coordinates, m) with one colour and instance id."""
        self._verts.append(verts)
        self._faces.append(faces + self._n_verts)
        nf = faces.shape[0]
        self._inst.append(np.full(nf, instance_id, dtype=np.int32))
        self._color.append(np.tile(np.asarray(color, dtype=np.uint8), (nf, 1)))
        self._n_verts += verts.shape[0]
        self._n_faces += nf

    def add_box(
        self,
        lo: tuple[float, float, float],
        hi: tuple[float, float, float],
        color: tuple[int, int, int],
        instance_id: int,
    ) -> None:
        """An axis-aligned box from world corners ``lo`` to ``hi`` (m)."""
        v, f = _unit_box()
        lo_a = np.asarray(lo, dtype=np.float64)
        hi_a = np.asarray(hi, dtype=np.float64)
        self.add(0.5 * (lo_a + hi_a) + v * (hi_a - lo_a), f, color, instance_id)

    def add_part(self, part: Part, transform: NDArray[np.float64], instance_id: int) -> None:
        """A furniture part given in its item frame, moved by ``transform`` (3x4)."""
        if part.kind == "box":
            v, f = _unit_box()
        else:
            v, f = _unit_cylinder()
        local = np.asarray(part.center, dtype=np.float64) + v * np.asarray(part.size, dtype=np.float64)
        world = local @ transform[:, :3].T + transform[:, 3]
        self.add(world, f, part.color, instance_id)

    def arrays(self) -> tuple[NDArray[np.float32], NDArray[np.int32], NDArray[np.int32], NDArray[np.uint8]]:
        """(vertices float32 (V,3), faces int32 (F,3), face_instance int32 (F,), face_color uint8 (F,3))."""
        if not self._faces:
            return (
                np.zeros((0, 3), np.float32),
                np.zeros((0, 3), np.int32),
                np.zeros(0, np.int32),
                np.zeros((0, 3), np.uint8),
            )
        return (
            np.concatenate(self._verts).astype(np.float32),
            np.concatenate(self._faces).astype(np.int32),
            np.concatenate(self._inst),
            np.concatenate(self._color),
        )


def rotated_footprint(w_m: float, d_m: float, yaw_quarter_turns: int) -> tuple[float, float]:
    """World x/y extents of a w x d footprint turned by quarter turns."""
    return (w_m, d_m) if int(yaw_quarter_turns) % 2 == 0 else (d_m, w_m)


def quarter_turns_facing(nx: float, ny: float) -> int:
    """Quarter turns that make the item's front (local -y) face the direction (nx, ny)."""
    ang = math.atan2(ny, nx) + math.pi / 2
    return int(round(ang / (math.pi / 2))) % 4
