"""Pinhole RGB-D-instance camera: the frame contract, the Embree (embreex) raycast backend, the factory.

Two backends render the same :class:`Frame` s: :class:`RaycastCamera` here (Embree) and
:class:`sitl.world.raster.RasterCamera` (OpenGL through a headless EGL context, moderngl), which agrees
with it pixel for pixel up to triangle edges. :func:`make_camera` picks one from the config's
``camera.backend`` (``raster`` by default; raycast, with one warning line per process saying why,
where no GL context can be made). The rest of this docstring describes the raycast.

Camera frame: x right, y down, z forward (optical axis). Pixel (v, u) looks along
((u - cx) / f, (v - cy) / f, 1) with the principal point at the image centre ((W-1)/2, (H-1)/2) and
f = W / (2 tan(HFOV/2)) (paper eq. 1). Because that direction has unit forward component, the ray
parameter of a hit *is* the z-depth. Depth outside ``depth_min_m``..``depth_max_m`` (or no hit) is 0;
rgb and the instance image keep every hit (a colour camera sees past 5 m). Rgb is the face colour
shaded by a fixed directional light (Lambert, both sides lit); instance id 0 = structure or nothing.

Ray directions are precomputed in the camera frame; a frame rotates them into the world, splits the
rays over a small thread pool (Embree releases the GIL) and gathers colours and ids from per-face
tables, so per frame only the output images and Embree's result arrays are allocated.
"""

from __future__ import annotations

import logging
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from embreex import mesh_construction, rtcore_scene
from numpy.typing import NDArray

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.config import CameraNoiseConfig
from sitl.scene.model import Scene

__all__ = [
    "Camera",
    "Frame",
    "RaycastCamera",
    "add_depth_noise",
    "camera_rotation",
    "face_shading",
    "make_camera",
    "ray_directions_cam",
]

logger = logging.getLogger(__name__)

_LIGHT = np.array([0.35, 0.55, 0.76])
_AMBIENT = 0.4
_BACKGROUND = (0, 0, 0)
_BLOCKS_PER_THREAD = 4


@dataclass(frozen=True, slots=True)
class Frame:
    """One rendered view: rgb uint8 (H,W,3), z-depth float32 (H,W) in m (0 = invalid),
    instance ids int32 (H,W) (0 = structure or no hit), and the camera pose it was taken from."""

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    instance_id: NDArray[np.int32]
    pose: Pose


class Camera(Protocol):
    """What a world needs of a camera backend."""

    @property
    def threads(self) -> int: ...

    def render(self, pose: Pose) -> Frame: ...

    def close(self) -> None: ...


_FALLBACK_WARNED: dict[str, bool] = {"done": False}


def make_camera(
    scene: Scene,
    camera: CameraConfig,
    noise: CameraNoiseConfig | None = None,
    rng: np.random.Generator | None = None,
    backend: str = "raster",
    threads: int | None = None,
) -> Camera:
    """A camera of ``backend`` (``raster`` or ``raycast``) for ``scene``.

    ``raster`` falls back to the raycast where this process cannot make a headless GL context,
    logging one warning line (the first time in the process) that says why. ``threads``: render
    threads (None = the backend's default; see the two classes)."""
    if backend not in ("raster", "raycast"):
        raise ValueError(f"unknown camera backend {backend!r} (raster or raycast)")
    if backend == "raster":
        from sitl.world.raster import GlUnavailableError, RasterCamera

        try:
            return RasterCamera(scene, camera, noise, rng, threads=threads)
        except GlUnavailableError as err:
            if not _FALLBACK_WARNED["done"]:
                _FALLBACK_WARNED["done"] = True
                logger.warning("camera: raster backend unavailable, using raycast: %s", err)
    return RaycastCamera(scene, camera, noise, rng, threads=threads)


def ray_directions_cam(camera: CameraConfig) -> NDArray[np.float32]:
    """(H*W, 3) ray directions in the camera frame, row-major, forward component 1."""
    h, w, f = camera.height_px, camera.width_px, camera.focal_px
    u = (np.arange(w, dtype=np.float64) - (w - 1) / 2.0) / f
    v = (np.arange(h, dtype=np.float64) - (h - 1) / 2.0) / f
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv, np.ones_like(uu)], axis=-1).reshape(-1, 3).astype(np.float32)


