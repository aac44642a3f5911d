"""The ground station's fused swarm state and its runtime (gcs/state.py, gcs/runtime.py), over the in-memory bus."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from companion.config import CompanionConfig, MapConfig
from companion.core.grid import GridGeometry
from companion.core.semantic_map import SemanticMap
from companion.link.bus import GCS_ID, InMemoryHub
from companion.link.codec import (
    Claim,
    GcsCommand,
    GoalFound,
    Heartbeat,
    LabelTable,
    MapDelta,
    MapDeltaEncoder,
    geometry_checksum,
)
from gcs.config import GcsConfig
from gcs.runtime import CommandError, GcsRuntime
from gcs.tiles import unpack_tiles


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _setup(**gcs_kw: object) -> tuple[GcsRuntime, InMemoryHub, Clock, CompanionConfig]:
    ccfg = CompanionConfig(map=MapConfig(size_m=4.0, n_semantic=4))
    geom = GridGeometry(ccfg.map.width_cells, ccfg.map.cell_m, 0.0, 0.0)
    hub = InMemoryHub(
        ccfg.swarm, geometry_checksum(geom, ccfg.map.n_channels), np.random.default_rng(0), 0.25
    )
    for i in (1, 2):
        hub.endpoint(i)
    clock = Clock()
    cfg = GcsConfig(**gcs_kw)  # type: ignore[arg-type]
    rt = GcsRuntime(cfg, ccfg, geom, hub.endpoint(GCS_ID), clock)
    return rt, hub, clock, ccfg


def _deliver(hub: InMemoryHub, rt: GcsRuntime, clock: Clock) -> None:
    hub.step()
    clock.t += 0.25
    rt.poll()


def _drone_map(ccfg: CompanionConfig, geom: GridGeometry, rng: np.random.Generator) -> SemanticMap:
    m = SemanticMap(ccfg.map, geom)
    m.set_goal("chair")
    for ch in (0, 1, 2):
        cells = rng.integers(0, geom.width_cells, (60, 2))
        m.integrate_cells(ch, cells, int(rng.integers(1, 256)))
    return m


def test_map_is_max_of_drone_deltas_with_goal_slot_remapped() -> None:
    """The fused map equals the element-wise max of both drones' maps; their goal slot lands in ours."""
    rt, hub, clock, ccfg = _setup()
    geom = rt.geometry
    rng = np.random.default_rng(1)
    maps = {}
    w = geom.width_cells
    for i in (1, 2):
        m = _drone_map(ccfg, geom, rng)
        m.slot_for("sofa")  # drone-local slot table differs from ours
        m.integrate_cells(2 + m.labels["sofa"], [[i, i]], 200)
        maps[i] = m
        enc = MapDeltaEncoder(ccfg.map.n_channels, w, ccfg.value_map.mu0, ccfg.value_map.var0)
        ep = hub.endpoint(i)
        ep.send(LabelTable(labels=m.labels))
        ep.send(enc.encode_delta(m.data, np.full((w, w), 0.5, np.float32), np.full((w, w), 0.5, np.float32)))
    _deliver(hub, rt, clock)
    fused = rt.state.map
    assert fused.goal_label == "chair"
    want = np.maximum(maps[1].data[:3], maps[2].data[:3])
    assert np.array_equal(fused.data[:3], want)
    sofa = 2 + fused.labels["sofa"]
    assert fused.data[sofa, 1, 1] == 200 and fused.data[sofa, 2, 2] == 200
    assert rt.state.drones[1].map_messages == 1 and rt.state.drones[2].map_messages == 1


