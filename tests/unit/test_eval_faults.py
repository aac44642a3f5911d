"""Per-configuration faults of the eval (RunSpec.faults): options, bus loss, odometry error, detector latency.

The runner checks fly the real world, swarm hub and Agent of ``configs/eval/smoke.yaml`` (90 x 160
camera) for 2 subtasks of 15 ticks on a 10 cm map; the detector backend is a ground-truth stand-in that reports
every visible instance as the goal (no text model to load), so detections, and the Agent's reaction
to them, happen in every episode.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from companion.agent import Agent
from companion.config import CompanionConfig, ConfigError, load_config
from companion.core.types import Pose
from companion.link.messages import Heartbeat
from companion.perception.protocol import Detection
from sitl.eval import runner
from sitl.eval.backends import FrameDetector, default_backends
from sitl.eval.config import EvalConfig, OdomNoiseConfig
from sitl.eval.episodes import RngTree
from sitl.eval.faults import DelayedFrameDetector, OdometryError, latency_ticks
from sitl.eval.runner import SceneCache, run_unit

ROOT = Path(__file__).resolve().parents[2]
SEED = 3
ZERO_ODOM = {k: 0.0 for k in OdomNoiseConfig.model_fields}


class EveryInstanceDetector:
    """Reports each visible instance (>= 20 px) as the prompt, score 0.9 + N(0, 0.02) from its generator."""

    def __init__(self, scene: Any, _sitl_cfg: Any, rng: np.random.Generator) -> None:
        self.rng = rng

    def detect(self, prompt: str, instance_id: np.ndarray, depth_m: np.ndarray) -> list[Detection]:
        out = []
        for k in np.unique(instance_id):
            mask = instance_id == k
            if k <= 0 or mask.sum() < 20:
                continue
            v, u = np.nonzero(mask)
            score = float(np.clip(0.9 + 0.02 * self.rng.standard_normal(), 0.0, 1.0))
            box = (int(u.min()), int(v.min()), int(u.max()) + 1, int(v.max()) + 1)
            out.append(Detection(score, box, mask, prompt, int(k)))
        return out


class LoggingAgent(Agent):
    """The real Agent, remembering the pose it was given each tick."""

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.seen: list[Pose] = []

    def step(self, obs: Any) -> Any:
        self.seen.append(obs.pose)
        return super().step(obs)


class LoggingWorld:
    """The real World, remembering (true pose, world time) whenever a drone's camera renders."""

    def __init__(self, world: Any) -> None:
        self._world = world
        self.truth: dict[int, list[tuple[Pose, float]]] = {}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._world, name)

    def render(self, i: int) -> Any:
        self.truth.setdefault(i, []).append((self._world.pose(i), float(self._world.time_s)))
        return self._world.render(i)


@pytest.fixture(scope="module")
def rig() -> dict[str, Any]:
    """Backends that keep every agent and world they build, and one scene cache for all runs."""
    made: dict[str, list[Any]] = {"agents": [], "worlds": []}
    base = default_backends()

    def agent(*args: Any) -> Agent:
        a = LoggingAgent(*args)
        made["agents"].append(a)
        return a

    def world(*args: Any) -> LoggingWorld:
        w = LoggingWorld(base.world(*args))
        made["worlds"].append(w)
        return w

    b = dataclasses.replace(base, detector=EveryInstanceDetector, agent=agent, world=world)
    out: dict[str, Any] = {"backends": b, "cache": SceneCache(b), "made": made}
    out["base"] = _run(out, _eval_cfg({}), "goalswarm")
    out["base_gated"] = sum(a.stats["gated"] for a in made["agents"])
    return out


def _eval_cfg(configs: dict[str, Any]) -> EvalConfig:
    data = json.loads(load_config(ROOT / "configs" / "eval" / "smoke.yaml", EvalConfig).model_dump_json())
    data["companion"]["map"] = {"cell_m": 0.1}  # 10 cm cells: ground truth and maps 4x cheaper
    data["configs"] = {"goalswarm": {"strategy": "goalswarm", "n_agents": 2}, **configs}
    return EvalConfig.model_validate(data)


def _run(rig: dict[str, Any], cfg: EvalConfig, name: str) -> dict[str, Any]:
    for v in rig["made"].values():
        v.clear()
    rec = run_unit(cfg, name, SEED, 0, rig["backends"], rig["cache"]).record
    rec.pop("wall_s")
    return rec


def _same_outcome(a: dict[str, Any], b: dict[str, Any]) -> bool:
    strip = ("config", "faults")
    return {k: v for k, v in a.items() if k not in strip} == {k: v for k, v in b.items() if k not in strip}


# ----------------------------------------------------------------------------- options


