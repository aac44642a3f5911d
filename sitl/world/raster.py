"""Pinhole RGB-D-instance camera that rasterizes the scene mesh with OpenGL (moderngl, headless EGL).

Same contract and conventions as :class:`sitl.world.camera.RaycastCamera`: camera x right, y down, z
forward; pixel (v, u) sees the ray ((u - cx) / f, (v - cy) / f, 1) with cx = (W-1)/2, cy = (H-1)/2.
With GL's pixel centres at window coordinates (u + 0.5, r + 0.5) that is a *symmetric* frustum
x_ndc = (2f/W) x/z, y_ndc = (2f/H) y/z, and with y_ndc growing with image row the framebuffer's
first row (window bottom) is image row 0, so the read-back needs no flip. The fragment shader writes
the flat face colour (the raycast's shading table), the camera z interpolated from a view-space
varying (float32; not reconstructed from the 24-bit depth buffer, which only resolves visibility)
set to 0 outside ``depth_min_m``..``depth_max_m``, and the face's instance id, into RGBA8, R32F and
R32I attachments; the three are read back with ``read_into`` into the frame's own arrays.

One GL context per process, made lazily by the first camera, so a spawned eval or Ray worker makes
its own after it starts (a child *forked* from a process that already has one cannot use GL and
falls back to the raycast; a child forked before makes its own). The scene's vertex buffers are
cached per process and shared by every camera of that scene; framebuffers are pooled per image size,
one per frame in flight: :meth:`RasterCamera.render_begin` draws and returns while the rasterizer
works, :meth:`RasterCamera.render_end` collects the frame. Frames are drawn and read under one
process-wide lock with the context made current on the calling thread, so any thread may render
(the real-time SITL renders on its camera thread). Surfaces nearer than 2 cm to the camera are
clipped (the raycast sees them; never valid depth, depth_min_m is 0.5 m).

llvmpipe (Mesa's CPU driver) uses ``LP_NUM_THREADS`` threads (default: all cores); the camera that
makes the process's context with ``threads`` > 0 uses that many (unless the variable is set). On a
machine with a GPU the same code runs on the GPU's GL driver (EGL's first device).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import math
import os
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.config import CameraConfig
from companion.core.types import Pose
from sitl.config import CameraNoiseConfig
from sitl.scene.model import Scene
from sitl.world.camera import Frame, add_depth_noise, camera_rotation, face_shading

__all__ = ["GlUnavailableError", "PendingFrame", "RasterCamera", "gl_unavailable_reason"]

logger = logging.getLogger(__name__)

NEAR_M = 0.02  # near clip plane, m
_FAR_MARGIN_M = 1.0
_SCENES_KEPT = 4  # scenes whose vertex buffers a process keeps (eval workers cycle through scenes)

_VERTEX_SHADER = """
#version 330
uniform mat3 u_world_to_cam;  // rows: the camera's right, down and forward axes in world
uniform vec3 u_cam_pos;       // m, world
uniform vec4 u_proj;          // 2f/W, 2f/H, A, B: z_clip = A z + B
in vec3 in_pos;
in vec3 in_color;
in int in_id;
out float v_z;
flat out vec3 v_color;
flat out int v_id;
void main() {
    vec3 p = u_world_to_cam * (in_pos - u_cam_pos);
    v_z = p.z;
    v_color = in_color;
    v_id = in_id;
    gl_Position = vec4(u_proj.x * p.x, u_proj.y * p.y, u_proj.z * p.z + u_proj.w, p.z);
}
"""

_FRAGMENT_SHADER = """
#version 330
uniform vec2 u_depth_range;   // depth_min_m, depth_max_m
in float v_z;
flat in vec3 v_color;
flat in int v_id;
layout(location = 0) out vec4 o_color;
layout(location = 1) out float o_z;
layout(location = 2) out int o_id;
void main() {
    o_color = vec4(v_color, 1.0);
    o_z = (v_z >= u_depth_range.x && v_z <= u_depth_range.y) ? v_z : 0.0;
    o_id = v_id;
}
"""

# per vertex: position (3 x f32), shaded face colour (3 x u8, normalised), pad, instance id (i32)
_VERTEX_DTYPE = np.dtype([("pos", "<f4", 3), ("color", "u1", 3), ("pad", "u1"), ("id", "<i4")])
_VERTEX_FORMAT = "3f4 3f1 1x 1i4"


_GL_COLOR = 0x1800
_ZERO_IVEC4 = (ctypes.c_int * 4)(0, 0, 0, 0)


def _clear_buffer_iv() -> Any:
    """glClearBufferiv through EGL's eglGetProcAddress (moderngl has no integer clear), or None."""
    try:
        name = ctypes.util.find_library("EGL")
        if name is None:
            return None
        egl = ctypes.CDLL(name)
        egl.eglGetProcAddress.restype = ctypes.c_void_p
        egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
        addr = egl.eglGetProcAddress(b"glClearBufferiv")
    except (OSError, AttributeError):
        return None
    if not addr:
        return None
    proto = ctypes.CFUNCTYPE(None, ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_int))
    return proto(addr)


