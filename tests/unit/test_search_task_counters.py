"""SearchTask's per-subtask counters around the goal: idle drone-ticks with the goal unknown, the
first tick a drone flies to a found goal, and the hand-off messages (agent counters' increase)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from companion.core.types import Pose
from companion.mission import StepResult, StepStatus
from sitl.eval.task import SearchTask


@dataclass
class _State:
    collisions: int = 0


@dataclass
class _Vehicle:
    state: _State = field(default_factory=_State)
    clearance_m: float = 1.0


class _World:
    def __init__(self, n: int) -> None:
        self.vehicles = {i: _Vehicle() for i in range(1, n + 1)}
        self.at: dict[int, tuple[float, float, float]] = {i: (float(i), 0.0, 1.5) for i in self.vehicles}

    def pose(self, i: int) -> Pose:
        return Pose(*self.at[i], 0.0)

    def place(self, i: int, x: float, y: float, z: float) -> None:
        self.at[i] = (x, y, z)

    def vehicle(self, i: int) -> _Vehicle:
        return self.vehicles[i]


class _Truth:
    def shortest_m(self, category: str, starts: Any) -> float:
        return 5.0

    def is_success(self, category: str, x_m: float, y_m: float) -> bool:
        return False


@dataclass
class _Cmd:
    mode: str


def _flown(mode: str) -> StepResult:
    return StepResult(StepStatus.FLOWN, command=_Cmd(mode))  # type: ignore[arg-type]


def _run(task: SearchTask, modes_per_tick: list[tuple[str, str]]) -> dict[str, Any]:
    for tick, modes in enumerate(modes_per_tick, start=1):
        for i, mode in zip((1, 2), modes, strict=True):
            task.after_agent_step(i, _flown(mode))
        task.after_world_step()
        task.after_tick(tick)
    return task.subtask_record()


def test_idle_ticks_count_only_while_no_drone_flies_to_a_goal() -> None:
    stats = [{"goals_announced": 1, "peer_goals": 0}, {"goals_announced": 0, "peer_goals": 2}]
    task = SearchTask(_World(2), _Truth(), [1, 2], lambda: [], 100, 25, stats=lambda: stats)  # type: ignore[arg-type]
    task.before_subtask(0, "chair")
    stats[0] = {
        "goals_announced": 2,
        "peer_goals": 0,
        "checks": 2,
        "checks_rejected": 1,
    }  # one sent, a check rejected
    stats[1] = {"goals_announced": 0, "peer_goals": 3}  # one peer goal marked
    rec = _run(
        task,
        [
            ("explore", "idle"),  # tick 0: 1 idle drone-tick, goal unknown
            ("idle", "idle"),  # tick 1: 2
            ("exploit", "idle"),  # tick 2: the goal is known to the team: not counted
            ("verify", "idle"),  # tick 3: looking again at a goal held as found: not counted either
            ("exploit", "explore"),
        ],
    )
    assert rec["idle_drone_ticks"] == 3
    assert rec["first_exploit_tick"] == 2
    assert rec["goals_announced"] == 1 and rec["peer_goals"] == 1
    assert rec["checks"] == 2 and rec["checks_rejected"] == 1


def test_no_exploit_gives_none_and_counters_restart_per_subtask() -> None:
    task = SearchTask(_World(2), _Truth(), [1, 2], lambda: [], 100, 25)  # type: ignore[arg-type]
    task.before_subtask(0, "chair")
    first = _run(task, [("idle", "idle")])
    assert first["idle_drone_ticks"] == 2 and first["first_exploit_tick"] is None
    assert "goals_announced" not in first  # no stats source: not reported
    task.before_subtask(1, "bed")
    second = _run(task, [("explore", "explore"), ("exploit", "idle")])
    assert second["idle_drone_ticks"] == 0 and second["first_exploit_tick"] == 1


def test_drone_drone_contacts_count_pairs_that_come_to_overlap() -> None:
    """Two drones whose cylinders come to overlap (centres 0.2 m apart at the same height) count one
    contact, however long they stay; apart and together again, a second; a pair 0.2 m apart but 0.5 m
    above each other does not overlap."""
    world = _World(2)
    task = SearchTask(world, _Truth(), [1, 2], lambda: [], 100, 25)  # type: ignore[arg-type]
    task.before_subtask(0, "chair")
    # drone 1 hovers at (1, 0, 1.5); drone 2 moves
    path = [
        (2.0, 0.0, 1.5),
        (1.2, 0.0, 1.5),
        (1.2, 0.0, 1.5),
        (2.0, 0.0, 1.5),
        (1.2, 0.0, 2.0),
        (1.2, 0.0, 1.5),
    ]
    for x, y, z in path:
        world.place(2, x, y, z)
        task.after_world_step()
    assert task.subtask_record()["drone_contacts"] == 2
