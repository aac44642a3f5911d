"""Ground-station feed: bytes per second to one browser and the achieved update rate.

``gcs_bytes_per_s`` (and ``gcs_bytes_per_s_heat`` with the value-map overlay on) replays a real
2-drone mission: two :class:`companion.agent.Agent` in the built-in house (lockstep World, SITL
ground-truth detector, prompt "chair", map deltas every ``timing.sync_every_ticks`` = 25 ticks)
on the in-memory bus, with the ground station's :class:`gcs.runtime.GcsRuntime` as bus node 0.
The runtime is polled, rendered and asked for a browser's frames at ``update_hz`` in *mission*
time, so the rate is per second of flight and does not depend on how fast this machine renders.
Bytes are the WebSocket payloads plus frame headers (server frames are unmasked: 2, 4 or 10 bytes).

``gcs_update_hz`` is measured live: the runtime (holding the mission's final state) is served by
uvicorn in a thread and a WebSocket client counts ``state`` frames per wall-clock second;
``gcs_live_bytes_per_s`` is what that idle feed costs. ``gcs_bytes_per_s_max_1s`` is the busiest
second of the replay; ``gcs_join_bytes`` what a browser that connects at the end of the mission
gets first (hello + every non-empty tile), once.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

THREADS_USED = {"bench_gcs": 2}


def _ws_overhead(n: int) -> int:
    return 2 if n < 126 else 4 if n < 65536 else 10


def _frame_bytes(frames: list[bytes | str]) -> int:
    total = 0
    for f in frames:
        n = len(f) if isinstance(f, bytes) else len(f.encode())
        total += n + _ws_overhead(n)
    return total


def _mission(ticks: int) -> tuple[object, dict[str, float]]:
    from companion.agent import Agent, Observation
    from companion.config import CompanionConfig
    from companion.core.grid import GridGeometry
    from companion.link.bus import GCS_ID, InMemoryHub
    from companion.link.messages import geometry_checksum
    from gcs.config import GcsConfig
    from gcs.runtime import GcsRuntime
    from sitl.config import SitlConfig
    from sitl.detector import SitlDetectorBackend
    from sitl.scene.generate import default_house
    from sitl.textmatch import TextMatcher
    from sitl.world import World, start_poses

    cfg, scfg = CompanionConfig(), SitlConfig()
    scene = default_house()
    ox, oy = scene.center_xy()
    geom = GridGeometry(cfg.map.width_cells, cfg.map.cell_m, float(ox), float(oy))
    dt = cfg.timing.dt_s
    hub = InMemoryHub(cfg.swarm, geometry_checksum(geom, cfg.map.n_channels), np.random.default_rng(2), dt)
    world = World(scene, scfg, start_poses(scene, 2), np.random.default_rng(0))
    backend = SitlDetectorBackend(scene, scfg.detector, np.random.default_rng(1), TextMatcher())
    frames: dict[int, object] = {}

    class Det:
        def __init__(self, i: int) -> None:
            self.i = i

        def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list:
            f = frames[self.i]
            return backend.detect(prompt, f.instance_id, f.depth_m)  # type: ignore[attr-defined]

    gcs_cfg = GcsConfig()
    clock = {"t": 0.0}
    rt = GcsRuntime(gcs_cfg, cfg, geom, hub.endpoint(GCS_ID), lambda: clock["t"])
    agents = [
        Agent(i, cfg, Det(i), hub.endpoint(i), np.random.default_rng(10 + i), 2, (ox, oy)) for i in (1, 2)
    ]
    for a in agents:
        a.set_goal("chair")
    plain, heat = rt.new_client(), rt.new_client()
    rt.set_heat(heat, True)
    sent = {"plain": 0, "heat": 0}
    n_frames = 0
    per_frame: list[int] = []
    period = 1.0 / gcs_cfg.update_hz
    next_frame = 0.0
    stopped: set[int] = set()
    for t in range(ticks):
        for a in agents:
            if a.id in stopped:
                continue
            f = world.render(a.id)
            frames[a.id] = f
            cmd = a.step(Observation(f.rgb, f.depth_m, world.pose(a.id), t, world.time_s))
            v = cmd.velocity
            world.vehicle(a.id).command(v.vx_m_s, v.vy_m_s, v.vz_m_s, v.yaw_rate_rad_s)
            world.vehicle(a.id).set_gimbal_pitch(v.cam_pitch_rad)
            if cmd.stop:
                stopped.add(a.id)
        world.step(dt)
        hub.step()
        while next_frame <= world.time_s:
            clock["t"] = next_frame
            rt.poll()
            rt.render()
            nb = _frame_bytes(rt.frames_for(plain))
            per_frame.append(nb)
            sent["plain"] += nb
            sent["heat"] += _frame_bytes(rt.frames_for(heat))
            n_frames += 1
            next_frame += period
    mission_s = world.time_s
    win = max(1, round(gcs_cfg.update_hz))  # frames in one second
    sums = np.convolve(np.asarray(per_frame[1:], float), np.ones(win), "valid")  # after the hello
    join = _frame_bytes(rt.frames_for(rt.new_client()))
    return rt, {
        "gcs_bytes_per_s_max_1s": float(sums.max()) if sums.size else 0.0,
        "gcs_join_bytes": float(join),
        "gcs_bytes_per_s": sent["plain"] / mission_s,
        "gcs_bytes_per_s_heat": sent["heat"] / mission_s,
        "gcs_mission_s": mission_s,
        "gcs_frames_per_mission_s": n_frames / mission_s,
    }


def _live_rate(rt: object, seconds: float) -> dict[str, float]:
    import uvicorn
    from websockets.sync.client import connect

    from gcs.server import create_app
    from tests.conftest import free_port

    class Quiet:
        def send(self, msg: object) -> None:
            pass

        def receive(self) -> list:
            return []

    rt.bus = Quiet()  # type: ignore[attr-defined]
    rt.clock = time.monotonic  # type: ignore[attr-defined]
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(rt), host="127.0.0.1", port=port, log_level="warning"))  # type: ignore[arg-type]
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    t_end = time.monotonic() + 20
    while not server.started and time.monotonic() < t_end:
        time.sleep(0.05)
    states, nbytes = 0, 0
    try:
        with connect(f"ws://127.0.0.1:{port}/ws", open_timeout=10, max_size=None) as ws:
            ws.recv(timeout=10)  # hello + the first (full) tile set are not the steady state
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.0:
                ws.recv(timeout=10)
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                m = ws.recv(timeout=10)
                nbytes += len(m) + _ws_overhead(len(m))
                if isinstance(m, str) and json.loads(m).get("type") == "state":
                    states += 1
            dt = time.monotonic() - t0
    finally:
        server.should_exit = True
        th.join(10)
    return {"gcs_update_hz": states / dt, "gcs_live_bytes_per_s": nbytes / dt}


def run(quick: bool) -> dict[str, float]:
    """Mission replay (``quick``: 80 ticks = 20 s of flight, else 400 = 100 s) and a live rate."""
    rt, out = _mission(80 if quick else 400)
    out.update(_live_rate(rt, 3.0 if quick else 10.0))
    return out


if __name__ == "__main__":
    import sys

    quick = "--quick" in sys.argv
    print(json.dumps(run(quick), indent=2))
