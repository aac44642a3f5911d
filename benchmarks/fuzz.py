"""The long fuzz job: ``python benchmarks/fuzz.py --inputs 1000000 --target all --seed S --out DIR``.

Runs every target (or the ``--target`` ones) for ``--inputs`` inputs each, drawn from the seeded
mutation engine of :mod:`benchmarks.fuzzing` (same seed, same inputs), in ``--jobs`` processes
(one target per process at a time). Prints a progress line per target every ``--progress``
inputs and a final table (inputs, crashes, distinct crashes, inputs/s), writes
``DIR/report.json`` and every crashing input as ``DIR/<target>/<kind>-<sha1>.bin`` with its
traceback in the ``.txt`` beside it. Exit status 1 when any target crashed.

``--replay FILE ...`` runs saved inputs again (the target is the folder's name unless
``--target`` names one) and exits 1 if any still crashes.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
import traceback
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from benchmarks.fuzzing import TARGETS, Report, make, replay, run_target, target_rng  # noqa: E402


def _fuzz_one(job: tuple[str, int, int, str, int]) -> dict[str, object]:
    name, n_inputs, seed, out, every = job
    target = make(name)

    def progress(r: Report) -> None:
        print(
            f"[fuzz] {name}: {r.inputs}/{n_inputs} inputs, {r.crashes} crashes, {r.inputs_per_s:.0f}/s",
            flush=True,
        )

    try:
        report = run_target(
            target, n_inputs, target_rng(seed, name), seed, Path(out), progress=progress, progress_every=every
        )
    finally:
        target.close()
    if report.inputs % every:
        progress(report)
    return report.as_dict()


def _replay(paths: list[Path], target_name: str | None) -> int:
    still = 0
    targets: dict[str, object] = {}
    for path in paths:
        name = target_name or path.parent.name
        if name not in targets:
            targets[name] = make(name)
        err = replay(targets[name], path.read_bytes())  # type: ignore[arg-type]
        if err is None:
            print(f"{path}: passes")
        else:
            still += 1
            print(f"{path}: CRASH")
            traceback.print_exception(type(err), err, err.__traceback__, file=sys.stdout)
    return 1 if still else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--inputs", type=int, default=1_000_000, help="inputs per target")
    ap.add_argument("--target", default="all", help=f"comma-separated names or 'all' ({', '.join(TARGETS)})")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("fuzz-out"), help="report and crashing inputs go here")
    ap.add_argument("--jobs", type=int, default=1, help="processes (targets run in parallel)")
    ap.add_argument("--progress", type=int, default=50_000, help="progress line every this many inputs")
    ap.add_argument("--replay", type=Path, nargs="+", help="run saved crashing inputs again")
    args = ap.parse_args()
    if args.replay:
        return _replay(args.replay, None if args.target == "all" else args.target)
    names = list(TARGETS) if args.target == "all" else args.target.split(",")
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        print(f"fuzz.py: unknown target(s): {', '.join(unknown)}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = [(n, args.inputs, args.seed, str(args.out), args.progress) for n in names]
    t0 = time.time()
    if args.jobs > 1:
        with multiprocessing.get_context("spawn").Pool(min(args.jobs, len(jobs))) as pool:
            reports = pool.map(_fuzz_one, jobs, chunksize=1)
    else:
        reports = [_fuzz_one(j) for j in jobs]
    total = {
        "targets": reports,
        "inputs": sum(int(r["inputs"]) for r in reports),  # type: ignore[call-overload]
        "crashes": sum(int(r["crashes"]) for r in reports),  # type: ignore[call-overload]
        "seed": args.seed,
        "jobs": args.jobs,
        "wall_s": round(time.time() - t0, 1),
    }
    (args.out / "report.json").write_text(json.dumps(total, indent=2) + "\n")
    print(f"\n{'target':<20}{'inputs':>10}{'crashes':>9}{'distinct':>9}{'inputs/s':>10}{'seconds':>9}")
    for r in reports:
        print(
            f"{r['target']:<20}{r['inputs']:>10}{r['crashes']:>9}{r['distinct_crashes']:>9}"
            f"{r['inputs_per_s']:>10.0f}{r['seconds']:>9.0f}"
        )
        for kind, count in r["crash_kinds"].items():  # type: ignore[attr-defined]
            print(f"    {count:>8} x {kind}")
    print(
        f"total: {total['inputs']} inputs, {total['crashes']} crashes, report in {args.out / 'report.json'}"
    )
    return 1 if total["crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
