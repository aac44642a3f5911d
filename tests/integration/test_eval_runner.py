"""The lockstep runner on a small grid world: scoring of STOPs, determinism, the RNG tree.

The grid world here (``fake_backends``) implements the World / detector / hub contracts on a 2-D
occupancy grid so the harness can be checked in milliseconds; the real world is exercised in
test_eval_small.py when ``sitl.world.lockstep`` is available.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any
from unittest import mock

import numpy as np
import pytest

from companion.core.grid import GridGeometry
from companion.core.types import Pose, VelocityCommand
from sitl.eval.backends import SimBackends
from sitl.eval.config import EvalConfig, RunSpec
from sitl.eval.groundtruth import GroundTruth, footprint_mask
from sitl.eval.runner import SceneCache, run_unit
from sitl.eval.scripted import ScriptedAgent, ScriptedCommand, ScriptedObservation


@dataclass
class FakeInstance:
    id: int
    category: str
    bbox_min: tuple[float, float, float]
    bbox_max: tuple[float, float, float]


@dataclass
class FakeScene:
    """A 10 m x 8 m house: two rooms split by a wall at x = 1 m with a 1.2 m door; three objects."""

    seed: int
    instances: list[FakeInstance] = field(default_factory=list)
    start_xy: tuple[float, float] = (-3.0, 0.0)

    def center_xy(self) -> tuple[float, float]:
        return (0.0, 0.0)

    def occupancy(self, geo: GridGeometry) -> np.ndarray:
        """Walls and objects on the grid."""
        w = geo.width_cells
        occ = np.zeros((w, w), dtype=bool)
        rr, cc = np.mgrid[0:w, 0:w]
        xs, ys = geo.cell_to_world(rr, cc)
        occ |= (np.abs(xs) >= 5.0) | (np.abs(ys) >= 4.0)
        occ |= (np.abs(xs - 1.0) < 0.06) & ~(np.abs(ys - (self.seed % 3 - 1.0)) < 0.6)
        for inst in self.instances:
            occ |= footprint_mask(geo, inst.bbox_min, inst.bbox_max)
        return occ


def fake_scene(seed: int, _sitl_cfg: Any = None) -> FakeScene:
    rng = np.random.default_rng(seed)
    ox, oy = rng.uniform(-0.5, 0.5, size=2)
    inst = [
        FakeInstance(1, "chair", (2.5 + ox, 2.0 + oy, 0.0), (2.9 + ox, 2.4 + oy, 0.9)),
        FakeInstance(2, "table", (-2.0, -3.0 + oy, 0.0), (-1.2, -2.4 + oy, 0.8)),
        FakeInstance(3, "bed", (3.0, -3.2, 0.0), (4.5, -2.0, 0.5)),
    ]
    return FakeScene(seed, inst)


def fake_truth(scene: FakeScene, geo: GridGeometry, eval_cfg: EvalConfig, cfg: Any) -> GroundTruth:
    from scipy import ndimage

    occ = scene.occupancy(geo)
    free = ndimage.distance_transform_edt(~occ) * geo.cell_m > cfg.planner.airframe_radius_m
    lab, _ = ndimage.label(free)
    r, c = geo.world_to_cell(*scene.start_xy)
    reach = lab == lab[int(r), int(c)]
    fps: dict[str, np.ndarray] = {}
    for inst in scene.instances:
        fps[inst.category] = footprint_mask(geo, inst.bbox_min, inst.bbox_max)
    return GroundTruth(geo, reach, fps, eval_cfg.viewpoint_radius_m, eval_cfg.success_radius_m)


@dataclass
class FakeState:
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float
    collisions: int = 0


@dataclass
class FakeFrame:
    rgb: np.ndarray
    depth_m: np.ndarray
    instance_id: np.ndarray
    pose: Pose


class FakeVehicle:
    def __init__(self, pose: Pose) -> None:
        self.state = FakeState(pose.x_m, pose.y_m, pose.z_m, pose.yaw_rad)
        self.cmd = (0.0, 0.0, 0.0, 0.0)
        self.pitch = 0.0
        self.clearance_m = math.inf  # the grid world measures no clearance

    def command(self, vx: float, vy: float, vz: float, yr: float) -> None:
        s = math.hypot(vx, vy)
        k = min(1.0, 1.0 / s) if s > 0 else 1.0
        self.cmd = (vx * k, vy * k, vz, float(np.clip(yr, -2.1, 2.1)))

    def set_gimbal_pitch(self, rad: float) -> None:
        self.pitch = rad


class FakeWorld:
    """Kinematic vehicles on the occupancy grid; the 'camera' casts one ray along the heading."""

    def __init__(self, scene: FakeScene, _cfg: Any, starts: list[Pose], rng: np.random.Generator) -> None:
        self.geo = GridGeometry(200, 0.05, 0.0, 0.0)
        self.occ = scene.occupancy(self.geo)
        self.ids = np.zeros_like(self.occ, dtype=np.int32)
        for inst in scene.instances:
            self.ids[footprint_mask(self.geo, inst.bbox_min, inst.bbox_max)] = inst.id
        self.vehicles = [FakeVehicle(p) for p in starts]
        self.rng = rng
        self.time_s = 0.0

    @property
    def n_vehicles(self) -> int:
        return len(self.vehicles)

    def vehicle(self, i: int) -> FakeVehicle:
        return self.vehicles[i - 1]

    def pose(self, i: int) -> Pose:
        s = self.vehicle(i).state
        return Pose(s.x_m, s.y_m, s.z_m, s.yaw_rad)

    def _blocked(self, x: float, y: float) -> bool:
        r, c = self.geo.world_to_cell(x, y)
        return not bool(self.geo.in_bounds(r, c)) or bool(self.occ[int(r), int(c)])

    def render(self, i: int) -> FakeFrame:
        p = self.pose(i)
        depth, inst = 0.0, 0
        for d in np.arange(0.05, 5.0, 0.05):
            x, y = p.x_m + d * math.cos(p.yaw_rad), p.y_m + d * math.sin(p.yaw_rad)
            if self._blocked(x, y):
                r, c = self.geo.world_to_cell(x, y)
                inst = int(self.ids[int(r), int(c)]) if self.geo.in_bounds(r, c) else 0
                depth = float(d) if d >= 0.5 else 0.0
                break
        noise = float(self.rng.normal(0.0, 0.001))
        shape = (6, 8)
        return FakeFrame(
            np.zeros((*shape, 3), np.uint8),
            np.full(shape, depth + noise if depth > 0 else 0.0, np.float32),
            np.full(shape, inst, np.int32),
            p,
        )

    def step(self, dt_s: float) -> None:
        for v in self.vehicles:
            s = v.state
            vx, vy, vz, yr = v.cmd
            nx, ny = s.x_m + vx * dt_s, s.y_m + vy * dt_s
            if self._blocked(nx, ny):
                s.collisions += 1
            else:
                s.x_m, s.y_m = nx, ny
            s.z_m += vz * dt_s
            s.yaw_rad = (s.yaw_rad + yr * dt_s + math.pi) % (2 * math.pi) - math.pi
        self.time_s += dt_s


@dataclass
class FakeDetection:
    score: float
    box_xyxy: tuple[int, int, int, int]
    mask: np.ndarray
    label: str


class FakeDetectorBackend:
    """Reports the goal category when its instance fills the frame, missing 10 % of the time."""

    def __init__(self, scene: FakeScene, _cfg: Any, rng: np.random.Generator) -> None:
        self.cat = {i.id: i.category for i in scene.instances}
        self.rng = rng

    def detect(self, prompt: str, instance_id: np.ndarray, depth_m: np.ndarray) -> list[FakeDetection]:
        iid = int(instance_id.flat[0])
        if iid == 0 or self.cat.get(iid) != prompt or self.rng.random() < 0.1:
            return []
        h, w = instance_id.shape
        score = float(np.clip(0.8 + self.rng.normal(0, 0.05), 0, 1))
        return [FakeDetection(score, (0, 0, w - 1, h - 1), np.ones((h, w), bool), prompt)]


class FakeHub:
    def __init__(self, n: int, _cfg: Any, _geo: Any, _bus: Any, rng: np.random.Generator) -> None:
        self.n = n

    def bus(self, i: int) -> Any:
        return None

    def advance(self) -> None:
        return None


@dataclass
class FakeObservation:
    rgb: np.ndarray
    depth_m: np.ndarray
    pose: Pose
    tick: int
    time_s: float
    frame_id: int = -1


def fake_backends(agent: Any = ScriptedAgent) -> SimBackends:
    """The grid world with the scripted agent (importable by worker processes as test_eval_runner:fake_backends)."""
    return SimBackends(
        fake_scene, fake_truth, FakeWorld, FakeDetectorBackend, FakeHub, agent, FakeObservation
    )


def small_eval_config(**kw: Any) -> EvalConfig:
    """Every configuration, 2 subtasks of 60 ticks, a 10 cm map (faster ground truth)."""
    names = {
        "goalswarm": ("goalswarm", 2),
        "single": ("single", 1),
        "greedy": ("greedy", 2),
        "no_shared_map": ("no_shared_map", 2),
        "random": ("random", 2),
        "goalswarm_n1": ("goalswarm", 1),
        "goalswarm_n4": ("goalswarm", 4),
        "goalswarm_n8": ("goalswarm", 8),
    }
    data: dict[str, Any] = dict(
        configs={n: RunSpec(strategy=s, n_agents=k) for n, (s, k) in names.items()},
        subtasks_per_episode=2,
        coverage_every_ticks=10,
        bootstrap_samples=200,
        companion={"timing": {"subtask_budget_ticks": 60}, "map": {"cell_m": 0.1}},
    )
    data.update(kw)
    return EvalConfig(**data)


class OracleAgent(ScriptedAgent):
    """Flies a straight line to a point given by the test, then STOPs (or STOPs at once)."""

    target: tuple[float, float] | None = None

    def step(self, obs: Any) -> ScriptedCommand:
        p = obs.pose
        if self.target is None:
            return ScriptedCommand(VelocityCommand(stop=True), True, "stop")
        dx, dy = self.target[0] - p.x_m, self.target[1] - p.y_m
        d = math.hypot(dx, dy)
        if d < 0.05:
            return ScriptedCommand(VelocityCommand(stop=True), True, "stop")
        s = min(1.0, d / 0.25)
        return ScriptedCommand(VelocityCommand(s * dx / d, s * dy / d, 0.0, 0.0), False, "go")


def test_same_seed_same_record() -> None:
    """Two runs of the same (config, seed, episode) give identical records; another episode differs."""
    cfg = small_eval_config()
    b = fake_backends()
    recs = [run_unit(cfg, "goalswarm", 4, 0, b, SceneCache(b)).record for _ in range(2)]
    other = run_unit(cfg, "goalswarm", 4, 1, b, SceneCache(b)).record
    for r in recs:
        r.pop("wall_s")
    other.pop("wall_s")
    assert recs[0] == recs[1]
    assert recs[0]["subtasks"] != other["subtasks"] or recs[0]["coverage"] != other["coverage"]
    assert len(recs[0]["subtasks"]) == 2
    assert recs[0]["coverage"] and 0.0 < recs[0]["coverage"][-1][1] <= 1.0


def _determinism_configs() -> EvalConfig:
    """Every configuration of small_eval_config plus faulted ones (bus loss, odometry drift)."""
    cfg = small_eval_config(subtasks_per_episode=1)
    faulted = {
        "goalswarm_loss": RunSpec(strategy="goalswarm", n_agents=2, faults={"bus_loss_prob": 0.3}),
        "goalswarm_odom": RunSpec(strategy="goalswarm", n_agents=2, faults={"odom_noise": {}}),
    }
    return cfg.model_copy(update={"configs": {**cfg.configs, **faulted}})


@pytest.mark.parametrize("name", list(_determinism_configs().configs))
def test_every_configuration_is_deterministic(name: str) -> None:
    """For every configuration (as dm_control's suite test over every domain), two runs of the same
    (seed, episode) through the shared mission step give identical records."""
    cfg = _determinism_configs()
    b = fake_backends()
    recs = [run_unit(cfg, name, 3, 0, b, SceneCache(b), keep_artifacts=True) for _ in range(2)]
    for r in recs:
        r.record.pop("wall_s")
    assert recs[0].record == recs[1].record
    assert recs[0].record["ticks"] > 0
    for a, b_ in zip(recs[0].trajectories, recs[1].trajectories, strict=True):
        assert np.array_equal(a, b_)
    assert recs[0].fused_map is not None and np.array_equal(recs[0].fused_map, recs[1].fused_map)


def test_false_stop_ends_the_subtask() -> None:
    """An agent that STOPs at once in the start room: false STOP, 1 step, SPL 0, then the next subtask."""
    cfg = small_eval_config()
    b = fake_backends(OracleAgent)
    rec = run_unit(cfg, "single", 1, 0, b, SceneCache(b)).record
    assert [st["steps"] for st in rec["subtasks"]] == [1, 1]
    for st in rec["subtasks"]:
        assert st["stopped"] and st["false_stop"] and not st["success"] and st["spl"] == 0.0


def test_straight_flight_to_viewpoint_succeeds_with_high_spl() -> None:
    """Flying straight to the nearest viewpoint and stopping there is a success with SPL close to 1."""
    cfg = small_eval_config(subtasks_per_episode=1)
    b = fake_backends()
    cache = SceneCache(b)
    e_cfg = cfg.companion_config("single")
    _, truth, _ = cache.get(0, cfg, e_cfg)
    from sitl.eval.episodes import generate_episode

    ep = generate_episode(
        truth,
        (-3.0, 0.0),
        0,
        0,
        1,
        8,
        1.5,
        0.6,
        1.31,
        first_goal_min_geodesic_m=cfg.first_goal_min_geodesic_m,
    )  # the episode run_unit flies
    cat = ep.subtasks[0]
    start = ep.starts[0]
    field_m = truth.geodesic(cat)
    vp = truth.viewpoints(cat)
    # target: the viewpoint with the smallest straight-line distance that is also geodesically straight
    rr, cc = np.nonzero(vp)
    xs, ys = truth.geometry.cell_to_world(rr, cc)
    d = np.hypot(xs - start.x_m, ys - start.y_m)
    r0, c0 = truth.geometry.world_to_cell(start.x_m, start.y_m)
    straight = np.isclose(d, field_m[int(r0), int(c0)], atol=0.3) | (d < 2.0)
    k = int(np.argmin(np.where(straight, d, np.inf))) if straight.any() else int(np.argmin(d))
    OracleAgent.target = (float(xs[k]), float(ys[k]))
    try:
        rec = run_unit(cfg, "single", 0, 0, fake_backends(OracleAgent), cache).record
    finally:
        OracleAgent.target = None
    st = rec["subtasks"][0]
    assert st["category"] == cat
    if not math.isclose(d[k], field_m[int(r0), int(c0)], abs_tol=0.3):
        pytest.skip("no straight-line viewpoint from this start in the grid world")
    assert st["success"] and not st["false_stop"]
    assert st["spl"] > 0.85
    assert st["path_m"] == pytest.approx(d[k], abs=0.2)


def test_default_hub_delivers_with_latency() -> None:
    """The runner's adapter over InMemoryHub: a heartbeat from drone 1 reaches drone 2 one tick later."""
    from companion.config import CompanionConfig
    from companion.link.messages import Heartbeat
    from sitl.eval.backends import default_backends
    from sitl.eval.config import BusSimConfig

    cfg = CompanionConfig()
    geo = GridGeometry(cfg.map.width_cells, cfg.map.cell_m, 0.0, 0.0)
    hub = default_backends().hub(2, cfg, geo, BusSimConfig(latency_ticks=1), np.random.default_rng(0))
    hub.bus(1).send(Heartbeat(sender=1, seq=0, x_m=1.0, y_m=2.0, z_m=1.3, yaw_rad=0.0))
    assert hub.bus(2).receive() == []
    hub.advance()
    got = hub.bus(2).receive()
    assert len(got) == 1 and got[0].x_m == 1.0 and got[0].sender == 1


def scripted_backends() -> SimBackends:
    """The real world, SITL detector backend and in-memory bus, flown by the scripted harness agent."""
    import dataclasses

    from sitl.eval.backends import default_backends

    return dataclasses.replace(default_backends(), agent=ScriptedAgent, observation=ScriptedObservation)


def test_runner_calls_task_hooks_in_fixed_order(monkeypatch: pytest.MonkeyPatch) -> None:
    """The runner drives sitl.eval.task.SearchTask in the documented order: per subtask
    before_subtask, then per tick one after_agent_step per drone, after_world_step, after_tick and
    get_termination; subtask_record; finish once at the end."""
    from sitl.eval import runner
    from sitl.eval.task import SearchTask

    made: list[mock.Mock] = []

    def spy(*args: object, **kw: object) -> mock.Mock:
        m = mock.Mock(spec=SearchTask, wraps=SearchTask(*args, **kw))  # type: ignore[arg-type]
        made.append(m)
        return m

    monkeypatch.setattr(runner, "SearchTask", spy)
    cfg = small_eval_config(companion={"timing": {"subtask_budget_ticks": 2}, "map": {"cell_m": 0.1}})
    b = fake_backends()
    runner.run_unit(cfg, "goalswarm", 2, 0, b, runner.SceneCache(b))
    (task,) = made
    names = [c[0] for c in task.mock_calls]
    tick = ["after_agent_step", "after_agent_step", "after_world_step", "after_tick", "get_termination"]
    sub = ["before_subtask", "get_termination", *tick, *tick, "subtask_record"]
    assert names == [*sub, *sub, "finish"]
