"""Localizing the goal on the map: which blob of the goal channel, its viewpoint and its confidence mu~."""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.core.allocation import GoalTarget
from companion.core.frontiers import disc_offsets
from companion.core.grid import GridGeometry
from companion.core.planner import Planner, Window

__all__ = ["blob_near", "blobs_by_size", "disc_cells", "largest_blob", "localize_goal"]

XY = tuple[float, float]

_MAX_BLOBS = 8  # blobs weighed by "nearest" (largest first): each costs a viewpoint search


def disc_cells(geometry: GridGeometry, xy: XY, radius_cells: float) -> NDArray[np.int64]:
    """Map cells (N, 2) within ``radius_cells`` of world point ``xy`` (m), clipped to the grid."""
    r, c = geometry.world_to_cell(*xy)
    rc = disc_offsets(radius_cells) + np.array([int(r), int(c)])
    w = geometry.width_cells
    return rc[(rc[:, 0] >= 0) & (rc[:, 0] < w) & (rc[:, 1] >= 0) & (rc[:, 1] < w)]


def largest_blob(goal_u8: NDArray[np.uint8]) -> tuple[NDArray[np.int64], tuple[float, float]] | None:
    """The largest 8-connected blob of non-zero cells of ``goal_u8`` (W, W): its cells (N, 2) and
    centroid (row, col, fractional), or None when the channel is empty (ties: the first label)."""
    blobs = blobs_by_size(goal_u8)
    return blobs[0] if blobs else None


def blob_near(
    goal_u8: NDArray[np.uint8], rc: tuple[float, float]
) -> tuple[NDArray[np.int64], tuple[float, float]] | None:
    """The 8-connected blob of non-zero cells of ``goal_u8`` (W, W) that holds the non-zero cell nearest
    to map cell ``rc`` (row, col): its cells (N, 2) and centroid (row, col, fractional); None when the
    channel is empty. The object a viewpoint was chosen for, when other blobs (a peer's goal cells)
    have grown larger since."""
    goal = goal_u8 > 0
    if not goal.any():
        return None
    _, labels, _, cents = cv2.connectedComponentsWithStats(goal.astype(np.uint8), connectivity=8)
    cells = np.argwhere(goal)
    k = int(np.argmin((cells[:, 0] - rc[0]) ** 2 + (cells[:, 1] - rc[1]) ** 2))
    lab = int(labels[cells[k, 0], cells[k, 1]])
    return np.argwhere(labels == lab).astype(np.int64), (float(cents[lab][1]), float(cents[lab][0]))


def blobs_by_size(goal_u8: NDArray[np.uint8]) -> list[tuple[NDArray[np.int64], tuple[float, float]]]:
    """Every 8-connected blob of non-zero cells of ``goal_u8`` (W, W), largest first (ties: label
    order): its cells (N, 2) and centroid (row, col, fractional); empty when the channel is."""
    goal = goal_u8 > 0
    if not goal.any():
        return []
    n, labels, stats, cents = cv2.connectedComponentsWithStats(goal.astype(np.uint8), connectivity=8)
    order = sorted(range(1, n), key=lambda k: (-int(stats[k, cv2.CC_STAT_AREA]), k))
    out = []
    for k in order:
        x0, y0 = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP])
        w, h = int(stats[k, cv2.CC_STAT_WIDTH]), int(stats[k, cv2.CC_STAT_HEIGHT])
        cells = np.argwhere(labels[y0 : y0 + h, x0 : x0 + w] == k).astype(np.int64) + np.array([y0, x0])
        out.append((cells, (float(cents[k][1]), float(cents[k][0]))))
    return out


def localize_goal(
    goal_u8: NDArray[np.uint8],
    mean: NDArray[np.float32],
    planner: Planner,
    traversable: NDArray[np.bool_],
    window: Window | None,
    positions_xy: Mapping[int, XY],
    my_xy: XY,
    radius_cells: float,
    min_cells: int,
    sight_blocked: NDArray[np.bool_] | None = None,
    choice: str = "largest",
    hold: bool = True,
) -> GoalTarget | None:
    """The goal to exploit, or None: no blob of ``min_cells`` cells, or no reachable viewpoint next to it.

    ``goal_u8`` is the goal channel (W, W) holding confirmed detections' confidences (0..255). With
    ``choice`` "largest" the largest 8-connected blob is the goal (ghost detections are small); with
    "nearest", of the blobs of ``min_cells`` cells or more (none: the largest), the one whose viewpoint
    costs least from ``my_xy`` on its geodesic cost field (ties: the larger blob), so that a drone
    next to one chair does not fly to a larger, farther blob (another instance, or a confusion a peer
    mapped). The viewpoint is :meth:`Planner.viewpoint` from ``my_xy`` (preferring one that sees the
    blob past the coarse obstacles ``sight_blocked``; with ``hold``, ``my_xy`` itself when the drone
    already holds a view of the blob, :meth:`Planner.holds_view`). mu~ is the larger of the median value-map ``mean`` over
    the disc of ``radius_cells`` around the blob's centroid and the blob's median confidence; every
    drone in ``positions_xy`` gets its geodesic cost to the viewpoint.
    """
    if int(np.count_nonzero(goal_u8)) < min_cells:
        return None
    if choice not in ("nearest", "largest"):
        raise ValueError(f"localize_goal: choice must be 'nearest' or 'largest', got {choice!r}")
    blobs = blobs_by_size(goal_u8)
    candidates = blobs[:1]
    if choice == "nearest":
        candidates = [b for b in blobs if b[0].shape[0] >= min_cells][:_MAX_BLOBS] or candidates
    field = planner.cost_field(traversable, my_xy, window)
    best: tuple[float, NDArray[np.int64], tuple[float, float], XY, bool] | None = None
    for rc_b, cen_b in candidates:
        held_b = hold and planner.holds_view(field, rc_b, my_xy, sight_blocked)
        vp_b = (float(my_xy[0]), float(my_xy[1])) if held_b else planner.viewpoint(field, rc_b, sight_blocked)
        if vp_b is None:
            continue
        cost = planner.cost_at(field, vp_b)
        if best is None or cost < best[0]:
            best = (cost, rc_b, cen_b, vp_b, held_b)
    if best is None:
        return None
    _, rc, (cr_f, cc_f), vp, held = best
    w = goal_u8.shape[0]
    cr, cc = int(round(cr_f)), int(round(cc_f))
    offs = disc_offsets(radius_cells)
    rr, ccs = offs[:, 0] + cr, offs[:, 1] + cc
    ok = (rr >= 0) & (rr < w) & (ccs >= 0) & (ccs < w)
    mu_bvm = float(np.median(mean[rr[ok], ccs[ok]])) if ok.any() else 0.0
    mu_det = float(np.median(goal_u8[rc[:, 0], rc[:, 1]])) / 255.0
    # the centroid, read as GoalChecker.goal_object reads a blob's
    ox, oy = planner.map_geometry.cell_to_world(cr_f, cc_f)
    return GoalTarget(
        vp,
        max(mu_bvm, mu_det),
        planner.goal_costs(traversable, vp, dict(positions_xy), window),
        (float(ox), float(oy)),
        held,
    )
