"""SITL detector backend: emulates SAM3 from the simulator's ground truth, with a seeded noise model.

For a frame it receives the instance-id image (and depth) of, it finds the visible instances and
scores each against the prompt by sentence-embedding similarity (:class:`~sitl.detector.textmatch.TextMatcher`):

1. Matching. s_cat = cos(prompt, category), s_desc = cos(prompt, description). An instance matches
   when s_cat >= ``match_threshold`` and s_cat is within ``category_margin`` of the best category of
   the scene's vocabulary (so "couch" finds the sofa, not the chair that is also somewhat similar).
2. Score. s = (s_cat + s_desc) / 2 ("red chair" prefers the red one through s_desc);
   base = ``score_max`` * clip((s - match_threshold) / (sim_full - match_threshold), 0, 1);
   visibility = min(1, sqrt(area_frac / full_visibility_area_frac)); categories in
   ``hard_categories`` (mirror, statue) are scaled by ``hard_score_factor``;
   score = base * visibility * hard + N(0, score_sigma), clipped to [0, 1].
3. Misses. P(miss) = miss_base + miss_per_m * d + (miss_small if area_frac < miss_small_area_frac),
   d the median valid depth of the mask (``depth_unknown_m`` when none).
4. Confusions. A visible non-matching instance with s_cat >= ``confusion_min_sim`` is reported as the
   prompt with probability ``confusion_rate``, score ``confusion_score`` * visibility + noise.
5. Ghosts. With probability ``ghost_rate`` per frame, a rectangle of ``ghost_area_*_frac`` of the
   image at a random place, score uniform in [ghost_score_min, ghost_score_max], instance_id -1.
6. Detections under ``report_threshold`` are not reported (SAM3's own output threshold).

With ``enabled = False`` steps 3-5 and the score noise are off (deterministic scores). The mask of
a detection is exactly the instance's pixels. ``latency_ms`` is applied by the server, not here,
so the lockstep evaluation can call :meth:`SitlDetectorBackend.detect` in-process at full speed.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.core.lru import LruDict
from companion.core.types import Pose
from companion.perception.protocol import Detection, DetectRequest, box_from_mask
from sitl.config import DetectorNoiseConfig

__all__ = [
    "BackendError",
    "GroundTruthStore",
    "InstanceLike",
    "SceneLike",
    "SitlDetectorBackend",
    "SitlFrameDetector",
    "TextSimilarity",
]

log = logging.getLogger(__name__)


class BackendError(ValueError):
    """A request the backend cannot serve (missing ground truth, bad arrays); one-line message."""


class InstanceLike(Protocol):
    """What the backend reads of a scene instance (sitl.scene.model.Instance)."""

    @property
    def id(self) -> int: ...
    @property
    def category(self) -> str: ...
    @property
    def description(self) -> str: ...


class SceneLike(Protocol):
    """What the backend reads of a scene (sitl.scene.model.Scene)."""

    @property
    def instances(self) -> Sequence[InstanceLike]: ...


class TextSimilarity(Protocol):
    """A text matcher: cosine similarity of a prompt to each of some texts."""

    def similarity(self, prompt: str, descriptions: Sequence[str]) -> np.ndarray: ...


@dataclass(frozen=True, slots=True)
class _PromptScores:
    s_cat: dict[int, float]  # instance id -> similarity to its category
    s_desc: dict[int, float]  # instance id -> similarity to its description
    best_cat: float


class SitlDetectorBackend:
    """Ground-truth SAM3 emulation for one scene; ``rng`` drives all noise (seeded by the caller).

    ``categories``: the vocabulary matched against (default: the scene's categories plus those of its
    instances); ``store``: where :meth:`detect_request` finds a frame's ground truth when the request
    does not carry it (waiting up to ``noise.stream_wait_ms``).
    """

    def __init__(
        self,
        scene: SceneLike,
        noise: DetectorNoiseConfig,
        rng: np.random.Generator,
        matcher: TextSimilarity,
        categories: Sequence[str] | None = None,
        store: GroundTruthStore | None = None,
        render_ids: Callable[[Pose], tuple[np.ndarray, np.ndarray]] | None = None,
    ) -> None:
        self.noise = noise
        self.store = store
        self.render_ids = render_ids
        self.stored_requests = 0
        self.store_wait_ms = float(noise.stream_wait_ms)
        self.rng = rng
        self.matcher = matcher
        self._instances = {int(i.id): i for i in scene.instances}
        self._max_id = max(self._instances, default=0)
        vocab = list(categories) if categories is not None else list(getattr(scene, "categories", []) or [])
        vocab += [i.category for i in scene.instances]
        self.categories = list(dict.fromkeys(vocab))
        self._prompt_cache: LruDict[str, _PromptScores] = LruDict(noise.prompt_cache_size)

    @property
    def latency_ms(self) -> float:
        """Extra latency the server adds per request, ms."""
        return float(self.noise.latency_ms)

    def _scores_for(self, prompt: str) -> _PromptScores:
        key = prompt.strip().lower()
        cached = self._prompt_cache.get(key)
        if cached is not None:
            return cached
        ids = list(self._instances)
        sim_cat = dict(
            zip(self.categories, self.matcher.similarity(key, self.categories).tolist(), strict=True)
        )
        descs = [self._instances[i].description or self._instances[i].category for i in ids]
        sim_desc = self.matcher.similarity(key, descs).tolist() if ids else []
        scores = _PromptScores(
            s_cat={i: float(sim_cat[self._instances[i].category]) for i in ids},
            s_desc={i: float(s) for i, s in zip(ids, sim_desc, strict=True)},
            best_cat=max(sim_cat.values(), default=-1.0),
        )
        self._prompt_cache[key] = scores
        return scores

    def detect_request(self, req: DetectRequest) -> list[Detection]:
        """Serve a wire request.

        Ground truth comes from the request's ``camera_meta`` arrays ``instance_id`` (+ ``depth_m``),
        or else from ``store`` by (``camera_meta['vehicle_id']`` (default 0), ``frame_id``). A request
        about a stored frame (``req.stored``) is answered from the scene: ``render_ids`` draws the
        instance ids and depth again at the stored pose (frames older than the stream buffer too).
        """
        if req.stored is not None:
            if self.render_ids is None:
                raise BackendError("this sitl backend has no scene camera to answer a stored-frame request")
            self.stored_requests += 1
            ids, depth = self.render_ids(req.stored.pose)
            if ids.shape != req.rgb.shape[:2]:
                raise BackendError(
                    f"stored frame is {req.rgb.shape[1]}x{req.rgb.shape[0]}, the scene camera renders "
                    f"{ids.shape[1]}x{ids.shape[0]}"
                )
            return self.detect(req.prompt, ids, depth)
        ids = req.camera_meta.get("instance_id")
        depth = req.camera_meta.get("depth_m")
        if ids is None and self.store is not None:
            vehicle = req.camera_meta.get("vehicle_id", 0)
            if not isinstance(vehicle, int):
                raise BackendError("camera_meta 'vehicle_id' must be an integer")
            frame = self.store.get(req.frame_id, vehicle, self.store_wait_ms)
            if frame is None:
                raise BackendError(
                    f"no ground truth for vehicle {vehicle} frame {req.frame_id} from the camera stream"
                )
            ids, depth = frame
        if not isinstance(ids, np.ndarray):
            raise BackendError("sitl backend needs camera_meta array 'instance_id' (H, W) for the frame")
        if depth is not None and not isinstance(depth, np.ndarray):
            raise BackendError("camera_meta 'depth_m' must be an array")
        if ids.shape != req.rgb.shape[:2] or (depth is not None and depth.shape != ids.shape):
            raise BackendError(f"instance_id/depth_m must match the image size {req.rgb.shape[:2]}")
        return self.detect(req.prompt, ids, depth)

    def detect(
        self, prompt: str, instance_id: np.ndarray, depth_m: np.ndarray | None = None
    ) -> list[Detection]:
        """Detections of ``prompt`` given the frame's instance ids int (H, W) and depth float32 (H, W), m."""
        if instance_id.ndim != 2:
            raise BackendError(f"instance_id must be 2-D, got shape {instance_id.shape}")
        h, w = instance_id.shape
        n_px = float(h * w)
        ids = instance_id.astype(np.int64, copy=False)
        flat = ids.ravel()
        if flat.size and flat.min() < 0:
            raise BackendError("instance_id has negative values")
        if flat.size and flat.max() > self._max_id:  # ids the scene does not know count as structure
            flat = np.where(flat > self._max_id, 0, flat)
        counts = np.bincount(flat) if flat.size else np.zeros(1, dtype=np.int64)
        visible = [int(k) for k in np.flatnonzero(counts) if k > 0 and int(k) in self._instances]
        ps = self._scores_for(prompt)
        cfg = self.noise
        out: list[Detection] = []
        for k in visible:
            s_cat = ps.s_cat[k]
            matches = s_cat >= cfg.match_threshold and s_cat >= ps.best_cat - cfg.category_margin
            confusable = (not matches) and s_cat >= cfg.confusion_min_sim
            if not (matches or confusable):
                continue
            if confusable and not (cfg.enabled and self.rng.random() < cfg.confusion_rate):
                continue
            mask = ids == k
            area_frac = counts[k] / n_px
            dist_m = self._distance(mask, depth_m)
            if cfg.enabled and self.rng.random() < self._miss_prob(dist_m, area_frac):
                continue
            vis = min(1.0, math.sqrt(area_frac / cfg.full_visibility_area_frac))
            if matches:
                s = 0.5 * (s_cat + ps.s_desc[k])
                span = max(cfg.sim_full - cfg.match_threshold, 1e-6)
                base = cfg.score_max * float(np.clip((s - cfg.match_threshold) / span, 0.0, 1.0))
            else:
                base = cfg.confusion_score
            hard = cfg.hard_score_factor if self._instances[k].category in cfg.hard_categories else 1.0
            score = base * vis * hard
            if cfg.enabled:
                score += float(self.rng.normal(0.0, cfg.score_sigma))
            score = float(np.clip(score, 0.0, 1.0))
            if score >= cfg.report_threshold:
                out.append(Detection(score, box_from_mask(mask), mask, prompt, instance_id=k))
        if cfg.enabled and self.rng.random() < cfg.ghost_rate:
            out.append(self._ghost(prompt, h, w))
        out.sort(key=lambda d: -d.score)
        return out

    def _distance(self, mask: np.ndarray, depth_m: np.ndarray | None) -> float:
        if depth_m is None:
            return self.noise.depth_unknown_m
        d = depth_m[mask]
        d = d[d > 0]
        return float(np.median(d)) if d.size else self.noise.depth_unknown_m

    def _miss_prob(self, dist_m: float, area_frac: float) -> float:
        cfg = self.noise
        p = cfg.miss_base + cfg.miss_per_m * dist_m
        if area_frac < cfg.miss_small_area_frac:
            p += cfg.miss_small
        return min(1.0, max(0.0, p))

    def _ghost(self, prompt: str, h: int, w: int) -> Detection:
        cfg = self.noise
        frac = self.rng.uniform(cfg.ghost_area_min_frac, cfg.ghost_area_max_frac)
        aspect = math.exp(self.rng.uniform(-0.7, 0.7))
        bh = int(np.clip(round(math.sqrt(frac * h * w / aspect)), 1, h))
        bw = int(np.clip(round(math.sqrt(frac * h * w * aspect)), 1, w))
        y0 = int(self.rng.integers(0, h - bh + 1))
        x0 = int(self.rng.integers(0, w - bw + 1))
        mask = np.zeros((h, w), dtype=bool)
        mask[y0 : y0 + bh, x0 : x0 + bw] = True
        score = float(self.rng.uniform(cfg.ghost_score_min, cfg.ghost_score_max))
        return Detection(score, (x0, y0, x0 + bw, y0 + bh), mask, prompt, instance_id=-1)


