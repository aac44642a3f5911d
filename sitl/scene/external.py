"""External meshes (GLB/OBJ from elsewhere) turned into labelled scenes through a category map."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from sitl.scene.model import Instance, Scene

__all__ = ["load_external"]

logger = logging.getLogger(__name__)

_GREY = np.array([160, 160, 160], dtype=np.uint8)


def _face_colours(geom: trimesh.Trimesh) -> NDArray[np.uint8]:
    n = len(geom.faces)
    vis = geom.visual
    try:
        if vis.kind == "face":
            return np.asarray(vis.face_colors, dtype=np.uint8)[:, :3]
        if vis.kind == "vertex":
            vc = np.asarray(vis.vertex_colors, dtype=np.uint8)[:, :3]
            return vc[np.asarray(geom.faces)[:, 0]]
        mat = getattr(vis, "material", None)
        if mat is not None:
            main = getattr(mat, "main_color", None)
            if main is not None:
                return np.tile(np.asarray(main, dtype=np.uint8)[:3], (n, 1))
    except (AttributeError, IndexError, ValueError):
        pass
    return np.tile(_GREY, (n, 1))


def _names(node: str, geom_name: str, geom: trimesh.Trimesh) -> list[str]:
    out = [node, geom_name]
    mat = getattr(geom.visual, "material", None)
    if mat is not None and getattr(mat, "name", None):
        out.append(str(mat.name))
    return [n.lower() for n in out if n]


def _match(names: list[str], category_map: dict[str, str]) -> str | None:
    # longest fragment first so "bookshelf" wins over "shelf"
    for frag in sorted(category_map, key=lambda k: (-len(k), k)):
        if any(frag.lower() in n for n in names):
            return category_map[frag]
    return None


def load_external(p: Path, category_map: dict[str, str]) -> Scene:
    """Load ``p`` with trimesh; nodes whose names match ``category_map`` become instances."""
    from sitl.scene.io import SceneError

    try:
        loaded = trimesh.load(str(p), force="scene", process=False)
    except Exception as err:  # trimesh raises many kinds on a damaged file
        raise SceneError(
            f"{p}: cannot parse mesh: {err.__class__.__name__}: {str(err).splitlines()[0] if str(err) else ''}"
        ) from None
    parts: list[tuple[str | None, NDArray[np.float64], NDArray[np.int64], NDArray[np.uint8], str]] = []
    for node in loaded.graph.nodes_geometry:
        tf, geom_name = loaded.graph[node]
        geom = loaded.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        v = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), tf)
        names = _names(str(node), str(geom_name), geom)
        parts.append(
            (
                _match(names, category_map),
                v,
                np.asarray(geom.faces, dtype=np.int64),
                _face_colours(geom),
                str(node),
            )
        )
    if not parts:
        raise SceneError(f"{p}: no triangles in the file")
    if not any(cat is not None for cat, *_ in parts):
        raise SceneError(
            f"{p}: unlabelled: no node or material name matches a category (give a category map)"
        )
    # structure first, then instances; y-up -> ENU z-up
    parts.sort(key=lambda t: t[0] is not None)
    verts, faces, finst, fcol, instances = [], [], [], [], []
    n_v = n_f = 0
    next_id = 1
    for cat, v, f, col, node in parts:
        enu = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
        iid = 0
        if cat is not None:
            iid = next_id
            next_id += 1
        verts.append(enu)
        faces.append(f + n_v)
        finst.append(np.full(len(f), iid, dtype=np.int32))
        fcol.append(col)
        if iid:
            lo, hi = enu.min(axis=0), enu.max(axis=0)
            rgb = tuple(int(x) for x in np.median(col, axis=0))
            instances.append(
                Instance(
                    iid,
                    cat,
                    f"{cat} ({node})",
                    rgb,
                    "unknown",
                    tuple(lo.tolist()),
                    tuple(hi.tolist()),
                    n_f,
                    len(f),
                    "",
                )  # type: ignore[arg-type]
            )
        n_v += len(v)
        n_f += len(f)
    allv = np.concatenate(verts)
    z0 = float(allv[:, 2].min())
    allv[:, 2] -= z0
    instances = [
        Instance(
            i.id,
            i.category,
            i.description,
            i.color_rgb,
            i.material,
            (i.bbox_min[0], i.bbox_min[1], i.bbox_min[2] - z0),
            (i.bbox_max[0], i.bbox_max[1], i.bbox_max[2] - z0),
            i.tri_start,
            i.tri_count,
            i.room,
        )
        for i in instances
    ]
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    cats = sorted(set(category_map.values()))
    return Scene(
        allv,
        np.concatenate(faces),
        np.concatenate(finst),
        np.concatenate(fcol),
        instances,
        [],
        (float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1]))),
        None,
        cats,
    )
