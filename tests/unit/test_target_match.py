"""Free-text targets resolve to a scene category with the SITL detector's own matcher (sitl/detector/textmatch.py):
`demo --target fridge` searches the refrigerator, launch says which category its goal matched."""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np
import pytest

from companion.cli import CliError
from companion.mission_config import MissionConfig
from sitl.detector.textmatch import TextMatcher, TextMatchError, match_category
from sitl.eval.config import EvalConfig
from sitl.eval.demo_cli import target_category
from sitl.launch import goal_category


class TableMatcher:
    """Similarities from a table (prompt, text) -> value; everything else 0."""

    def __init__(self, table: dict[tuple[str, str], float]) -> None:
        self.table = table
        self.calls = 0

    def similarity(self, prompt: str, texts: Sequence[str]) -> np.ndarray:
        self.calls += 1
        return np.array([self.table.get((prompt, t), 0.0) for t in texts], dtype=np.float32)


def test_match_category_rule() -> None:
    """Best category at or above the threshold; an exact name needs no model; below: none, closest named."""
    m = TableMatcher({("fridge", "refrigerator"): 0.96, ("fridge", "cabinet"): 0.48, ("ufo", "lamp"): 0.3})
    got = match_category(m, "Fridge ", ["cabinet", "refrigerator"], 0.45)
    assert (got.category, got.best) == ("refrigerator", "refrigerator")
    assert got.describe() == "'Fridge ' matches category 'refrigerator' (similarity 0.96)"
    none = match_category(m, "ufo", ["lamp", "cabinet"], 0.45)
    assert none.category is None and none.describe() == (
        "'ufo' matches no category (closest 'lamp', similarity 0.30 < match threshold 0.45)"
    )
    calls = m.calls
    assert match_category(m, "lamp", ["lamp"], 0.45).category == "lamp" and m.calls == calls


@pytest.fixture(scope="module")
def matcher() -> TextMatcher:
    try:
        return TextMatcher()
    except TextMatchError as err:  # pragma: no cover - the model ships as a dependency
        pytest.skip(str(err))


@pytest.fixture(scope="module")
def house() -> SimpleNamespace:
    """The default house's vocabulary and the categories it holds (no ground-truth rasters needed)."""
    from sitl.scene.generate import default_house

    scene = default_house()
    truth = SimpleNamespace(footprints={i.category: None for i in scene.instances})
    return SimpleNamespace(scene=scene, truth=truth)


@pytest.mark.parametrize(
    ("target", "category"),
    [("fridge", "refrigerator"), ("red sofa", "sofa"), ("couch", "sofa"), ("chair", "chair")],
)
def test_demo_target_free_text(
    matcher: TextMatcher, house: SimpleNamespace, target: str, category: str
) -> None:
    cfg = EvalConfig(configs={"demo": {"strategy": "goalswarm", "n_agents": 2}}, baseline="demo")
    assert target_category(target, house.scene, house.truth, cfg, matcher) == category


def test_demo_target_refused_with_reason(matcher: TextMatcher, house: SimpleNamespace) -> None:
    """A phrase matching nothing, or a category the house lacks: one line saying which and what it has."""
    cfg = EvalConfig(configs={"demo": {"strategy": "goalswarm", "n_agents": 2}}, baseline="demo")
    with pytest.raises(
        CliError, match=r"^--target 'spaceship' matches no category \(closest '\w+', similarity"
    ):
        target_category("spaceship", house.scene, house.truth, cfg, matcher)
    with pytest.raises(
        CliError,
        match=r"^--target 'statue' matches category 'statue' .*, but the default house has none \(it has: bathtub, bed,",
    ):
        target_category("statue", house.scene, house.truth, cfg, matcher)


def test_launch_says_which_category_the_goal_matched(matcher: TextMatcher, house: SimpleNamespace) -> None:
    line = goal_category(MissionConfig(goal="fridge"), house.scene, matcher)
    assert line.startswith("goal 'fridge' matches category 'refrigerator' (similarity 0.9")
    assert goal_category(MissionConfig(goal="statue"), house.scene, matcher).startswith(
        "goal 'statue' matches category 'statue' (similarity 1.00); the scene has none (it has: "
    )
    assert goal_category(MissionConfig(goal="spaceship"), house.scene, matcher).startswith(
        "warning: goal 'spaceship' matches no category"
    )