class GroundTruthStore:
    """Thread-safe store of recent frames' ground truth, keyed by (vehicle id, frame id).

    Keeps the last ``capacity`` frames per vehicle. :meth:`get` can wait up to ``wait_ms`` for a frame
    that has not arrived yet (the companion may ask before the detector's copy of the stream has it).
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self._frames: dict[int, OrderedDict[int, tuple[np.ndarray, np.ndarray | None]]] = {}
        self._cond = threading.Condition()
        self.received = 0

    def put(
        self, frame_id: int, instance_id: np.ndarray, depth_m: np.ndarray | None, vehicle_id: int = 0
    ) -> None:
        """Remember a frame's instance ids int (H, W) and depth float32 (H, W), m."""
        with self._cond:
            frames = self._frames.setdefault(int(vehicle_id), OrderedDict())
            frames[int(frame_id)] = (instance_id, depth_m)
            frames.move_to_end(int(frame_id))
            while len(frames) > self.capacity:
                frames.popitem(last=False)
            self.received += 1
            self._cond.notify_all()

    def get(
        self, frame_id: int, vehicle_id: int = 0, wait_ms: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray | None] | None:
        """The frame's (instance ids, depth), or None if it is not (or no longer) held."""
        key_v, key_f = int(vehicle_id), int(frame_id)
        deadline = time.monotonic() + wait_ms / 1000.0
        with self._cond:
            while True:
                frame = self._frames.get(key_v, OrderedDict()).get(key_f)
                remaining = deadline - time.monotonic()
                if frame is not None or remaining <= 0:
                    return frame
                self._cond.wait(remaining)


