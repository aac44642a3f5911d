"""Airframe collision against a scene mesh: a voxel grid of the surfaces plus per-layer distance fields.

The mesh surfaces are sampled (spacing a third of a voxel) into a 3D occupancy grid of
``voxel_m`` cubes (the floor surface itself is left out: the vehicle model handles ground contact).
For each horizontal layer a Euclidean distance transform gives, per column, the horizontal distance
to the nearest occupied voxel; a cylinder of radius r and half height h at p touches geometry when,
in any layer overlapping [z - h, z + h], that distance is below r plus a margin covering the voxel
quantisation (sqrt(2) voxel + the sampling spacing). The check is conservative: the airframe stops
early (about 8 cm, at most ~16 cm at 5 cm voxels) but never ends up inside a wall, the ceiling or
furniture. Distance layers are computed the first time a vehicle needs them and stored in centimetres (uint8, capped at 2.55 m).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import NDArray

from sitl.scene.model import Scene
from sitl.scene.truth import distance_cells, iter_triangle_samples

__all__ = ["VoxelCollider"]

logger = logging.getLogger(__name__)

_FLOOR_EPS_M = 1e-3
_BISECT = 8
_NEAR_M = 0.5  # gap_m is computed exactly (to the voxel squares) within this of geometry


class VoxelCollider:
    """Implements :class:`sitl.world.vehicle.Collider` for a scene; outside the grid is free space."""

    def __init__(self, scene: Scene, voxel_m: float = 0.05, pad_m: float = 1.0) -> None:
        if not voxel_m > 0:
            raise ValueError("voxel_m must be > 0")
        self.voxel_m = float(voxel_m)
        lo, hi = scene.bounds()
        self._x0 = float(lo[0]) - pad_m
        self._y0 = float(lo[1]) - pad_m
        self._nx = int(math.ceil((float(hi[0]) - float(lo[0]) + 2 * pad_m) / voxel_m)) + 1
        self._ny = int(math.ceil((float(hi[1]) - float(lo[1]) + 2 * pad_m) / voxel_m)) + 1
        self._nz = max(1, int(math.ceil(max(float(hi[2]), 0.0) / voxel_m)) + 1)
        spacing = voxel_m / 3.0
        self.margin_m = math.sqrt(2.0) * voxel_m + spacing
        occ = np.zeros((self._nz, self._ny, self._nx), dtype=bool)
        tris = scene.vertices.astype(np.float64)[scene.faces]
        if tris.shape[0]:
            tris = tris[tris[:, :, 2].max(axis=1) > _FLOOR_EPS_M]
        for pts in iter_triangle_samples(tris, spacing):
            pts = pts[pts[:, 2] > _FLOOR_EPS_M]
            ix = np.floor((pts[:, 0] - self._x0) / voxel_m).astype(np.int64)
            iy = np.floor((pts[:, 1] - self._y0) / voxel_m).astype(np.int64)
            iz = np.floor(pts[:, 2] / voxel_m).astype(np.int64)
            ok = (ix >= 0) & (ix < self._nx) & (iy >= 0) & (iy < self._ny) & (iz >= 0) & (iz < self._nz)
            occ[iz[ok], iy[ok], ix[ok]] = True
        self._occ = occ
        self._layers: list[NDArray[np.uint8] | None] = [None] * self._nz
        logger.debug("voxel collider %dx%dx%d at %.3f m", self._nx, self._ny, self._nz, voxel_m)

    def _layer(self, k: int) -> NDArray[np.uint8] | None:
        """Horizontal distance (cm, capped at 255) to the nearest occupied voxel of layer k; None if empty."""
        if not self._occ[k].any():
            return None
        d = self._layers[k]
        if d is None:
            cm = distance_cells(~self._occ[k]) * (self.voxel_m * 100.0)
            d = np.minimum(np.floor(cm), 255).astype(np.uint8)
            self._layers[k] = d
        return d

    def clearance_m(self, p: NDArray[np.float64], half_height_m: float) -> float:
        """Conservative horizontal distance (m) from the axis at p to geometry within +-half_height of p[2]."""
        ix = int(math.floor((p[0] - self._x0) / self.voxel_m))
        iy = int(math.floor((p[1] - self._y0) / self.voxel_m))
        if not (0 <= ix < self._nx and 0 <= iy < self._ny):
            return math.inf
        k0 = max(0, int(math.floor((p[2] - half_height_m) / self.voxel_m)))
        k1 = min(self._nz - 1, int(math.floor((p[2] + half_height_m) / self.voxel_m)))
        best = math.inf
        for k in range(k0, k1 + 1):
            layer = self._layer(k)
            if layer is not None:
                best = min(best, float(layer[iy, ix]) / 100.0)
        return best - self.margin_m

    def gap_m(self, p: NDArray[np.float64], radius_m: float, half_height_m: float) -> float:
        """A lower bound (m) on the horizontal gap between a cylinder at p and the scene.

        Geometry counts in the layers the cylinder spans (its height band rounded out to whole
        voxels). Near geometry (within ``near_m`` of the surface) the gap is the distance from p to
        the nearest occupied voxel's square, less the radius: the surface lies inside that square,
        so the true gap is at most about sqrt(2) voxels larger. Farther away the column's distance
        field gives a coarser lower bound. inf when nothing is within 2.55 m or p is off the grid."""
        ix = int(math.floor((p[0] - self._x0) / self.voxel_m))
        iy = int(math.floor((p[1] - self._y0) / self.voxel_m))
        if not (0 <= ix < self._nx and 0 <= iy < self._ny):
            return math.inf
        k0 = max(0, int(math.floor((p[2] - half_height_m) / self.voxel_m)))
        k1 = min(self._nz - 1, int(math.floor((p[2] + half_height_m) / self.voxel_m)))
        best = 255
        for k in range(k0, k1 + 1):
            layer = self._layer(k)
            if layer is not None:
                best = min(best, int(layer[iy, ix]))
        if best >= 255:
            return math.inf
        v = self.voxel_m
        coarse_m = best / 100.0 - math.sqrt(2.0) * v  # centre-to-centre, less both half diagonals
        if coarse_m - radius_m > _NEAR_M:
            return coarse_m - radius_m
        reach = int(math.ceil((best / 100.0 + 0.01) / v)) + 2
        y0, y1 = max(0, iy - reach), min(self._ny, iy + reach + 1)
        x0, x1 = max(0, ix - reach), min(self._nx, ix + reach + 1)
        occ = self._occ[k0 : k1 + 1, y0:y1, x0:x1].any(axis=0)
        rows, cols = np.nonzero(occ)
        if rows.size == 0:
            return coarse_m - radius_m
        bx0 = self._x0 + (cols + x0) * v
        by0 = self._y0 + (rows + y0) * v
        dx = np.maximum(np.maximum(bx0 - p[0], p[0] - (bx0 + v)), 0.0)
        dy = np.maximum(np.maximum(by0 - p[1], p[1] - (by0 + v)), 0.0)
        return float(np.sqrt(dx * dx + dy * dy).min()) - radius_m

    def collides(self, p: NDArray[np.float64], radius_m: float, half_height_m: float) -> bool:
        """Whether a cylinder at p touches geometry."""
        return self.clearance_m(p, half_height_m) < radius_m

    def limit_motion(
        self, p0: NDArray[np.float64], p1: NDArray[np.float64], radius_m: float, half_height_m: float
    ) -> tuple[NDArray[np.float64], bool]:
        """Furthest collision-free point on p0 -> p1 and whether contact happened.

        A vehicle that starts in contact may move only where its clearance does not shrink."""
        p0 = np.asarray(p0, dtype=np.float64)
        p1 = np.asarray(p1, dtype=np.float64)
        c0 = self.clearance_m(p0, half_height_m)
        if c0 < radius_m:
            c1 = self.clearance_m(p1, half_height_m)
            if c1 >= radius_m:
                return p1.copy(), False
            return (p1.copy(), True) if c1 >= c0 else (p0.copy(), True)
        length = float(np.linalg.norm(p1 - p0))
        n = max(1, int(math.ceil(length / (0.5 * self.voxel_m))))
        prev = 0.0
        for i in range(1, n + 1):
            t = i / n
            if self.collides(p0 + t * (p1 - p0), radius_m, half_height_m):
                lo, hi = prev, t
                for _ in range(_BISECT):
                    mid = 0.5 * (lo + hi)
                    if self.collides(p0 + mid * (p1 - p0), radius_m, half_height_m):
                        hi = mid
                    else:
                        lo = mid
                return p0 + lo * (p1 - p0), True
            prev = t
        return p1.copy(), False
