"""A small evaluation end to end: every configuration, results.json / table.md / plots, resume, CLI, Ray.

These runs use the grid world of test_eval_runner.py (``--backends test_eval_runner:fake_backends``)
with the scripted agent and 2 subtasks of 60 ticks, so they check the harness, not GoalSwarm's numbers.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from sitl.eval.evaluate import evaluate
from sitl.eval.parallel import EpisodeStore

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from test_eval_runner import small_eval_config  # noqa: E402

from tests.conftest import child_env, goalswarm_argv  # noqa: E402

REF = "test_eval_runner:fake_backends"
NAMES = [
    "goalswarm",
    "single",
    "greedy",
    "no_shared_map",
    "random",
    "goalswarm_n1",
    "goalswarm_n4",
    "goalswarm_n8",
]


def _stats(res: dict) -> dict:
    """Per-config statistics without the wall-clock fields."""
    return {n: {k: v for k, v in c.items() if not k.startswith("wall_s")} for n, c in res["configs"].items()}


def _check_results(out: Path, n_seeds: int) -> dict:
    res = json.loads((out / "results.json").read_text())
    assert set(res["configs"]) == set(NAMES)
    for c in res["configs"].values():
        assert 0.0 <= c["sr"] <= 1.0 and 0.0 <= c["spl"] <= 1.0
        lo, hi = c["sr_ci95"]
        assert 0.0 <= lo <= c["sr"] <= hi <= 1.0
        assert c["n_subtasks"] == 2 * n_seeds
        assert c["avg_steps"] > 0
    assert set(res["paired"]) == set(NAMES) - {"goalswarm"}
    for p in res["paired"].values():
        assert p["ci95"][0] <= p["sr_diff_vs_goalswarm"] <= p["ci95"][1]
        assert p["n_pairs"] == 2 * n_seeds
    assert res["git"]
    main_table = (out / "table.md").read_text().split("\n\n")[1]  # then the per-subtask-index table
    assert main_table.count("\n| ") == len(NAMES)
    for png in ("sr_spl.png", "coverage.png", "trajectories.png"):
        assert (out / png).stat().st_size > 1000
    return res


@pytest.mark.slow
def test_small_eval_two_workers_and_resume(tmp_path: Path) -> None:
    """2 houses x 2 subtasks x all configurations on 2 worker processes; a rerun skips everything recorded;
    after losing records (an interrupted run) --report-only counts only complete seeds, and a rerun flies
    only the missing episodes."""
    cfg = small_eval_config()
    res = evaluate(cfg, [0, 1], 1, tmp_path, workers=2, backends_ref=REF)
    _check_results(tmp_path, 2)
    assert res["units"] == {"planned": 16, "recorded": 16, "ran": 16, "failed": 0}
    again = evaluate(cfg, [0, 1], 1, tmp_path, workers=1, backends_ref=REF)
    assert again["units"]["ran"] == 0
    assert _stats(again) == _stats(res)
    # simulate an interruption: keep 10 records and a torn last line
    # (records sorted by seed first: two workers write them in whichever order they finish)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    lines.sort(key=lambda line: (json.loads(line)["seed"], json.loads(line)["config"]))
    (tmp_path / "episodes.jsonl").write_text("\n".join(lines[:10]) + "\n" + lines[10][:40])
    store = EpisodeStore(tmp_path)
    assert len(store.load()) == 10 and store.bad_lines == 1
    partial = evaluate(cfg, [0, 1], 1, tmp_path, report_only=True, backends_ref=REF)
    assert partial["units"]["ran"] == 0 and partial["seeds"] == [0]  # seed 1 lacks configurations
    assert all(c["n_subtasks"] == 2 for c in partial["configs"].values())
    resumed = evaluate(cfg, [0, 1], 1, tmp_path, workers=1, backends_ref=REF)
    assert resumed["units"]["ran"] == 6
    assert _stats(resumed) == _stats(res)  # same seeds -> the same records again


def test_cli_eval(tmp_path: Path) -> None:
    """`goalswarm eval --config F --seeds 0-1 --out DIR` writes results.json; a bad seed range is one line, exit 2."""
    cfg = small_eval_config()
    f = tmp_path / "small.yaml"
    f.write_text(yaml.safe_dump(json.loads(cfg.model_dump_json())))
    env = child_env(PYTHONPATH=f"{HERE.parents[1]}:{HERE}")
    out = tmp_path / "run"
    argv = goalswarm_argv("eval", "--config", str(f), "--seeds", "0-1", "--workers", "1", "--out", str(out))
    argv += ["--backends", REF, "--configs", ",".join(NAMES)]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "| goalswarm |" in proc.stdout
    _check_results(out, 2)
    bad = subprocess.run(
        goalswarm_argv("eval", "--config", str(f), "--seeds", "9-3", "--out", str(out)),
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().count("\n") == 0 and "seed range" in bad.stderr


@pytest.mark.slow
def test_ray_local_cluster(tmp_path: Path) -> None:
    """The same episode list on a local Ray cluster (2 CPUs, loopback) gives the same results as processes."""
    pytest.importorskip("ray", reason="ray is an optional extra (pip install 'goalswarm[ray]')")
    cfg = small_eval_config().select(["goalswarm", "single"])
    a = evaluate(cfg, [0], 1, tmp_path / "mp", workers=1, backends_ref=REF)
    b = evaluate(cfg, [0], 1, tmp_path / "ray", workers=2, ray_address="local", backends_ref=REF)
    assert b["units"]["ran"] == 2 and b["units"]["failed"] == 0
    assert a["configs"].keys() == b["configs"].keys()
    for n in a["configs"]:
        for k in ("sr", "spl", "avg_steps", "false_stops", "collisions"):
            assert a["configs"][n][k] == b["configs"][n][k]


def _real_backends_ref() -> str:
    """The real Agent on the real world, detector backend and bus."""
    return "sitl.eval.backends:default_backends"


@pytest.mark.slow
def test_small_eval_real_world(tmp_path: Path) -> None:
    """configs/eval/smoke.yaml (2 subtasks of 15 ticks, 90x160 camera) on 2 procedural houses x all
    configurations with the real world, detector backend and bus writes a valid results.json."""
    from companion.config import load_config
    from sitl.eval.config import EvalConfig

    cfg = load_config(HERE.parents[1] / "configs" / "eval" / "smoke.yaml", EvalConfig)
    res = evaluate(cfg, [0, 1], 1, tmp_path, workers=2, backends_ref=_real_backends_ref())
    assert res["units"]["failed"] == 0, (tmp_path / "errors.jsonl").read_text()
    _check_results(tmp_path, 2)


@pytest.mark.slow
def test_real_world_is_deterministic(tmp_path: Path) -> None:
    """The same (config, seed, episode) on the real world twice gives identical records."""
    from companion.config import load_config
    from sitl.eval.config import EvalConfig
    from sitl.eval.parallel import resolve_backends
    from sitl.eval.runner import SceneCache, run_unit

    b = resolve_backends(_real_backends_ref())
    cfg = load_config(HERE.parents[1] / "configs" / "eval" / "smoke.yaml", EvalConfig)
    recs = []
    for _ in range(2):
        rec = run_unit(cfg, "goalswarm", 3, 0, b, SceneCache(b)).record
        rec.pop("wall_s")
        recs.append(rec)
    assert recs[0] == recs[1]
