"""Run an episode list over worker processes or a Ray cluster, resumably.

The work is one unit per (configuration, scene seed, episode index). Each finished unit's record is
appended to ``DIR/episodes.jsonl`` and flushed at once, so an interrupted run loses only the units
in flight; rerunning into the same DIR skips every key already there. A unit that raises is logged
to ``DIR/errors.jsonl`` (and retried by the next run), never stops the others.
"""

from __future__ import annotations

import faulthandler
import importlib
import json
import logging
import multiprocessing as mp
import os
import signal
import sys
import traceback
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np

from sitl.eval.backends import SimBackends
from sitl.eval.config import EvalConfig
from sitl.eval.runner import EpisodeOutcome, SceneCache, run_unit

__all__ = ["EpisodeStore", "UnitKey", "execute", "plan_units"]

logger = logging.getLogger(__name__)

UnitKey = tuple[str, int, int]
BackendsRef = str  # "module:function" returning SimBackends; importable in workers


def plan_units(eval_cfg: EvalConfig, seeds: list[int], episodes: int) -> list[UnitKey]:
    """All (config, seed, episode) keys, grouped by scene so workers reuse a scene's ground truth."""
    return [(name, s, e) for s in seeds for e in range(episodes) for name in eval_cfg.configs]


class EpisodeStore:
    """``DIR/episodes.jsonl``: one JSON record per finished unit, appended and flushed."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / "episodes.jsonl"
        self.errors_path = self.out_dir / "errors.jsonl"
        self.bad_lines = 0

    def load(self) -> dict[UnitKey, dict[str, Any]]:
        """Records by key; a torn or malformed line (an interrupted write) is dropped and counted."""
        out: dict[UnitKey, dict[str, Any]] = {}
        self.bad_lines = 0
        if not self.path.exists():
            return out
        with self.path.open(encoding="utf-8") as fh:
            for line in fh:
                line = line.strip()
                if not line:
                    continue
                try:
                    rec = json.loads(line)
                    key = (str(rec["config"]), int(rec["seed"]), int(rec["episode"]))
                except (ValueError, KeyError, TypeError):
                    self.bad_lines += 1
                    continue
                out[key] = rec
        if self.bad_lines:
            logger.warning("%s: dropped %d malformed line(s)", self.path, self.bad_lines)
        return out

    def append(self, record: dict[str, Any]) -> None:
        """Append one record and make it durable before returning (a torn last line is closed first)."""
        torn = False
        if self.path.exists() and self.path.stat().st_size > 0:
            with self.path.open("rb") as fh:
                fh.seek(-1, os.SEEK_END)
                torn = fh.read(1) != b"\n"
        with self.path.open("a", encoding="utf-8") as fh:
            if torn:
                fh.write("\n")
            fh.write(json.dumps(record, sort_keys=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def error(self, key: UnitKey, message: str) -> None:
        """Log a failed unit."""
        with self.errors_path.open("a", encoding="utf-8") as fh:
            fh.write(
                json.dumps({"config": key[0], "seed": key[1], "episode": key[2], "error": message}) + "\n"
            )

    def save_artifact(self, outcome: EpisodeOutcome) -> Path | None:
        """Write the fused map and trajectories of an episode kept for the trajectory plot."""
        if outcome.fused_map is None and not outcome.trajectories:
            return None
        rec = outcome.record
        path = self.out_dir / f"episode_{rec['config']}_{rec['seed']}_{rec['episode']}.npz"
        g = outcome.geometry
        arrays: dict[str, Any] = {f"traj_{i + 1}": t for i, t in enumerate(outcome.trajectories)}
        if outcome.fused_map is not None:
            arrays["fused_map"] = outcome.fused_map
        if g is not None:
            arrays["geometry"] = np.array([g.width_cells, g.cell_m, g.origin_x_m, g.origin_y_m])
        np.savez_compressed(path, **arrays)
        return path


def resolve_backends(ref: BackendsRef) -> SimBackends:
    """Import ``"module:function"`` and call it."""
    module, _, func = ref.partition(":")
    return getattr(importlib.import_module(module), func)()


# per-process state of a worker
_STATE: dict[str, Any] = {}


def _init_worker(ref: BackendsRef, eval_json: str) -> None:
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    backends = resolve_backends(ref)
    _STATE.update(
        ref=ref,
        backends=backends,
        cache=SceneCache(backends),
        eval_cfg=EvalConfig.model_validate_json(eval_json),
    )


def _init_pool_worker(ref: BackendsRef, eval_json: str) -> None:
    """Initializer of a pool worker: Ctrl-C (sent to the whole process group) is the parent's to
    handle; it terminates the pool, so a worker never dies half-way through a traceback of its own.
    A worker that dies of a fatal signal (a segfault in native code) writes every thread's Python
    stack to stderr first (:mod:`faulthandler`), so the run's log says where it died."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    faulthandler.enable(all_threads=True)
    _init_worker(ref, eval_json)


def _work(job: tuple[UnitKey, bool]) -> tuple[UnitKey, EpisodeOutcome | None, str | None]:
    key, keep = job
    try:
        out = run_unit(_STATE["eval_cfg"], key[0], key[1], key[2], _STATE["backends"], _STATE["cache"], keep)
        return key, out, None
    except Exception as err:  # one broken unit is reported, the run goes on
        logger.debug("unit %s failed:\n%s", key, traceback.format_exc())
        return key, None, f"{type(err).__name__}: {err}".splitlines()[0]


