"""`goalswarm demo` writes its summary and images; on the real default house when the simulator is present."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from tests.conftest import child_env, goalswarm_argv

HERE = Path(__file__).resolve().parent
ENTRY = goalswarm_argv()


def _check(runs: Path) -> dict:
    (out,) = list(runs.glob("demo-*"))
    for f in ("trajectories.png", "map.png", "summary.md", "summary.json"):
        assert (out / f).stat().st_size > 100, f
    s = json.loads((out / "summary.json").read_text())
    assert s["target"] == "chair" and s["drones"] == 2
    assert 0.0 <= s["spl"] <= 1.0 and s["steps"] >= 1
    return s


def test_demo_grid_world(tmp_path: Path) -> None:
    """The demo command on the grid world of test_eval_runner: prints SR/SPL/steps and writes runs/demo-*/."""
    env = child_env(PYTHONPATH=f"{HERE.parents[1]}:{HERE}")
    argv = [
        *ENTRY,
        "demo",
        "--runs",
        str(tmp_path),
        "--ticks",
        "80",
        "--backends",
        "test_eval_runner:fake_backends",
    ]
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "SR " in proc.stdout and "SPL " in proc.stdout and "steps " in proc.stdout
    _check(tmp_path)


@pytest.mark.slow
def test_demo_default_house(tmp_path: Path) -> None:
    """`goalswarm demo` on the default house with the real world, detector backend, bus and Agent
    (budget cut to 40 ticks to keep the suite fast; the full demo uses 500)."""
    proc = subprocess.run(
        [*ENTRY, "demo", "--runs", str(tmp_path)],
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    _check(tmp_path)
