"""Aggregate episode records into ``results.json`` (DESIGN §6) and ``table.md``.

Per configuration: success rate with its Wilson 95 % interval, SPL with a bootstrap interval,
average steps per subtask, false STOPs, collisions, coverage. Per configuration other than the
baseline: the paired difference in SR (and SPL) against the baseline over the subtasks both ran,
with a paired bootstrap 95 % interval and the exact McNemar p-value. Plots are in :mod:`sitl.eval.plots`.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import subprocess
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sitl.eval.config import EvalConfig
from sitl.eval.metrics import mcnemar_exact_p, paired_bootstrap_diff, wilson_interval

__all__ = ["aggregate", "coverage_curve", "git_describe", "write_results", "write_table"]

logger = logging.getLogger(__name__)

SubtaskKey = tuple[int, int, int]


def git_describe(cwd: Path | None = None) -> str:
    """Short commit of the checkout (``-dirty`` if modified); ``unknown`` outside git."""
    here = cwd or Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--abbrev=12"],
            cwd=here,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _subtasks(records: Iterable[dict[str, Any]]) -> dict[SubtaskKey, dict[str, Any]]:
    out: dict[SubtaskKey, dict[str, Any]] = {}
    for rec in records:
        for st in rec["subtasks"]:
            out[(int(rec["seed"]), int(rec["episode"]), int(st["index"]))] = st
    return out


def coverage_curve(records: list[dict[str, Any]], ticks: np.ndarray) -> np.ndarray:
    """Mean team coverage (fraction) at ``ticks`` over episodes; an episode that ended early holds its last value."""
    curves = []
    for rec in records:
        cov = np.asarray(rec.get("coverage") or [], dtype=np.float64).reshape(-1, 2)
        if cov.size == 0:
            continue
        idx = np.searchsorted(cov[:, 0], ticks, side="right") - 1
        curves.append(np.where(idx >= 0, cov[np.clip(idx, 0, None), 1], 0.0))
    if not curves:
        return np.zeros_like(ticks, dtype=np.float64)
    return np.mean(curves, axis=0)


def _by_subtask(sts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """SR, SPL, steps, false STOPs, idle drone-ticks, ticks to the first flight to a found goal and
    hand-off messages per subtask index (0 = an episode's first goal); fields that older records lack
    are None."""
    out = []
    for k in sorted({int(st["index"]) for st in sts}):
        group = [st for st in sts if int(st["index"]) == k]
        n = len(group)
        row: dict[str, Any] = {
            "index": k,
            "n": n,
            "sr": sum(bool(st["success"]) for st in group) / n,
            "spl": float(np.mean([st["spl"] for st in group])),
            "avg_steps": float(np.mean([st["steps"] for st in group])),
            "false_stops": int(sum(st["false_stop"] for st in group)),
        }
        row.update(_subtask_counters(group))
        out.append(row)
    return out


def _subtask_counters(group: list[dict[str, Any]]) -> dict[str, Any]:
    """Sums and medians of the per-subtask counters of ``group`` (None where no record has them)."""
    idle = [int(st["idle_drone_ticks"]) for st in group if st.get("idle_drone_ticks") is not None]
    first = [int(st["first_exploit_tick"]) for st in group if st.get("first_exploit_tick") is not None]
    has_first = any("first_exploit_tick" in st for st in group)
    out: dict[str, Any] = {
        "idle_drone_ticks": int(sum(idle)) if idle else None,
        "first_exploit_tick_p50": float(np.median(first)) if first else None,
        "with_exploit": len(first) if has_first else None,
    }
    for key in ("goals_announced", "peer_goals", "checks", "checks_rejected"):
        vals = [int(st[key]) for st in group if st.get(key) is not None]
        out[key] = int(sum(vals)) if vals else None
    return out


def _drone_contacts(sts: list[dict[str, Any]]) -> float | None:
    """Drone-drone contact starts per subtask (None for records from before they were counted)."""
    vals = [int(st["drone_contacts"]) for st in sts if st.get("drone_contacts") is not None]
    return float(sum(vals)) / len(vals) if vals else None


def clearance_quantile_m(hist_cm: NDArray[np.int64] | list[int], q: float) -> float | None:
    """The ``q`` quantile (0..1) of per-tick drone clearances from a 1 cm histogram (last bin = 50 cm
    or more), as the lower edge of its bin (m): a conservative value. None without samples."""
    h = np.asarray(hist_cm, dtype=np.int64)
    total = int(h.sum())
    if total == 0:
        return None
    k = int(np.searchsorted(np.cumsum(h), q * total, side="left"))
    return min(k, h.size - 1) / 100.0


def _config_stats(recs: list[dict[str, Any]], rng: np.random.Generator, n_boot: int) -> dict[str, Any]:
    sts = [st for r in recs for st in r["subtasks"]]
    n = len(sts)
    succ = np.array([st["success"] for st in sts], dtype=bool)
    spl = np.array([st["spl"] for st in sts], dtype=np.float64)
    k = int(succ.sum())
    lo, hi = wilson_interval(k, n)
    if n:
        boot = spl[rng.integers(0, n, size=(n_boot, n))].mean(axis=1)
        spl_ci = [float(np.quantile(boot, 0.025)), float(np.quantile(boot, 0.975))]
    else:
        spl_ci = [0.0, 0.0]
    final_cov = [r["coverage"][-1][1] for r in recs if r.get("coverage")]
    by_subtask = _by_subtask(sts)
    first = by_subtask[0] if by_subtask and by_subtask[0]["index"] == 0 else None
    false_stops = int(sum(st["false_stop"] for st in sts))
    collisions = int(sum(st["collisions"] for st in sts))
    team_path_m = float(sum(st.get("team_path_m") or 0.0 for st in sts))
    hists = [np.asarray(st["clearance_hist_cm"], dtype=np.int64) for st in sts if st.get("clearance_hist_cm")]
    hist = np.sum(hists, axis=0) if hists else np.zeros(0, dtype=np.int64)
    mins = [st["min_clearance_m"] for st in sts if st.get("min_clearance_m") is not None]
    return {
        "sr": k / n if n else 0.0,
        "sr_ci95": [lo, hi],
        "spl": float(spl.mean()) if n else 0.0,
        "spl_ci95": spl_ci,
        "sr_first": first["sr"] if first else None,
        "spl_first": first["spl"] if first else None,
        "by_subtask": by_subtask,
        **_subtask_counters(sts),
        "avg_steps": float(np.mean([st["steps"] for st in sts])) if n else 0.0,
        "n_subtasks": n,
        "n_episodes": len(recs),
        "successes": k,
        "false_stops": false_stops,
        "false_stop_rate": false_stops / n if n else 0.0,
        "no_stop": int(sum(not st["stopped"] for st in sts)),
        "collisions": collisions,
        "collisions_per_subtask": collisions / n if n else 0.0,
        "contacts_per_subtask": collisions / n if n else 0.0,
        "contacts_per_100m": 100.0 * collisions / team_path_m if team_path_m > 0 else None,
        "subtasks_without_contact": int(sum(st["collisions"] == 0 for st in sts)),
        "drone_contacts_per_subtask": _drone_contacts(sts),
        "min_clearance_m_p01": clearance_quantile_m(hist, 0.01) if hist.size else None,
        "min_clearance_m": float(min(mins)) if mins else None,
        "coverage_final": float(np.mean(final_cov)) if final_cov else None,
        "strategy": recs[0]["strategy"] if recs else None,
        "n_agents": recs[0]["n_agents"] if recs else None,
        "wall_s_per_episode": float(np.mean([r.get("wall_s", 0.0) for r in recs])) if recs else 0.0,
    }


def aggregate(
    records: list[dict[str, Any]], eval_cfg: EvalConfig, seeds: list[int], episodes: int
) -> dict[str, Any]:
    """The results document of DESIGN §6 from episode records (any order)."""
    rng = np.random.default_rng(eval_cfg.stats_seed)
    by_cfg: dict[str, list[dict[str, Any]]] = {}
    for rec in records:
        by_cfg.setdefault(rec["config"], []).append(rec)
    for recs in by_cfg.values():
        recs.sort(key=lambda r: (r["seed"], r["episode"]))
    names = [n for n in eval_cfg.configs if n in by_cfg]
    configs = {n: _config_stats(by_cfg[n], rng, eval_cfg.bootstrap_samples) for n in names}
    for n in names:
        configs[n]["strategy"] = eval_cfg.configs[n].strategy
        configs[n]["n_agents"] = eval_cfg.configs[n].n_agents
    paired: dict[str, Any] = {}
    base = eval_cfg.baseline
    if base in by_cfg:
        base_st = _subtasks(by_cfg[base])
        for n in names:
            if n == base:
                continue
            other = _subtasks(by_cfg[n])
            keys = sorted(set(base_st) & set(other))
            a = np.array([other[k]["success"] for k in keys], dtype=float)
            b = np.array([base_st[k]["success"] for k in keys], dtype=float)
            d, lo, hi = paired_bootstrap_diff(a, b, rng, eval_cfg.bootstrap_samples)
            sa = np.array([other[k]["spl"] for k in keys], dtype=float)
            sb = np.array([base_st[k]["spl"] for k in keys], dtype=float)
            ds, slo, shi = paired_bootstrap_diff(sa, sb, rng, eval_cfg.bootstrap_samples)
            paired[n] = {
                "sr_diff_vs_goalswarm": d,
                "ci95": [lo, hi],
                "mcnemar_p": mcnemar_exact_p(a.astype(bool), b.astype(bool)),
                "spl_diff_vs_goalswarm": ds,
                "spl_ci95": [slo, shi],
                "n_pairs": len(keys),
                "baseline": base,
            }
    return {
        "configs": configs,
        "paired": paired,
        "seeds": sorted({int(s) for s in seeds}),
        "episodes_per_seed": int(episodes),
        "subtasks_per_episode": eval_cfg.subtasks_per_episode,
        "git": git_describe(),
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "baseline": base,
    }


def write_results(results: dict[str, Any], out_dir: Path) -> Path:
    """``DIR/results.json``."""
    path = Path(out_dir) / "results.json"
    path.write_text(json.dumps(results, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    return path


def _opt(x: float | None, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f}"


def write_table(results: dict[str, Any], out_dir: Path) -> Path:
    """``DIR/table.md``: one row per configuration, paired SR difference against the baseline."""
    base = results.get("baseline", "goalswarm")
    lines = [
        f"Seeds {results['seeds'][0] if results['seeds'] else '-'}-{results['seeds'][-1] if results['seeds'] else '-'}"
        f" ({len(results['seeds'])} scenes x {results['episodes_per_seed']} episode(s) x "
        f"{results['subtasks_per_episode']} subtasks), git {results['git']}.",
        "",
        f"| config | strategy | drones | SR % [95% CI] | SPL [95% CI] | avg steps | false STOPs | contacts / subtask | contacts / 100 m | clearance p01 (m) | drone-drone contacts / subtask | ΔSR vs {base} [95% CI] | McNemar p | n |",
        "|---|---|---:|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for name, c in results["configs"].items():
        p = results["paired"].get(name)
        diff = f"{_pct(p['sr_diff_vs_goalswarm'])} [{_pct(p['ci95'][0])}, {_pct(p['ci95'][1])}]" if p else "—"
        mp = f"{p['mcnemar_p']:.3f}" if p else "—"
        lines.append(
            f"| {name} | {c['strategy']} | {c['n_agents']} | {_pct(c['sr'])} [{_pct(c['sr_ci95'][0])}, "
            f"{_pct(c['sr_ci95'][1])}] | {c['spl']:.3f} [{c['spl_ci95'][0]:.3f}, {c['spl_ci95'][1]:.3f}] | "
            f"{c['avg_steps']:.1f} | {c['false_stops']} | {c['contacts_per_subtask']:.2f} | {_opt(c.get('contacts_per_100m'), '.2f')} | "
            f"{_opt(c.get('min_clearance_m_p01'), '.2f')} | {_opt(c.get('drone_contacts_per_subtask'), '.2f')} | "
            f"{diff} | {mp} | {c['n_subtasks']} |"
        )
    n_idx = max((len(c.get("by_subtask") or []) for c in results["configs"].values()), default=0)
    if n_idx > 1:
        head = " | ".join(f"subtask {k + 1}" for k in range(n_idx))
        lines += [
            "",
            "SR % / SPL by subtask index (subtask 1 = each episode's first goal):",
            "",
            f"| config | {head} |",
            "|---|" + "---:|" * n_idx,
        ]
        for name, c in results["configs"].items():
            cells = [f"{_pct(b['sr'])} / {b['spl']:.3f}" for b in c.get("by_subtask") or []]
            cells += ["—"] * (n_idx - len(cells))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Around the goal: idle drone-ticks with the goal unknown (all subtasks), median subtask tick of the first",
        "flight to a found goal (and in how many subtasks a drone flew to one), GoalFound messages sent, peers'",
        "goals marked, goal checks before a STOP and the checks that rejected their goal:",
        "",
        "| config | idle drone-ticks | first exploit tick p50 | subtasks with exploit | goals announced | peer goals marked | checks | rejected |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, c in results["configs"].items():
        lines.append(
            f"| {name} | {_opt(c.get('idle_drone_ticks'), 'd')} | {_opt(c.get('first_exploit_tick_p50'), '.0f')} | "
            f"{_opt(c.get('with_exploit'), 'd')} | {_opt(c.get('goals_announced'), 'd')} | {_opt(c.get('peer_goals'), 'd')} | "
            f"{_opt(c.get('checks'), 'd')} | {_opt(c.get('checks_rejected'), 'd')} |"
        )
    path = Path(out_dir) / "table.md"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