def _ray_work(ref: BackendsRef, eval_json: str, job: tuple[UnitKey, bool]) -> tuple[UnitKey, Any, str | None]:
    if _STATE.get("ref") != ref or _STATE.get("eval_json") != eval_json:
        _init_worker(ref, eval_json)
        _STATE["eval_json"] = eval_json
    return _work(job)


def _iter_pool(
    jobs: list[tuple[UnitKey, bool]], workers: int, ref: BackendsRef, eval_json: str
) -> Iterator[Any]:
    """Results of ``jobs`` as they finish, on ``workers`` spawned processes.

    At most ``workers`` units are in flight. When a worker process dies (a crash in native code: a
    segfault, the OOM killer) the units in flight are run again one at a time on a fresh pool, so a
    unit that kills its worker alone is known and reported failed ("worker process died"), and the
    others are recorded as usual; the run neither hangs nor loses them."""
    if workers <= 1:
        _init_worker(ref, eval_json)
        for job in jobs:
            yield _work(job)
        return
    ctx = mp.get_context("spawn")
    queue = list(jobs)
    isolate: list[tuple[UnitKey, bool]] = []  # in flight when a worker died: each runs alone
    while queue or isolate:
        pool = ProcessPoolExecutor(
            workers, mp_context=ctx, initializer=_init_pool_worker, initargs=(ref, eval_json)
        )
        running: dict[Future[Any], tuple[UnitKey, bool]] = {}
        try:
            broken = False
            while (queue or isolate or running) and not broken:
                alone = bool(isolate)
                while (isolate or queue) and len(running) < (1 if alone else workers) and not broken:
                    job = isolate.pop(0) if alone else queue.pop(0)
                    try:
                        running[pool.submit(_work, job)] = job
                    except BrokenProcessPool:  # a worker died since the last wait
                        (isolate if alone else queue).insert(0, job)
                        broken = True
                if not broken:
                    finished, _ = wait(running, return_when=FIRST_COMPLETED)
                    broken = any(isinstance(f.exception(), BrokenProcessPool) for f in finished)
                    for fut in finished:
                        if not isinstance(fut.exception(), BrokenProcessPool):
                            running.pop(fut)
                            yield fut.result()
                if broken:
                    wait(running)  # every future of a broken pool ends (with its result or the error)
                    lost = []
                    for fut, job in running.items():
                        if fut.exception() is None:
                            yield fut.result()
                        else:
                            lost.append(job)
                    running.clear()
                    if alone:  # it was the only unit in flight: it killed its worker
                        for key, _ in lost:
                            logger.warning("unit %s killed its worker process: failed", key)
                            yield key, None, "worker process died (a crash in native code?)"
                    else:
                        isolate.extend(lost)
                        logger.warning("an eval worker died; %d unit(s) run again one at a time", len(lost))
        except BaseException:
            procs = list((getattr(pool, "_processes", None) or {}).values())
            for proc in procs:  # an interrupt: do not leave workers running (or waiting for work)
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                proc.join(timeout=10)
            raise
        pool.shutdown(wait=True, cancel_futures=True)


def _iter_ray(
    jobs: list[tuple[UnitKey, bool]], address: str, workers: int, ref: BackendsRef, eval_json: str
) -> Iterator[Any]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--ray needs the 'ray' package (pip install 'goalswarm[ray]')") from None
    path = os.pathsep.join(p for p in sys.path if p and Path(p).is_dir())
    runtime_env = {"env_vars": {"PYTHONPATH": path, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}}
    started = not ray.is_initialized()
    if started:
        if address == "local":
            ray.init(
                num_cpus=max(1, workers),
                _node_ip_address="127.0.0.1",  # a throw-away cluster on loopback
                include_dashboard=False,
                runtime_env=runtime_env,
                log_to_driver=False,
            )
        else:
            ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(_ray_work)
    pending: list[Any] = []
    try:
        pending = [remote.remote(ref, eval_json, job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        for p in pending:
            ray.cancel(p, force=True)
        if started:
            ray.shutdown()


def execute(
    eval_cfg: EvalConfig,
    keys: list[UnitKey],
    store: EpisodeStore,
    workers: int = 1,
    ray_address: str | None = None,
    backends_ref: BackendsRef = "sitl.eval.backends:default_backends",
    on_done: Callable[[UnitKey, bool], None] | None = None,
) -> tuple[int, int]:
    """Run every key not yet in the store; returns (units run, units failed).

    The first unit of the baseline configuration also keeps its fused map and trajectories
    (``DIR/episode_<config>_<seed>_<episode>.npz``) for the trajectory plot.
    """
    done = store.load()
    todo = [k for k in keys if k not in done]
    keep_key = next((k for k in keys if k[0] == eval_cfg.baseline), None)
    jobs = [(k, k == keep_key) for k in todo]
    if not jobs:
        return 0, 0
    eval_json = eval_cfg.model_dump_json()
    it = (
        _iter_ray(jobs, ray_address, workers, backends_ref, eval_json)
        if ray_address
        else _iter_pool(jobs, workers, backends_ref, eval_json)
    )
    ran = failed = 0
    try:
        for key, outcome, error in it:
            ran += 1
            if error is not None or outcome is None:
                failed += 1
                logger.warning("episode %s failed: %s", key, error)
                store.error(key, error or "no result")
            else:
                store.save_artifact(outcome)
                store.append(outcome.record)
            if on_done is not None:
                on_done(key, error is None)
    finally:
        it.close()  # on an interrupt: terminate the pool (or cancel the Ray tasks) now, not at GC
    return ran, failed
