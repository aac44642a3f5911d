"""World <-> map-cell conversion: the one place where metres become indices.

Cell (row, col) = (iy, ix): row index grows with world +y (north), column with world +x (east).
Cell (0, 0) covers the south-west corner of the map; the map centre is ``origin_enu_m``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["GridGeometry", "geometry_from_map_config"]


@dataclass(frozen=True, slots=True)
class GridGeometry:
    """A square grid of ``width_cells`` x ``width_cells`` cells of ``cell_m`` metres centred on ``origin_enu_m``."""

    width_cells: int
    cell_m: float
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0

    @property
    def size_m(self) -> float:
        """Side length of the grid, m."""
        return self.width_cells * self.cell_m

    @property
    def min_x_m(self) -> float:
        return self.origin_x_m - 0.5 * self.size_m

    @property
    def min_y_m(self) -> float:
        return self.origin_y_m - 0.5 * self.size_m

    def world_to_cell(self, x_m: ArrayLike, y_m: ArrayLike) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(row, col) integer indices of the cells containing world points (may be out of range)."""
        col = np.floor((np.asarray(x_m, dtype=np.float64) - self.min_x_m) / self.cell_m).astype(np.int64)
        row = np.floor((np.asarray(y_m, dtype=np.float64) - self.min_y_m) / self.cell_m).astype(np.int64)
        return row, col

    def world_to_cell_f(
        self, x_m: ArrayLike, y_m: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Continuous (row, col) coordinates; cell centres are at integer + 0.5."""
        col = (np.asarray(x_m, dtype=np.float64) - self.min_x_m) / self.cell_m
        row = (np.asarray(y_m, dtype=np.float64) - self.min_y_m) / self.cell_m
        return row, col

    def cell_to_world(
        self, row: ArrayLike, col: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """World (x, y) of cell centres."""
        x = self.min_x_m + (np.asarray(col, dtype=np.float64) + 0.5) * self.cell_m
        y = self.min_y_m + (np.asarray(row, dtype=np.float64) + 0.5) * self.cell_m
        return x, y

    def in_bounds(self, row: ArrayLike, col: ArrayLike) -> NDArray[np.bool_]:
        """True where (row, col) is inside the grid."""
        r = np.asarray(row)
        c = np.asarray(col)
        return (r >= 0) & (r < self.width_cells) & (c >= 0) & (c < self.width_cells)

    def coarsen(self, factor: int) -> GridGeometry:
        """The grid with cells ``factor`` times larger, same origin (width rounded down)."""
        if factor < 1:
            raise ValueError("factor must be >= 1")
        return GridGeometry(
            self.width_cells // factor, self.cell_m * factor, self.origin_x_m, self.origin_y_m
        )


def geometry_from_map_config(
    width_cells: int, cell_m: float, origin_xy_m: tuple[float, float]
) -> GridGeometry:
    """The map grid for a mission: ``MapConfig.width_cells`` cells of ``cell_m`` centred on ``origin_xy_m``."""
    return GridGeometry(int(width_cells), float(cell_m), float(origin_xy_m[0]), float(origin_xy_m[1]))