def test_fault_options_default_to_none_and_validate(tmp_path: Path) -> None:
    """No faults by default; each bad value is a one-line ConfigError naming the field; the shipped
    faults_2subtasks.yaml holds the clean run and one run per fault on the same 2-drone layout."""
    cfg = _eval_cfg({})
    assert not cfg.configs["goalswarm"].faults.any()
    assert cfg.bus_for("goalswarm") == cfg.bus
    f = tmp_path / "e.yaml"
    bad = {
        "bus_loss_prob: 1.0": "bus_loss_prob",
        "bus_loss_prob: -0.1": "bus_loss_prob",
        "bus_latency_ticks: 0": "bus_latency_ticks",
        "detector_latency_s: -0.25": "detector_latency_s",
        "detector_latency_s: .nan": "detector_latency_s",
        "odom_noise: {xy_white_m: -1}": "xy_white_m",
        "odom_noise: {drift: 1}": "drift",
        "colour: red": "colour",
    }
    for text, field in bad.items():
        f.write_text(f"configs:\n  a:\n    strategy: goalswarm\n    n_agents: 2\n    faults: {{{text}}}\n")
        with pytest.raises(ConfigError) as info:
            load_config(f, EvalConfig)
        msg = str(info.value)
        assert "\n" not in msg and field in msg, msg
    shipped = load_config(ROOT / "configs" / "eval" / "faults_2subtasks.yaml", EvalConfig)
    specs = shipped.configs
    assert list(specs) == [
        "goalswarm",
        "goalswarm_loss30",
        "goalswarm_odom",
        "goalswarm_lat250",
        "goalswarm_no_safety",
    ]
    assert specs["goalswarm_no_safety"].overrides == {"safety": {"enabled": False}}
    assert not specs["goalswarm_no_safety"].faults.any()
    assert {s.strategy for s in specs.values()} == {"goalswarm"} and {s.n_agents for s in specs.values()} == {
        2
    }
    assert not specs["goalswarm"].faults.any() and shipped.subtasks_per_episode == 2
    assert shipped.bus_for("goalswarm_loss30").loss_prob == 0.3
    assert specs["goalswarm_odom"].faults.odom_noise == OdomNoiseConfig()
    assert latency_ticks(specs["goalswarm_lat250"].faults.detector_latency_s, 0.25) == 1


def test_latency_rounds_up_to_whole_ticks() -> None:
    """Seconds to ticks of 0.25 s, rounded up; 0.25 s is exactly one tick; bad values are one-line errors."""
    assert [latency_ticks(s, 0.25) for s in (0.0, 0.1, 0.25, 0.26, 0.5, 0.75)] == [0, 1, 1, 2, 2, 3]
    for s, dt in ((-0.1, 0.25), (math.inf, 0.25), (0.25, 0.0)):
        with pytest.raises(ValueError):
            latency_ticks(s, dt)


# ----------------------------------------------------------------------------- baseline


def test_zero_faults_reproduce_the_baseline(rig: dict[str, Any], monkeypatch: pytest.MonkeyPatch) -> None:
    """Faults of zero size, forced through every fault path (odometry model with all sigmas 0, the
    delayed detector with 0 ticks, explicit bus loss 0 and latency 1), give exactly the clean record,
    and the clean record carries no fault summary."""
    cfg = _eval_cfg(
        {
            "zero": {
                "strategy": "goalswarm",
                "n_agents": 2,
                "faults": {"odom_noise": ZERO_ODOM, "bus_loss_prob": 0.0, "bus_latency_ticks": 1},
            }
        }
    )
    base = rig["base"]
    assert "faults" not in base and base["detector_queries"] > 0
    assert rig["base_gated"] > 0  # the detections do steer the agents

    def zero_latency(backend: Any, latency_s: float, cfg: CompanionConfig) -> DelayedFrameDetector:
        return DelayedFrameDetector(backend, latency_s, cfg.timing.dt_s, cfg.perception.timeout_ms)

    monkeypatch.setattr(runner, "_frame_detector", zero_latency)
    zero = _run(rig, cfg, "zero")
    # answered through submit/collect on their own tick: fused, and not counted as late
    assert all(a.stats["queries"] > 0 and a.stats["late_answers"] == 0 for a in rig["made"]["agents"])
    assert all(isinstance(a.detector, DelayedFrameDetector) for a in rig["made"]["agents"])
    assert zero["faults"]["odom_error_m"] == [0.0, 0.0]
    assert _same_outcome(base, zero)


# ----------------------------------------------------------------------------- swarm bus


