"""Scene data model: one triangle mesh with per-face instance ids and colours, plus annotations.

Units are metres in the world ENU frame (x east, y north, z up); the floor is at z = 0.
Instance ids start at 1; id 0 is the building structure (walls, floor, ceiling, door frames).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["STRUCTURE_ID", "Instance", "Room", "Scene"]

logger = logging.getLogger(__name__)

STRUCTURE_ID = 0


@dataclass(frozen=True, slots=True)
class Instance:
    """One labelled object of the scene.

    ``bbox_min``/``bbox_max`` are the axis-aligned bounds in metres; the object's triangles are
    ``faces[tri_start : tri_start + tri_count]``. ``description`` is a short phrase of real words
    ("red fabric sofa") that a text matcher can compare with a prompt.
    """

    id: int
    category: str
    description: str
    color_rgb: tuple[int, int, int]
    material: str
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]
    tri_start: int
    tri_count: int
    room: str

    @property
    def center_xyz(self) -> tuple[float, float, float]:
        """Centre of the bounding box, m."""
        return tuple(0.5 * (a + b) for a, b in zip(self.bbox_min, self.bbox_max, strict=True))  # type: ignore[return-value]


@dataclass(frozen=True, slots=True)
class Room:
    """An axis-aligned room: floor rectangle ``min_xy``..``max_xy`` (m) and its ceiling height (m above the floor)."""

    name: str
    kind: str
    min_xy: tuple[float, float]
    max_xy: tuple[float, float]
    ceiling_m: float

    def contains(self, x_m: float, y_m: float) -> bool:
        """True if the point lies on the room's floor rectangle (edges included)."""
        return self.min_xy[0] <= x_m <= self.max_xy[0] and self.min_xy[1] <= y_m <= self.max_xy[1]

    @property
    def center_xy(self) -> tuple[float, float]:
        return (0.5 * (self.min_xy[0] + self.max_xy[0]), 0.5 * (self.min_xy[1] + self.max_xy[1]))

    @property
    def size_xy(self) -> tuple[float, float]:
        return (self.max_xy[0] - self.min_xy[0], self.max_xy[1] - self.min_xy[1])


@dataclass(slots=True)
class Scene:
    """A mesh scene: vertices (V,3) float32 m, faces (F,3) int32, per-face instance id and colour.

    ``start_xy`` is the centre of the start area (where vehicles take off), ``seed`` the generator
    seed (``None`` for a loaded external mesh), ``categories`` the category vocabulary.
    """

    vertices: NDArray[np.float32]
    faces: NDArray[np.int32]
    face_instance: NDArray[np.int32]
    face_color: NDArray[np.uint8]
    instances: list[Instance]
    rooms: list[Room]
    start_xy: tuple[float, float]
    seed: int | None
    categories: list[str]
    _by_id: dict[int, Instance] = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32).reshape(-1, 3)
        self.face_instance = np.ascontiguousarray(self.face_instance, dtype=np.int32).reshape(-1)
        self.face_color = np.ascontiguousarray(self.face_color, dtype=np.uint8).reshape(-1, 3)
        n_f = self.faces.shape[0]
        if self.face_instance.shape[0] != n_f or self.face_color.shape[0] != n_f:
            raise ValueError(
                f"scene arrays disagree: {n_f} faces, {self.face_instance.shape[0]} instance ids, "
                f"{self.face_color.shape[0]} colours"
            )
        if n_f and (self.faces.min() < 0 or self.faces.max() >= self.vertices.shape[0]):
            raise ValueError("scene faces index vertices out of range")
        self._by_id = {inst.id: inst for inst in self.instances}

    @property
    def n_triangles(self) -> int:
        return int(self.faces.shape[0])

    def bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(min_xyz, max_xyz) of all vertices, m."""
        if self.vertices.shape[0] == 0:
            z = np.zeros(3)
            return z, z.copy()
        v = self.vertices.astype(np.float64)
        return v.min(axis=0), v.max(axis=0)

    def center_xy(self) -> tuple[float, float]:
        """Centre of the xy bounds, m (the default map centre)."""
        lo, hi = self.bounds()
        return (float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])))

    def ceiling_at(self, x_m: float, y_m: float) -> float:
        """Ceiling height (m above the floor) of the room containing the point; the lowest ceiling if none."""
        for room in self.rooms:
            if room.contains(x_m, y_m):
                return room.ceiling_m
        if self.rooms:
            return min(r.ceiling_m for r in self.rooms)
        return float(self.bounds()[1][2])

    def room_at(self, x_m: float, y_m: float) -> Room | None:
        """The room whose floor rectangle contains the point, or None."""
        for room in self.rooms:
            if room.contains(x_m, y_m):
                return room
        return None

    def instance(self, instance_id: int) -> Instance:
        """The instance with this id; KeyError (one line) if there is none."""
        try:
            return self._by_id[int(instance_id)]
        except KeyError:
            raise KeyError(f"no instance with id {instance_id}") from None

    def instances_of(self, category: str) -> list[Instance]:
        """All instances of a category, in id order."""
        return [inst for inst in self.instances if inst.category == category]

    def category_counts(self) -> dict[str, int]:
        """Number of instances per category (categories with none are omitted)."""
        out: dict[str, int] = {}
        for inst in self.instances:
            out[inst.category] = out.get(inst.category, 0) + 1
        return out