class SitlFrameDetector:
    """In-process :class:`~companion.perception.client.Detector` over a SITL backend, keyed by frame id.

    The simulator puts each rendered frame's instance ids and depth into ``store`` under its frame
    id; :meth:`detect` answers for a frame id the store holds, None otherwise (counted in
    ``unknown_frames``). The lockstep evaluation uses it with no sockets.
    """

    def __init__(
        self,
        backend: SitlDetectorBackend,
        capacity: int | None = None,
        vehicle_id: int = 0,
        store: GroundTruthStore | None = None,
    ) -> None:
        self.backend = backend
        self.vehicle_id = int(vehicle_id)
        if store is None:
            store = GroundTruthStore(
                capacity if capacity is not None else backend.noise.stream_capacity_frames
            )
        self.store = store
        self.unknown_frames = 0

    def put(self, frame_id: int, instance_id: np.ndarray, depth_m: np.ndarray | None) -> None:
        """Remember a frame's ground truth (instance ids int (H, W), depth float32 (H, W) m)."""
        self.store.put(frame_id, instance_id, depth_m, self.vehicle_id)

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list[Detection] | None:
        """Detections for a remembered frame; None (no answer) for an unknown frame id."""
        frame = self.store.get(frame_id, self.vehicle_id)
        if frame is None:
            self.unknown_frames += 1
            log.debug("no ground truth for frame %d", frame_id)
            return None
        return self.backend.detect(prompt, frame[0], frame[1])


class SceneIdRenderer:
    """``render_ids`` of a mesh scene: instance ids int32 (H, W) and z-depth float32 (H, W) m seen
    from a pose, through a noise-free raycast camera of ``camera`` (built at the first call: the BVH
    takes a moment)."""

    def __init__(self, scene: object, camera: object) -> None:
        self.scene = scene
        self.camera_cfg = camera
        self._camera: object | None = None
        self._lock = threading.Lock()

    def __call__(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        from sitl.world.camera import RaycastCamera

        with self._lock:
            if self._camera is None:
                self._camera = RaycastCamera(self.scene, self.camera_cfg, None, None, threads=1)  # type: ignore[arg-type]
            frame = self._camera.render(pose)  # type: ignore[attr-defined]
        return frame.instance_id, frame.depth_m