def test_full_bus_loss_delivers_nothing(rig: dict[str, Any]) -> None:
    """bus_loss_prob just under 1 reaches the hub of that run only: no message arrives, every delivery
    of the episode is counted lost, and the episode still runs to the end."""
    p = 1.0 - 1e-12
    cfg = _eval_cfg({"deaf": {"strategy": "goalswarm", "n_agents": 2, "faults": {"bus_loss_prob": p}}})
    assert cfg.bus_for("deaf").loss_prob == p and cfg.bus_for("goalswarm").loss_prob is None
    geo = rig["cache"].get(SEED, cfg, cfg.companion_config("deaf"))[2]
    hub = default_backends().hub(2, CompanionConfig(), geo, cfg.bus_for("deaf"), np.random.default_rng(0))
    for seq in range(20):
        hub.bus(1).send(Heartbeat(sender=1, seq=seq, x_m=0.0, y_m=0.0, z_m=1.3, yaw_rad=0.0))
        hub.advance()
        assert hub.bus(2).receive() == []
    rec = _run(rig, cfg, "deaf")
    f = rec["faults"]
    assert f["bus_deliveries"] > 0 and f["bus_lost"] == f["bus_deliveries"]
    assert len(rec["subtasks"]) == 2
    for a in rig["made"]["agents"]:  # neither drone ever heard of the other
        assert a.swarm.peer_xy == {} and a.swarm.stats["map_messages"] == 0


# ----------------------------------------------------------------------------- odometry


def test_odometry_noise_moves_the_agent_pose_not_the_world(rig: dict[str, Any]) -> None:
    """Each tick the Agent sees OdometryError(tree.odometry(i)).observe(true pose, time), replayed here
    from the world's own poses: the world keeps its true poses, the Agent's differ and drift."""
    noisy = {k: 10.0 * v for k, v in OdomNoiseConfig().model_dump().items()}  # 10x typical: clearly visible
    cfg = _eval_cfg({"odom": {"strategy": "goalswarm", "n_agents": 1, "faults": {"odom_noise": noisy}}})
    rec = _run(rig, cfg, "odom")
    (world,) = rig["made"]["worlds"]
    tree = RngTree(SEED, 0)
    for agent in rig["made"]["agents"]:
        truth = world.truth[agent.id]
        assert len(truth) == len(agent.seen) > 10
        replay = OdometryError(OdomNoiseConfig(**noisy), truth[0][0], tree.odometry(agent.id))
        expect = [replay.observe(p, t) for p, t in truth]
        assert agent.seen == expect
        err = [math.hypot(s.x_m - p.x_m, s.y_m - p.y_m) for s, (p, _) in zip(agent.seen, truth, strict=True)]
        assert max(err) > 0.05 and all(s != p for s, (p, _) in zip(agent.seen, truth, strict=True))
    assert all(e > 0 for e in rec["faults"]["odom_error_m"])


def test_odometry_model_zero_and_frame_consistency() -> None:
    """All sigmas 0: the observed pose is the true pose exactly. With a heading and scale error, a
    velocity commanded in the drifted frame and turned back by to_true_velocity moves the observed
    pose by exactly that velocity (the autopilot flies on the same odometry); the error grows."""
    start = Pose(1.0, 2.0, 1.3, 3.0)
    zero = OdometryError(OdomNoiseConfig(**ZERO_ODOM), start, np.random.default_rng(1))
    for k in range(5):
        p = Pose(1.0 + 0.3 * k, 2.0 - 0.2 * k, 1.3, 3.0 - 0.1 * k)
        assert zero.observe(p, 0.25 * k) == p
    quiet = OdomNoiseConfig(**{**ZERO_ODOM, "scale_sigma": 0.05})
    odo = OdometryError(quiet, start, np.random.default_rng(2))
    odo.err_yaw_rad = 0.2
    assert odo.scale != 0.0
    seen0 = odo.observe(start, 0.0)
    vx, vy = odo.to_true_velocity(0.8, -0.3)
    moved = Pose(start.x_m + vx * 0.25, start.y_m + vy * 0.25, 1.3, 3.0)
    seen1 = odo.observe(moved, 0.25)
    assert seen1.x_m - seen0.x_m == pytest.approx(0.8 * 0.25, abs=1e-12)
    assert seen1.y_m - seen0.y_m == pytest.approx(-0.3 * 0.25, abs=1e-12)
    assert odo.horizontal_error_m() > 0.0


# ----------------------------------------------------------------------------- detector latency


def _late(latency_s: float, timeout_ms: float = 1000.0) -> tuple[FrameDetector, DelayedFrameDetector]:
    """The undelayed adapter and a delayed one over identical noise streams (ticks of 0.25 s)."""
    now = FrameDetector(EveryInstanceDetector(None, None, np.random.default_rng(5)))
    late = DelayedFrameDetector(
        EveryInstanceDetector(None, None, np.random.default_rng(5)), latency_s, 0.25, timeout_ms
    )
    return now, late


