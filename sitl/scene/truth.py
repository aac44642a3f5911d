"""Ground truth on a top-down grid: occupancy of a height band, free space for an airframe, reachability.

Occupancy comes from points sampled densely on every triangle (spacing half a cell), so a cell
is occupied when some surface in the height band passes through it. The cell <-> world conversion is
:class:`companion.core.grid.GridGeometry`'s, the same as the companion's map.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.core.grid import GridGeometry
from sitl.scene.model import Scene

__all__ = [
    "distance_cells",
    "free_space",
    "instance_min_over_cells",
    "iter_indexed_samples",
    "iter_triangle_samples",
    "instance_cells",
    "occupancy",
    "occupancy_of_triangles",
    "reachable",
    "reachable_instances",
    "sample_triangles",
]

logger = logging.getLogger(__name__)

_MAX_SUBDIV = 4096


_STEPS = np.array(
    sorted({min(_MAX_SUBDIV, m << k) for k in range(11) for m in (4, 5, 6, 7)} | {1, 2, 3}), dtype=np.int64
)


def _round_up_steps(n: NDArray[np.float64]) -> NDArray[np.int64]:
    """Step counts rounded up to 1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 14, 16, 20, ... (few distinct
    lattices, at most 1.25x more steps than needed)."""
    n = np.clip(n, 1, _MAX_SUBDIV)
    return _STEPS[np.searchsorted(_STEPS, n)]


@lru_cache(maxsize=512)
def _lattice(k1: int, k2: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Barycentric lattice (1, P, 1) arrays u, v with u*k1, v*k2 integers and u + v <= 1."""
    i, j = np.meshgrid(np.arange(k1 + 1), np.arange(k2 + 1), indexing="ij")
    keep = (i * k2 + j * k1) <= k1 * k2
    return (i[keep] / k1)[None, :, None], (j[keep] / k2)[None, :, None]


def iter_triangle_samples(
    tris: NDArray[np.float64], spacing_m: float, max_points: int = 1 << 20
) -> Iterator[NDArray[np.float64]]:
    """Points on triangles (T,3,3); see :func:`iter_indexed_samples`."""
    for pts, _ in iter_indexed_samples(tris, spacing_m, max_points):
        yield pts


