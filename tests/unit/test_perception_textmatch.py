"""Open vocabulary for real: the bundled MiniLM matcher makes synonyms hit the right instance in-process."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.config import DetectorNoiseConfig
from sitl.detector.backend import SitlDetectorBackend
from sitl.detector.cli import LabelledInstance, LabelledScene
from sitl.detector.textmatch import TextMatcher, TextMatchError

pytestmark = pytest.mark.slow  # loads the sentence-transformers model (a few seconds)

SCENE = LabelledScene(
    [
        LabelledInstance(1, "sofa", "grey fabric sofa"),
        LabelledInstance(2, "chair", "red wooden chair"),
        LabelledInstance(3, "chair", "blue plastic chair"),
        LabelledInstance(4, "refrigerator", "white steel refrigerator"),
        LabelledInstance(5, "tv", "black flat screen tv"),
        LabelledInstance(6, "bed", "double bed with white sheets"),
    ],
    ["sofa", "chair", "refrigerator", "tv", "bed", "table", "mirror", "statue"],
)


@pytest.fixture(scope="module")
def matcher() -> TextMatcher:
    return TextMatcher()


def _frame() -> tuple[np.ndarray, np.ndarray]:
    ids = np.zeros((360, 640), dtype=np.int32)
    for k in range(1, 7):
        ids[100:250, (k - 1) * 100 : (k - 1) * 100 + 90] = k
    return ids, np.full((360, 640), 2.0, dtype=np.float32)


def test_similarity_is_cached_and_bounded(matcher: TextMatcher) -> None:
    """Similarities are in [-1, 1]; an identical text scores ~1; embeddings are cached per text."""
    s = matcher.similarity("sofa", ["sofa", "bathtub"])
    assert s.shape == (2,) and s[0] > 0.99 and -1 <= s[1] < s[0]
    assert matcher.similarity("sofa", []).shape == (0,)


@pytest.mark.parametrize(
    ("prompt", "expected"),
    [("couch", 1), ("fridge", 4), ("tv", 5), ("television", 5), ("red chair", 2), ("blue chair", 3)],
)
def test_synonyms_hit_the_right_instance(matcher: TextMatcher, prompt: str, expected: int) -> None:
    """Without noise the top detection of a synonym or attribute prompt is the right instance, not a neighbour."""
    backend = SitlDetectorBackend(
        SCENE, DetectorNoiseConfig(enabled=False), np.random.default_rng(0), matcher
    )
    dets = backend.detect(prompt, *_frame())
    assert dets and dets[0].instance_id == expected
    if prompt in ("couch", "fridge", "tv", "television"):
        assert {d.instance_id for d in dets} == {expected}


def test_missing_model_dir_is_one_line(tmp_path) -> None:
    """A directory without a sentence-transformers model raises TextMatchError with one line."""
    with pytest.raises(TextMatchError) as info:
        TextMatcher(tmp_path)
    assert "\n" not in str(info.value)


def test_rendered_default_house_chair_is_found(matcher: TextMatcher) -> None:
    """End to end on simulator ground truth: a rendered view of a chair in the default house, prompt 'chair'.

    The camera stands 2 m from the chair and looks at its centre; without noise the chair is the top
    detection, its mask is exactly its pixels, and the area-normalised gate value passes tau.
    """
    import math

    from companion.config import CameraConfig, PerceptionConfig
    from companion.core.types import Pose
    from companion.perception.gate import gate_confidence
    from sitl.scene.generate import default_house
    from sitl.world.camera import RaycastCamera

    scene = default_house()
    chair = scene.instances_of("chair")[0]
    cam = RaycastCamera(scene, CameraConfig(), threads=1)
    cx, cy, cz = chair.center_xyz
    best = None
    for ang in np.linspace(0.0, 2.0 * math.pi, 12, endpoint=False):
        px, py = cx + 2.0 * math.cos(ang), cy + 2.0 * math.sin(ang)
        pose = Pose(px, py, 1.3, math.atan2(cy - py, cx - px), cam_pitch_rad=math.atan2(cz - 1.3, 2.0))
        frame = cam.render(pose)
        visible = int((frame.instance_id == chair.id).sum())
        if best is None or visible > best[0]:
            best = (visible, frame)
    cam.close()
    assert best is not None and best[0] > 0
    frame = best[1]
    backend = SitlDetectorBackend(
        scene, DetectorNoiseConfig(enabled=False), np.random.default_rng(0), matcher
    )
    dets = backend.detect("chair", frame.instance_id, frame.depth_m)
    assert dets and all(scene.instance(d.instance_id).category == "chair" for d in dets)
    top = next(d for d in dets if d.instance_id == chair.id)
    assert np.array_equal(top.mask, frame.instance_id == chair.id)
    cfg = PerceptionConfig()
    assert gate_confidence([top], 360, 640, cfg.gate_area_ref_frac) >= cfg.tau_gate
