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
from sitl.eval.config import EvalConfig, RunSpec  # noqa: E402

__all__ = ["build_parser", "run"]

logger = logging.getLogger(__name__)


def build_parser(prog: str) -> argparse.ArgumentParser:
    """Arguments of ``goalswarm demo``."""
    p = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    p.add_argument("--target", default="chair", help="object to search for (default: chair)")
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
    return p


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
    from sitl.eval.episodes import generate_episode
    from sitl.eval.parallel import resolve_backends
    from sitl.eval.plots import map_image, plot_trajectories
    from sitl.eval.runner import SceneCache, run_episode

    if args.drones < 1 or args.drones > 16:
        raise CliError("--drones must be in 1..16")
    if args.ticks is not None and args.ticks < 1:
        raise CliError("--ticks must be >= 1")
    companion: dict[str, Any] = {}
    if args.ticks is not None:
        companion["timing"] = {"subtask_budget_ticks": args.ticks}
    eval_cfg = EvalConfig(
        configs={"demo": RunSpec(strategy=args.strategy, n_agents=args.drones)},
        baseline="demo",
        subtasks_per_episode=1,
        max_agents=max(args.drones, 2),
        companion=companion,
    )
    try:
        backends = _demo_scene(resolve_backends(args.backends))
    except (ImportError, AttributeError) as err:
        raise CliError(f"cannot load backends {args.backends!r}: {err}") from None
    cfg = eval_cfg.companion_config("demo")
    t0 = time.perf_counter()
    scene, truth, _ = SceneCache(backends).get(0, eval_cfg, cfg)
    if args.target not in truth.footprints:
        have = ", ".join(sorted(truth.footprints))
        raise CliError(f"no {args.target!r} in the default house (it has: {have})")
    ep = generate_episode(
        truth,
        tuple(scene.start_xy),
        getattr(scene, "seed", None) or 0,
        args.episode,
        n_subtasks=1,
        max_agents=eval_cfg.max_agents,
        start_radius_m=eval_cfg.start_radius_m,
        start_min_sep_m=eval_cfg.start_min_sep_m,
        start_z_m=cfg.altitude.takeoff_m + cfg.map.floor_z_m,
    )
    ep = dataclasses.replace(ep, subtasks=(args.target,))
    print(f"demo: {args.drones} drone(s) searching the default house for {args.target!r} ...", flush=True)
    out = run_episode("demo", cfg, args.drones, ep, scene, truth, eval_cfg, backends, keep_artifacts=True)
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
