"""The eval configs: shipped YAML files load, overrides reach the companion config, bad input is one line."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion.config import ConfigError, load_config, parse_config
from sitl.eval.config import EvalConfig

ROOT = Path(__file__).resolve().parents[2]
TABLE_I = {"goalswarm": 2, "single": 1, "greedy": 2, "no_shared_map": 2, "random": 2}
SWEEP = {"goalswarm_n1": 1, "goalswarm_n4": 4, "goalswarm_n8": 8}


@pytest.mark.parametrize("name", ["ablations.yaml", "smoke.yaml"])
def test_shipped_eval_configs(name: str) -> None:
    """Both files name the paper's Table I configurations and the agent-count sweep (the benchmark
    also the memory ablation of issue 16)."""
    cfg = load_config(ROOT / "configs" / "eval" / name, EvalConfig)
    extra = {"goalswarm_no_memory": 2} if name == "ablations.yaml" else {}
    assert {n: s.n_agents for n, s in cfg.configs.items()} == {**TABLE_I, **SWEEP, **extra}
    assert cfg.baseline == "goalswarm"
    for n, spec in cfg.configs.items():
        assert cfg.companion_config(n).strategy == spec.strategy


def test_ablations_defaults() -> None:
    """The benchmark config keeps the paper's budget and the documented seed splits."""
    cfg = load_config(ROOT / "configs" / "eval" / "ablations.yaml", EvalConfig)
    assert cfg.subtasks_per_episode == 5
    assert cfg.companion_config("goalswarm").timing.subtask_budget_ticks == 500
    assert (cfg.dev_seeds.first, cfg.dev_seeds.last) == (0, 999)
    assert (cfg.val_unseen_seeds.first, cfg.val_unseen_seeds.last) == (10000, 10024)


def test_overrides_merge() -> None:
    """Global then per-configuration overrides are deep-merged into the companion config."""
    cfg = EvalConfig(
        configs={"a": {"strategy": "greedy", "n_agents": 2, "overrides": {"navigation": {"d_safe_m": 0.7}}}},
        baseline="a",
        companion={"timing": {"subtask_budget_ticks": 40}, "navigation": {"stuck_ticks": 5}},
    )
    c = cfg.companion_config("a")
    assert c.strategy == "greedy"
    assert c.timing.subtask_budget_ticks == 40 and c.timing.dt_s == 0.25
    assert c.navigation.d_safe_m == 0.7 and c.navigation.stuck_ticks == 5


def test_bad_eval_config_is_one_line(tmp_path: Path) -> None:
    """Unknown keys, an unknown baseline, a bad override or an unknown --configs name are one-line errors."""
    f = tmp_path / "e.yaml"
    f.write_text("configs:\n  a: {strategy: goalswarm, n_agents: 2, colour: red}\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(f, EvalConfig)
    f.write_text("baseline: zzz\nconfigs:\n  a: {strategy: goalswarm, n_agents: 2}\n")
    with pytest.raises(ConfigError, match="baseline"):
        load_config(f, EvalConfig)
    # a bad override fails when the eval config is read, not later in each unit (issue 19)
    bad = {"configs": {"a": {"strategy": "goalswarm", "n_agents": 2, "overrides": {"map": {"cell_m": -1}}}}}
    with pytest.raises(ConfigError) as info:
        parse_config({**bad, "baseline": "a"}, EvalConfig, "e.yaml")
    assert "\n" not in str(info.value) and "eval config 'a': map.cell_m" in str(info.value)
    cfg = EvalConfig(configs={"a": {"strategy": "goalswarm", "n_agents": 2}}, baseline="a")
    with pytest.raises(ConfigError, match="unknown configuration"):
        cfg.select(["b"])


def test_no_memory_ablation() -> None:
    """goalswarm_no_memory is goalswarm with the keyframe memory off (issue 16), paired with it."""
    cfg = load_config(ROOT / "configs" / "eval" / "ablations.yaml", EvalConfig)
    on, off = cfg.companion_config("goalswarm"), cfg.companion_config("goalswarm_no_memory")
    assert on.memory.enabled and not off.memory.enabled
    assert off.model_copy(update={"memory": on.memory}) == on
    assert cfg.configs["goalswarm_no_memory"].n_agents == cfg.configs["goalswarm"].n_agents


def test_behaviour_ablations_are_goalswarm_with_one_switch_off() -> None:
    """configs/eval/behaviours.yaml samples the benchmark's episodes (same sampling fields as
    ablations.yaml), and each row differs from goalswarm only in its own section."""
    bench = load_config(ROOT / "configs" / "eval" / "ablations.yaml", EvalConfig)
    beh = load_config(ROOT / "configs" / "eval" / "behaviours.yaml", EvalConfig)
    for field in (
        "subtasks_per_episode",
        "max_agents",
        "start_radius_m",
        "start_min_sep_m",
        "start_clearance_m",
        "first_goal_min_geodesic_m",
        "viewpoint_radius_m",
        "success_radius_m",
    ):
        assert getattr(beh, field) == getattr(bench, field), field
    assert beh.companion_config("goalswarm") == bench.companion_config("goalswarm")
    base = beh.companion_config("goalswarm")
    switched = {
        "goalswarm_no_handoff": "bidding",
        "goalswarm_no_search": "agent",
        "goalswarm_old_safety": "safety",
        "goalswarm_no_check": "verify",
        "goalswarm_no_lookaround": "agent",
    }
    assert set(beh.configs) == {"goalswarm", *switched}
    for name, section in switched.items():
        c = beh.companion_config(name)
        assert getattr(c, section) != getattr(base, section), name
        assert c.model_copy(update={section: getattr(base, section)}) == base, name
