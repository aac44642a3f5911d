"""Ground truth for scoring one scene: reachable free space, viewpoints per category, geodesic fields.

Everything is on the mission map grid (``GridGeometry``, the companion's 5 cm cells centred on the
scene centre), so the team's explored channel can be compared cell by cell for coverage.

- free space: cells where the airframe (radius, at the flight height) fits, restricted to the
  component reachable from the start area;
- footprint of an instance: the cells under its axis-aligned bounding box;
- viewpoints of a category: reachable free cells within ``viewpoint_radius_m`` of any of its
  instances' footprints;
- success zone: cells within ``success_radius_m`` (Euclidean) of a viewpoint;
- geodesic field: fast-marching distance (m) through the free space to the nearest viewpoint.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from companion.core.grid import GridGeometry
from sitl.eval.metrics import geodesic_field_m

__all__ = ["GroundTruth", "footprint_mask"]

logger = logging.getLogger(__name__)


def footprint_mask(
    geometry: GridGeometry, bbox_min: tuple[float, ...], bbox_max: tuple[float, ...]
) -> NDArray[np.bool_]:
    """Cells (W, W) covered by the xy extent of a bounding box (world metres); at least one cell."""
    w = geometry.width_cells
    r0, c0 = geometry.world_to_cell(bbox_min[0], bbox_min[1])
    r1, c1 = geometry.world_to_cell(bbox_max[0], bbox_max[1])
    r0, r1 = sorted((int(np.clip(r0, 0, w - 1)), int(np.clip(r1, 0, w - 1))))
    c0, c1 = sorted((int(np.clip(c0, 0, w - 1)), int(np.clip(c1, 0, w - 1))))
    mask = np.zeros((w, w), dtype=bool)
    mask[r0 : r1 + 1, c0 : c1 + 1] = True
    return mask


@dataclass
class GroundTruth:
    """Scoring ground truth of one scene on the map grid.

    ``free`` is the reachable free space (bool (W, W)); ``footprints`` maps a category to the union
    of its instances' footprints (bool (W, W)). Derived masks and fields are computed lazily and cached.
    """

    geometry: GridGeometry
    free: NDArray[np.bool_]
    footprints: Mapping[str, NDArray[np.bool_]]
    viewpoint_radius_m: float = 1.0
    success_radius_m: float = 1.0
    _cache: dict[tuple[str, str], Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        w = self.geometry.width_cells
        if self.free.shape != (w, w):
            raise ValueError(f"GroundTruth: free space is {self.free.shape}, grid is {(w, w)}")
        self.free = np.asarray(self.free, dtype=bool)

    @property
    def free_area_m2(self) -> float:
        """Area of the reachable free space, m^2."""
        return float(self.free.sum()) * self.geometry.cell_m**2

    def _within(self, mask: NDArray[np.bool_], radius_m: float) -> NDArray[np.bool_]:
        """Cells whose centre is within ``radius_m`` of a cell of ``mask`` (Euclidean, on the grid)."""
        if not mask.any():
            return np.zeros_like(mask)
        dist_cells = ndimage.distance_transform_edt(~mask)
        return dist_cells * self.geometry.cell_m <= radius_m + 1e-9

    def viewpoints(self, category: str) -> NDArray[np.bool_]:
        """Reachable free cells within ``viewpoint_radius_m`` of the category's footprints."""
        key = ("vp", category)
        if key not in self._cache:
            fp = self.footprints.get(category)
            if fp is None:
                vp = np.zeros_like(self.free)
            else:
                vp = self._within(fp, self.viewpoint_radius_m) & self.free
            self._cache[key] = vp
        return self._cache[key]

    def success_zone(self, category: str) -> NDArray[np.bool_]:
        """Cells within ``success_radius_m`` of a viewpoint of the category."""
        key = ("zone", category)
        if key not in self._cache:
            self._cache[key] = self._within(self.viewpoints(category), self.success_radius_m)
        return self._cache[key]

    def geodesic(self, category: str) -> NDArray[np.float64]:
        """Geodesic distance (m) through the free space to the nearest viewpoint; inf off the free space."""
        key = ("geo", category)
        if key not in self._cache:
            self._cache[key] = geodesic_field_m(self.free, self.viewpoints(category), self.geometry.cell_m)
        return self._cache[key]

    def categories(self) -> list[str]:
        """Categories with at least one reachable viewpoint, sorted by name."""
        return sorted(c for c in self.footprints if self.viewpoints(c).any())

    def _cell(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        r, c = self.geometry.world_to_cell(x_m, y_m)
        r, c = int(r), int(c)
        if not bool(self.geometry.in_bounds(r, c)):
            return None
        return r, c

    def is_success(self, category: str, x_m: float, y_m: float) -> bool:
        """Whether a STOP at world (x, y) counts as finding the category."""
        rc = self._cell(x_m, y_m)
        return rc is not None and bool(self.success_zone(category)[rc])

    def shortest_m(self, category: str, starts_xy: Iterable[tuple[float, float]]) -> float:
        """l*: geodesic distance (m) from the nearest start to the nearest viewpoint.

        A start off the free space (e.g. hovering just inside an inflated obstacle) is snapped to
        the nearest free cell. Returns inf if no start connects to a viewpoint.
        """
        field_m = self.geodesic(category)
        best = np.inf
        for x, y in starts_xy:
            rc = self._nearest_free(x, y)
            if rc is not None:
                best = min(best, float(field_m[rc]))
        return best

    def _nearest_free(self, x_m: float, y_m: float) -> tuple[int, int] | None:
        rc = self._cell(x_m, y_m)
        if rc is not None and self.free[rc]:
            return rc
        if not self.free.any():
            return None
        key = ("nearest", "free")
        if key not in self._cache:
            _, idx = ndimage.distance_transform_edt(~self.free, return_indices=True)
            self._cache[key] = idx
        idx = self._cache[key]
        if rc is None:
            r, c = self.geometry.world_to_cell(x_m, y_m)
            w = self.geometry.width_cells
            rc = (int(np.clip(r, 0, w - 1)), int(np.clip(c, 0, w - 1)))
        return int(idx[0][rc]), int(idx[1][rc])

    def coverage(self, explored: NDArray[np.bool_]) -> float:
        """Fraction of the reachable free space marked explored in ``explored`` (bool (W, W))."""
        total = int(self.free.sum())
        if total == 0:
            return 0.0
        return float(np.count_nonzero(explored & self.free)) / total

    @classmethod
    def from_scene(
        cls,
        scene: Any,
        geometry: GridGeometry,
        radius_m: float,
        z_m: float,
        viewpoint_radius_m: float,
        success_radius_m: float,
    ) -> GroundTruth:
        """Build the ground truth of a ``sitl.scene.model.Scene`` with ``sitl.scene.truth``.

        ``radius_m`` is the airframe radius, ``z_m`` the flight height (m above the floor) at which
        free space is evaluated; the reachable component is the one holding ``scene.start_xy``.
        """
        from sitl.scene import truth

        free = truth.free_space(scene, geometry, radius_m, z_m)
        start = GroundTruth(geometry, free, {})._nearest_free(*scene.start_xy)
        if start is None:
            raise ValueError("GroundTruth: the scene has no free space at the flight height")
        reach = truth.reachable(free, start)
        footprints: dict[str, NDArray[np.bool_]] = {}
        for inst in scene.instances:
            fp = footprint_mask(geometry, inst.bbox_min, inst.bbox_max)
            footprints[inst.category] = footprints.get(inst.category, np.zeros_like(fp)) | fp
        return cls(geometry, reach, footprints, viewpoint_radius_m, success_radius_m)