def test_heartbeats_claims_goal_and_status() -> None:
    """Poses, trails, claims (expiring), goal-found events and link age appear in the page summary."""
    rt, hub, clock, _ = _setup(trail_step_m=0.5)
    ep = hub.endpoint(1)
    for k in range(4):
        ep.send(
            Heartbeat(
                x_m=0.3 * k, y_m=0.0, z_m=2.0, yaw_rad=0.1, phase="room", mode="explore", battery_frac=0.8
            )
        )
        _deliver(hub, rt, clock)
    ep.send(Claim(frontier_id=3, x_m=1.0, y_m=1.0, score=2.5, valid_for_s=1.0))
    ep.send(GoalFound(x_m=1.5, y_m=-0.5, label="chair", confidence=0.9))
    rt.state.note_command("set_prompt", "chair", clock.t)
    _deliver(hub, rt, clock)
    s = rt.state.summary(clock.t, with_trails=True)
    d1 = next(d for d in s["drones"] if d["id"] == 1)
    assert d1["pose"]["x_m"] == pytest.approx(0.9) and d1["phase"] == "room" and d1["agent_mode"] == "explore"
    assert d1["battery"] == pytest.approx(0.8) and d1["link_ok"] and d1["claim"]["frontier_id"] == 3
    assert len(d1["trail_px"]) == 2  # 0.0 and 0.6 (0.3 and 0.9 are within 0.5 m of the last point)
    assert s["mission"]["state"] == "goal_found"
    assert [e["kind"] for e in rt.state.events] == ["command", "goal_found"]
    assert rt.state.events[1]["from_memory"] is False
    ep.send(GoalFound(x_m=2.0, y_m=1.0, label="sink", confidence=0.5, from_memory=True))
    _deliver(hub, rt, clock)
    assert rt.state.events[-1]["kind"] == "goal_found" and rt.state.events[-1]["from_memory"] is True
    d2 = next(d for d in s["drones"] if d["id"] == 2)
    assert d2["pose"] is None and d2["link_age_s"] is None and not d2["link_ok"]
    later = rt.state.summary(clock.t + 5.0)
    d1 = next(d for d in later["drones"] if d["id"] == 1)
    assert d1["claim"] is None and not d1["link_ok"]
    json.dumps(later, allow_nan=False)


def test_bad_messages_are_counted_not_raised() -> None:
    """A non-finite pose, a map of another width and garbage frames are dropped and counted."""
    rt, hub, clock, ccfg = _setup()
    ep = hub.endpoint(1)
    nan_pose = Heartbeat(x_m=float("nan"), y_m=0.0, z_m=1.0, yaw_rad=0.0)
    rt.state.apply(
        dataclasses.replace(nan_pose, sender=1), clock.t
    )  # the codec refuses NaN; a decoder might not
    w = ccfg.map.width_cells
    enc = MapDeltaEncoder(ccfg.map.n_channels, w + 2, 0.5, 0.5)
    data = np.zeros((ccfg.map.n_channels, w + 2, w + 2), np.uint8)
    data[1, 0, 0] = 255
    ep.send(enc.encode_delta(data, np.full((w + 2, w + 2), 0.5), np.full((w + 2, w + 2), 0.5)))
    hub.endpoint(GCS_ID).inject(b"\x00garbage")
    before = rt.state.map.data.copy()
    _deliver(hub, rt, clock)
    assert rt.state.stats["rejected"] == 2
    assert np.array_equal(rt.state.map.data, before)  # nothing of the misfit map was written
    assert rt.state.drones[1].x_m is None
    assert hub.endpoint(GCS_ID).stats["malformed"] == 1
    assert rt.state.summary(clock.t)["bad_messages"] == 2
    rt.state.apply(dataclasses.replace(MapDelta(width_cells=w, n_channels=3, snapshot=1), sender=-4), clock.t)
    assert rt.state.stats["rejected"] == 3


def test_command_needs_confirmation_and_reaches_drones() -> None:
    """POST-style request sends nothing; confirm sends it once to every drone; tokens are single-use and expire."""
    rt, hub, clock, _ = _setup(confirm_ttl_s=10.0)
    req = rt.request_command("start", "red chair")
    assert "red chair" in req["summary"]
    hub.step()
    assert hub.endpoint(1).receive() == []
    rt.confirm_command(req["token"])
    hub.step()
    for i in (1, 2):
        got = [(m.command, m.prompt) for m in hub.endpoint(i).receive() if isinstance(m, GcsCommand)]
        assert got == [("set_prompt", "red chair"), ("start", "red chair")]
    assert rt.state.mission.state == "searching" and rt.state.mission.prompt == "red chair"
    with pytest.raises(CommandError, match="unknown or expired"):
        rt.confirm_command(req["token"])
    late = rt.request_command("abort")
    clock.t += 11.0
    with pytest.raises(CommandError, match="unknown or expired"):
        rt.confirm_command(late["token"])
    with pytest.raises(CommandError, match="unknown command"):
        rt.request_command("self_destruct")
    with pytest.raises(CommandError, match="non-empty prompt"):
        rt.request_command("set_prompt", "  ")
    rt.confirm_command(rt.request_command("abort")["token"])
    assert rt.state.mission.state == "aborting"


