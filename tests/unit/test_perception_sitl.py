"""SITL detector backend: ground-truth masks, seeded noise model (misses, ghosts, confusions, hard classes)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from companion.perception.gate import gate_confidence
from companion.perception.protocol import DetectRequest
from sitl.config import DetectorNoiseConfig
from sitl.detector.backend import BackendError, SitlDetectorBackend
from sitl.detector.cli import LabelledInstance, LabelledScene

H, W = 360, 640

# cosine similarities measured with all-MiniLM-L6-v2 (rounded); unknown pairs are unrelated
_SIMS = {
    ("couch", "sofa"): 0.86,
    ("couch", "chair"): 0.56,
    ("couch", "grey sofa"): 0.62,
    ("couch", "red chair"): 0.5,
    ("chair", "sofa"): 0.61,
    ("mirror", "chair"): 0.3,
}


class FakeMatcher:
    """Table-driven similarity: identical or contained text = 1, table entries, else 0.1."""

    def similarity(self, prompt: str, descriptions: Sequence[str]) -> np.ndarray:
        out = []
        for d in descriptions:
            if prompt == d or prompt in d.split():
                out.append(1.0)
            else:
                out.append(_SIMS.get((prompt, d), _SIMS.get((d, prompt), 0.1)))
        return np.asarray(out, dtype=np.float32)


SCENE = LabelledScene(
    [
        LabelledInstance(1, "sofa", "grey sofa"),
        LabelledInstance(2, "chair", "red chair"),
        LabelledInstance(3, "mirror", "round mirror"),
    ],
    ["sofa", "chair", "mirror"],
)


def _frame(area_frac: dict[int, float], depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Instance image with instance k filling area_frac[k] of the frame in its own band of columns."""
    ids = np.zeros((H, W), dtype=np.int32)
    col = 0
    for k, frac in area_frac.items():
        cols = max(1, int(round(frac * W)))
        ids[:, col : col + cols] = k
        col += cols
    return ids, np.full((H, W), depth_m, dtype=np.float32)


def _backend(seed: int = 0, **noise: object) -> SitlDetectorBackend:
    return SitlDetectorBackend(
        SCENE, DetectorNoiseConfig(**noise), np.random.default_rng(seed), FakeMatcher()
    )


def test_noise_free_mask_is_the_instance_and_synonym_wins() -> None:
    """Without noise 'couch' returns exactly the sofa's pixels (not the chair), with its box."""
    ids, depth = _frame({1: 0.2, 2: 0.2}, 2.0)
    (det,) = _backend(enabled=False).detect("couch", ids, depth)
    assert det.instance_id == 1 and det.label == "couch"
    assert np.array_equal(det.mask, ids == 1)
    assert det.box_xyxy == (0, 0, 128, 360)
    assert 0.3 < det.score <= 0.95


def test_same_seed_same_detections() -> None:
    """The noise model draws only from the injected generator: equal seeds give equal outputs."""
    ids, depth = _frame({1: 0.05, 2: 0.05, 3: 0.01}, 3.0)
    a, b = _backend(seed=5, ghost_rate=0.3), _backend(seed=5, ghost_rate=0.3)
    for _ in range(30):
        da, db = a.detect("chair", ids, depth), b.detect("chair", ids, depth)
        assert [(d.instance_id, d.score, d.box_xyxy) for d in da] == [
            (d.instance_id, d.score, d.box_xyxy) for d in db
        ]


def _hit_rate(
    backend: SitlDetectorBackend, prompt: str, ids: np.ndarray, depth: np.ndarray, k: int, n: int = 400
) -> float:
    return sum(any(d.instance_id == k for d in backend.detect(prompt, ids, depth)) for _ in range(n)) / n


def test_misses_grow_with_distance_and_small_area() -> None:
    """A chair is found less often at 4.5 m than at 1 m, and a 0.1 % mask less often than a 5 % one."""
    b = _backend(seed=1, ghost_rate=0.0, confusion_rate=0.0)
    near = _hit_rate(b, "chair", *_frame({2: 0.05}, 1.0), k=2)
    far = _hit_rate(b, "chair", *_frame({2: 0.05}, 4.5), k=2)
    small = _hit_rate(b, "chair", *_frame({2: 0.001}, 1.0), k=2)
    assert near > far + 0.1
    assert near > small + 0.2


def test_ghosts_at_the_configured_rate() -> None:
    """ghost_rate = 1 adds a ghost (instance -1, score in range) to every frame; 0 never does."""
    ids, depth = _frame({2: 0.05}, 2.0)
    always = _backend(seed=2, ghost_rate=1.0)
    for _ in range(20):
        ghosts = [d for d in always.detect("sofa", ids, depth) if d.instance_id == -1]
        assert len(ghosts) == 1 and 0.2 <= ghosts[0].score <= 0.6 and ghosts[0].area_px > 0
    never = _backend(seed=2, ghost_rate=0.0, confusion_rate=0.0)
    assert all(d.instance_id != -1 for _ in range(50) for d in never.detect("sofa", ids, depth))