class GlUnavailableError(RuntimeError):
    """No headless OpenGL 3.3 context can be made in this process (message says why, one line)."""


class _SceneBuffers:
    """One scene's un-indexed triangle vertices (each carries its face's colour and id) on the GL side."""

    def __init__(self, gl: _Gl, scene: Scene) -> None:
        self.n_vertices = 3 * scene.n_triangles
        self.corners = _bbox_corners(scene)
        self.vao: Any = None
        self._vbo: Any = None
        if scene.n_triangles == 0:
            return
        data = np.zeros(self.n_vertices, dtype=_VERTEX_DTYPE)
        data["pos"] = scene.vertices[scene.faces].reshape(-1, 3)
        data["color"] = np.repeat(face_shading(scene)[:-1], 3, axis=0)
        data["id"] = np.repeat(scene.face_instance, 3)
        self._vbo = gl.ctx.buffer(data.tobytes())
        self.vao = gl.ctx.vertex_array(
            gl.program, [(self._vbo, _VERTEX_FORMAT, "in_pos", "in_color", "in_id")]
        )


class _Target:
    """A framebuffer of one image size: RGBA8 colour, R32F camera z, R32I instance id, 24-bit depth."""

    def __init__(self, gl: _Gl, width_px: int, height_px: int) -> None:
        size = (width_px, height_px)
        self.color = gl.ctx.texture(size, 4, dtype="f1")
        self.z = gl.ctx.texture(size, 1, dtype="f4")
        self.ids = gl.ctx.texture(size, 1, dtype="i4")
        self.depth = gl.ctx.depth_renderbuffer(size)
        self.fbo = gl.ctx.framebuffer([self.color, self.z, self.ids], self.depth)
        # glClear leaves an integer attachment undefined: the id image is reset by glClearBufferiv,
        # or (where that entry point cannot be had) from a zero buffer
        self.zero_ids = (
            None if gl.clear_buffer_iv is not None else gl.ctx.buffer(bytes(4 * width_px * height_px))
        )

    def clear(self, gl: _Gl) -> None:
        """Background everywhere: colour 0, camera z 0 (invalid), id 0, depth buffer at the far plane."""
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        if gl.clear_buffer_iv is not None:
            gl.clear_buffer_iv(_GL_COLOR, 2, _ZERO_IVEC4)  # draw buffer 2 = the id attachment
        else:
            self.ids.write(self.zero_ids)


class _Gl:
    """This process's GL context, shader program, framebuffers by size and scene buffers by scene."""

    def __init__(self) -> None:
        import moderngl

        self.ctx = moderngl.create_context(standalone=True, backend="egl", require=330)
        try:
            self.ctx.gc_mode = "context_gc"  # dropped objects are released by ctx.gc(), context current
            self.renderer = str(self.ctx.info.get("GL_RENDERER", "?"))
            self.program = self.ctx.program(vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER)
            self.ctx.enable_only(self.ctx.DEPTH_TEST)  # no culling (both sides seen), no blending
            self.clear_buffer_iv = _clear_buffer_iv()
        finally:
            # made current on this thread at creation: let go, every use makes it current (``with ctx``)
            self.ctx.__exit__(None, None, None)
        self.free_targets: dict[tuple[int, int], list[_Target]] = {}
        self.scenes: OrderedDict[int, tuple[Scene, _SceneBuffers]] = OrderedDict()
        self.pid = os.getpid()
        self.threads = 1  # llvmpipe's threads, set by _gl()

    def scene_buffers(self, scene: Scene) -> _SceneBuffers:
        hit = self.scenes.get(id(scene))
        if hit is not None and hit[0] is scene:
            self.scenes.move_to_end(id(scene))
            return hit[1]
        bufs = _SceneBuffers(self, scene)
        self.scenes[id(scene)] = (scene, bufs)
        while len(self.scenes) > _SCENES_KEPT:
            self.scenes.popitem(last=False)  # released by gc() once no camera holds them
        self.ctx.gc()
        return bufs

    def acquire_target(self, width_px: int, height_px: int) -> _Target:
        """A framebuffer of this size that no frame in flight uses (made if none is free)."""
        free = self.free_targets.setdefault((width_px, height_px), [])
        return free.pop() if free else _Target(self, width_px, height_px)

    def release_target(self, target: _Target) -> None:
        self.free_targets.setdefault((target.fbo.width, target.fbo.height), []).append(target)