FRAME = np.zeros((6, 8), np.int32)
FRAME[0:5, 1:7] = 4
DEPTH = np.full((6, 8), 2.0, np.float32)


def test_delayed_frame_detector_answers_when_the_reply_arrives() -> None:
    """A 0.5 s server on 0.25 s ticks: a query on tick 5 comes back from collect on tick 7, not before,
    with the same detections the undelayed adapter gives for that frame (same noise draws);
    detect() is refused."""
    now, late = _late(0.5)
    assert late.delay_ticks == 2
    now.put(5, FRAME, DEPTH)
    late.put(5, FRAME, DEPTH)
    expect = now.detect("chair", 5)
    late.submit("chair", 5)
    assert late.collect() == []
    late.put(6, FRAME, DEPTH)
    assert late.collect() == []
    late.put(7, FRAME, DEPTH)
    got = late.collect()
    assert [fid for fid, _ in got] == [5] and expect
    assert [(d.score, d.box_xyxy) for d in got[0][1]] == [(d.score, d.box_xyxy) for d in expect]
    assert late.collect() == [] and (late.answered, late.timed_out, late.superseded) == (1, 0, 0)
    with pytest.raises(RuntimeError, match="submit"):
        late.detect("chair", 7)


def test_delayed_frame_detector_past_the_deadline_is_no_answer_at_the_deadline() -> None:
    """A server slower (1.2 s) than the client's deadline (1 s): the query asked on tick 0 ends as
    no answer on tick 4 (the deadline), as DetectorClient gives up then; the late reply never comes."""
    _, late = _late(1.2)
    late.put(0, FRAME, DEPTH)
    late.submit("chair", 0)
    for tick in (1, 2, 3):
        late.put(tick, FRAME, DEPTH)
        assert late.collect() == []
    late.put(4, FRAME, DEPTH)
    assert late.collect() == [(0, None)]
    for tick in (5, 6):
        late.put(tick, FRAME, DEPTH)
        assert late.collect() == []
    assert (late.answered, late.timed_out) == (0, 1)


def test_delayed_frame_detector_queues_like_the_companion_worker() -> None:
    """One query in flight, one waiting: with a 0.6 s server, queries on ticks 0, 1, 2 give frame 1
    'no answer' at once (replaced by frame 2 while waiting), frame 0 at 0.6 s (tick 3) and frame 2,
    sent when frame 0 ended, at 1.2 s (tick 5)."""
    _, late = _late(0.6)
    got: dict[int, list[tuple[int, bool]]] = {}
    for tick in range(7):
        late.put(tick, FRAME, DEPTH)
        if tick <= 2:
            late.submit("chair", tick)
        got[tick] = [(fid, dets is not None) for fid, dets in late.collect()]
    assert got[2] == [(1, False)]
    assert got[3] == [(0, True)] and got[5] == [(2, True)]
    assert got[0] == got[1] == got[4] == got[6] == []
    assert (late.answered, late.timed_out, late.superseded) == (2, 0, 1)


@pytest.mark.parametrize(("latency_s", "answered"), [(0.25, True), (1.5, False)])
def test_detector_latency_in_a_run(rig: dict[str, Any], latency_s: float, answered: bool) -> None:
    """A 0.25 s server (within the client's 1 s deadline): every answer the Agent fuses arrived a
    tick late and none timed out. A 1.5 s server (past the deadline): the client gets nothing,
    every query is 'no answer' and nothing is fused, as the shipped client does against such a
    server (tests/integration/test_detector_server.py checks the client against a real one)."""
    faults = {"detector_latency_s": latency_s}
    cfg = _eval_cfg({"lat": {"strategy": "goalswarm", "n_agents": 1, "faults": faults}})
    rec = _run(rig, cfg, "lat")
    assert rec["faults"]["detector_delay_ticks"] == latency_ticks(latency_s, 0.25)
    stats = Counter()
    for a in rig["made"]["agents"]:
        stats.update(a.stats)
    if answered:
        assert stats["late_answers"] > 0 and stats["late_answer_timeout"] == 0
        assert rec["faults"]["detector_answered"] > 0 and rec["faults"]["detector_timed_out"] == 0
    else:
        assert rec["faults"]["detector_answered"] == 0 and rec["faults"]["detector_timed_out"] > 0
        assert stats["gated"] == 0 and stats["no_answer"] == stats["queries"] > 0
    assert stats["queries"] == stats["late_answers"] + stats["late_answer_timeout"]
