"""The lockstep benchmark runs the shipped loop end to end (smoke run; its speed is not checked here).

``benchmarks/bench_sim.py`` drives the real Agent through the eval runner; a change of the runner's
agent interface once broke it at the first coverage sample (tick 25) without any test noticing.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bench_sim_quick_runs_and_reports_every_metric(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT), HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "run.py"),
            "--quick",
            "--only",
            "bench_sim",
            "--json",
            str(out),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["failed"] == []
    metrics = result["metrics"]
    for name in ("sim_agent_steps_per_s", "companion_tick_ms_p50", "sim_scripted_agent_steps_per_s"):
        assert name in metrics and math.isfinite(metrics[name]) and metrics[name] > 0, name
