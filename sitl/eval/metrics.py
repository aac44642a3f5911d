"""Evaluation metrics: success, SPL, Wilson intervals, paired differences, path lengths, geodesics.

Definitions (docs/evaluation.md): a subtask succeeds when the drone that commands STOP is within
``success_radius_m`` of a viewpoint of any instance of the goal category. SPL follows Anderson et al.
(2018): ``S * l* / max(l, l*)`` with ``l*`` the ground-truth geodesic distance (metres) and ``l`` the
horizontal path length (metres) of the drone that stopped. All functions here are pure.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
import skfmm
from numpy.typing import NDArray

__all__ = [
    "geodesic_field_m",
    "mcnemar_exact_p",
    "paired_bootstrap_diff",
    "path_length_m",
    "spl_term",
    "wilson_interval",
]

logger = logging.getLogger(__name__)

Z_95 = 1.959963984540054


def wilson_interval(successes: int, n: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion; (0, 1) when ``n == 0``.

    ``successes`` and ``n`` are counts, ``z`` the normal quantile (1.96 for 95 %).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"wilson_interval: need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    z2 = z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def spl_term(success: bool, shortest_m: float, path_m: float) -> float:
    """One subtask's SPL term ``S * l* / max(l, l*)`` (dimensionless, in [0, 1]).

    ``shortest_m`` is the ground-truth geodesic distance l*, ``path_m`` the path length l actually flown.
    A failure scores 0. If l* is 0 (started on a viewpoint) a success scores 1.
    """
    if not success:
        return 0.0
    if not (math.isfinite(shortest_m) and shortest_m >= 0.0):
        raise ValueError(f"spl_term: shortest path must be finite and >= 0, got {shortest_m}")
    if path_m < 0.0 or not math.isfinite(path_m):
        raise ValueError(f"spl_term: path length must be finite and >= 0, got {path_m}")
    longest = max(path_m, shortest_m)
    if longest <= 0.0:
        return 1.0
    return float(shortest_m / longest)


def path_length_m(xy_m: NDArray[np.float64] | Sequence[Sequence[float]]) -> float:
    """Horizontal length of a polyline of (x, y) points in metres (rows = samples)."""
    pts = np.asarray(xy_m, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"path_length_m: expected an (N, 2) array, got shape {pts.shape}")
    if len(pts) < 2:
        return 0.0
    seg = np.diff(pts[:, :2], axis=0)
    return float(np.sum(np.hypot(seg[:, 0], seg[:, 1])))


def geodesic_field_m(
    free: NDArray[np.bool_], targets: NDArray[np.bool_], cell_m: float
) -> NDArray[np.float64]:
    """Geodesic distance (m) from every free cell to the nearest target cell, by fast marching.

    ``free`` and ``targets`` are boolean (H, W) grids of ``cell_m`` metre cells; targets outside
    ``free`` are ignored. Target cells are 0, cells not connected to a target (or not free) are
    ``inf``. The distance is to the target region's boundary (half a cell closer than centre to
    centre), the usual level-set convention.
    """
    free = np.asarray(free, dtype=bool)
    tgt = np.asarray(targets, dtype=bool) & free
    out = np.full(free.shape, np.inf, dtype=np.float64)
    if not tgt.any():
        return out
    out[tgt] = 0.0
    if tgt.all() or not (free & ~tgt).any():
        return out
    phi = np.ma.MaskedArray(np.where(tgt, -1.0, 1.0), mask=~free)
    dist = skfmm.distance(phi, dx=float(cell_m))
    vals = np.ma.filled(dist.astype(np.float64), np.inf)
    reach = free & ~tgt & np.isfinite(vals) & ~np.ma.getmaskarray(dist)
    out[reach] = np.maximum(vals[reach], 0.0)
    # cells the march never reached keep skfmm's fill value; treat very large values as unreachable
    out[free & ~tgt & (out > 1e9)] = np.inf
    return out


def paired_bootstrap_diff(
    a: Sequence[float] | NDArray[np.float64],
    b: Sequence[float] | NDArray[np.float64],
    rng: np.random.Generator,
    n_boot: int = 2000,
    alpha: float = 0.05,
) -> tuple[float, float, float]:
    """Mean of ``a - b`` over paired samples and its percentile bootstrap (1 - alpha) interval.

    ``a[k]`` and ``b[k]`` are outcomes of the same subtask under two configurations.
    Returns (diff, lo, hi); (0, 0, 0) for empty input.
    """
    x = np.asarray(a, dtype=np.float64)
    y = np.asarray(b, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(
            f"paired_bootstrap_diff: need two equal-length 1-D arrays, got {x.shape} and {y.shape}"
        )
    if x.size == 0:
        return (0.0, 0.0, 0.0)
    d = x - y
    diff = float(d.mean())
    idx = rng.integers(0, d.size, size=(int(n_boot), d.size))
    means = d[idx].mean(axis=1)
    lo, hi = np.quantile(means, [alpha / 2.0, 1.0 - alpha / 2.0])
    return (diff, float(lo), float(hi))


def mcnemar_exact_p(a: Sequence[bool], b: Sequence[bool]) -> float:
    """Two-sided exact McNemar p-value for paired binary outcomes (binomial test on discordant pairs)."""
    x = np.asarray(a, dtype=bool)
    y = np.asarray(b, dtype=bool)
    if x.shape != y.shape:
        raise ValueError("mcnemar_exact_p: outcome arrays differ in length")
    n01 = int(np.sum(~x & y))
    n10 = int(np.sum(x & ~y))
    n = n01 + n10
    if n == 0:
        return 1.0
    k = min(n01, n10)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return float(min(1.0, 2.0 * tail))
