"""One evaluation end to end: plan the units, run the missing ones, write results.json, table.md, plots."""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sitl.eval.config import EvalConfig, FaultConfig
from sitl.eval.parallel import EpisodeStore, UnitKey, execute, plan_units
from sitl.eval.plots import plot_coverage, plot_episode_file, plot_sr_spl
from sitl.eval.report import aggregate, write_results, write_table

__all__ = ["RunDirError", "evaluate"]

logger = logging.getLogger(__name__)


class RunDirError(ValueError):
    """The output folder holds a run of a different evaluation config (one-line message)."""


def _comparable(spec: dict[str, Any]) -> dict[str, Any]:
    """A configuration's recorded definition without a "no faults" entry (runs recorded before faults existed)."""
    no_faults = json.loads(FaultConfig().model_dump_json())
    return {k: v for k, v in spec.items() if not (k == "faults" and v == no_faults)}


def _check_run_dir(out_dir: Path, eval_cfg: EvalConfig) -> None:
    meta = out_dir / "eval_config.json"
    mine = json.loads(eval_cfg.model_dump_json())
    if meta.exists():
        try:
            theirs = json.loads(meta.read_text(encoding="utf-8"))
        except ValueError:
            theirs = None
        # the selection of configurations may differ between runs; their definitions may not
        if theirs is not None:
            for name, spec in mine["configs"].items():
                old = theirs.get("configs", {}).get(name)
                if old is not None and _comparable(old) != _comparable(spec):
                    raise RunDirError(
                        f"{out_dir}: configuration {name!r} differs from the run recorded there"
                    )
            rest_old = {k: v for k, v in theirs.items() if k not in ("configs", "baseline")}
            rest_new = {k: v for k, v in mine.items() if k not in ("configs", "baseline")}
            if rest_old != rest_new:
                raise RunDirError(f"{out_dir}: evaluation settings differ from the run recorded there")
            merged = dict(theirs)
            merged["configs"] = {**theirs.get("configs", {}), **mine["configs"]}
            mine = merged
    out_dir.mkdir(parents=True, exist_ok=True)
    meta.write_text(json.dumps(mine, indent=2, sort_keys=True) + "\n", encoding="utf-8")


def evaluate(
    eval_cfg: EvalConfig,
    seeds: list[int],
    episodes: int,
    out_dir: Path,
    workers: int = 1,
    ray_address: str | None = None,
    backends_ref: str = "sitl.eval.backends:default_backends",
    on_start: Callable[[int, int], None] | None = None,
    on_done: Callable[[UnitKey, bool], None] | None = None,
    report_only: bool = False,
) -> dict[str, Any]:
    """Run (or resume) the evaluation into ``out_dir`` and write its outputs; returns the results document.

    ``on_start(total, already_done)`` is called once before running, ``on_done(key, ok)`` per finished unit.
    ``report_only`` writes the outputs from the records already in ``out_dir`` without running anything
    (e.g. after an interrupted run); only (seed, episode) pairs recorded for every configuration count.
    """
    out_dir = Path(out_dir)
    _check_run_dir(out_dir, eval_cfg)
    store = EpisodeStore(out_dir)
    keys = plan_units(eval_cfg, seeds, episodes)
    have = store.load()
    if on_start is not None:
        on_start(len(keys), sum(1 for k in keys if k in have))
    ran = failed = 0
    if not report_only:
        ran, failed = execute(eval_cfg, keys, store, workers, ray_address, backends_ref, on_done)
    wanted = set(keys)
    records = [r for k, r in store.load().items() if k in wanted]
    if report_only:
        have = {(r["config"], r["seed"], r["episode"]) for r in records}
        complete = {
            (s, e) for s in seeds for e in range(episodes) if all((n, s, e) in have for n in eval_cfg.configs)
        }
        records = [r for r in records if (r["seed"], r["episode"]) in complete]
        seeds = sorted({s for s, _ in complete})
    results = aggregate(records, eval_cfg, seeds, episodes)
    results["units"] = {"planned": len(keys), "recorded": len(records), "ran": ran, "failed": failed}
    write_results(results, out_dir)
    write_table(results, out_dir)
    if results["configs"]:
        plot_sr_spl(results, out_dir)
        plot_coverage(records, list(results["configs"]), out_dir)
    episode_files = sorted(out_dir.glob(f"episode_{eval_cfg.baseline}_*.npz")) or sorted(
        out_dir.glob("episode_*.npz")
    )
    if episode_files:
        plot_episode_file(episode_files[0], out_dir / "trajectories.png")
    return results
