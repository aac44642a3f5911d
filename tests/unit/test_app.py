"""CompanionApp against the in-test autopilot of test_mavlink_link, a scripted agent, a fake camera
and an in-memory bus: STOP -> hover, announce, land; budget; abort flies home; pilot takeover
pauses the loop; every tick lands in the JSONL log and the summary/map are written."""

from __future__ import annotations

import json
import math
import socket
import threading
import time

import numpy as np
import pytest

from companion.app import AppSettings, CompanionApp, GcsTap
from companion.app_return import Breadcrumbs, follow_velocity
from companion.config import CompanionConfig
from companion.core.types import Pose, VelocityCommand
from companion.link.camera import CameraFrame
from companion.link.mavlink import AutopilotLink
from companion.link.mavlink_modes import Flavor
from companion.link.messages import GcsCommand, GoalFound
from companion.missionlog import MissionLog, read_jsonl
from tests.conftest import free_port
from tests.unit.app_doubles import AgentDouble, Cmd, Obs
from tests.unit.mavlink_helpers import FAST, FakeAutopilot


class ScriptedAgent(AgentDouble):
    """Flies east at 0.5 m/s; STOPs at tick ``stop_at`` (None = never), naming an object ``object_dx_m``
    east of the STOP point (None: none named)."""

    def __init__(
        self, stop_at: int | None, bus: GcsTap | None = None, object_dx_m: float | None = None
    ) -> None:
        self.stop_at = stop_at
        self.object_dx_m = object_dx_m
        self.bus = bus
        self.goal = ""
        self.ticks: list[int] = []

    def set_goal(self, prompt: str) -> None:
        self.goal = prompt

    def step(self, obs: Obs) -> Cmd:
        if self.bus is not None:
            self.bus.receive()
        self.ticks.append(obs.tick)
        if self.stop_at is not None and obs.tick >= self.stop_at:
            dx = self.object_dx_m
            return Cmd(
                VelocityCommand(stop=True),
                stop=True,
                phase="stop",
                goal_xy=(obs.pose.x_m, obs.pose.y_m),
                object_xy=None if dx is None else (obs.pose.x_m + dx, obs.pose.y_m),
            )
        return Cmd(VelocityCommand(vx_m_s=0.5, cam_pitch_rad=math.radians(-30)))

    def snapshot(self) -> dict:
        return {"goal": self.goal, "ticks": len(self.ticks), "map": np.zeros((2, 4, 4), np.uint8)}


class Camera:
    def __init__(self) -> None:
        self.n = 0

    def latest(self, timeout_s: float) -> CameraFrame | None:
        time.sleep(min(timeout_s, 0.005))
        self.n += 1
        return CameraFrame(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8), np.float32), self.n, 0.0)

    def close(self) -> None:
        pass


class Bus:
    def __init__(self) -> None:
        self.sent: list = []
        self.inbox: list = []
        self.lock = threading.Lock()

    def send(self, msg) -> None:
        self.sent.append(msg)

    def receive(self) -> list:
        with self.lock:
            out, self.inbox = self.inbox, []
        return out


@pytest.fixture
def setup(tmp_path, request):
    flavor = getattr(request, "param", Flavor.ARDUPILOT)
    if flavor is Flavor.ARDUPILOT:
        port = free_port()
        ap = FakeAutopilot(flavor, port)
        link = AutopilotLink(f"tcp:127.0.0.1:{port}", FAST, 20.0, source_system=1)
    else:
        port = free_port(socket.SOCK_DGRAM)
        link = AutopilotLink(f"udpin:127.0.0.1:{port}", FAST, 20.0, source_system=1)
        ap = FakeAutopilot(flavor, port)
    link.connect()
    bus = Bus()
    tap = GcsTap(bus)
    yield ap, link, bus, tap, tmp_path
    link.close()
    ap.close()


def _app(link, tap, tmp_path, agent, max_ticks=200, reconnect_timeout_s=2.0) -> CompanionApp:
    cfg = CompanionConfig()
    settings = AppSettings(
        drone_id=1, goal="chair", max_ticks=max_ticks, speedup=5.0, reconnect_timeout_s=reconnect_timeout_s
    )
    return CompanionApp(cfg, settings, link, Camera(), agent, Obs, MissionLog(tmp_path, 1), bus=tap)