_LOCK = threading.RLock()
_STATE: dict[str, Any] = {"gl": None, "failed": None, "pid": None}


def _after_fork_in_child() -> None:
    """A forked child may inherit a held lock, and the parent's context, which is unusable there; a
    new one cannot safely be made either (Mesa's state and llvmpipe's threads do not survive a fork),
    so such a child renders with the raycast. A child forked before any context was made makes its own."""
    global _LOCK
    _LOCK = threading.RLock()
    had_gl = _STATE["gl"] is not None
    _STATE.update(gl=None, failed=None, pid=os.getpid())
    if had_gl:
        _STATE["failed"] = "this process was forked from one with a GL context (start workers with spawn)"


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def _gl(threads: int | None = None) -> _Gl:
    """The process's GL state, made on first use; GlUnavailableError (cached) if it cannot be made."""
    if _STATE["pid"] != os.getpid():
        _STATE.update(gl=None, failed=None, pid=os.getpid())
    if _STATE["gl"] is not None:
        return _STATE["gl"]
    if _STATE["failed"] is not None:
        raise GlUnavailableError(_STATE["failed"])
    # llvmpipe reads LP_NUM_THREADS when the context is made: set it for that moment only, so the
    # process's environment (and the subprocesses it starts) keep what they had
    saved = os.environ.get("LP_NUM_THREADS")
    if threads and saved is None:
        os.environ["LP_NUM_THREADS"] = str(int(threads))
    try:
        gl = _Gl()
        gl.threads = _threads_from_env(os.environ.get("LP_NUM_THREADS"))
    except ImportError as err:
        _STATE["failed"] = f"moderngl is not installed ({err})"
        raise GlUnavailableError(_STATE["failed"]) from None
    except Exception as err:  # glcontext raises plain Exceptions for missing libEGL, no display, old GL
        msg = " ".join(str(err).split()) or type(err).__name__
        _STATE["failed"] = f"no headless OpenGL 3.3 context (EGL): {msg}"
        raise GlUnavailableError(_STATE["failed"]) from None
    finally:
        if saved is None:
            os.environ.pop("LP_NUM_THREADS", None)
    logger.debug("raster camera: GL renderer %s", gl.renderer)
    _STATE["gl"] = gl
    return gl


def _threads_from_env(value: str | None) -> int:
    try:
        return max(1, int(value or ""))
    except ValueError:
        return os.cpu_count() or 1


def gl_unavailable_reason(threads: int | None = None) -> str | None:
    """None if this process can make (or has) a headless GL context for the raster camera, else why not."""
    with _LOCK:
        try:
            _gl(threads)
        except GlUnavailableError as err:
            return str(err)
    return None


def _bbox_corners(scene: Scene) -> np.ndarray:
    lo, hi = scene.bounds()
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


