"""RGB rendering of a semantic map for the demo and the ground station (``to_image``).

North is up: image row 0 is the map's last row (largest y). Colours: unexplored dark grey,
explored light grey, obstacles near-black, semantic slots from a fixed palette (slot 0, the
goal, in red), an optional value-map heat overlay on explored cells, frontier cells in cyan and
agents as coloured discs with a heading line.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.core.value_map import ValueMap

if TYPE_CHECKING:
    from companion.core.semantic_map import SemanticMap

__all__ = ["AGENT_COLOURS", "SLOT_COLOURS", "to_image"]

log = logging.getLogger(__name__)

UNEXPLORED = (40, 40, 46)
EXPLORED = (205, 205, 200)
OBSTACLE = (20, 20, 20)
FRONTIER = (0, 200, 230)
SLOT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (230, 30, 40),
    (60, 160, 60),
    (70, 110, 230),
    (240, 170, 20),
    (160, 70, 200),
    (20, 170, 170),
    (200, 90, 40),
    (130, 130, 40),
    (230, 110, 180),
    (90, 60, 30),
    (40, 90, 120),
    (170, 200, 90),
    (120, 40, 80),
    (250, 220, 120),
    (100, 190, 240),
    (180, 120, 120),
)
AGENT_COLOURS: tuple[tuple[int, int, int], ...] = (
    (255, 80, 0),
    (0, 120, 255),
    (0, 180, 60),
    (200, 0, 200),
    (230, 200, 0),
    (0, 200, 200),
)


def _agent_xy_yaw(agent: Any) -> tuple[float, float, float]:
    if hasattr(agent, "x_m"):
        return float(agent.x_m), float(agent.y_m), float(getattr(agent, "yaw_rad", 0.0))
    vals = tuple(float(v) for v in agent)
    if len(vals) != 3:
        raise ValueError(f"an agent is a Pose or (x_m, y_m, yaw_rad), got {agent!r}")
    return vals


def _frontier_cells(frontier: Any) -> NDArray[np.int64]:
    cells = getattr(frontier, "cells_rc", frontier)
    return np.asarray(cells, dtype=np.int64).reshape(-1, 2)


def to_image(
    semantic_map: SemanticMap,
    value_map: ValueMap | NDArray[np.floating] | None = None,
    agents: Iterable[Any] = (),
    frontiers: Iterable[Any] = (),
    value_alpha: float = 0.45,
) -> NDArray[np.uint8]:
    """uint8 (W, W, 3) RGB picture of the map, north up.

    ``value_map``: a ValueMap or a float (W, W) grid in [0, 1] (e.g. a combined mean), drawn as a
    heat overlay with opacity ``value_alpha`` on explored cells. ``agents``: Poses or
    (x_m, y_m, yaw_rad) tuples, world metres. ``frontiers``: Frontier objects (``cells_rc``) or
    int (N, 2) cell arrays.
    """
    data = semantic_map.data
    w = data.shape[1]
    img = np.empty((w, w, 3), dtype=np.uint8)
    img[:] = UNEXPLORED
    explored = data[1] > 0
    img[explored] = EXPLORED
    if value_map is not None:
        v = np.asarray(value_map.mean if isinstance(value_map, ValueMap) else value_map, dtype=np.float32)
        if v.shape != (w, w):
            raise ValueError(f"value map is {v.shape}, map is {(w, w)}")
        heat = cv2.applyColorMap(np.clip(v * 255.0, 0, 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[..., ::-1]
        blend = (1.0 - value_alpha) * img[explored] + value_alpha * heat[explored]
        img[explored] = blend.astype(np.uint8)
    for slot in range(data.shape[0] - 2 - 1, -1, -1):
        sem = data[2 + slot] > 0
        if sem.any():
            img[sem] = SLOT_COLOURS[slot % len(SLOT_COLOURS)]
    img[data[0] > 0] = OBSTACLE
    for fr in frontiers:
        cells = _frontier_cells(fr)
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < w)
        img[cells[ok, 0], cells[ok, 1]] = FRONTIER
    img = np.ascontiguousarray(img[::-1])
    geom = semantic_map.geometry
    radius = max(2, w // 120)
    for i, agent in enumerate(agents):
        x, y, yaw = _agent_xy_yaw(agent)
        row_f, col_f = geom.world_to_cell_f(x, y)
        px, py = float(col_f) - 0.5, w - 0.5 - float(row_f)
        colour = AGENT_COLOURS[i % len(AGENT_COLOURS)]
        centre = (round(px), round(py))
        tip = (round(px + 3 * radius * math.cos(yaw)), round(py - 3 * radius * math.sin(yaw)))
        cv2.line(img, centre, tip, colour, 1, cv2.LINE_AA)
        cv2.circle(img, centre, radius, colour, -1, cv2.LINE_AA)
    return img
