"""The lockstep benchmarks run the shipped loop end to end (smoke runs; their speed is not checked here).

``bench_sim``, ``bench_large`` and ``bench_memory`` drive the real Agent through the eval runner
behind a timing wrapper; a change of the runner's agent interface once broke them at the first
coverage sample (tick 25), and again when the runner began reading the agents' counters, without
any test noticing.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


METRICS = {
    "bench_sim": ("sim_agent_steps_per_s", "companion_tick_ms_p50", "sim_scripted_agent_steps_per_s"),
    "bench_large": ("sync_bytes_p50_large", "sync_full_bytes_large"),
    "bench_memory": ("memory_requery_ms_p50", "memory_bytes"),
}


@pytest.mark.slow
def test_lockstep_benchmarks_quick_run_reports_their_metrics(tmp_path: Path) -> None:
    """One ``run.py --quick`` process runs the three benchmarks (one interpreter and text-matcher
    load for all); each reports its metrics, finite and positive."""
    out = tmp_path / "bench.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT), HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "run.py"),
            "--quick",
            "--only",
            *sorted(METRICS),
            "--json",
            str(out),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["failed"] == []
    metrics = result["metrics"]
    for bench, names in METRICS.items():
        for name in names:
            assert name in metrics and math.isfinite(metrics[name]) and metrics[name] > 0, (
                bench,
                name,
                metrics,
            )