class RasterCamera:
    """Renders :class:`~sitl.world.camera.Frame` s of ``scene`` for ``camera`` by rasterizing it (see module doc).

    ``noise`` (if enabled) adds the same seeded depth noise and dropout as the raycast camera, after
    rendering. ``threads``: llvmpipe threads if the process's context is made here and
    ``LP_NUM_THREADS`` is unset (None or 0: llvmpipe's default, every core). Raises
    :class:`GlUnavailableError` if no GL context can be made.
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
        f = camera.focal_px
        self._sx, self._sy = 2.0 * f / self._w, 2.0 * f / self._h
        with _LOCK:
            gl = _gl(threads)
            with gl.ctx:
                self._bufs = gl.scene_buffers(scene)
                gl.release_target(gl.acquire_target(self._w, self._h))  # one framebuffer of this size ready
            self._gl = gl

    @property
    def threads(self) -> int:
        """Rasterizer threads of the process's context (llvmpipe's ``LP_NUM_THREADS`` when it was
        made, else the cores; on a GPU driver this number means nothing)."""
        return self._gl.threads

    @property
    def renderer(self) -> str:
        """The GL renderer string (e.g. ``llvmpipe (LLVM 15.0.6, 256 bits)``)."""
        return self._gl.renderer

    def close(self) -> None:
        """Nothing to stop: the context and buffers belong to the process (kept for the next camera)."""

    def render(self, pose: Pose) -> Frame:
        """Render from ``pose``: the camera sits ``mount_offset_m`` above the pose position, heading
        ``yaw_rad``, pitched by ``cam_pitch_rad + pitch_rad`` and rolled by ``roll_rad``."""
        return self.render_end(self.render_begin(pose))

    def render_begin(self, pose: Pose) -> PendingFrame:
        """Start rendering from ``pose`` and return at once: the rasterizer (llvmpipe's threads, or the
        GPU) draws while the caller goes on; :meth:`render_end` collects the frame, :meth:`discard`
        drops it. ValueError for a non-finite pose."""
        vals = (pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad, pose.roll_rad, pose.pitch_rad, pose.cam_pitch_rad)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"cannot render from a non-finite pose {pose}")
        pos = (pose.x_m, pose.y_m, pose.z_m + self.camera.mount_offset_m)
        cam_pose = Pose(
            pos[0], pos[1], pos[2], pose.yaw_rad, pose.roll_rad, pose.pitch_rad, pose.cam_pitch_rad
        )
        if self._bufs.vao is None:
            return PendingFrame(self, cam_pose, None)
        rot = camera_rotation(pose.yaw_rad, pose.cam_pitch_rad + pose.pitch_rad, pose.roll_rad)
        far = float(np.linalg.norm(self._bufs.corners - np.asarray(pos), axis=1).max()) + _FAR_MARGIN_M
        far = max(far, 2.0 * NEAR_M)
        proj = (self._sx, self._sy, (far + NEAR_M) / (far - NEAR_M), -2.0 * far * NEAR_M / (far - NEAR_M))
        prog = self._gl.program
        with _LOCK, self._gl.ctx as ctx:
            target = self._gl.acquire_target(self._w, self._h)
            # GLSL mat3 is column-major: the bytes of rot (row-major, columns = camera axes) are R^T
            prog["u_world_to_cam"].write(np.ascontiguousarray(rot, dtype=np.float32).tobytes())
            prog["u_cam_pos"].value = pos
            prog["u_proj"].value = proj
            prog["u_depth_range"].value = (self.camera.depth_min_m, self.camera.depth_max_m)
            target.fbo.use()
            target.clear(self._gl)
            self._bufs.vao.render(mode=ctx.TRIANGLES, vertices=self._bufs.n_vertices)
        # leaving the context (eglMakeCurrent(NO_CONTEXT)) flushed it: the rasterizer is at work
        return PendingFrame(self, cam_pose, target)

    def render_end(self, pending: PendingFrame) -> Frame:
        """The frame of a :meth:`render_begin` (waits for the rasterizer); noise is drawn here, so
        frames collected in the same order get the same noise as with :meth:`render`."""
        if pending.camera is not self or pending.done:
            raise ValueError("this pending frame is not this camera's, or was already collected")
        h, w = self._h, self._w
        rgb = np.empty((h, w, 3), dtype=np.uint8)
        depth = np.empty((h, w), dtype=np.float32)
        ids = np.empty((h, w), dtype=np.int32)
        t = pending.target
        if t is None:
            rgb[:] = 0
            depth[:] = 0.0
            ids[:] = 0
        else:
            with _LOCK, self._gl.ctx:
                t.fbo.read_into(rgb, components=3, attachment=0, alignment=1, dtype="f1")
                t.fbo.read_into(depth, components=1, attachment=1, alignment=4, dtype="f4")
                t.fbo.read_into(ids, components=1, attachment=2, alignment=4, dtype="i4")
                self._gl.release_target(t)
        pending.done = True
        if self.noise is not None:
            add_depth_noise(depth.reshape(-1), self.noise, self.camera, self.rng)
        return Frame(rgb, depth, ids, pending.pose)

    def discard(self, pending: PendingFrame) -> None:
        """Drop a pending frame without reading it (its framebuffer goes back to the pool)."""
        if pending.camera is self and not pending.done:
            pending.done = True
            if pending.target is not None:
                with _LOCK:
                    self._gl.release_target(pending.target)


@dataclass(eq=False, slots=True)
class PendingFrame:
    """A frame in flight: :meth:`RasterCamera.render_end` collects it, :meth:`RasterCamera.discard` drops it."""

    camera: RasterCamera
    pose: Pose  # the camera pose (mount offset applied), as in Frame.pose
    target: _Target | None  # None: nothing to draw (empty scene)
    done: bool = False
