"""Short fuzz run: every target of :mod:`benchmarks.fuzzing` for a few seconds (the long job is ``benchmarks/fuzz.py``).

Metrics: ``fuzz_crashes`` (all targets together; the target is 0) and ``fuzz_inputs`` (inputs
run in total), plus ``fuzz_<target>_inputs_per_s``. Seed 0, the same inputs every run (how many
fit in the time depends on the machine). Crashing inputs are saved under
``$TMPDIR/goalswarm-bench-fuzz/`` and listed on stderr.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from benchmarks.fuzzing import TARGETS, make, run_target, target_rng

THREADS_USED = {"bench_fuzz": 1}

SECONDS_PER_TARGET = 4.0
QUICK_SECONDS_PER_TARGET = 1.5
SEED = 0


def run(quick: bool = False) -> dict[str, float]:
    """Fuzz each target for a few seconds; total crashes and inputs."""
    budget = QUICK_SECONDS_PER_TARGET if quick else SECONDS_PER_TARGET
    out_dir = Path(tempfile.gettempdir()) / "goalswarm-bench-fuzz"
    metrics: dict[str, float] = {"fuzz_crashes": 0.0, "fuzz_inputs": 0.0}
    for name in TARGETS:
        target = make(name)
        try:
            r = run_target(target, 10**9, target_rng(SEED, name), SEED, out_dir, time_budget_s=budget)
        finally:
            target.close()
        metrics["fuzz_crashes"] += r.crashes
        metrics["fuzz_inputs"] += r.inputs
        metrics[f"fuzz_{name}_inputs_per_s"] = round(r.inputs_per_s, 1)
        for f in r.crash_files:
            print(f"bench_fuzz: {name} crashed, input saved as {f}", file=sys.stderr)
    return metrics


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
