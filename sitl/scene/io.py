"""Scene files: GLB with the annotations in the glTF extras, and loading of external GLB/OBJ meshes.

``save_scene`` writes one glTF 2.0 binary with a single triangle mesh (POSITION float32, COLOR_0
uint8, uint32 indices) converted to glTF's y-up convention ((x, y, z) ENU -> (x, z, -y)); the rooms,
instances, start area, seed and categories travel as JSON in ``asset.extras.goalswarm``. Face colours
are stored as vertex colours (faces that disagree on a shared vertex get their own vertices), the
per-face instance ids follow from the instances' triangle ranges. Loading such a file gives the same
arrays back exactly.

Other GLB/OBJ files are read with trimesh (y-up assumed, moved so the floor is at z = 0); each node
whose node, mesh or material name matches a category (``category_map``: name fragment -> category,
default: the category names themselves) becomes an instance, everything else is structure (id 0).
Every problem is a :class:`SceneError` with a one-line message.
"""

from __future__ import annotations

import json
import logging
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl.config import DEFAULT_CATEGORIES
from sitl.scene.model import Instance, Room, Scene

__all__ = ["FORMAT_VERSION", "SceneError", "check_scene", "load_scene", "save_scene"]

logger = logging.getLogger(__name__)

FORMAT_VERSION = 1
_MAGIC = b"glTF"
_JSON = 0x4E4F534A
_BIN = 0x004E4942
_KEY = "goalswarm"


class SceneError(ValueError):
    """A scene file that cannot be used (missing, truncated, corrupt, unlabelled); one-line message."""


def _to_gltf(v: NDArray[np.float32]) -> NDArray[np.float32]:
    return np.ascontiguousarray(np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1), dtype=np.float32)


def _from_gltf(v: NDArray[np.float32]) -> NDArray[np.float32]:
    return np.ascontiguousarray(np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1), dtype=np.float32)


def _vertex_colours(scene: Scene) -> tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.uint8]]:
    """Vertices, faces and per-vertex colours that reproduce the face colours exactly."""
    f = scene.faces.astype(np.int64)
    vcol = np.zeros((scene.vertices.shape[0], 3), dtype=np.uint8)
    vcol[f.reshape(-1)] = np.repeat(scene.face_color, 3, axis=0)
    if (
        np.array_equal(vcol[f[:, 0]], scene.face_color)
        and np.array_equal(vcol[f[:, 1]], scene.face_color)
        and np.array_equal(vcol[f[:, 2]], scene.face_color)
    ):
        return scene.vertices, f, vcol
    verts = scene.vertices[f.reshape(-1)]
    return (
        verts,
        np.arange(verts.shape[0], dtype=np.int64).reshape(-1, 3),
        np.repeat(scene.face_color, 3, axis=0),
    )


def _annotations(scene: Scene) -> dict[str, Any]:
    return {
        "version": FORMAT_VERSION,
        "seed": scene.seed,
        "start_xy": list(scene.start_xy),
        "categories": list(scene.categories),
        "rooms": [
            {
                "name": r.name,
                "kind": r.kind,
                "min_xy": list(r.min_xy),
                "max_xy": list(r.max_xy),
                "ceiling_m": r.ceiling_m,
            }
            for r in scene.rooms
        ],
        "instances": [
            {
                "id": i.id,
                "category": i.category,
                "description": i.description,
                "color_rgb": list(i.color_rgb),
                "material": i.material,
                "bbox_min": list(i.bbox_min),
                "bbox_max": list(i.bbox_max),
                "tri_start": i.tri_start,
                "tri_count": i.tri_count,
                "room": i.room,
            }
            for i in scene.instances
        ],
    }