@pytest.mark.parametrize("setup", [Flavor.ARDUPILOT, Flavor.PX4], indirect=True, ids=["ardupilot", "px4"])
def test_stop_hovers_announces_lands_and_logs(setup) -> None:
    """STOP at tick 12: hover, GoalFound on the bus at the object the agent named (0.8 m east of the
    STOP point, which the summary keeps as goal_xy), land; JSONL has every tick, summary and map exist."""
    ap, link, bus, tap, tmp_path = setup
    agent = ScriptedAgent(stop_at=12, bus=tap, object_dx_m=0.8)
    out = _app(link, tap, tmp_path, agent).run()
    assert out.goal_found and out.reason == "goal_found" and out.steps == 13
    assert out.landed and ap.mode in ("LAND", "AUTO.LAND")
    found = [m for m in bus.sent if isinstance(m, GoalFound) and m.label == "chair"]
    assert len(found) == 1 and out.goal_xy is not None
    assert found[0].x_m == pytest.approx(out.goal_xy[0] + 0.8) and found[0].y_m == pytest.approx(
        out.goal_xy[1]
    )
    assert out.path_length_m > 0.1
    assert ap.mount_pitch_deg == pytest.approx(-30.0)
    recs = read_jsonl(tmp_path / "drone1.jsonl")
    assert [r["tick"] for r in recs] == list(range(13))
    summary = json.loads((tmp_path / "drone1_summary.json").read_text())
    assert summary["goal_found"] is True and summary["steps"] == 13
    with np.load(tmp_path / "drone1_map.npz") as z:
        assert z["map"].shape == (2, 4, 4) and z["trajectory_xy_m"].shape[1] == 2


def test_budget_ends_and_lands(setup) -> None:
    """Without a STOP the mission ends after max_ticks steps and lands."""
    ap, link, bus, tap, tmp_path = setup
    out = _app(link, tap, tmp_path, ScriptedAgent(stop_at=None, bus=tap), max_ticks=6).run()
    assert out.reason == "budget" and out.steps == 6 and not out.goal_found and out.landed


@pytest.mark.slow
def test_abort_flies_back_and_lands_at_start(setup) -> None:
    """GCS abort after 60 ticks east (~1.5 m): the drone flies back along its path and lands near the start."""
    ap, link, bus, tap, tmp_path = setup
    agent = ScriptedAgent(stop_at=None, bus=tap)
    app = _app(link, tap, tmp_path, agent)

    def abort_later() -> None:
        while len(agent.ticks) < 60:
            time.sleep(0.01)
        with bus.lock:
            bus.inbox.append(GcsCommand(command="abort"))

    threading.Thread(target=abort_later, daemon=True).start()
    out = app.run()
    assert out.reason == "aborted" and out.landed
    st = link.state()
    assert st.pose is not None and abs(st.pose.x_m) < 0.5 and abs(st.pose.y_m) < 0.5
    assert max(p[0] for p in app.crumbs.points) > 0.8


def test_takeover_pauses_the_agent(setup) -> None:
    """Pilot switches to LOITER: no agent steps, no setpoints; back to GUIDED: the loop resumes."""
    ap, link, bus, tap, tmp_path = setup
    agent = ScriptedAgent(stop_at=30, bus=tap)
    app = _app(link, tap, tmp_path, agent)
    seen: dict[str, int] = {}

    def pilot() -> None:
        while len(agent.ticks) < 5:
            time.sleep(0.01)
        ap.mode = "LOITER"
        time.sleep(0.6)
        seen["ticks"], seen["setpoints"] = len(agent.ticks), len(ap.setpoints)
        time.sleep(0.4)
        seen["ticks2"], seen["setpoints2"] = len(agent.ticks), len(ap.setpoints)
        ap.mode = "GUIDED"

    threading.Thread(target=pilot, daemon=True).start()
    out = app.run()
    assert seen["ticks"] == seen["ticks2"] and seen["setpoints"] == seen["setpoints2"]
    assert out.goal_found and out.paused_ticks > 0
    phases = {r["phase"] for r in read_jsonl(tmp_path / "drone1.jsonl")}
    assert "paused" in phases


def test_breadcrumbs_and_follow() -> None:
    """Breadcrumbs keep one point per spacing and reverse to the start; follow points at the waypoint."""
    b = Breadcrumbs(0.5)
    for i in range(11):
        b.add(0.1 * i, 0.0)
    assert b.way_back()[-1] == (0.0, 0.0) and b.length_m == pytest.approx(1.0)
    v = follow_velocity(Pose(0.0, 0.0, 1.0), (2.0, 0.0), 1.5, 1.0, 2.0, 1.0, 1.0)
    assert (
        v.vx_m_s == pytest.approx(1.0) and v.vy_m_s == pytest.approx(0.0) and v.vz_m_s == pytest.approx(0.5)
    )


def test_missionlog_torn_line(tmp_path) -> None:
    """A torn last line (killed mid-write) is skipped by read_jsonl; NaN becomes null."""
    ml = MissionLog(tmp_path, 3)
    ml.write({"tick": 1, "x": float("nan"), "a": np.arange(3)})
    ml.close()
    with (tmp_path / "drone3.jsonl").open("a") as fh:
        fh.write('{"tick": 2, "x"')
    recs = read_jsonl(tmp_path / "drone3.jsonl")
    assert recs == [{"tick": 1, "x": None, "a": [0, 1, 2]}]