def iter_indexed_samples(
    tris: NDArray[np.float64], spacing_m: float, max_points: int = 1 << 20
) -> Iterator[tuple[NDArray[np.float64], NDArray[np.int64]]]:
    """Points on triangles (T,3,3), in batches of about ``max_points``.

    Each triangle is sampled on a lattice spanned by its two edges at the vertex opposite the longest
    edge, ``ceil(edge / spacing_m)`` steps along each, so neighbouring samples are at most
    ``spacing_m`` apart along either edge and a right triangle gets about area / spacing^2 points."""
    if tris.shape[0] == 0:
        return
    e = np.stack(
        [
            np.linalg.norm(tris[:, 2] - tris[:, 1], axis=1),
            np.linalg.norm(tris[:, 0] - tris[:, 2], axis=1),
            np.linalg.norm(tris[:, 1] - tris[:, 0], axis=1),
        ],
        axis=1,
    )
    apex = np.argmax(e, axis=1)  # vertex opposite the longest edge
    idx = np.arange(tris.shape[0])
    a = tris[idx, apex]
    b = tris[idx, (apex + 1) % 3]
    c = tris[idx, (apex + 2) % 3]
    n1 = _round_up_steps(np.ceil(np.linalg.norm(b - a, axis=1) / spacing_m))
    n2 = _round_up_steps(np.ceil(np.linalg.norm(c - a, axis=1) / spacing_m))
    key = n1 * (_MAX_SUBDIV + 1) + n2
    for k in np.unique(key):
        k1, k2 = int(k // (_MAX_SUBDIV + 1)), int(k % (_MAX_SUBDIV + 1))
        sel = np.nonzero(key == k)[0]
        u, v = _lattice(k1, k2)
        per = max(1, max_points // int(u.shape[1]))
        for s0 in range(0, sel.shape[0], per):
            ss = sel[s0 : s0 + per]
            aa, bb, cc = a[ss][:, None, :], b[ss][:, None, :], c[ss][:, None, :]
            pts = (aa + u * (bb - aa) + v * (cc - aa)).reshape(-1, 3)
            yield pts, np.repeat(ss, u.shape[1])


def sample_triangles(tris: NDArray[np.float64], spacing_m: float) -> NDArray[np.float64]:
    """All points of :func:`iter_triangle_samples` in one (N,3) array."""
    parts = list(iter_triangle_samples(tris, spacing_m))
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def occupancy_of_triangles(
    tris: NDArray[np.float64], geometry: GridGeometry, z_min_m: float, z_max_m: float
) -> NDArray[np.bool_]:
    """bool (W,W): cells crossed by any of the triangles (T,3,3) inside the band z_min_m..z_max_m."""
    occ = np.zeros((geometry.width_cells, geometry.width_cells), dtype=bool)
    if tris.shape[0] == 0:
        return occ
    zlo = tris[:, :, 2].min(axis=1)
    zhi = tris[:, :, 2].max(axis=1)
    tris = tris[(zhi >= z_min_m) & (zlo <= z_max_m)]
    if tris.shape[0] == 0:
        return occ
    for pts in iter_triangle_samples(tris, geometry.cell_m / 2.0):
        pts = pts[(pts[:, 2] >= z_min_m) & (pts[:, 2] <= z_max_m)]
        row, col = geometry.world_to_cell(pts[:, 0], pts[:, 1])
        ok = geometry.in_bounds(row, col)
        occ[row[ok], col[ok]] = True
    return occ


def _triangles(scene: Scene, face_sel: NDArray[np.int64] | slice | None = None) -> NDArray[np.float64]:
    faces = scene.faces if face_sel is None else scene.faces[face_sel]
    return scene.vertices.astype(np.float64)[faces]


def occupancy(scene: Scene, geometry: GridGeometry, z_min_m: float, z_max_m: float) -> NDArray[np.bool_]:
    """bool (W,W): cells with scene geometry between z_min_m and z_max_m (m above the floor)."""
    return occupancy_of_triangles(_triangles(scene), geometry, z_min_m, z_max_m)


def instance_cells(
    scene: Scene, instance_id: int, geometry: GridGeometry, z_min_m: float = -1e9, z_max_m: float = 1e9
) -> NDArray[np.bool_]:
    """bool (W,W): cells covered by one instance's triangles in the band."""
    inst = scene.instance(instance_id)
    sel = slice(inst.tri_start, inst.tri_start + inst.tri_count)
    return occupancy_of_triangles(_triangles(scene, sel), geometry, z_min_m, z_max_m)


def instance_min_over_cells(
    scene: Scene, values: NDArray[np.float64], geometry: GridGeometry, z_min_m: float, z_max_m: float
) -> dict[int, float]:
    """For every instance, the smallest ``values`` (W,W) over the cells its triangles cover in the
    band (inf where it covers none); one pass over all triangles, for checks over many instances."""
    n_inst = int(scene.face_instance.max()) + 1 if scene.n_triangles else 1
    best = np.full(n_inst, np.inf)
    tris = _triangles(scene)
    in_band = (tris[:, :, 2].max(axis=1) >= z_min_m) & (tris[:, :, 2].min(axis=1) <= z_max_m)
    sel = np.nonzero(in_band)[0]
    for pts, tri_local in iter_indexed_samples(tris[sel], geometry.cell_m / 2.0):
        tri = sel[tri_local]
        keep = (pts[:, 2] >= z_min_m) & (pts[:, 2] <= z_max_m)
        pts, tri = pts[keep], tri[keep]
        row, col = geometry.world_to_cell(pts[:, 0], pts[:, 1])
        ok = geometry.in_bounds(row, col)
        np.minimum.at(best, scene.face_instance[tri[ok]], values[row[ok], col[ok]])
    return {inst.id: float(best[inst.id]) for inst in scene.instances}


def distance_cells(free: NDArray[np.bool_]) -> NDArray[np.float32]:
    """Exact Euclidean distance (in cells, centre to centre) from every cell to the nearest cell that
    is not ``free`` (OpenCV's precise transform; far larger than the grid if every cell is free)."""
    if free.all():
        return np.full(free.shape, np.float32(1e9))
    return cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def _disc_clear(occ: NDArray[np.bool_], radius_m: float, cell_m: float) -> NDArray[np.bool_]:
    """Cells whose centre is at least radius + half a cell from every occupied cell centre."""
    if not occ.any():
        return np.ones_like(occ)
    return distance_cells(~occ) * cell_m >= radius_m + 0.5 * cell_m


def free_space(
    scene: Scene, geometry: GridGeometry, radius_m: float, z_m: float, half_height_m: float = 0.1
) -> NDArray[np.bool_]:
    """bool (W,W): cells where an airframe of ``radius_m`` (cylinder of ``half_height_m`` about ``z_m``)
    fits, i.e. no geometry within radius + half a cell in that band; cells outside every room are not free."""
    occ = occupancy(scene, geometry, z_m - half_height_m, z_m + half_height_m)
    free = _disc_clear(occ, radius_m, geometry.cell_m)
    if scene.rooms:
        rr, cc = np.mgrid[0 : geometry.width_cells, 0 : geometry.width_cells]
        x, y = geometry.cell_to_world(rr, cc)
        inside = np.zeros_like(free)
        for room in scene.rooms:
            inside |= (
                (x >= room.min_xy[0]) & (x <= room.max_xy[0]) & (y >= room.min_xy[1]) & (y <= room.max_xy[1])
            )
        free &= inside
    return free


def reachable(free: NDArray[np.bool_], start_rc: tuple[int, int]) -> NDArray[np.bool_]:
    """bool (W,W): free cells 4-connected to ``start_rc`` (empty if the start is not free or outside)."""
    r, c = int(start_rc[0]), int(start_rc[1])
    if not (0 <= r < free.shape[0] and 0 <= c < free.shape[1]) or not free[r, c]:
        return np.zeros_like(free)
    _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    return labels == labels[r, c]


def reachable_instances(
    occ_structure: NDArray[np.bool_],
    inst_masks: list[NDArray[np.bool_]],
    geometry: GridGeometry,
    start_xy: tuple[float, float],
    passage_m: float,
    reach_m: float,
    points_rc: list[tuple[int, int]] | None = None,
) -> tuple[NDArray[np.bool_], list[bool]]:
    """Which instances a disc of diameter ``passage_m`` can get within ``reach_m`` of from the start.

    ``occ_structure`` and ``inst_masks`` are band occupancies; returns (reachable cells, one flag per
    instance, then one flag per cell of ``points_rc`` that must itself be reachable).
    """
    points_rc = points_rc or []
    occ = occ_structure.copy()
    for m in inst_masks:
        occ |= m
    free = _disc_clear(occ, 0.5 * passage_m, geometry.cell_m)
    r, c = geometry.world_to_cell(start_xy[0], start_xy[1])
    reach = reachable(free, (int(r), int(c)))
    if not reach.any():
        return reach, [False] * (len(inst_masks) + len(points_rc))
    dist_m = distance_cells(~reach) * geometry.cell_m
    limit = reach_m + 0.5 * math.sqrt(2.0) * geometry.cell_m
    flags = [bool(m.any() and float(dist_m[m].min()) <= limit) for m in inst_masks]
    flags += [bool(reach[r, c]) for r, c in points_rc]
    return reach, flags
