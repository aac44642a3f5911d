"""``goalswarm eval``: the benchmark of GoalSwarm and its ablations (DESIGN §5, §6).

Runs every configuration of the eval config on the same episode list (scene seeds x episodes),
in worker processes (``--workers``) or on a Ray cluster (``--ray ADDRESS``, ``local`` starts one
in-process), with a progress bar; resumable into the same ``--out`` folder.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from companion.cli import CliError
from companion.config import load_config
from sitl.eval.config import EvalConfig
from sitl.eval.episodes import parse_seed_range
from sitl.eval.progress import eval_progress, progress_wanted

__all__ = ["build_parser", "run"]

logger = logging.getLogger(__name__)


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm eval``."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument(
        "--config", type=Path, default=Path("configs/eval/ablations.yaml"), help="eval config YAML"
    )
    p.add_argument(
        "--seeds", default="10000-10024", help="inclusive range of scene seeds A-B (default: val-unseen)"
    )
    p.add_argument("--episodes", type=int, default=1, help="episodes per seed (default 1)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--out", type=Path, required=True, help="output folder (resumable)")
    p.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster (host:port, 'auto', or 'local')")
    p.add_argument("--configs", help="comma-separated subset of configuration names")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="write results.json/table.md/plots from what DIR holds (seeds complete for every config), run nothing",
    )
    p.add_argument(
        "--backends",
        default="sitl.eval.backends:default_backends",
        help="module:function building the simulated parts (default: the real world and Agent)",
    )
    return p


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; prints the table."""
    from sitl.eval.evaluate import RunDirError, evaluate

    if args.episodes < 1:
        raise CliError("--episodes must be >= 1")
    if args.workers < 1:
        raise CliError("--workers must be >= 1")
    if args.out.exists() and not args.out.is_dir():
        raise CliError(f"--out {args.out}: exists and is not a folder (give the run's output folder)")
    try:
        seeds = parse_seed_range(args.seeds)
    except ValueError as err:
        raise CliError(str(err)) from None
    eval_cfg = load_config(args.config, EvalConfig)
    if args.configs:
        eval_cfg = eval_cfg.select([n.strip() for n in args.configs.split(",") if n.strip()])
    if args.ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise CliError("--ray needs the 'ray' package (pip install 'goalswarm[ray]')") from None
    progress = eval_progress(progress_wanted(args.no_progress))
    state: dict[str, Any] = {}

    def on_start(total: int, done: int) -> None:
        state["task"] = progress.add_task(f"{len(eval_cfg.configs)} configs", total=total, completed=done)
        if done and not args.report_only:
            print(f"resuming: {done}/{total} episodes already in {args.out}", file=sys.stderr)

    def on_done(key: tuple[str, int, int], ok: bool) -> None:
        progress.advance(state["task"])
        if not progress.disable:
            return
        print(f"  {'done' if ok else 'FAILED'} {key[0]} seed {key[1]} episode {key[2]}", file=sys.stderr)

    try:
        with progress:
            results = evaluate(
                eval_cfg,
                seeds,
                args.episodes,
                args.out,
                workers=args.workers,
                ray_address=args.ray,
                backends_ref=args.backends,
                on_start=on_start,
                on_done=on_done,
                report_only=args.report_only,
            )
    except RunDirError as err:
        raise CliError(str(err)) from None
    print((args.out / "table.md").read_text(encoding="utf-8"))
    units = results["units"]
    print(
        f"results: {args.out / 'results.json'} ({units['recorded']}/{units['planned']} episodes, {units['failed']} failed)"
    )
    return 1 if units["failed"] else 0