def camera_rotation(yaw_rad: float, pitch_rad: float, roll_rad: float = 0.0) -> NDArray[np.float64]:
    """3x3 matrix whose columns are the camera's right, down and forward axes in ENU.

    ``pitch_rad`` > 0 looks up; ``roll_rad`` turns the image clockwise about the optical axis."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    fwd = np.array([cp * cy, cp * sy, sp])
    right = np.array([sy, -cy, 0.0])
    down = np.cross(fwd, right)
    if roll_rad:
        cr, sr = math.cos(roll_rad), math.sin(roll_rad)
        right, down = cr * right + sr * down, -sr * right + cr * down
    return np.stack([right, down, fwd], axis=1)


def face_shading(scene: Scene) -> NDArray[np.uint8]:
    """(F+1, 3) shaded face colours; the extra last row is the background (indexed by primID -1).

    Both camera backends draw these colours, so their images agree byte for byte."""
    v = scene.vertices.astype(np.float64)
    f = scene.faces
    out = np.zeros((f.shape[0] + 1, 3), dtype=np.uint8)
    out[-1] = _BACKGROUND
    if f.shape[0] == 0:
        return out
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    lam = np.abs(n @ (_LIGHT / np.linalg.norm(_LIGHT)))
    shade = _AMBIENT + (1.0 - _AMBIENT) * lam
    out[:-1] = np.clip(scene.face_color.astype(np.float64) * shade[:, None], 0, 255).astype(np.uint8)
    return out


class RaycastCamera:
    """Renders :class:`Frame` s of ``scene`` for the intrinsics in ``camera``.

    ``noise`` (if enabled) adds seeded depth noise (std = k d^2) and dropout using ``rng``.
    ``threads`` = worker threads for the raycast (default: the machine's cores, at most 4).
    """

    def __init__(
        self,
        scene: Scene,
        camera: CameraConfig,
        noise: CameraNoiseConfig | None = None,
        rng: np.random.Generator | None = None,
        threads: int | None = None,
    ) -> None:
        self.scene = scene
        self.camera = camera
        self.noise = noise if noise is not None and noise.enabled else None
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self._h, self._w = camera.height_px, camera.width_px
        self._dirs_cam = ray_directions_cam(camera)
        n = self._dirs_cam.shape[0]
        self._dirs = np.empty((n, 3), dtype=np.float32)
        self._origins = np.empty((n, 3), dtype=np.float32)
        self._shade = face_shading(scene)
        self._ids = np.append(scene.face_instance, np.int32(0)).astype(np.int32)
        self._embree = rtcore_scene.EmbreeScene()
        self._mesh = None
        if scene.n_triangles:
            tris = np.ascontiguousarray(scene.vertices[scene.faces], dtype=np.float32)
            self._mesh = mesh_construction.TriangleMesh(self._embree, tris)
        n_thr = threads if threads is not None else min(4, os.cpu_count() or 1)
        self._n_threads = max(1, int(n_thr))
        # a few row blocks per thread: rows cost differently (floor vs far walls), so blocks balance load
        n_blocks = self._n_threads * (_BLOCKS_PER_THREAD if self._n_threads > 1 else 1)
        bounds = np.linspace(0, self._h, n_blocks + 1).round().astype(int) * self._w
        self._chunks = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
        self._pool = ThreadPoolExecutor(self._n_threads) if self._n_threads > 1 else None

    @property
    def threads(self) -> int:
        """Worker threads used for a frame."""
        return self._n_threads

    def close(self) -> None:
        """Stop the worker threads (the camera still renders, single-threaded)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False)

    def render(self, pose: Pose) -> Frame:
        """Render from ``pose``: the camera sits ``mount_offset_m`` above the pose position, heading
        ``yaw_rad``, pitched by ``cam_pitch_rad + pitch_rad`` and rolled by ``roll_rad``."""
        vals = (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.roll_rad, pose.pitch_rad, pose.cam_pitch_rad)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"cannot render from a non-finite pose {pose}")
        rot = camera_rotation(pose.yaw_rad, pose.cam_pitch_rad + pose.pitch_rad, pose.roll_rad)
        pos = (pose.x_m, pose.y_m, pose.z_m + self.camera.mount_offset_m)
        rgb = np.empty((self._h * self._w, 3), dtype=np.uint8)
        depth = np.empty(self._h * self._w, dtype=np.float32)
        ids = np.empty(self._h * self._w, dtype=np.int32)
        rot32 = rot.T.astype(np.float32)

        def work(a: int, b: int) -> None:
            np.matmul(self._dirs_cam[a:b], rot32, out=self._dirs[a:b])
            self._origins[a:b] = pos
            self._trace(a, b, rgb, depth, ids)

        if self._pool is None:
            for a, b in self._chunks:
                work(a, b)
        else:
            for fut in [self._pool.submit(work, a, b) for a, b in self._chunks]:
                fut.result()
        if self.noise is not None:
            self._add_noise(depth)
        return Frame(
            rgb.reshape(self._h, self._w, 3),
            depth.reshape(self._h, self._w),
            ids.reshape(self._h, self._w),
            Pose(pos[0], pos[1], pos[2], pose.yaw_rad, pose.roll_rad, pose.pitch_rad, pose.cam_pitch_rad),
        )

    def _trace(
        self, a: int, b: int, rgb: NDArray[np.uint8], depth: NDArray[np.float32], ids: NDArray[np.int32]
    ) -> None:
        if self._mesh is None:
            rgb[a:b] = _BACKGROUND
            depth[a:b] = 0.0
            ids[a:b] = 0
            return
        res = self._embree.run(self._origins[a:b], self._dirs[a:b], output=1)
        prim = res["primID"]
        t = res["tfar"]
        np.take(self._shade, prim, axis=0, out=rgb[a:b], mode="wrap")
        np.take(self._ids, prim, out=ids[a:b], mode="wrap")
        valid = (prim >= 0) & (t >= self.camera.depth_min_m) & (t <= self.camera.depth_max_m)
        np.multiply(t, valid, out=depth[a:b])

    def _add_noise(self, depth: NDArray[np.float32]) -> None:
        assert self.noise is not None
        add_depth_noise(depth, self.noise, self.camera, self.rng)


def add_depth_noise(
    depth: NDArray[np.float32], noise: CameraNoiseConfig, camera: CameraConfig, rng: np.random.Generator
) -> None:
    """In place on a flat z-depth image: seeded Gaussian noise of std ``sigma_m_per_m2 * d^2`` on every
    valid pixel, pushed out of ``depth_min_m``..``depth_max_m`` -> 0, and ``dropout`` of them set to 0.
    Applied after either camera backend, so a seed gives the same noise on both."""
    valid = depth > 0
    d = depth[valid].astype(np.float64)
    noisy = d + rng.standard_normal(d.shape[0]) * (noise.sigma_m_per_m2 * d * d)
    ok = (noisy >= camera.depth_min_m) & (noisy <= camera.depth_max_m)
    if noise.dropout > 0:
        ok &= rng.random(d.shape[0]) >= noise.dropout
    depth[valid] = np.where(ok, noisy, 0.0).astype(np.float32)
