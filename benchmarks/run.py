"""Performance benchmarks: ``python benchmarks/run.py --json F``.

Each ``benchmarks/bench_*.py`` module exposes ``run(quick: bool) -> dict[str, float]`` and optionally
``THREADS_USED: dict[str, int]``. This script runs them all (or those named with ``--only``) and writes
``{"metrics": {...}, "machine": {"cores": n, "threads_used": {...}}, "date": ..., "git": ...}``.
Not part of the test suite: speed targets are measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import json
import os
import subprocess
import sys
import traceback
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def _git() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the results here")
    ap.add_argument("--only", nargs="*", help="benchmark module names (e.g. bench_render)")
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    args = ap.parse_args()
    names = sorted(p.stem for p in HERE.glob("bench_*.py"))
    if args.only:
        unknown = set(args.only) - set(names)
        if unknown:
            print(f"run.py: unknown benchmark(s): {', '.join(sorted(unknown))}", file=sys.stderr)
            return 2
        names = [n for n in names if n in args.only]
    metrics: dict[str, float] = {}
    threads: dict[str, int] = {}
    failed: list[str] = []
    for name in names:
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        try:
            mod = importlib.import_module(name)
            out = mod.run(quick=args.quick)
            metrics.update({k: float(v) for k, v in out.items()})
            threads.update(getattr(mod, "THREADS_USED", {}))
        except Exception:  # a broken benchmark is reported, the others still run
            traceback.print_exc()
            failed.append(name)
    result = {
        "metrics": metrics,
        "machine": {"cores": os.cpu_count() or 1, "threads_used": threads},
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "git": _git(),
        "failed": failed,
    }
    text = json.dumps(result, indent=2, sort_keys=True)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