def test_confusion_with_close_category() -> None:
    """'couch' confuses the (similar) chair at confusion_rate = 1 and never at 0; unrelated mirrors never."""
    ids, depth = _frame({2: 0.1, 3: 0.1}, 1.5)
    confused = _backend(seed=3, confusion_rate=1.0, miss_base=0.0, miss_per_m=0.0, ghost_rate=0.0)
    hits = [d.instance_id for _ in range(20) for d in confused.detect("couch", ids, depth)]
    assert 2 in hits and 3 not in hits
    clean = _backend(seed=3, confusion_rate=0.0, ghost_rate=0.0)
    assert all(not clean.detect("couch", ids, depth) for _ in range(20))


def test_default_noise_keeps_small_mirrors_under_the_gate_sometimes() -> None:
    """With the defaults a far, small mirror often stays under tau = 0.3 while a near chair nearly always passes."""
    b = _backend(seed=4)
    mirror_ids, mirror_depth = _frame({3: 0.006}, 4.0)
    chair_ids, chair_depth = _frame({2: 0.08}, 2.0)
    n = 300
    mirror_pass = sum(
        gate_confidence(b.detect("mirror", mirror_ids, mirror_depth), H, W, 0.02) >= 0.3 for _ in range(n)
    )
    chair_pass = sum(
        gate_confidence(b.detect("chair", chair_ids, chair_depth), H, W, 0.02) >= 0.3 for _ in range(n)
    )
    assert 0 < mirror_pass < 0.5 * n
    assert chair_pass > 0.8 * n


def test_bad_ground_truth_is_a_backend_error() -> None:
    """Missing or mismatched instance arrays and negative ids raise BackendError (one line)."""
    b = _backend()
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    with pytest.raises(BackendError, match="instance_id"):
        b.detect_request(DetectRequest("chair", 1, rgb, {}))
    with pytest.raises(BackendError, match="match the image"):
        b.detect_request(DetectRequest("chair", 1, rgb, {"instance_id": np.zeros((4, 4), dtype=np.int32)}))
    with pytest.raises(BackendError, match="negative"):
        b.detect("chair", np.full((H, W), -1, dtype=np.int32), None)
    ids, depth = _frame({2: 0.1}, 2.0)
    dets = b.detect_request(DetectRequest("chair", 1, rgb, {"instance_id": ids, "depth_m": depth}))
    assert all(d.mask.shape == (H, W) for d in dets)


def test_unknown_instance_ids_are_ignored() -> None:
    """Pixels of ids the scene does not know (e.g. structure 0, stale ids) are never detected."""
    ids, depth = _frame({9: 0.3, 2: 0.1}, 2.0)
    ids[0, 0] = 2**31 - 1
    assert [d.instance_id for d in _backend(enabled=False).detect("chair", ids, depth)] == [2]


def test_frame_detector_keys_ground_truth_by_frame_id() -> None:
    """SitlFrameDetector answers for frames it holds (the last `capacity`) and None for unknown ids."""
    from sitl.detector.backend import SitlFrameDetector

    fd = SitlFrameDetector(_backend(enabled=False), capacity=2)
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    ids_sofa, depth = _frame({1: 0.2}, 2.0)
    ids_chair, _ = _frame({2: 0.2}, 2.0)
    fd.put(1, ids_sofa, depth)
    fd.put(2, ids_chair, depth)
    assert [d.instance_id for d in fd.detect("chair", 2, rgb) or []] == [2]
    assert fd.detect("chair", 1, rgb) == []
    fd.put(3, ids_chair, depth)
    assert fd.detect("chair", 1, rgb) is None and fd.unknown_frames == 1


def test_backend_reads_ground_truth_from_the_store_by_vehicle_and_frame() -> None:
    """Without arrays in the request the backend looks up (meta vehicle_id, frame_id); a late frame is awaited."""
    import threading

    from sitl.detector.backend import GroundTruthStore

    store = GroundTruthStore(capacity=4)
    b = SitlDetectorBackend(
        SCENE,
        DetectorNoiseConfig(enabled=False, stream_wait_ms=2000),
        np.random.default_rng(0),
        FakeMatcher(),
        store=store,
    )
    rgb = np.zeros((H, W, 3), dtype=np.uint8)
    ids_sofa, depth = _frame({1: 0.2}, 2.0)
    ids_chair, _ = _frame({2: 0.2}, 2.0)
    store.put(5, ids_sofa, depth, vehicle_id=1)
    store.put(5, ids_chair, depth, vehicle_id=2)
    got = b.detect_request(DetectRequest("chair", 5, rgb, {"vehicle_id": 2}))
    assert [d.instance_id for d in got] == [2]
    assert b.detect_request(DetectRequest("chair", 5, rgb, {"vehicle_id": 1})) == []
    late = threading.Timer(0.05, lambda: store.put(6, ids_chair, depth, vehicle_id=2))
    late.start()
    assert [d.instance_id for d in b.detect_request(DetectRequest("chair", 6, rgb, {"vehicle_id": 2}))] == [2]
    late.join()
    b.store_wait_ms = 0.0
    with pytest.raises(BackendError, match="vehicle 3 frame 5"):
        b.detect_request(DetectRequest("chair", 5, rgb, {"vehicle_id": 3}))
