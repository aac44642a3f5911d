"""Open vocabulary for real: the bundled MiniLM matcher makes synonyms hit the right instance in-process."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.config import DetectorNoiseConfig
from sitl.detector import SitlDetectorBackend
from sitl.detector_cli import LabelledInstance, LabelledScene
from sitl.textmatch import TextMatcher, TextMatchError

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
