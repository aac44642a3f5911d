"""Keyframe memory: a bounded set of past camera frames, chosen so that together they see as much
of the building as possible (issue 16, after 3D-Mem's snapshot memory and GOAT-Bench's memory agents).

A frame is offered with the map cells it saw (the projection's view cells). Coverage is counted
on a coarse grid (``coverage_cell_m``, 20 cm by default): a frame is *kept* when at least
``min_new_frac`` of its coarse cells are seen by no kept frame; it *replaces* a kept frame when it
sees the same space (``same_view_overlap`` of that frame's cells) and more of it. When the memory
is over ``max_frames`` or ``max_bytes`` the frame that is the only one to see the fewest cells is
dropped (possibly the new one). Frames are stored compressed: rgb as JPEG, depth as a 16-bit PNG of
millimetres (lossless to 1 mm; 0 = no return), with their pose and tick.

Pure: numpy and OpenCV only; the caller decides when to offer frames and what to do with them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from companion.config import MemoryConfig
from companion.core.types import Pose

__all__ = ["Keyframe", "KeyframeMemory"]

logger = logging.getLogger(__name__)

_MM_PER_M = 1000.0


@dataclass(frozen=True, slots=True)
class Keyframe:
    """One remembered frame: ``key`` (unique in its memory), the ``tick`` and ``pose`` it was taken
    at, its rgb (JPEG bytes) and depth (PNG of uint16 mm), and ``cells``: the sorted flat indices of
    the coarse coverage cells it saw."""

    key: int
    tick: int
    pose: Pose
    rgb_jpeg: bytes
    depth_png: bytes
    cells: NDArray[np.int64]

    @property
    def nbytes(self) -> int:
        """Bytes this keyframe holds (images + coverage cells)."""
        return len(self.rgb_jpeg) + len(self.depth_png) + int(self.cells.nbytes)

    def rgb(self) -> NDArray[np.uint8]:
        """The frame's rgb image, uint8 (H, W, 3)."""
        bgr = cv2.imdecode(np.frombuffer(self.rgb_jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
        return np.ascontiguousarray(bgr[:, :, ::-1])

    def depth_m(self) -> NDArray[np.float32]:
        """The frame's z-depth, float32 (H, W) metres, 0 where there was no valid return."""
        mm = cv2.imdecode(np.frombuffer(self.depth_png, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        return mm.astype(np.float32) / np.float32(_MM_PER_M)


class KeyframeMemory:
    """The keyframes of one drone over a mission, on a map of ``width_cells`` cells of ``cell_m``.

    Not thread-safe: one owner (the Agent) offers and reads."""

    def __init__(self, cfg: MemoryConfig, width_cells: int, cell_m: float) -> None:
        if width_cells < 1 or not cell_m > 0:
            raise ValueError(f"bad map geometry: {width_cells} cells of {cell_m} m")
        self.cfg = cfg
        self._cell_m = float(cell_m)
        self._k = max(1, int(round(cfg.coverage_cell_m / cell_m)))
        self._cw = -(-int(width_cells) // self._k)
        self._count = np.zeros(self._cw * self._cw, dtype=np.int32)
        self._frames: list[Keyframe] = []
        self._next_key = 0
        self._bytes = 0
        self.offered = 0
        self.kept = 0
        self.replaced = 0
        self.evicted = 0

    # -- reading ------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._frames)

    @property
    def frames(self) -> tuple[Keyframe, ...]:
        """The kept keyframes, oldest first."""
        return tuple(self._frames)

    @property
    def nbytes(self) -> int:
        """Bytes held by all keyframes."""
        return self._bytes

    @property
    def covered_cells(self) -> int:
        """Coarse cells seen by at least one keyframe."""
        return int(np.count_nonzero(self._count))

    @property
    def coverage_cell_m(self) -> float:
        """Side of a coarse coverage cell (a whole number of map cells), m."""
        return self._k * self._cell_m

    def coarse_cells(self, view_rc: NDArray[np.integer]) -> NDArray[np.int64]:
        """Sorted unique flat coarse-cell indices of map cells (N, 2) (row, col)."""
        rc = np.asarray(view_rc, dtype=np.int64).reshape(-1, 2)
        if rc.size == 0:
            return np.zeros(0, dtype=np.int64)
        ok = (
            (rc[:, 0] >= 0)
            & (rc[:, 1] >= 0)
            & (rc[:, 0] < self._cw * self._k)
            & (rc[:, 1] < self._cw * self._k)
        )
        rc = rc[ok] // self._k
        return np.unique(rc[:, 0] * self._cw + rc[:, 1])

    def ranked(self, value_mean: NDArray[np.floating] | None = None) -> list[Keyframe]:
        """Keyframes most promising first: by the highest value-map mean over the cells each saw
        (``value_mean``, float (W, W) on the map grid, when given), then by how much each saw, then newest."""
        if not self._frames:
            return []
        score = np.zeros(len(self._frames))
        if value_mean is not None:
            coarse = self._coarse_max(np.asarray(value_mean, dtype=np.float32))
            score = np.array([float(coarse[f.cells].max()) if f.cells.size else 0.0 for f in self._frames])
        order = sorted(
            range(len(self._frames)),
            key=lambda i: (-score[i], -self._frames[i].cells.size, -self._frames[i].key),
        )
        return [self._frames[i] for i in order]

    def _coarse_max(self, fine: NDArray[np.float32]) -> NDArray[np.float32]:
        k, cw = self._k, self._cw
        pad = np.full((cw * k, cw * k), -np.inf, dtype=np.float32)
        h, w = min(fine.shape[0], cw * k), min(fine.shape[1], cw * k)
        pad[:h, :w] = fine[:h, :w]
        return pad.reshape(cw, k, cw, k).max(axis=(1, 3)).ravel()

    # -- writing ------------------------------------------------------------------------------
    def clear(self) -> None:
        """Forget every keyframe (a new mission)."""
        self._frames.clear()
        self._count.fill(0)
        self._bytes = 0

    def offer(
        self,
        rgb: NDArray[np.uint8],
        depth_m: NDArray[np.floating],
        pose: Pose,
        tick: int,
        view_rc: NDArray[np.integer],
    ) -> bool:
        """Consider one frame (rgb uint8 (H, W, 3), z-depth (H, W) m, its pose and tick, and the map
        cells it saw); returns whether it was kept."""
        self.offered += 1
        cfg = self.cfg
        cells = self.coarse_cells(view_rc)
        if cells.size < cfg.min_view_cells:
            return False
        unseen = int(np.count_nonzero(self._count[cells] == 0))
        worse = self._worse_view_of(cells)
        if worse is None and unseen < cfg.min_new_frac * cells.size:
            return False
        frame = self._encode(rgb, depth_m, pose, tick, cells)
        if worse is not None:
            self._remove(worse)
            self.replaced += 1
        self._add(frame)
        while len(self._frames) > cfg.max_frames or self._bytes > cfg.max_bytes:
            victim = self._least_unique()
            self._remove(victim)
            if victim is frame:
                return False
            self.evicted += 1
        self.kept += 1
        return True

    def _worse_view_of(self, cells: NDArray[np.int64]) -> int | None:
        """Index of a kept frame that sees mostly the same space as ``cells`` and less of it."""
        best, best_n = None, cells.size
        for i, f in enumerate(self._frames):
            if f.cells.size >= best_n or f.cells.size == 0:
                continue
            common = np.intersect1d(f.cells, cells, assume_unique=True).size
            if common >= self.cfg.same_view_overlap * f.cells.size:
                best, best_n = i, f.cells.size
        return best

    def _least_unique(self) -> Keyframe:
        """The keyframe that alone sees the fewest cells (oldest on a tie)."""
        uniq = [int(np.count_nonzero(self._count[f.cells] == 1)) for f in self._frames]
        return self._frames[int(np.argmin(uniq))]

    def _encode(
        self,
        rgb: NDArray[np.uint8],
        depth_m: NDArray[np.floating],
        pose: Pose,
        tick: int,
        cells: NDArray[np.int64],
    ) -> Keyframe:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[:2] != depth_m.shape:
            raise ValueError(f"rgb {rgb.shape} and depth {depth_m.shape} do not match")
        ok, jpg = cv2.imencode(
            ".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, self.cfg.jpeg_quality]
        )
        d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        mm = np.clip(np.rint(d * _MM_PER_M), 0, np.iinfo(np.uint16).max).astype(np.uint16)
        ok2, png = cv2.imencode(".png", mm, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        if not (ok and ok2):
            raise ValueError("frame could not be compressed")
        key = self._next_key
        self._next_key += 1
        return Keyframe(key, int(tick), pose, jpg.tobytes(), png.tobytes(), cells)

    def _add(self, frame: Keyframe) -> None:
        self._frames.append(frame)
        self._count[frame.cells] += 1  # cells are unique
        self._bytes += frame.nbytes

    def _remove(self, frame: Keyframe | int) -> None:
        i = frame if isinstance(frame, int) else next(k for k, f in enumerate(self._frames) if f is frame)
        f = self._frames.pop(i)
        self._count[f.cells] -= 1
        self._bytes -= f.nbytes
