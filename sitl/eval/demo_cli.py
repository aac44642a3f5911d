"""``goalswarm demo``: 2 drones search the built-in default house for "chair", in lockstep.

Needs no files, servers or network: the scene is ``sitl.scene.generate.default_house()``, the
detector is the SITL backend in-process, the swarm bus is in memory. Prints SR / SPL / steps and
writes the fused map, the trajectories and a summary under ``runs/demo-<UTC timestamp>/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import logging
import time
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from companion.cli import CliError  # noqa: E402
from companion.config import check_strategy, parse_config  # noqa: E402
from sitl.eval.config import EvalConfig  # noqa: E402
from sitl.eval.progress import demo_progress, progress_wanted  # noqa: E402

__all__ = ["build_parser", "run"]

logger = logging.getLogger(__name__)


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm demo``."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument(
        "--target",
        default="chair",
        help="object to search for, free text matched to a category as the detector does (default: chair)",
    )
    p.add_argument("--drones", type=int, default=2, help="number of drones (default 2)")
    p.add_argument("--episode", type=int, default=0, help="episode index: start poses (default 0)")
    p.add_argument(
        "--ticks", type=int, default=None, help="tick budget (default: timing.subtask_budget_ticks)"
    )
    p.add_argument("--strategy", default="goalswarm", help="allocation strategy (default goalswarm)")
    p.add_argument(
        "--runs", type=Path, default=Path("runs"), help="parent folder of the output (default runs/)"
    )
    p.add_argument(
        "--backends",
        default="sitl.eval.backends:default_backends",
        help="module:function building the simulated parts (default: the real world and Agent)",
    )
    p.add_argument(
        "--no-progress", action="store_true", help="no progress bar (shown when stderr is a terminal)"
    )
    return p


def _demo_config(args: argparse.Namespace) -> EvalConfig:
    """The one-configuration eval config of the demo; ConfigError (one line) for a bad flag value."""
    if args.drones < 1 or args.drones > 16:
        raise CliError("--drones must be in 1..16")
    if args.ticks is not None and args.ticks < 1:
        raise CliError("--ticks must be >= 1")
    if not args.target.strip():
        raise CliError("--target must not be empty")
    try:
        check_strategy(args.strategy)
    except ValueError as err:
        raise CliError(f"--strategy: {err}") from None
    companion: dict[str, Any] = {}
    if args.ticks is not None:
        companion["timing"] = {"subtask_budget_ticks": args.ticks}
    data = {
        "configs": {"demo": {"strategy": args.strategy, "n_agents": args.drones}},
        "baseline": "demo",
        "subtasks_per_episode": 1,
        "max_agents": max(args.drones, 2),
        "companion": companion,
    }
    return parse_config(data, EvalConfig, "demo")


def target_category(target: str, scene: Any, truth: Any, eval_cfg: EvalConfig, matcher: Any = None) -> str:
    """The category of the house that ``target`` (free text) names, by the SITL detector's matcher
    (``matcher``: a :class:`~sitl.detector.textmatch.TextMatcher`; None = the detector backend's own)."""
    from sitl.detector.textmatch import TextMatchError, match_category
    from sitl.eval.backends import shared_text_matcher

    have = sorted(truth.footprints)
    vocab = list(getattr(scene, "categories", []) or []) + have
    threshold = eval_cfg.sitl_config().detector.match_threshold
    if target.strip().lower() in have:
        return target.strip().lower()
    try:
        match = match_category(matcher or shared_text_matcher(), target, vocab, threshold)
    except TextMatchError as err:
        raise CliError(str(err)) from None
    if match.category is None:
        raise CliError(f"--target {match.describe()}; the default house has: {', '.join(have)}")
    if match.category not in have:
        raise CliError(
            f"--target {match.describe()}, but the default house has none (it has: {', '.join(have)})"
        )
    return match.category


def _demo_scene(backends: Any) -> Any:
    """Swap the scene factory for the built-in default house (whatever seed is asked for)."""
    if backends.scene.__module__ != "sitl.eval.backends":
        return backends

    def scene(_seed: int, _cfg: Any) -> Any:
        from sitl.scene.generate import default_house

        return default_house()

    return dataclasses.replace(backends, scene=scene)


def run(args: argparse.Namespace) -> int:
    """Fly the demo and write its outputs; exit status 0 whether or not the target was found."""
    eval_cfg = _demo_config(args)  # before anything slow loads
    from sitl.eval.episodes import generate_episode
    from sitl.eval.parallel import resolve_backends
    from sitl.eval.plots import map_image, plot_trajectories
    from sitl.eval.runner import EpisodeProgress, SceneCache, run_episode

    try:
        backends = _demo_scene(resolve_backends(args.backends))
    except (ImportError, AttributeError) as err:
        raise CliError(f"cannot load backends {args.backends!r}: {err}") from None
    cfg = eval_cfg.companion_config("demo")
    t0 = time.perf_counter()
    scene, truth, _ = SceneCache(backends).get(0, eval_cfg, cfg)
    category = target_category(args.target, scene, truth, eval_cfg)
    ep = generate_episode(
        truth,
        tuple(scene.start_xy),
        getattr(scene, "seed", None) or 0,
        args.episode,
        n_subtasks=1,
        max_agents=eval_cfg.max_agents,
        start_radius_m=eval_cfg.start_radius_m,
        start_min_sep_m=eval_cfg.start_min_sep_m,
        start_clearance_m=eval_cfg.start_clearance_m,
        start_z_m=cfg.altitude.takeoff_m + cfg.map.floor_z_m,
    )
    ep = dataclasses.replace(ep, subtasks=(category,))
    matched = f" (category {category!r})" if category != args.target else ""
    print(
        f"demo: {args.drones} drone(s) searching the default house for {args.target!r}{matched} ...",
        flush=True,
    )
    budget = cfg.timing.subtask_budget_ticks
    with demo_progress(progress_wanted(args.no_progress)) as progress:
        task = progress.add_task("demo", total=budget, coverage="-", state="")

        def on_tick(p: EpisodeProgress) -> None:
            cov = "-" if p.coverage is None else f"{100 * p.coverage:.0f} %"
            state = " ".join(f"{i}:{m}" for i, m in enumerate(p.modes, start=1))
            progress.update(task, completed=p.steps, coverage=cov, state=state)

        out = run_episode(
            "demo",
            cfg,
            args.drones,
            ep,
            scene,
            truth,
            eval_cfg,
            backends,
            keep_artifacts=True,
            prompts=(args.target,),
            on_tick=on_tick,
        )
    wall_s = time.perf_counter() - t0
    st = out.record["subtasks"][0]
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    out_dir = args.runs / f"demo-{stamp}"
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_trajectories(
        out.fused_map,
        out.trajectories,
        out.geometry,
        out_dir / "trajectories.png",
        title=f"demo: {args.target!r}, {'found' if st['success'] else 'not found'} (o start, x end)",
    )
    if out.fused_map is not None:
        plt.imsave(out_dir / "map.png", map_image(out.fused_map, out.geometry))
    cov = out.record["coverage"][-1][1] if out.record["coverage"] else None
    summary = {
        "target": args.target,
        "category": category,
        "drones": args.drones,
        "strategy": args.strategy,
        "sr": 1.0 if st["success"] else 0.0,
        "spl": st["spl"],
        "steps": st["steps"],
        "stopped": st["stopped"],
        "false_stop": st["false_stop"],
        "shortest_m": st["shortest_m"],
        "path_m": st["path_m"],
        "collisions": st["collisions"],
        "coverage": cov,
        "wall_s": wall_s,
    }
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    lines = [
        f"# GoalSwarm demo ({stamp})",
        "",
        f"{args.drones} drone(s), strategy {args.strategy}, target {args.target!r} in the default house.",
        "",
        f"- SR: {summary['sr']:.0f}  SPL: {st['spl']:.3f}  steps: {st['steps']}",
        f"- STOP: {'yes' if st['stopped'] else 'no'}{' (false STOP)' if st['false_stop'] else ''};"
        f" l* = {st['shortest_m']} m, l = {st['path_m']} m; collisions: {st['collisions']}",
        f"- team coverage of the free space: {cov if cov is None else f'{100 * cov:.1f} %'}",
        f"- wall time: {wall_s:.1f} s",
    ]
    (out_dir / "summary.md").write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(
        f"SR {summary['sr']:.0f}  SPL {st['spl']:.3f}  steps {st['steps']}  "
        f"({'found' if st['success'] else 'not found'}, {wall_s:.1f} s)"
    )
    print(f"wrote {out_dir}/ (trajectories.png, map.png, summary.md, summary.json)")
    return 0
