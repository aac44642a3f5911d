"""Where to land after the goal is found: not on it (issue 17, found flying a real ArduCopter).

The STOP point is a viewpoint beside the object, but a vehicle that brakes late (ArduCopter's
jerk-limited velocity control travels 0.4-0.8 m after a zero setpoint) can end over the object
itself, and landing straight down then puts the airframe on a chair seat. The map's obstacle
channel holds whatever occupies the obstacle band (0.25-1.91 m) under and around the drone, so a
spot clear of it by the airframe radius plus the safety clearance is free to descend onto.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.core.grid import GridGeometry

__all__ = ["landing_spot"]

XY = tuple[float, float]


def landing_spot(
    obstacle: NDArray[np.bool_],
    explored: NDArray[np.bool_],
    geometry: GridGeometry,
    xy_m: XY,
    clear_m: float,
    search_m: float,
) -> XY | None:
    """None when the drone at ``xy_m`` (world, m) may land where it is: its cell is at least
    ``clear_m`` from every obstacle cell. Otherwise the centre of the nearest explored, obstacle-free
    cell that is (within ``search_m``), or None when there is none (land in place: nothing better is
    known). ``obstacle`` and ``explored`` are the map's (W, W) channels."""
    if clear_m <= 0 or search_m <= 0:
        raise ValueError(f"clear_m and search_m must be positive, got {clear_m}, {search_m}")
    r, c = geometry.world_to_cell(xy_m[0], xy_m[1])
    r, c = int(r), int(c)
    w = geometry.width_cells
    k = int(np.ceil((search_m + clear_m) / geometry.cell_m)) + 1
    r0, r1, c0, c1 = max(0, r - k), min(w, r + k + 1), max(0, c - k), min(w, c + k + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    obs = np.asarray(obstacle[r0:r1, c0:c1], dtype=bool)
    free = (~obs).astype(np.uint8)
    # distance (m) from each cell to the nearest obstacle cell of the window (outside it: far enough)
    dist = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * geometry.cell_m
    if not obs.any():
        dist = np.full(obs.shape, np.inf)
    here = (r - r0, c - c0)
    if 0 <= here[0] < obs.shape[0] and 0 <= here[1] < obs.shape[1] and dist[here] >= clear_m:
        return None
    ok = (dist >= clear_m) & np.asarray(explored[r0:r1, c0:c1], dtype=bool) & ~obs
    rr, cc = np.nonzero(ok)
    if rr.size == 0:
        return None
    d2 = (rr - here[0]) ** 2 + (cc - here[1]) ** 2
    i = int(np.argmin(d2))
    if np.sqrt(d2[i]) * geometry.cell_m > search_m:
        return None
    x, y = geometry.cell_to_world(rr[i] + r0, cc[i] + c0)
    return (float(x), float(y))