def save_scene(scene: Scene, path: str | Path) -> None:
    """Write ``scene`` as a GLB with its annotations; SceneError if the file cannot be written."""
    p = Path(path)
    verts, faces, vcol = _vertex_colours(scene)
    pos = _to_gltf(verts).tobytes()
    col = np.ascontiguousarray(vcol).tobytes()
    idx = np.ascontiguousarray(faces.reshape(-1), dtype=np.uint32).tobytes()

    def pad4(b: bytes) -> bytes:
        return b + b"\x00" * (-len(b) % 4)

    blobs = [pad4(pos), pad4(col), pad4(idx)]
    offsets = np.cumsum([0] + [len(b) for b in blobs]).tolist()
    n_v = int(verts.shape[0])
    lo = _to_gltf(verts).min(axis=0).tolist() if n_v else [0.0, 0.0, 0.0]
    hi = _to_gltf(verts).max(axis=0).tolist() if n_v else [0.0, 0.0, 0.0]
    doc = {
        "asset": {"version": "2.0", "generator": "goalswarm", "extras": {_KEY: _annotations(scene)}},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"name": "house", "mesh": 0}],
        "meshes": [
            {
                "name": "house",
                "primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 1}, "indices": 2, "mode": 4}],
            }
        ],
        "buffers": [{"byteLength": offsets[-1]}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": offsets[0], "byteLength": len(pos), "target": 34962},
            {"buffer": 0, "byteOffset": offsets[1], "byteLength": len(col), "target": 34962},
            {"buffer": 0, "byteOffset": offsets[2], "byteLength": len(idx), "target": 34963},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": n_v, "type": "VEC3", "min": lo, "max": hi},
            {"bufferView": 1, "componentType": 5121, "normalized": True, "count": n_v, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5125, "count": int(faces.size), "type": "SCALAR"},
        ],
    }
    js = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    js += b" " * (-len(js) % 4)
    binary = b"".join(blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    out = struct.pack("<4sII", _MAGIC, 2, total) + struct.pack("<II", len(js), _JSON) + js
    out += struct.pack("<II", len(binary), _BIN) + binary
    try:
        p.write_bytes(out)
    except OSError as err:
        raise SceneError(f"{p}: cannot write: {err.strerror or err}") from None


def _read_glb(p: Path, data: bytes) -> tuple[dict[str, Any], bytes]:
    if len(data) < 20 or data[:4] != _MAGIC:
        raise SceneError(f"{p}: not a GLB file (bad header)")
    _, version, total = struct.unpack_from("<4sII", data, 0)
    if version != 2:
        raise SceneError(f"{p}: glTF version {version} is not supported (need 2)")
    if total != len(data):
        raise SceneError(f"{p}: truncated or padded GLB ({len(data)} bytes, header says {total})")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    if jtype != _JSON or 20 + jlen > len(data):
        raise SceneError(f"{p}: corrupt GLB (bad JSON chunk)")
    try:
        doc = json.loads(data[20 : 20 + jlen].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SceneError(f"{p}: corrupt GLB JSON: {err.__class__.__name__}") from None
    binary = b""
    off = 20 + jlen
    if off + 8 <= len(data):
        blen, btype = struct.unpack_from("<II", data, off)
        if btype != _BIN or off + 8 + blen > len(data):
            raise SceneError(f"{p}: corrupt GLB (bad binary chunk)")
        binary = data[off + 8 : off + 8 + blen]
    if not isinstance(doc, dict):
        raise SceneError(f"{p}: corrupt GLB JSON (not an object)")
    return doc, binary


def _accessor(doc: dict[str, Any], binary: bytes, i: int, dtype: Any, width: int) -> NDArray[Any]:
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
    count = int(acc["count"])
    nbytes = count * width * np.dtype(dtype).itemsize
    if start < 0 or start + nbytes > len(binary):
        raise ValueError("accessor outside the binary chunk")
    return np.frombuffer(binary, dtype=dtype, count=count * width, offset=start).reshape(count, width)


def _own_scene(p: Path, doc: dict[str, Any], binary: bytes) -> Scene:
    ann = doc["asset"]["extras"][_KEY]
    try:
        if int(ann.get("version", 0)) > FORMAT_VERSION:
            raise SceneError(f"{p}: annotations version {ann['version']} is newer than {FORMAT_VERSION}")
        prim = doc["meshes"][0]["primitives"][0]
        verts = _from_gltf(_accessor(doc, binary, prim["attributes"]["POSITION"], np.float32, 3))
        vcol = _accessor(doc, binary, prim["attributes"]["COLOR_0"], np.uint8, 3)
        idx = _accessor(doc, binary, prim["indices"], np.uint32, 1).reshape(-1, 3).astype(np.int64)
        if idx.size and int(idx.max()) >= verts.shape[0]:
            raise ValueError("indices out of range")
        instances = [
            Instance(
                int(d["id"]),
                str(d["category"]),
                str(d["description"]),
                tuple(int(c) for c in d["color_rgb"]),  # type: ignore[arg-type]
                str(d["material"]),
                tuple(float(x) for x in d["bbox_min"]),
                tuple(float(x) for x in d["bbox_max"]),  # type: ignore[arg-type]
                int(d["tri_start"]),
                int(d["tri_count"]),
                str(d["room"]),
            )
            for d in ann["instances"]
        ]
        rooms = [
            Room(
                str(d["name"]),
                str(d["kind"]),
                (float(d["min_xy"][0]), float(d["min_xy"][1])),
                (float(d["max_xy"][0]), float(d["max_xy"][1])),
                float(d["ceiling_m"]),
            )
            for d in ann["rooms"]
        ]
        face_inst = np.zeros(idx.shape[0], dtype=np.int32)
        for inst in instances:
            if inst.tri_start < 0 or inst.tri_start + inst.tri_count > idx.shape[0]:
                raise ValueError(f"instance {inst.id} triangle range outside the mesh")
            face_inst[inst.tri_start : inst.tri_start + inst.tri_count] = inst.id
        seed = ann.get("seed")
        return Scene(
            verts,
            idx.astype(np.int32),
            face_inst,
            vcol[idx[:, 0]],
            instances,
            rooms,
            (float(ann["start_xy"][0]), float(ann["start_xy"][1])),
            None if seed is None else int(seed),
            [str(c) for c in ann["categories"]],
        )
    except SceneError:
        raise
    except (KeyError, IndexError, TypeError, ValueError) as err:
        raise SceneError(f"{p}: corrupt scene annotations or mesh: {err.__class__.__name__}: {err}") from None


def check_scene(p: Path, scene: Scene) -> Scene:
    """``scene`` if its mesh is finite and its start point finite and inside its bounds, else SceneError."""
    if scene.vertices.size and not np.isfinite(scene.vertices).all():
        raise SceneError(f"{p}: the mesh has non-finite vertex coordinates")
    sx, sy = scene.start_xy
    if not (math.isfinite(sx) and math.isfinite(sy)):
        raise SceneError(f"{p}: start point ({sx}, {sy}) is not finite")
    if scene.vertices.size:
        lo, hi = scene.bounds()
        if not (lo[0] <= sx <= hi[0] and lo[1] <= sy <= hi[1]):
            raise SceneError(
                f"{p}: start point ({sx:g}, {sy:g}) is outside the scene "
                f"(x {lo[0]:.2f}..{hi[0]:.2f} m, y {lo[1]:.2f}..{hi[1]:.2f} m)"
            )
    return scene


def load_scene(path: str | Path, category_map: dict[str, str] | None = None) -> Scene:
    """Read a scene: a GoalSwarm GLB exactly, or an external GLB/OBJ labelled through ``category_map``.

    Raises :class:`SceneError` (one line) for a missing, unreadable or corrupt file, a non-finite
    mesh or a start point that is not finite or outside the scene."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"{p}: no such file")
    suffix = p.suffix.lower()
    if suffix not in (".glb", ".obj"):
        raise SceneError(f"{p}: unsupported scene format {suffix or '(none)'} (use .glb or .obj)")
    try:
        data = p.read_bytes()
    except OSError as err:
        raise SceneError(f"{p}: cannot read: {err.strerror or err}") from None
    if not data:
        raise SceneError(f"{p}: empty file")
    if suffix == ".glb":
        doc, binary = _read_glb(p, data)
        if isinstance(doc.get("asset"), dict) and _KEY in (doc["asset"].get("extras") or {}):
            return check_scene(p, _own_scene(p, doc, binary))
    from sitl.scene.external import load_external

    return check_scene(p, load_external(p, category_map or {c: c for c in DEFAULT_CATEGORIES}))