def test_missionlog_survives_sigkill(tmp_path) -> None:
    """A process SIGKILLed while logging loses at most the tick being written (flushed every tick)."""
    import signal
    import subprocess
    import sys

    code = (
        "import sys, time\n"
        "from companion.missionlog import MissionLog\n"
        "ml = MissionLog(sys.argv[1], 1)\n"
        "for i in range(100000):\n"
        "    ml.write({'tick': i, 'pad': 'x' * 200})\n"
        "    print(i, flush=True)\n"
        "    time.sleep(0.001)\n"
    )
    from tests.conftest import child_env

    proc = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True, env=child_env()
    )
    assert proc.stdout is not None
    last = -1
    while last < 50:
        last = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    recs = read_jsonl(tmp_path / "drone1.jsonl")
    assert recs[-1]["tick"] >= last and [r["tick"] for r in recs] == list(range(len(recs)))


@pytest.mark.slow
def test_link_lost_then_back_resumes(tmp_path) -> None:
    """The autopilot link drops mid-mission (TCP peer gone): the app stops stepping, waits, and when
    the autopilot is back in GUIDED it resumes and finishes the mission."""
    port = free_port()
    ap = FakeAutopilot(Flavor.ARDUPILOT, port)
    cfg = FAST.model_copy(update={"link_lost_s": 0.5})
    link = AutopilotLink(f"tcp:127.0.0.1:{port}", cfg, 20.0, source_system=1)
    link.connect()
    agent = ScriptedAgent(stop_at=40)
    app = _app(link, None, tmp_path, agent, reconnect_timeout_s=15.0)
    state: dict = {"ap": ap}

    def outage() -> None:
        while len(agent.ticks) < 10:
            time.sleep(0.01)
        pos = list(state["ap"].pos)
        state["ap"].close()
        time.sleep(1.5)
        state["ticks_during"] = len(agent.ticks)
        new = FakeAutopilot(Flavor.ARDUPILOT, port)
        new.mode, new.armed, new.pos = "GUIDED", True, pos
        state["ap"] = new

    t = threading.Thread(target=outage, daemon=True)
    t.start()
    try:
        out = app.run()
        t.join(timeout=5)
        assert out.goal_found and out.steps == 41
        assert state["ticks_during"] <= 22  # stepping stopped once the loss was noticed (0.5 s = 10 ticks)
        assert link.state().reconnects >= 1
    finally:
        link.close()
        state["ap"].close()


class ReturningAgent(ScriptedAgent):
    """ScriptedAgent with the Agent's ``return_to``: flies straight home and STOPs there."""

    def __init__(self, bus: GcsTap) -> None:
        super().__init__(stop_at=None, bus=bus)
        self.home: tuple[float, float] | None = None

    def return_to(self, xy_m: tuple[float, float]) -> bool:
        self.home = xy_m
        return True

    def step(self, obs: Obs) -> Cmd:
        if self.home is None:
            return super().step(obs)
        self.ticks.append(obs.tick)
        if math.dist((obs.pose.x_m, obs.pose.y_m), self.home) < 0.15:
            return Cmd(VelocityCommand(stop=True), stop=True, phase="home", goal_xy=self.home)
        return Cmd(follow_velocity(obs.pose, self.home, obs.pose.z_m, 0.5, 1.0, 1.0, 1.0), phase="return")


@pytest.mark.slow
def test_abort_uses_agent_return_to(setup) -> None:
    """With an agent that plans the way home (return_to), abort hands it the start, the agent brings
    the drone back and STOPs, and the app lands there without announcing a goal."""
    ap, link, bus, tap, tmp_path = setup
    agent = ReturningAgent(tap)
    app = _app(link, tap, tmp_path, agent)

    def abort_later() -> None:
        while len(agent.ticks) < 40:
            time.sleep(0.01)
        with bus.lock:
            bus.inbox.append(GcsCommand(command="abort"))

    threading.Thread(target=abort_later, daemon=True).start()
    out = app.run()
    assert out.reason == "aborted" and out.landed and not out.goal_found
    assert agent.home is not None and math.dist(agent.home, (0.0, 0.0)) < 0.2
    st = link.state()
    assert st.pose is not None and math.dist((st.pose.x_m, st.pose.y_m), agent.home) < 0.4
    assert not any(isinstance(m, GoalFound) for m in bus.sent)


