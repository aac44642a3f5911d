"""Two faults in one real 2-drone mission (issue 10), each with its own assertions.

``goalswarm launch`` runs the SITL (built-in house, ArduPilot, speed-up 2) and two companions over
MAVLink and the ZMQ swarm bus; the test runs the detector server itself, so that it can kill it.

A. "A companion killed mid-mission: its peers mark it lost and take over its frontier within 5 s;
   the mission finishes." At the first tick where a drone yields its best frontier to its peer's
   stronger claim, the peer's companion is SIGKILLed. Precisely, the survivor must: mark it lost
   within ``swarm.peer_timeout_s`` + 1.5 s (its next tick, slow on a loaded machine); hold the victim's claim until that
   tick and drop it in that tick (released by the loss, not left to expire ``claim_timeout_s``
   after its last refresh), so within 5 s of the kill the frontier the victim had reserved is the
   survivor's to bid on; and never yield to the victim again. Whether the survivor then claims that
   frontier (a target within ``bidding.claim_radius_m`` of the victim's last claim, the radius in
   which the allocation treats two claims as one frontier) depends on its own bids: it is measured
   and reported, not asserted - frontiers move as the survivor's own camera maps them.
B. "Detector server down for 30 s: no false STOP; detection resumes when it returns." Once the
   takeover window is over and the survivor has had detector replies, the server is SIGKILLed; a new
   one comes back on the same port 30 s later (tests/integration/warm_start.py: imports done
   beforehand, so the outage is the 30 s plus the server's own start). While it is down the
   survivor gets no reply, never gates, confirms or STOPs, counts the timeouts, stays in GUIDED and
   keeps streaming setpoints and flying; after it the replies come again.

The goal is a statue, which the built-in house does not have: the mission cannot end before
the faults, and it ends by the survivor's budget, with a summary; the launch reports the
killed companion. Everything asserted is read from the companions' mission logs; their ``clock_s``
is time.monotonic(), system-wide, so it is compared with the test's own fault times.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

import pytest
import yaml

from companion.config import CompanionConfig
from tests.conftest import child_env, goalswarm_argv, stop_process
from tests.integration.fault_helpers import ROOT, LogTail, Record, mission_files, wait_for

OUTAGE_S = 30.0  # the fault as specified
TAKEOVER_S = 5.0  # the bound of the feature
LOSS_SLACK_S = 1.5  # the loss is seen at the survivor's next tick: up to ~1 s apart on a loaded machine
CFG = CompanionConfig()
WARM = [sys.executable, str(ROOT / "tests" / "integration" / "warm_start.py")]


def _detector_args(port: int) -> list[str]:
    from sitl.scene.generate import DEFAULT_HOUSE_SEED

    return [
        "-v", "detector", "--backend", "sitl", "--bind", f"tcp://127.0.0.1:{port}",
        "--scene", str(DEFAULT_HOUSE_SEED), "--seed", "0", "--config", str(ROOT / "configs" / "sitl.yaml"),
    ]  # fmt: skip


def _start(argv: list[str], log: Path) -> tuple[subprocess.Popen[bytes], IO[bytes]]:
    fh = log.open("wb")
    proc = subprocess.Popen(argv, env=child_env(), stdout=fh, stderr=subprocess.STDOUT)
    return proc, fh


def _replies(r: Record) -> int:
    return int((r.get("detector") or {}).get("replies", 0))


def _timeouts(r: Record) -> int:
    return int((r.get("detector") or {}).get("timeouts", 0))


def _path_m(recs: list[Record]) -> float:
    pts = [(r["ap_pose"]["x_m"], r["ap_pose"]["y_m"]) for r in recs if r.get("ap_pose")]
    return sum(math.dist(a, b) for a, b in zip(pts, pts[1:], strict=False))


def _yield(recs: list[Record], t0: float) -> tuple[int, Record] | None:
    """(peer, record) of the first tick at/after ``t0`` where a drone yielded to a peer's claim."""
    for r in recs:
        a = r.get("agent") or {}
        peer = a.get("yielded_to")
        if r["clock_s"] >= t0 and peer is not None and str(peer) in (r.get("claims") or {}):
            return int(peer), r
    return None


