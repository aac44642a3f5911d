"""Frontier extraction and UCB utility (paper §III-D, eq. 9).

A frontier cell is an explored, obstacle-free map cell with at least one 4-neighbour that is not
explored. Frontier cells are grouped into 8-connected clusters (OpenCV connected components);
clusters smaller than ``min_size_cells`` are dropped. All indices are map cells (row, col) of the
5 cm map grid (:mod:`companion.core.grid`).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["Frontier", "disc_offsets", "extract_frontiers", "frontier_mask", "score_ucb"]

logger = logging.getLogger(__name__)

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@dataclass(frozen=True, slots=True)
class Frontier:
    """One frontier cluster.

    ``cells_rc``: int64 (N, 2) map cells; ``centroid_rc``: mean (row, col) of the cells (may lie off
    the frontier, e.g. inside a wall for a curved frontier); ``target_rc``: the frontier cell nearest
    the centroid, the point a drone flies to; ``size``: S(f), the number of cells; ``utility``: U(f)
    of eq. 9 (0 until :func:`score_ucb`); ``mean``/``var``: the medians mu~ and sigma~^2 behind it.
    """

    id: int
    cells_rc: NDArray[np.int64]
    centroid_rc: tuple[float, float]
    size: int
    utility: float = 0.0
    target_rc: tuple[int, int] = (0, 0)
    mean: float = 0.0
    var: float = 0.0


def _check_pair(explored: NDArray[np.bool_], obstacle: NDArray[np.bool_]) -> None:
    if explored.ndim != 2 or explored.shape != obstacle.shape:
        raise ValueError(
            f"explored and obstacle must be 2-D arrays of the same shape, got {explored.shape} and {obstacle.shape}"
        )


def frontier_mask(explored: NDArray[np.bool_], obstacle: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Bool (W, W): explored free cells with an unexplored 4-neighbour (cells off the map do not count)."""
    explored = np.asarray(explored, dtype=bool)
    obstacle = np.asarray(obstacle, dtype=bool)
    _check_pair(explored, obstacle)
    unknown = (~explored).astype(np.uint8)
    near_unknown = cv2.dilate(unknown, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return explored & ~obstacle & near_unknown


def extract_frontiers(
    explored: NDArray[np.bool_], obstacle: NDArray[np.bool_], min_size_cells: int
) -> list[Frontier]:
    """Frontier clusters of at least ``min_size_cells`` cells, ids 0.. in raster order of their first cell.

    ``explored`` and ``obstacle`` are bool (W, W) map channels. Utilities are 0; see :func:`score_ucb`.
    The result depends only on the inputs (deterministic order).
    """
    if min_size_cells < 1:
        raise ValueError(f"min_size_cells must be >= 1, got {min_size_cells}")
    mask = frontier_mask(explored, obstacle).astype(np.uint8)
    n_labels, labels = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    if n_labels <= 1:
        return []
    pts = cv2.findNonZero(mask).reshape(
        -1, 2
    )  # (x, y) = (col, row), raster order; far faster than np.nonzero
    rows, cols = pts[:, 1].astype(np.int64), pts[:, 0].astype(np.int64)
    lab = labels[rows, cols]
    order = np.argsort(lab, kind="stable")
    lab_sorted = lab[order]
    starts = np.searchsorted(lab_sorted, np.arange(1, n_labels), side="left")
    ends = np.searchsorted(lab_sorted, np.arange(1, n_labels), side="right")
    cells_all = np.stack([rows[order], cols[order]], axis=1).astype(np.int64)
    clusters: list[tuple[int, NDArray[np.int64]]] = []
    for s, e in zip(starts, ends, strict=True):
        if e - s >= min_size_cells:
            cells = cells_all[s:e]
            clusters.append((int(cells[0, 0]) * labels.shape[1] + int(cells[0, 1]), cells))
    clusters.sort(key=lambda item: item[0])
    out: list[Frontier] = []
    for fid, (_, cells) in enumerate(clusters):
        out.append(_cluster(fid, cells))
    return out


def _cluster(cluster_id: int, cells: NDArray[np.int64]) -> Frontier:
    """A :class:`Frontier` of ``cells`` (N, 2): centroid, and the cell nearest it as the target."""
    centroid = cells.mean(axis=0)
    tr, tc = cells[int(np.argmin(((cells - centroid) ** 2).sum(axis=1)))]
    return Frontier(
        id=cluster_id,
        cells_rc=cells,
        centroid_rc=(float(centroid[0]), float(centroid[1])),
        size=int(cells.shape[0]),
        target_rc=(int(tr), int(tc)),
    )


SEARCH_ID_BASE = 1_000_000
"""Search targets get ids from here on, so their claims never collide with frontier ids."""


def search_targets(
    explored: NDArray[np.bool_],
    obstacle: NDArray[np.bool_],
    var: NDArray[np.floating],
    var_min: float,
    block_cells: int,
    min_cells: int,
) -> list[Frontier]:
    """Where the team has not looked for the current prompt: targets for when frontiers run out.

    A cell is unsearched when it is explored free space whose value-map variance (the team's
    combined ``var``, reset for every prompt and lowered only where the detector was asked about a
    frame that saw the cell) is still above ``var_min``. Unsearched cells are grouped into
    ``block_cells`` x ``block_cells`` blocks; a block with at least ``min_cells`` of them is one
    target (a :class:`Frontier` with ids from :data:`SEARCH_ID_BASE`, its unsearched cells, the one
    nearest their centroid as the point to fly to). Utilities are 0; see :func:`score_ucb`.
    Deterministic (blocks in raster order)."""
    if block_cells < 1 or min_cells < 1:
        raise ValueError(f"block_cells and min_cells must be >= 1, got {block_cells}, {min_cells}")
    cand = np.asarray(explored, dtype=bool) & ~np.asarray(obstacle, dtype=bool) & (np.asarray(var) > var_min)
    rows, cols = np.nonzero(cand)
    if rows.size == 0:
        return []
    nb = -(-cand.shape[1] // block_cells)
    block = (rows // block_cells) * nb + cols // block_cells
    order = np.argsort(block, kind="stable")
    block, rows, cols = block[order], rows[order], cols[order]
    ids, starts, counts = np.unique(block, return_index=True, return_counts=True)
    out: list[Frontier] = []
    for b, s0, n in zip(ids, starts, counts, strict=True):
        if n < min_cells:
            continue
        cells = np.stack([rows[s0 : s0 + n], cols[s0 : s0 + n]], axis=1).astype(np.int64)
        out.append(_cluster(SEARCH_ID_BASE + int(b), cells))
    return out


def relaxed_levels(first: float, relax: float, steps: int) -> list[float]:
    """Variance thresholds for :func:`search_targets`, strictest first: ``first``, then ``steps`` times
    multiplied by ``relax`` (0 < relax < 1), then 0 (every explored free block is a target, ranked
    later by its variance): once all space was looked at for a prompt, the space looked at least."""
    if not 0.0 < relax < 1.0 or steps < 0 or first < 0.0:
        raise ValueError(f"need first >= 0, 0 < relax < 1, steps >= 0, got {first}, {relax}, {steps}")
    return [first * relax**k for k in range(steps + 1)] + [0.0]


def disc_offsets(radius_cells: float) -> NDArray[np.int64]:
    """Int64 (K, 2) (drow, dcol) offsets of the cells whose centres lie within ``radius_cells``."""
    r = max(0, int(np.floor(radius_cells)))
    d = np.arange(-r, r + 1)
    dr, dc = np.meshgrid(d, d, indexing="ij")
    keep = dr**2 + dc**2 <= radius_cells**2 + 1e-9
    return np.stack([dr[keep], dc[keep]], axis=1).astype(np.int64)


def score_ucb(
    frontiers: Sequence[Frontier],
    mean: NDArray[np.floating],
    var: NDArray[np.floating],
    radius_cells: float,
    beta: float,
) -> list[Frontier]:
    """Frontiers with ``utility = mu~ + beta * sqrt(max(0, sigma~^2))`` (eq. 9).

    mu~ and sigma~^2 are the medians of ``mean`` and ``var`` (float (W, W), the value map) over the
    cells within ``radius_cells`` of the rounded centroid, clipped to the grid.
    """
    mean = np.asarray(mean)
    var = np.asarray(var)
    if mean.ndim != 2 or mean.shape != var.shape:
        raise ValueError(
            f"mean and var must be 2-D arrays of the same shape, got {mean.shape} and {var.shape}"
        )
    if not frontiers:
        return []
    h, w = mean.shape
    offs = disc_offsets(radius_cells)
    centre = np.array([[round(f.centroid_rc[0]), round(f.centroid_rc[1])] for f in frontiers], dtype=np.int64)
    rr = centre[:, :1] + offs[None, :, 0]  # (F, K)
    cc = centre[:, 1:] + offs[None, :, 1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    rc_, cc_ = np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)
    mu_cells = mean[rc_, cc_].astype(np.float64)
    var_cells = var[rc_, cc_].astype(np.float64)
    if inside.all():
        mus, sig2s = np.median(mu_cells, axis=1), np.median(var_cells, axis=1)
    else:  # a disc partly off the map: medians of its on-map cells (the centroid is always on it)
        mus = np.nanmedian(np.where(inside, mu_cells, np.nan), axis=1)
        sig2s = np.nanmedian(np.where(inside, var_cells, np.nan), axis=1)
    out: list[Frontier] = []
    for f, mu, sig2 in zip(frontiers, mus, sig2s, strict=True):
        utility = float(mu) + beta * float(np.sqrt(max(0.0, float(sig2))))
        out.append(replace(f, utility=utility, mean=float(mu), var=float(sig2)))
    return out