class OverTheObjectAgent(ReturningAgent):
    """STOPs at tick 8 (the goal found) over what its map says is an obstacle; its landing spot is
    0.6 m north of there; ``return_to`` then flies it there and STOPs."""

    def __init__(self, bus: GcsTap) -> None:
        super().__init__(bus)
        self.asked: tuple[float, float] | None = None

    def landing_spot(self, xy_m: tuple[float, float]) -> tuple[float, float] | None:
        self.asked = xy_m
        return (xy_m[0], xy_m[1] + 0.6)

    def step(self, obs: Obs) -> Cmd:
        if self.home is None and obs.tick >= 8:
            self.ticks.append(obs.tick)
            return Cmd(
                VelocityCommand(stop=True), stop=True, phase="stop", goal_xy=(obs.pose.x_m, obs.pose.y_m)
            )
        return super().step(obs)


def test_goal_found_over_an_obstacle_lands_beside_it(setup) -> None:
    """The goal is found where the map shows an obstacle under the drone (a late-braking autopilot
    ended over the object): the app announces the goal, flies to the agent's landing spot, then lands
    there, not where it STOPped."""
    ap, link, bus, tap, tmp_path = setup
    agent = OverTheObjectAgent(tap)
    out = _app(link, tap, tmp_path, agent).run()
    assert out.goal_found and out.reason == "goal_found" and out.landed
    assert agent.asked is not None and agent.home == (agent.asked[0], agent.asked[1] + 0.6)
    st = link.state()
    assert st.pose is not None and math.dist((st.pose.x_m, st.pose.y_m), agent.home) < 0.4
    assert math.dist((st.pose.x_m, st.pose.y_m), agent.asked) > 0.3
    assert sum(isinstance(m, GoalFound) for m in bus.sent) == 1


class BrokenAgent(ScriptedAgent):
    """Raises on its 5th tick."""

    def step(self, obs: Obs) -> Cmd:
        if obs.tick == 4:
            raise RuntimeError("boom")
        return super().step(obs)


def test_agent_crash_lands_and_reports(setup) -> None:
    """An exception inside the agent ends the mission with reason 'error' and the vehicle landed."""
    ap, link, bus, tap, tmp_path = setup
    out = _app(link, tap, tmp_path, BrokenAgent(stop_at=None, bus=tap)).run()
    assert out.reason == "error" and "boom" in out.error and out.landed
    assert json.loads((tmp_path / "drone1_summary.json").read_text())["reason"] == "error"


class WallCamera(Camera):
    """Full-size frames of a wall 2 m ahead (every depth pixel 2 m: the z-depth of a facing wall)."""

    def latest(self, timeout_s: float) -> CameraFrame | None:
        time.sleep(min(timeout_s, 0.005))
        self.n += 1
        c = CompanionConfig().camera
        depth = np.full((c.height_px, c.width_px), 2.0, np.float32)
        return CameraFrame(np.zeros((c.height_px, c.width_px, 3), np.uint8), depth, self.n, 0.0)


@pytest.mark.parametrize("flavor", [Flavor.ARDUPILOT, Flavor.PX4], ids=["ardupilot", "px4"])
def test_app_sends_obstacle_distance_from_its_frames(tmp_path, flavor: Flavor) -> None:
    """The app turns each frame into 72 sectors and the link streams them: the wall 2 m ahead
    arrives as OBSTACLE_DISTANCE sector 0 ~ 200 cm (less the ageing), unseen sectors unknown."""
    if flavor is Flavor.ARDUPILOT:
        port = free_port()
        ap = FakeAutopilot(flavor, port, mavlink2=True)
        link = AutopilotLink(f"tcp:127.0.0.1:{port}", FAST, 20.0, source_system=1)
    else:
        port = free_port(socket.SOCK_DGRAM)
        link = AutopilotLink(f"udpin:127.0.0.1:{port}", FAST, 20.0, source_system=1)
        ap = FakeAutopilot(flavor, port, mavlink2=True)
    try:
        link.connect()
        tap = GcsTap(Bus())
        cfg = CompanionConfig()
        settings = AppSettings(drone_id=1, goal="chair", max_ticks=40, speedup=1.0)
        app = CompanionApp(
            cfg, settings, link, WallCamera(), ScriptedAgent(stop_at=None, bus=tap), Obs,
            MissionLog(tmp_path, 1), bus=tap,
        )  # fmt: skip
        out = app.run()
        assert out.reason == "budget" and app.obstacle_errors == 0
        assert len(ap.obstacles) >= 5
        d = ap.obstacles[-1][1].distances
        assert 150 <= d[0] <= 200 and d[36] == 65535
    finally:
        link.close()
        ap.close()


def test_bad_frame_for_obstacles_is_counted_not_fatal(setup) -> None:
    """A depth image of the wrong size cannot give sectors: counted, the flight goes on."""
    ap, link, bus, tap, tmp_path = setup
    app = _app(link, tap, tmp_path, ScriptedAgent(stop_at=None, bus=tap), max_ticks=6)
    out = app.run()
    assert out.reason == "budget" and app.obstacle_errors == 6