@pytest.mark.slow
def test_detector_outage_and_killed_companion(tmp_path: Path) -> None:
    """A companion SIGKILLed while its peer yields to it: lost within peer_timeout_s + 1.5 s, its
    claim released with the loss (within 5 s); detector down 30 s: no gate, no STOP, timeouts
    counted, still flying, replies again after; the survivor finishes the mission."""
    # a statue: the one category the built-in house lacks, so the mission cannot end by its goal before
    # both faults and any STOP is false; 480 ticks (60 s at speed-up 2) outlast the 30 s outage
    mission = mission_files(tmp_path, speedup=2.0, max_ticks=480, start_detector=False, goal="statue")
    port = yaml.safe_load(mission.read_text())["detector_port"]
    run_dir = tmp_path / "run"
    det, det_log = _start(goalswarm_argv(*_detector_args(port)), tmp_path / "detector1.log")
    launch = subprocess.Popen(
        goalswarm_argv("launch", str(mission), "--run-dir", str(run_dir), "--timeout", "300"),
        env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    det2 = det2_log = None
    logs = {i: LogTail(run_dir / f"drone{i}.jsonl") for i in (1, 2)}

    def poll() -> None:
        assert launch.poll() is None, f"launch ended early: {launch.communicate()[0]}"
        for t in logs.values():
            t.poll()

    try:
        assert launch.stdout is not None
        pids: dict[int, int] = {}
        while len(pids) < 2:
            line = launch.stdout.readline()
            assert line, "launch ended before starting both companions"
            if "started companion" in line:
                pids[int(line.split("started companion")[1].split()[0])] = int(
                    line.split("(pid ")[1].split(")")[0]
                )
        # --- fault A: at the first tick where a drone yields its best frontier to its peer's
        # stronger claim, that peer's companion is SIGKILLed
        survivor, victim, _ = wait_for(
            lambda: next((((i, *y) for i in (1, 2) if (y := _yield(logs[i].records, 0.0)))), None),
            120, "a drone yielding a frontier to its peer", poll,
        )  # fmt: skip
        os.kill(pids[victim], signal.SIGKILL)
        t_kill = time.monotonic()
        poll()
        before = [
            r
            for r in logs[survivor].records
            if r["clock_s"] <= t_kill and str(victim) in (r.get("claims") or {})
        ]
        last_claim = tuple(before[-1]["claims"][str(victim)][:2])
        # --- fault B: after the takeover window, once the survivor has had answers, the detector dies
        wait_for(
            lambda: time.monotonic() > t_kill + TAKEOVER_S and _replies(logs[survivor].records[-1]) > 0,
            120, "detector replies in the survivor's log", poll,
        )  # fmt: skip
        det.kill()
        det.wait(timeout=10)
        t_down = time.monotonic()
        det2_log = (tmp_path / "detector2.log").open("wb")
        det2 = subprocess.Popen(
            [*WARM, "--at", str(t_down + OUTAGE_S), "--preload", "sentence_transformers,sitl.detector.cli",
             "--", *_detector_args(port)],
            env=child_env(), stdout=det2_log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        wait_for(
            lambda: "serving" in (tmp_path / "detector2.log").read_text(errors="replace"),
            OUTAGE_S + 60,
            "the restarted detector",
            poll,
        )
        t_up = time.monotonic()
        out, _ = launch.communicate(timeout=300)
        for t in logs.values():
            t.poll()
    finally:
        for p in (launch, det, det2):
            if p is not None:
                stop_process(p, timeout_s=20)
        for fh in (det_log, det2_log):
            if fh is not None:
                fh.close()
    report: dict[str, float] = {"outage_s": t_up - t_down}
    surv = logs[survivor].records

    # --- fault B: detector outage
    # the new server cannot answer before its start at t_down + OUTAGE_S (it serves from t_up on)
    down = [r for r in surv if t_down <= r["clock_s"] <= t_down + OUTAGE_S]
    assert down, "no ticks logged during the outage"
    assert {_replies(r) for r in down} == {_replies(down[0])}, "a reply arrived while the server was dead"
    assert not any(r.get("stop") or (r.get("agent") or {}).get("confirmed") for r in down), "false STOP"
    gated = {(r.get("agent") or {}).get("stats", {}).get("gated", 0) for r in down if r.get("agent")}
    assert len(gated) == 1, "the gate passed a detection while the server was dead"
    assert _timeouts(down[-1]) - _timeouts(down[0]) >= 10, "detector timeouts were not counted"
    assert all(r["mode"] == "GUIDED" and r["commanding"] for r in down)
    assert down[-1]["setpoints_sent"] - down[0]["setpoints_sent"] >= 100, "setpoints stopped"
    assert _path_m(down) > 2.0, "the survivor stopped flying without its detector"
    back = [r for r in surv if r["clock_s"] > t_down + OUTAGE_S and _replies(r) > _replies(down[-1])]
    assert back, "no detector reply after the server came back"
    report["replies_back_after_s"] = back[0]["clock_s"] - t_up

    # --- fault A: the killed companion
    def peer_lost(r: Record) -> bool:
        return bool((r.get("peers") or {}).get(str(victim), {}).get("lost"))

    def theirs(xy: list[float]) -> bool:  # a frontier the victim's claim reserved (the allocation's rule)
        return math.dist(xy[:2], last_claim) <= CFG.bidding.claim_radius_m

    assert not any(peer_lost(r) for r in surv if r["clock_s"] < t_kill), "lost before it was killed"
    k = next((n for n, r in enumerate(surv) if r["clock_s"] >= t_kill and peer_lost(r)), None)
    assert k is not None, f"drone {survivor} never marked drone {victim} lost"
    report["lost_after_s"] = surv[k]["clock_s"] - t_kill
    assert report["lost_after_s"] <= CFG.swarm.peer_timeout_s + LOSS_SLACK_S, report
    # its claim stood until the loss and was released with it (not left to expire claim_timeout_s later)
    assert str(victim) in (surv[k - 1].get("claims") or {}), "the claim was gone before the loss"
    assert all(str(victim) not in (r.get("claims") or {}) for r in surv[k:]), "claim of a lost peer kept"
    assert report["lost_after_s"] <= TAKEOVER_S
    # the snapshot shows the last allocation: from the first replan after the loss on, no yield to it
    replanned = [r for r in surv[k:] if r["tick"] >= surv[k]["tick"] + CFG.agent.replan_every_ticks]
    assert replanned and not any((r.get("agent") or {}).get("yielded_to") == victim for r in replanned)
    window = [r for r in surv[k:] if r["clock_s"] <= t_kill + TAKEOVER_S]
    took = [
        r
        for r in window
        if (r.get("agent") or {}).get("mode") == "explore" and theirs(r["agent"]["target_xy"])
    ]
    bid = [r for r in window if any(theirs(b) for b in (r.get("agent") or {}).get("bids", []))]
    report["claimed_after_s"] = round(took[0]["clock_s"] - t_kill, 2) if took else None
    report["bid_on_it_in_window"] = bool(bid)

    # --- the mission finishes: the survivor lands with a summary, the launch reports the kill
    summary = json.loads((run_dir / "launch_summary.json").read_text())
    assert launch.returncode == 1 and summary["failed"] == [f"companion{victim}"], out
    s = summary["drones"][survivor - 1]
    assert s["exit_code"] == 0 and s["reason"] == "budget" and s["landed"], s
    report["survivor_steps"] = s["steps"]
    report["survivor_reason"] = s["reason"]
    (tmp_path / "faults_report.json").write_text(json.dumps(report))
    print(f"faults: survivor {survivor}, victim {victim}: {json.dumps(report)}", file=sys.stderr)