def test_mission_landed_when_every_drone_reports_landed() -> None:
    """After an abort the mission reads 'landed' once both drones' heartbeats say so."""
    rt, hub, clock, _ = _setup()
    for i in (1, 2):
        hub.endpoint(i).send(Heartbeat(x_m=0.0, y_m=0.0, z_m=2.0, yaw_rad=0.0, mode="explore"))
    _deliver(hub, rt, clock)
    rt.confirm_command(rt.request_command("abort")["token"])
    hub.endpoint(1).send(Heartbeat(x_m=0.0, y_m=0.0, z_m=0.1, yaw_rad=0.0, mode="landed"))
    _deliver(hub, rt, clock)
    assert rt.state.mission.state == "aborting"
    hub.endpoint(2).send(Heartbeat(x_m=0.0, y_m=0.0, z_m=0.1, yaw_rad=0.0, mode="landed"))
    _deliver(hub, rt, clock)
    assert rt.state.mission.state == "landed"


def test_mission_landed_when_autopilots_disarm() -> None:
    """With MAVLink telemetry, a drone whose autopilot disarmed after the abort counts as landed."""
    rt, hub, clock, _ = _setup()
    for i in (1, 2):
        hub.endpoint(i).send(Heartbeat(x_m=0.0, y_m=0.0, z_m=2.0, yaw_rad=0.0, mode="explore"))
        rt.state.apply_telemetry(i, clock.t, "GUIDED", True, 0.9)
    _deliver(hub, rt, clock)
    rt.confirm_command(rt.request_command("abort")["token"])
    rt.state.apply_telemetry(1, clock.t, "LAND", False, None)
    assert rt.state.mission.state == "aborting"
    hub.endpoint(2).send(Heartbeat(x_m=0.0, y_m=0.0, z_m=0.1, yaw_rad=0.0, mode="landed"))
    _deliver(hub, rt, clock)
    assert rt.state.mission.state == "landed"
    d1 = rt.state.summary(clock.t)["drones"][0]
    assert d1["mode"] == "LAND" and d1["armed"] is False and d1["battery"] == pytest.approx(0.9)


def test_frames_send_hello_then_only_changed_tiles() -> None:
    """First frames: hello + tiles; with no change only the small state JSON; heat tiles only when asked."""
    rt, hub, clock, ccfg = _setup()
    w = ccfg.map.width_cells
    m = _drone_map(ccfg, rt.geometry, np.random.default_rng(3))
    enc = MapDeltaEncoder(ccfg.map.n_channels, w, 0.5, 0.5)
    mean = np.full((w, w), 0.5, np.float32)
    mean[10:20, 10:20] = 0.9
    var = np.full((w, w), 0.5, np.float32)
    var[10:20, 10:20] = 0.1
    hub.endpoint(1).send(enc.encode_delta(m.data, mean, var))
    _deliver(hub, rt, clock)
    rt.render()
    client = rt.new_client()
    first = rt.frames_for(client)
    assert json.loads(first[0])["type"] == "hello"
    tiles = [f for f in first if isinstance(f, bytes)]
    assert len(tiles) == 1 and len(unpack_tiles(tiles[0])[3]) > 0
    assert json.loads(first[-1])["type"] == "state"
    clock.t += 0.1
    rt.render()
    again = rt.frames_for(client)
    assert len(again) == 1 and isinstance(again[0], str) and len(again[0]) < 2000
    rt.set_heat(client, True)
    clock.t += 2.0
    rt.render()
    heat = [unpack_tiles(f) for f in rt.frames_for(client) if isinstance(f, bytes)]
    assert [h[0] for h in heat] == [1] and heat[0][3]
    pic = rt.snapshot_rgb(heat=True)
    assert pic.shape == (w, w, 3)
    assert not np.array_equal(pic, rt.snapshot_rgb(heat=False))  # the overlay shows the value map
