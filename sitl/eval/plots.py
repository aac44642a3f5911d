"""PNG plots of an evaluation: SR and SPL per configuration, coverage over time, one episode's map.

Uses matplotlib's non-interactive Agg backend; every function writes one file and returns its path.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from companion.core.grid import GridGeometry  # noqa: E402
from sitl.eval.report import coverage_curve  # noqa: E402

__all__ = ["map_image", "plot_coverage", "plot_sr_spl", "plot_trajectories"]

logger = logging.getLogger(__name__)


def plot_sr_spl(results: dict[str, Any], out_dir: Path) -> Path:
    """``sr_spl.png``: SR with Wilson 95 % intervals and SPL with bootstrap 95 % intervals per configuration."""
    names = list(results["configs"])
    cfgs = [results["configs"][n] for n in names]
    x = np.arange(len(names))
    fig, axes = plt.subplots(1, 2, figsize=(min(12.0, max(6.0, 1.5 * len(names))), 3.8))
    for ax, key, ci, title in (
        (axes[0], "sr", "sr_ci95", "success rate"),
        (axes[1], "spl", "spl_ci95", "SPL"),
    ):
        val = np.array([c[key] for c in cfgs])
        lo = np.array([c[ci][0] for c in cfgs])
        hi = np.array([c[ci][1] for c in cfgs])
        ax.bar(x, val, color="#4c72b0")
        ax.errorbar(
            x, val, yerr=[np.maximum(val - lo, 0), np.maximum(hi - val, 0)], fmt="none", ecolor="k", capsize=3
        )
        ax.set_xticks(x, names, rotation=35, ha="right", fontsize=8)
        ax.set_ylim(0, 1)
        ax.set_title(f"{title} (95 % CI)")
    fig.tight_layout()
    path = Path(out_dir) / "sr_spl.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_coverage(records: list[dict[str, Any]], names: list[str], out_dir: Path) -> Path:
    """``coverage.png``: mean fraction of the true free space explored by the team vs tick."""
    fig, ax = plt.subplots(figsize=(6.0, 3.6))
    max_tick = max((int(r.get("ticks", 0)) for r in records), default=1)
    ticks = np.linspace(0, max(max_tick, 1), 100)
    for n in names:
        recs = [r for r in records if r["config"] == n and r.get("coverage")]
        if recs:
            ax.plot(ticks, coverage_curve(recs, ticks), label=n)
    ax.set_xlabel("tick (0.25 s)")
    ax.set_ylabel("explored fraction of free space")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    ax.set_title("team coverage over the episode")
    fig.tight_layout()
    path = Path(out_dir) / "coverage.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def map_image(fused_map: np.ndarray, geometry: GridGeometry | None = None) -> np.ndarray:
    """RGB (W, W, 3) picture of a uint8 (C, W, W) map, north up (row 0 = north edge).

    Drawn by the companion's ``companion.core.render.to_image`` (obstacles, explored, semantic slots).
    """
    from companion.config import MapConfig
    from companion.core.render import to_image
    from companion.core.semantic_map import SemanticMap

    c, w, _ = fused_map.shape
    geo = geometry or GridGeometry(w, 0.05, 0.0, 0.0)
    smap = SemanticMap(MapConfig(size_m=w * geo.cell_m, cell_m=geo.cell_m, n_semantic=max(1, c - 2)), geo)
    if smap.data.shape != fused_map.shape:
        raise ValueError(f"map_image: map is {fused_map.shape}, expected {smap.data.shape}")
    smap.data[...] = fused_map
    return to_image(smap)


def plot_trajectories(
    fused_map: np.ndarray | None,
    trajectories: list[np.ndarray],
    geometry: GridGeometry | None,
    out_path: Path,
    title: str = "",
) -> Path:
    """One episode's drone trajectories (world metres) drawn on the team's fused map."""
    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    if fused_map is not None and geometry is not None:
        g = geometry
        extent = (g.min_x_m, g.min_x_m + g.size_m, g.min_y_m, g.min_y_m + g.size_m)
        ax.imshow(map_image(fused_map, g), origin="upper", extent=extent, interpolation="nearest")
    for i, traj in enumerate(trajectories):
        t = np.asarray(traj)
        if t.size:
            ax.plot(t[:, 0], t[:, 1], lw=1.2, label=f"drone {i + 1}")
            ax.plot(t[0, 0], t[0, 1], "o", ms=5, color=ax.lines[-1].get_color())
            ax.plot(t[-1, 0], t[-1, 1], "x", ms=7, color=ax.lines[-1].get_color())
    pts = [np.asarray(t) for t in trajectories if np.asarray(t).size]
    if pts:
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0) - 4.0, allp.max(axis=0) + 4.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(title or "trajectories on the fused map (o start, x end)")
    fig.tight_layout()
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return Path(out_path)


def plot_episode_file(npz_path: Path, out_path: Path) -> Path:
    """Draw ``plot_trajectories`` from an episode file written by the executor."""
    with np.load(npz_path) as z:
        trajs = [
            z[k] for k in sorted((k for k in z.files if k.startswith("traj_")), key=lambda s: int(s[5:]))
        ]
        fused = z["fused_map"] if "fused_map" in z.files else None
        geo = None
        if "geometry" in z.files:
            w, cell, ox, oy = z["geometry"]
            geo = GridGeometry(int(w), float(cell), float(ox), float(oy))
    return plot_trajectories(fused, trajs, geo, out_path, title=f"{Path(npz_path).stem} (o start, x end)")
