"""Aggregation into results.json on hand-built records: SR, Wilson interval, SPL, paired differences."""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl.eval.config import EvalConfig
from sitl.eval.report import aggregate, coverage_curve, write_table


def _rec(config: str, seed: int, wins: list[bool], spl: float = 0.5) -> dict:
    return {
        "config": config,
        "seed": seed,
        "episode": 0,
        "strategy": config,
        "n_agents": 2,
        "ticks": 10 * len(wins),
        "coverage": [[10, 0.2], [20, 0.5]],
        "subtasks": [
            {
                "index": k,
                "category": "chair",
                "success": w,
                "stopped": True,
                "false_stop": not w,
                "steps": 10,
                "spl": spl if w else 0.0,
                "collisions": 1,
                "team_path_m": 25.0,
                "min_clearance_m": 0.03 if k == 0 else 0.2,
                "clearance_hist_cm": [0, 0, 0, 1] + [0] * 16 + [99] + [0] * 30,
                "idle_drone_ticks": 3,
                "first_exploit_tick": 4 + k if w else None,
                "goals_announced": 1 if w else 0,
                "peer_goals": 0,
            }
            for k, w in enumerate(wins)
        ],
    }


def test_aggregate_paired(tmp_path: Path) -> None:
    """goalswarm 6/10 vs single 3/10 on the same subtasks: SR, Wilson bounds, paired difference -0.3."""
    cfg = EvalConfig(
        configs={
            "goalswarm": {"strategy": "goalswarm", "n_agents": 2},
            "single": {"strategy": "single", "n_agents": 1},
        },
        bootstrap_samples=500,
    )
    recs = [
        _rec("goalswarm", 0, [True] * 5),
        _rec("goalswarm", 1, [True, False, False, False, False]),
        _rec("single", 0, [True, True, True, False, False]),
        _rec("single", 1, [False] * 5),
    ]
    res = aggregate(recs, cfg, [0, 1], 1)
    g, s = res["configs"]["goalswarm"], res["configs"]["single"]
    assert g["sr"] == pytest.approx(0.6) and s["sr"] == pytest.approx(0.3)
    assert g["sr_ci95"] == pytest.approx([0.3127, 0.8318], abs=1e-3)
    assert g["spl"] == pytest.approx(0.3) and g["false_stops"] == 4 and g["collisions"] == 10
    assert g["n_subtasks"] == 10 and g["avg_steps"] == 10.0
    p = res["paired"]["single"]
    assert p["sr_diff_vs_goalswarm"] == pytest.approx(-0.3)
    assert p["ci95"][0] <= -0.3 <= p["ci95"][1] and p["n_pairs"] == 10
    assert "goalswarm" not in res["paired"]
    assert res["seeds"] == [0, 1]
    text = write_table(res, tmp_path).read_text()
    assert "| single | single | 1 | 30.0 [" in text
    # contacts and clearance: 1 contact per subtask over 25 m of team path; 1 % of the ticks at 3 cm
    assert g["contacts_per_subtask"] == 1.0 and g["contacts_per_100m"] == pytest.approx(4.0)
    assert g["subtasks_without_contact"] == 0
    assert g["min_clearance_m_p01"] == pytest.approx(0.03) and g["min_clearance_m"] == pytest.approx(0.03)
    # per subtask index: goalswarm won subtask 1 in both episodes, subtasks 2-5 in one of two
    by = g["by_subtask"]
    assert [b["index"] for b in by] == [0, 1, 2, 3, 4] and all(b["n"] == 2 for b in by)
    assert [b["sr"] for b in by] == [1.0, 0.5, 0.5, 0.5, 0.5]
    assert g["sr_first"] == 1.0 and g["spl_first"] == pytest.approx(0.5)
    assert by[1]["spl"] == pytest.approx(0.25) and by[1]["false_stops"] == 1
    assert s["sr_first"] == 0.5 and [b["sr"] for b in s["by_subtask"]] == [0.5, 0.5, 0.5, 0.0, 0.0]
    assert "| goalswarm | 100.0 / 0.500 | 50.0 / 0.250 |" in text
    # around the goal: 3 idle drone-ticks per subtask; goalswarm flew to a goal in its 6 won subtasks,
    # at subtask ticks 4, 5, 6, 7, 8 (episode 0) and 4 (episode 1): median 5.5
    assert g["idle_drone_ticks"] == 30 and g["with_exploit"] == 6 and g["first_exploit_tick_p50"] == 5.5
    assert g["goals_announced"] == 6 and g["peer_goals"] == 0
    assert by[0]["first_exploit_tick_p50"] == 4.0 and by[1]["with_exploit"] == 1
    assert "| goalswarm | 30 | 6 | 6 | 6 | 0 |" in text


def test_clearance_quantile_is_the_lower_bin_edge() -> None:
    """Quantiles of the 1 cm clearance histogram are bin lower edges; the last bin is 50 cm or more."""
    from sitl.eval.report import clearance_quantile_m

    h = [0] * 51
    h[5], h[20], h[50] = 2, 97, 1
    assert clearance_quantile_m(h, 0.01) == pytest.approx(0.05)
    assert clearance_quantile_m(h, 0.5) == pytest.approx(0.20)
    assert clearance_quantile_m(h, 1.0) == pytest.approx(0.50)
    assert clearance_quantile_m([0] * 51, 0.01) is None


def test_coverage_curve_holds_last_value() -> None:
    """An episode that ended at tick 20 keeps its last coverage; before the first sample it is 0."""
    import numpy as np

    recs = [{"coverage": [[10, 0.2], [20, 0.5]]}, {"coverage": [[10, 0.4], [20, 0.6], [30, 0.9]]}]
    got = coverage_curve(recs, np.array([0, 10, 20, 30]))
    assert got == pytest.approx([0.0, 0.3, 0.55, 0.7])
