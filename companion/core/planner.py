"""Geodesic planning with the fast marching method (scikit-fmm) on a coarse grid.

The planning grid is the map grid coarsened by ``k = plan_cell_m / map cell_m`` (10 cm from 5 cm):
a coarse cell is an obstacle when any of its map cells is (max-pooling). Obstacles are inflated
by the airframe radius plus a margin (OpenCV dilate with a disc); unknown cells are free when
``unknown_is_free`` (optimistic planning; only within ``unknown_reach_m`` of an explored cell, so
the march does not flood deep unknown space), otherwise blocked. A cost field is the geodesic
distance in metres from one start position to every coarse cell (``inf`` where unreachable);
one field per drone gives its cost to every frontier. Paths are read back by 8-neighbour steepest
descent on the field. To keep a replan fast the field can be computed in a window (the explored
bounding box plus a margin) and within an optional narrow band.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence

import cv2
import numpy as np
import skfmm
from numpy.typing import NDArray

from companion.config import PlannerConfig
from companion.core.frontiers import Frontier, disc_offsets
from companion.core.grid import GridGeometry

__all__ = ["Planner", "Window"]

logger = logging.getLogger(__name__)

Window = tuple[int, int, int, int]
"""(r0, r1, c0, c1) half-open row/column range of the coarse grid."""

_NEIGHBOURS = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


class Planner:
    """FMM planner on the coarse grid derived from the map grid ``geometry`` (5 cm cells)."""

    def __init__(self, cfg: PlannerConfig, geometry: GridGeometry) -> None:
        factor = int(round(cfg.plan_cell_m / geometry.cell_m))
        if factor < 1 or abs(factor * geometry.cell_m - cfg.plan_cell_m) > 1e-6:
            raise ValueError(
                f"plan_cell_m {cfg.plan_cell_m} must be a whole multiple of the map cell {geometry.cell_m}"
            )
        self.cfg = cfg
        self.map_geometry = geometry
        self.factor = factor
        self.geometry = geometry.coarsen(factor)
        self.inflate_cells = (cfg.airframe_radius_m + cfg.inflate_margin_m) / cfg.plan_cell_m
        r = int(math.floor(self.inflate_cells))
        kernel = np.zeros((2 * r + 1, 2 * r + 1), dtype=np.uint8)
        offs = disc_offsets(self.inflate_cells)
        kernel[offs[:, 0] + r, offs[:, 1] + r] = 1
        self._kernel = kernel
        self._reach_kernel: NDArray[np.uint8] | None = None
        if cfg.unknown_reach_m is not None:
            reach = cfg.unknown_reach_m / cfg.plan_cell_m
            rr = int(math.floor(reach))
            rk = np.zeros((2 * rr + 1, 2 * rr + 1), dtype=np.uint8)
            roffs = disc_offsets(reach)
            rk[roffs[:, 0] + rr, roffs[:, 1] + rr] = 1
            self._reach_kernel = rk

    # ------------------------------------------------------------------ grids
    def _pool(self, fine: NDArray[np.bool_]) -> NDArray[np.bool_]:
        fine = np.asarray(fine, dtype=bool)
        w = self.map_geometry.width_cells
        if fine.shape != (w, w):
            raise ValueError(f"map array must be ({w}, {w}), got {fine.shape}")
        k = self.factor
        wc = self.geometry.width_cells
        out = np.zeros((wc, wc), dtype=bool)
        for i in range(k):  # k*k strided ORs: much faster than reshape(...).any() for small k
            for j in range(k):
                out |= fine[i : wc * k : k, j : wc * k : k]
        return out

    def coarse_obstacle(self, obstacle: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Bool (Wc, Wc): coarse cells containing any obstacle map cell (not inflated)."""
        return self._pool(obstacle)

    def traversable(self, obstacle: NDArray[np.bool_], explored: NDArray[np.bool_]) -> NDArray[np.bool_]:
        """Bool (Wc, Wc) coarse grid: True where the airframe centre may go.

        ``obstacle`` and ``explored`` are the bool (W, W) map channels.
        """
        blocked = self._pool(obstacle).astype(np.uint8)
        blocked = cv2.dilate(blocked, self._kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(
            bool
        )
        known = self._pool(explored)
        if not self.cfg.unknown_is_free:
            blocked |= ~known
        elif self._reach_kernel is not None:
            near = cv2.dilate(
                known.astype(np.uint8), self._reach_kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0
            )
            blocked |= near == 0
        return ~blocked

    def window(self, explored: NDArray[np.bool_], points_xy: Iterable[tuple[float, float]] = ()) -> Window:
        """Coarse window covering the explored cells and ``points_xy`` plus ``window_margin_m``.

        Frontiers lie on explored cells, so their costs are exact as long as the best path does
        not leave the window through unknown space.
        """
        pooled = self._pool(explored)
        rows = np.nonzero(pooled.any(axis=1))[0]
        cols = np.nonzero(pooled.any(axis=0))[0]
        wc = self.geometry.width_cells
        rs: list[int] = [int(rows[0]), int(rows[-1])] if rows.size else []
        cs: list[int] = [int(cols[0]), int(cols[-1])] if cols.size else []
        for x, y in points_xy:
            r, c = self.geometry.world_to_cell(x, y)
            rs.append(int(np.clip(r, 0, wc - 1)))
            cs.append(int(np.clip(c, 0, wc - 1)))
        if not rs:
            return (0, wc, 0, wc)
        m = int(math.ceil(self.cfg.window_margin_m / self.cfg.plan_cell_m))
        return (max(0, min(rs) - m), min(wc, max(rs) + m + 1), max(0, min(cs) - m), min(wc, max(cs) + m + 1))

    # ------------------------------------------------------------ cost fields
    def _start_cell(self, xy: tuple[float, float]) -> tuple[int, int]:
        r, c = self.geometry.world_to_cell(xy[0], xy[1])
        if not bool(self.geometry.in_bounds(r, c)):
            raise ValueError(f"position ({xy[0]:.2f}, {xy[1]:.2f}) m is outside the planning grid")
        return int(r), int(c)

    def _free_start(self, trav: NDArray[np.bool_], rc: tuple[int, int]) -> None:
        """Open a 4-connected corridor from a blocked start to the nearest traversable cell nearby:
        within the inflation radius + 2 cells, else within ``start_escape_m`` (a drone that mapped
        obstacles all round itself, e.g. hovering over a counter among cupboards, is physically in
        free space and must be able to fly out)."""
        h, w = trav.shape
        rr = cc = np.zeros(0, dtype=np.int64)
        r0 = c0 = 0
        for reach in self._reaches(2):
            r0, r1 = max(0, rc[0] - reach), min(h, rc[0] + reach + 1)
            c0, c1 = max(0, rc[1] - reach), min(w, rc[1] + reach + 1)
            rr, cc = np.nonzero(trav[r0:r1, c0:c1])
            if rr.size:
                break
        if rr.size:
            d2 = (rr + r0 - rc[0]) ** 2 + (cc + c0 - rc[1]) ** 2
            i = int(np.argmin(d2))
            canvas = trav.view(np.uint8)
            cv2.line(canvas, (rc[1], rc[0]), (int(cc[i]) + c0, int(rr[i]) + r0), 1, 1, lineType=4)
        trav[rc] = True

    def _reaches(self, extra_cells: int) -> list[int]:
        """Search radii (coarse cells) round a drone for a free or reachable cell: the inflation radius
        + ``extra_cells``, then ``start_escape_m`` if that is farther (a drone boxed in by the map)."""
        near = int(math.ceil(self.inflate_cells)) + extra_cells
        far = int(math.ceil(self.cfg.start_escape_m / self.cfg.plan_cell_m))
        return [near, far] if far > near else [near]

    def cost_field(
        self,
        traversable: NDArray[np.bool_],
        start_xy: tuple[float, float],
        window: Window | None = None,
        max_range_m: float | None = None,
    ) -> NDArray[np.float64]:
        """Float64 (Wc, Wc): geodesic distance in metres from ``start_xy``; ``inf`` where unreachable.

        A start inside the inflated obstacles is connected to the nearest free cell. With
        ``window`` only that part of the grid is computed (the rest is ``inf``); with
        ``max_range_m`` (a narrow band) cells farther than that are ``inf`` too.
        """
        wc = self.geometry.width_cells
        trav = np.asarray(traversable, dtype=bool)
        if trav.shape != (wc, wc):
            raise ValueError(f"traversable must be ({wc}, {wc}), got {trav.shape}")
        sr, sc = self._start_cell(start_xy)
        r0, r1, c0, c1 = window if window is not None else (0, wc, 0, wc)
        r0, r1 = min(r0, sr), max(r1, sr + 1)
        c0, c1 = min(c0, sc), max(c1, sc + 1)
        if max_range_m is not None:  # geodesic >= straight line: nothing beyond this box is in the band
            k = int(math.ceil(max_range_m / self.cfg.plan_cell_m)) + 1
            r0, r1 = max(r0, sr - k), min(r1, sr + k + 1)
            c0, c1 = max(c0, sc - k), min(c1, sc + k + 1)
        sub = trav[r0:r1, c0:c1].copy()
        s = (sr - r0, sc - c0)
        if not sub[s]:
            self._free_start(sub, s)
        phi = np.ones(sub.shape, dtype=np.float64)
        phi[s] = 0.0
        field = np.full((wc, wc), np.inf, dtype=np.float64)
        kwargs: dict[str, float] = {}
        if max_range_m is not None:
            kwargs["narrow"] = float(max_range_m)
        try:
            dist = skfmm.distance(
                np.ma.MaskedArray(phi, ~sub), dx=self.cfg.plan_cell_m, order=self.cfg.fmm_order, **kwargs
            )
        except ValueError:  # isolated start: nothing to march into
            field[sr, sc] = 0.0
            return field
        vals = np.ma.filled(np.abs(dist).astype(np.float64), np.inf)
        if max_range_m is not None:
            vals[vals > max_range_m] = np.inf
        field[r0:r1, c0:c1] = vals
        field[sr, sc] = 0.0
        return field

    # ----------------------------------------------------------------- lookups
    def costs_at(self, field: NDArray[np.float64], xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Float64 (N,): field values at world points ``xy`` (N, 2); ``inf`` off the grid."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        r, c = self.geometry.world_to_cell(xy[:, 0], xy[:, 1])
        ok = self.geometry.in_bounds(r, c)
        out = np.full(xy.shape[0], np.inf)
        out[ok] = field[r[ok], c[ok]]
        return out

    def cost_at(self, field: NDArray[np.float64], xy: tuple[float, float]) -> float:
        """Geodesic cost in metres at a world point (``inf`` if unreachable or off the grid)."""
        return float(self.costs_at(field, np.array([xy]))[0])

    def map_cells_to_xy(self, rc: NDArray[np.int64]) -> NDArray[np.float64]:
        """World xy (N, 2) of map (5 cm) cells (N, 2)."""
        rc = np.asarray(rc).reshape(-1, 2)
        x, y = self.map_geometry.cell_to_world(rc[:, 0], rc[:, 1])
        return np.stack([x, y], axis=1)

    def frontier_goals(
        self, frontiers: Sequence[Frontier], traversable: NDArray[np.bool_]
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Goal point xy (F, 2) and its coarse cell (F, 2) per frontier: the frontier's traversable
        cell nearest its centroid (``target_rc`` when that is traversable, so a curved frontier's
        goal is never inside a wall); a frontier with no traversable cell keeps ``target_rc`` and
        gets cell (-1, -1). Independent of any cost field."""
        xy_out = np.zeros((len(frontiers), 2))
        rc_out = np.full((len(frontiers), 2), -1, dtype=np.int64)
        for i, f in enumerate(frontiers):
            txy = self.map_cells_to_xy(np.array([f.target_rc]))
            r, c = self.geometry.world_to_cell(txy[:, 0], txy[:, 1])
            xy_out[i] = txy[0]
            if traversable[int(r[0]), int(c[0])]:
                rc_out[i] = (int(r[0]), int(c[0]))
                continue
            cells_xy = self.map_cells_to_xy(f.cells_rc)
            rr, cc = self.geometry.world_to_cell(cells_xy[:, 0], cells_xy[:, 1])
            ok = traversable[rr, cc]
            if not ok.any():
                continue
            d2 = ((f.cells_rc - np.asarray(f.centroid_rc)) ** 2).sum(axis=1)
            d2[~ok] = np.inf
            k = int(np.argmin(d2))
            xy_out[i] = cells_xy[k]
            rc_out[i] = (int(rr[k]), int(cc[k]))
        return xy_out, rc_out

    @staticmethod
    def costs_at_cells(field: NDArray[np.float64], rc: NDArray[np.int64]) -> NDArray[np.float64]:
        """Field values (N,) at coarse cells (N, 2); ``inf`` for cell (-1, -1)."""
        rc = np.asarray(rc, dtype=np.int64).reshape(-1, 2)
        out = np.full(rc.shape[0], np.inf)
        ok = rc[:, 0] >= 0
        out[ok] = field[rc[ok, 0], rc[ok, 1]]
        return out

    def frontier_targets(
        self, field: NDArray[np.float64], frontiers: Sequence[Frontier], traversable: NDArray[np.bool_]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Goal points xy (F, 2) (see :meth:`frontier_goals`) and their geodesic costs (F,) m in
        ``field`` (``inf`` if unreachable or outside a narrow band). The goals do not depend on the
        field, so a narrow band and a full field agree wherever the band reaches."""
        xy, rc = self.frontier_goals(frontiers, traversable)
        return xy, self.costs_at_cells(field, rc)

    def goal_costs(
        self,
        traversable: NDArray[np.bool_],
        goal_xy: tuple[float, float],
        positions_xy: dict[int, tuple[float, float]],
        window: Window | None = None,
    ) -> dict[int, float]:
        """Geodesic cost (m) from each drone position to ``goal_xy``, by drone id, from one field
        seeded at the goal (geodesic distance is symmetric). A drone whose own cell is not traversable
        (hovering inside the inflated obstacles, which are wider than the airframe) is costed from the
        nearest reachable cell within the inflation radius plus one cell, adding that distance;
        ``inf`` for a drone with none."""
        field = self.cost_field(traversable, goal_xy, window)
        ids = sorted(positions_xy)
        if not ids:
            return {}
        xy = np.array([positions_xy[i] for i in ids], dtype=np.float64)
        costs = self.costs_at(field, xy)
        for k in np.flatnonzero(~np.isfinite(costs)):
            costs[k] = self._nearest_reachable_cost(field, (float(xy[k, 0]), float(xy[k, 1])))
        return {i: float(c) for i, c in zip(ids, costs, strict=True)}

    def _nearest_reachable_cost(self, field: NDArray[np.float64], xy: tuple[float, float]) -> float:
        """min over finite field cells within the inflation radius + 1 cell of xy (none there: within
        ``start_escape_m``, as :meth:`_free_start` connects a blocked drone): cost + distance (m)."""
        r, c = self.geometry.world_to_cell(xy[0], xy[1])
        w = self.geometry.width_cells
        for reach in self._reaches(1):
            r0, r1 = max(0, int(r) - reach), min(w, int(r) + reach + 1)
            c0, c1 = max(0, int(c) - reach), min(w, int(c) + reach + 1)
            if r0 >= r1 or c0 >= c1:
                return math.inf
            sub = field[r0:r1, c0:c1]
            rr, cc = np.mgrid[r0:r1, c0:c1]
            d_m = np.hypot(rr - int(r), cc - int(c)) * self.geometry.cell_m
            total = np.where(np.isfinite(sub) & (d_m <= reach * self.geometry.cell_m), sub + d_m, np.inf)
            best = float(total.min())
            if math.isfinite(best):
                return best
        return math.inf

    # ------------------------------------------------------------------ paths
    def path(self, field: NDArray[np.float64], goal_xy: tuple[float, float]) -> NDArray[np.float64]:
        """World xy (N, 2) from the field's start to ``goal_xy``; (0, 2) when the goal is unreachable.

        8-neighbour steepest descent from the goal cell; a diagonal step needs both orthogonal
        neighbours reachable (no corner cutting). The last point is ``goal_xy`` itself.
        """
        wc = self.geometry.width_cells
        r, c = self.geometry.world_to_cell(goal_xy[0], goal_xy[1])
        if not bool(self.geometry.in_bounds(r, c)) or not np.isfinite(field[r, c]):
            return np.zeros((0, 2))
        cells = [(int(r), int(c))]
        cur = (int(r), int(c))
        for _ in range(4 * wc * wc):
            v = field[cur]
            if v <= 0.0:
                break
            best, best_v = None, v
            for dr, dc in _NEIGHBOURS:
                nr, nc = cur[0] + dr, cur[1] + dc
                if not (0 <= nr < wc and 0 <= nc < wc):
                    continue
                if (
                    dr
                    and dc
                    and not (
                        np.isfinite(field[cur[0] + dr, cur[1]]) and np.isfinite(field[cur[0], cur[1] + dc])
                    )
                ):
                    continue
                nv = field[nr, nc]
                if nv < best_v:
                    best, best_v = (nr, nc), nv
            if best is None:
                break
            cur = best
            cells.append(cur)
        cells.reverse()
        arr = np.asarray(cells)
        x, y = self.geometry.cell_to_world(arr[:, 0], arr[:, 1])
        pts = np.stack([x, y], axis=1)
        return np.vstack([pts, np.asarray([goal_xy], dtype=np.float64)])

    def waypoint(
        self, field: NDArray[np.float64], start_xy: tuple[float, float], goal_xy: tuple[float, float]
    ) -> tuple[float, float] | None:
        """The point ``waypoint_lookahead_m`` along the path from ``start_xy`` (the goal if nearer); None if unreachable."""
        pts = self.path(field, goal_xy)
        if pts.shape[0] == 0:
            return None
        pts = np.vstack([np.asarray([start_xy], dtype=np.float64), pts])
        seg = np.hypot(np.diff(pts[:, 0]), np.diff(pts[:, 1]))
        acc = np.concatenate([[0.0], np.cumsum(seg)])
        look = self.cfg.waypoint_lookahead_m
        if acc[-1] <= look:
            return (float(goal_xy[0]), float(goal_xy[1]))
        i = int(np.searchsorted(acc, look, side="right")) - 1
        t = (look - acc[i]) / max(seg[i], 1e-12)
        p = pts[i] + t * (pts[i + 1] - pts[i])
        return (float(p[0]), float(p[1]))

    def viewpoint(
        self,
        field: NDArray[np.float64],
        object_rc: NDArray[np.int64],
        sight_blocked: NDArray[np.bool_] | None = None,
        here_xy: tuple[float, float] | None = None,
    ) -> tuple[float, float] | None:
        """Goal point for an object: a reachable coarse cell within ``viewpoint_radius_m`` of it, less the
        STOP radius (``stop_cells``) and half a planning cell, so that a STOP near it is within the radius.

        A drone at ``here_xy`` that already sees the object from close enough (:meth:`holds_view`)
        keeps where it is: that point is returned exactly, so it checks and STOPs without moving.

        ``object_rc`` are the object's map (5 cm) cells; cells holding any of them are never chosen.
        The cell nearest to ``viewpoint_standoff_m`` from the object is taken (in 1-cell distance
        bands; within a band the lowest geodesic cost), so the drone can stop there without the
        object itself blocking its centre sector (d_safe in exploit mode); with a standoff of 0 it
        is simply the reachable cell nearest the object. With ``sight_blocked`` (bool (Wc, Wc) coarse
        cells holding a mapped obstacle, not inflated: :meth:`coarse_obstacle`) and
        ``viewpoint_line_of_sight`` on, cells whose straight line to the object's nearest cell crosses
        no blocked cell other than the object's own are preferred: a cell
        behind a wall beside the object is near but cannot see it. None when no reachable cell is near
        enough.
        """
        obj = np.asarray(object_rc, dtype=np.int64).reshape(-1, 2)
        if obj.shape[0] == 0:
            return None
        if here_xy is not None and self.holds_view(field, obj, here_xy, sight_blocked):
            return (float(here_xy[0]), float(here_xy[1]))
        oxy = self.map_cells_to_xy(obj)
        orr, occ = self.geometry.world_to_cell(oxy[:, 0], oxy[:, 1])
        ok = self.geometry.in_bounds(orr, occ)
        if not ok.any():
            return None
        orr, occ = orr[ok], occ[ok]
        wc = self.geometry.width_cells
        m = int(math.ceil(self.cfg.viewpoint_radius_m / self.cfg.plan_cell_m)) + 1
        r0, r1 = max(0, int(orr.min()) - m), min(wc, int(orr.max()) + m + 1)
        c0, c1 = max(0, int(occ.min()) - m), min(wc, int(occ.max()) + m + 1)
        objmask = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        objmask[orr - r0, occ - c0] = 1
        dist_m = cv2.distanceTransform(1 - objmask, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * self.cfg.plan_cell_m
        sub = field[r0:r1, c0:c1]
        # a STOP anywhere within the STOP radius of the viewpoint stays within the viewpoint radius of
        # the object (less half a planning cell for the distance transform's grid)
        stop_m = self.cfg.stop_cells * self.map_geometry.cell_m
        reach_m = self.cfg.viewpoint_radius_m - stop_m - 0.5 * self.cfg.plan_cell_m
        cand = np.isfinite(sub) & (objmask == 0) & (dist_m <= reach_m)
        if not cand.any():
            return None
        rr, cc = np.nonzero(cand)
        if sight_blocked is not None and self.cfg.viewpoint_line_of_sight:
            blocked = np.asarray(sight_blocked, dtype=bool)[r0:r1, c0:c1] & (objmask == 0)
            if blocked.any():
                sees = _line_of_sight(
                    blocked, rr, cc, np.unique(np.column_stack([orr - r0, occ - c0]), axis=0)
                )
                if sees.any():
                    rr, cc = rr[sees], cc[sees]
        band = np.round(np.abs(dist_m[rr, cc] - self.cfg.viewpoint_standoff_m) / self.cfg.plan_cell_m)
        key = np.lexsort((sub[rr, cc], band))
        i = int(key[0])
        x, y = self.geometry.cell_to_world(rr[i] + r0, cc[i] + c0)
        return (float(x), float(y))

    def holds_view(
        self,
        field: NDArray[np.float64],
        object_rc: NDArray[np.int64],
        here_xy: tuple[float, float],
        sight_blocked: NDArray[np.bool_] | None = None,
    ) -> bool:
        """Whether a drone at ``here_xy`` may take where it is as the goal point for the object on the
        map (5 cm) cells ``object_rc``: ``hold_view_m`` > 0; the nearest object cell between
        ``viewpoint_standoff_m`` (less half a planning cell: nearer, the check cannot see it whole)
        and ``hold_view_m`` away; its own coarse cell reachable on ``field`` and holding no object
        cell; and, with ``sight_blocked`` given and ``viewpoint_line_of_sight`` on, the straight line
        to the object's nearest cell free of mapped obstacles (other than the object's own cells)."""
        hold_m = self.cfg.hold_view_m
        obj = np.asarray(object_rc, dtype=np.int64).reshape(-1, 2)
        if hold_m <= 0.0 or obj.shape[0] == 0:
            return False
        oxy = self.map_cells_to_xy(obj)
        d_m = float(np.hypot(oxy[:, 0] - here_xy[0], oxy[:, 1] - here_xy[1]).min())
        if not (self.cfg.viewpoint_standoff_m - 0.5 * self.cfg.plan_cell_m <= d_m <= hold_m):
            return False
        if not math.isfinite(self.cost_at(field, here_xy)):
            return False
        hr, hc = (int(v) for v in self.geometry.world_to_cell(here_xy[0], here_xy[1]))
        orr, occ = self.geometry.world_to_cell(oxy[:, 0], oxy[:, 1])
        ok = self.geometry.in_bounds(orr, occ)
        if not ok.any():
            return False
        ocells = np.unique(np.column_stack([orr[ok], occ[ok]]).astype(np.int64), axis=0)
        if bool(((ocells[:, 0] == hr) & (ocells[:, 1] == hc)).any()):
            return False
        if sight_blocked is None or not self.cfg.viewpoint_line_of_sight:
            return True
        r0 = max(0, min(hr, int(ocells[:, 0].min())) - 1)
        c0 = max(0, min(hc, int(ocells[:, 1].min())) - 1)
        r1 = min(self.geometry.width_cells, max(hr, int(ocells[:, 0].max())) + 2)
        c1 = min(self.geometry.width_cells, max(hc, int(ocells[:, 1].max())) + 2)
        blocked = np.asarray(sight_blocked, dtype=bool)[r0:r1, c0:c1].copy()
        blocked[ocells[:, 0] - r0, ocells[:, 1] - c0] = False
        if not blocked.any():
            return True
        sees = _line_of_sight(blocked, np.array([hr - r0]), np.array([hc - c0]), ocells - np.array([r0, c0]))
        return bool(sees[0])

    def at_goal(self, xy: tuple[float, float], goal_xy: tuple[float, float]) -> bool:
        """True when ``xy`` is within ``stop_cells`` map cells of ``goal_xy`` (the STOP rule)."""
        d = math.hypot(xy[0] - goal_xy[0], xy[1] - goal_xy[1])
        return d <= self.cfg.stop_cells * self.map_geometry.cell_m + 1e-9


def _line_of_sight(
    blocked: NDArray[np.bool_], rr: NDArray[np.int64], cc: NDArray[np.int64], obj: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """For each cell (``rr[i]``, ``cc[i]``) of the bool grid ``blocked``: whether the straight line to
    the nearest of the cells ``obj`` (M, 2) crosses no blocked cell, sampled every half cell and
    leaving out the last 0.75 cell (the object's own cell, as rounded)."""
    d2 = (rr[:, None] - obj[None, :, 0]) ** 2 + (cc[:, None] - obj[None, :, 1]) ** 2
    j = np.argmin(d2, axis=1)
    tr, tc = obj[j, 0].astype(np.float64), obj[j, 1].astype(np.float64)
    length = np.sqrt(d2[np.arange(rr.shape[0]), j].astype(np.float64))
    n = int(math.ceil(2.0 * float(length.max(initial=0.0)))) + 1
    t = np.linspace(0.0, 1.0, max(n, 2))
    sr = np.rint(rr[:, None] + t[None, :] * (tr - rr)[:, None]).astype(np.int64)
    sc = np.rint(cc[:, None] + t[None, :] * (tc - cc)[:, None]).astype(np.int64)
    upto = t[None, :] * length[:, None] <= length[:, None] - 0.75
    return ~np.any(blocked[sr, sc] & upto, axis=1)
