"""Ground-station feed: bytes per second to a browser and the update rate it sees, during a mission.

``gcs_update_hz`` / ``gcs_bytes_per_s`` (``_heat``: with the value-map overlay on) are measured on
real traffic while a mission runs: a real ``goalswarm gcs`` process (its own uvicorn, ZMQ swarm bus
and pump) listens to two drones, and this process flies them: two :class:`companion.agent.Agent`
in the built-in house (lockstep World, SITL ground-truth detector, prompt "chair"), each on its own
real :class:`companion.link.swarm.SwarmBus` (ZMQ PUB/SUB on loopback, as ``goalswarm companion``
uses), paced to the wall clock at ``timing.dt_s`` per tick. Two WebSocket clients (one with the heat
overlay asked for, as the page's toggle does) read ``/ws`` as a browser would; the figures are
their ``state`` frames and bytes (payload + frame header) per wall-clock second over the mission,
after the first second (hello and the first tile set). ``gcs_bytes_per_s_max_1s`` is the busiest
second; ``gcs_live_mission_speed`` the mission seconds flown per wall second (1.0: real time; less
when this machine cannot render and plan two drones in real time, and then the map traffic is that
much thinner than a real mission's); ``gcs_live_drones_seen`` the drones the last state listed.

``gcs_replay_*`` replays the same kind of mission on the in-memory bus with the ground station's
:class:`gcs.runtime.GcsRuntime` as bus node 0, polled, rendered and asked for a browser's frames at
``update_hz`` in *mission* time (so per second of flight, whatever this machine's speed):
``gcs_replay_bytes_per_s`` (``_heat``), ``gcs_replay_bytes_per_s_max_1s``; ``gcs_join_bytes`` is
what a browser that connects at the end of that mission gets first (hello + every non-empty tile).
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
    from sitl.detector.backend import SitlDetectorBackend
    from sitl.detector.textmatch import TextMatcher
    from sitl.scene.generate import default_house
    from sitl.world.lockstep import World, start_poses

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
        "gcs_replay_mission_s": mission_s,
        "gcs_replay_frames_per_mission_s": n_frames / mission_s,
    }


def _free_base(n: int) -> int:
    """A port B with B + 1 .. B + n free on loopback (drone i's swarm PUB is B + i)."""
    import socket

    for base in range(int(np.random.default_rng().integers(20000, 40000)), 60000, 7):
        try:
            socks = []
            for i in range(1, n + 1):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", base + i))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError("no free run of ports")


class _Browser:
    """A WebSocket client of the page's feed on a thread: (wall time, bytes, is state) per message."""

    def __init__(self, url: str, heat: bool) -> None:
        self.url = url
        self.heat = heat
        self.got: list[tuple[float, int, bool]] = []
        self.last_state: dict | None = None
        self.error: BaseException | None = None
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        if not self._ready.wait(30) or self.error is not None:
            raise RuntimeError(f"cannot open {url}: {self.error}")

    def _run(self) -> None:
        from websockets.sync.client import connect

        try:
            ws = None
            for _ in range(100):  # the page may still be starting
                try:
                    ws = connect(self.url, open_timeout=20, max_size=None)
                    break
                except OSError:
                    time.sleep(0.1)
            if ws is None:
                raise RuntimeError("connection refused")
        except BaseException as err:
            self.error = err
            self._ready.set()
            return
        with ws:
            if self.heat:
                ws.send(json.dumps({"heat": True}))
            self._ready.set()
            while not self._stop.is_set():
                try:
                    m = ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                except Exception:  # the server went away
                    return
                state = isinstance(m, str) and m.startswith('{"type":"state"')
                if state:
                    self.last_state = json.loads(m)
                self.got.append((time.monotonic(), len(m) + _ws_overhead(len(m)), state))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)

    def rates(self, t0: float, t1: float) -> tuple[float, float, float]:
        """(state frames / s, bytes / s, busiest 1 s bytes) between wall times t0 and t1."""
        inside = [(t, b, st) for t, b, st in self.got if t0 <= t <= t1]
        span = max(t1 - t0, 1e-9)
        states = sum(1 for _, _, st in inside if st)
        total = sum(b for _, b, _ in inside)
        busiest = 0
        for t, _, _ in inside:
            busiest = max(busiest, sum(b for u, b, _ in inside if t <= u < t + 1.0))
        return states / span, total / span, float(busiest)


def _live(ticks: int) -> dict[str, float]:
    """A two-drone mission on real swarm buses, paced to the wall clock, watched through a real
    ``goalswarm gcs`` by two WebSocket clients."""
    import subprocess
    import sys
    from pathlib import Path

    from companion.agent import Agent, Observation
    from companion.config import CompanionConfig
    from companion.core.grid import GridGeometry
    from companion.link.messages import geometry_checksum
    from companion.link.swarm import SwarmBus
    from sitl.config import SitlConfig
    from sitl.detector.backend import SitlDetectorBackend
    from sitl.detector.textmatch import TextMatcher
    from sitl.scene.generate import default_house
    from sitl.world.lockstep import World, start_poses
    from tests.conftest import child_env, free_port

    root = Path(__file__).resolve().parents[1]
    cfg, scfg = CompanionConfig(), SitlConfig()
    scene = default_house()
    ox, oy = scene.center_xy()
    geom = GridGeometry(cfg.map.width_cells, cfg.map.cell_m, float(ox), float(oy))
    base, cmd_port, web_port = _free_base(2), free_port(), free_port()
    argv = [sys.executable, "-m", "companion.cli", "gcs", "--bind", f"127.0.0.1:{web_port}", "--drones", "2",
            "--base-port", str(base), "--command-endpoint", f"tcp://127.0.0.1:{cmd_port}",
            "--scene", "default"]  # fmt: skip
    gcs = subprocess.Popen(argv, cwd=root, env=child_env(), stdout=subprocess.PIPE, text=True)
    buses: list[SwarmBus] = []
    browsers: list[_Browser] = []
    try:
        assert gcs.stdout is not None
        line = gcs.stdout.readline()
        if "http://" not in line:
            raise RuntimeError(f"goalswarm gcs did not start: {line!r}")
        ep = {i: f"tcp://127.0.0.1:{base + i}" for i in (1, 2)}
        crc = geometry_checksum(geom, cfg.map.n_channels)
        for i in (1, 2):
            buses.append(
                SwarmBus(
                    i,
                    ep[i],
                    {j: e for j, e in ep.items() if j != i},
                    cfg=cfg.swarm,
                    geom_crc=crc,
                    clock=time.monotonic,
                    gcs_endpoint=f"tcp://127.0.0.1:{cmd_port}",
                    map_shape=(cfg.map.n_channels, cfg.map.width_cells),
                )  # fmt: skip
            )
        url = f"ws://127.0.0.1:{web_port}/ws"
        browsers.extend(_Browser(url, heat) for heat in (False, True))
        world = World(scene, scfg, start_poses(scene, 2), np.random.default_rng(0))
        backend = SitlDetectorBackend(scene, scfg.detector, np.random.default_rng(1), TextMatcher())
        frames: dict[int, object] = {}

        class Det:
            def __init__(self, i: int) -> None:
                self.i = i

            def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list:
                f = frames[self.i]
                return backend.detect(prompt, f.instance_id, f.depth_m)  # type: ignore[attr-defined]

        agents = [
            Agent(i, cfg, Det(i), buses[i - 1], np.random.default_rng(10 + i), 2, (ox, oy)) for i in (1, 2)
        ]
        for a in agents:
            a.set_goal("chair")
        dt = cfg.timing.dt_s
        t_start = time.monotonic()
        for t in range(ticks):
            for a in agents:  # a drone that STOPped keeps its loop (and heartbeats), hovering
                f = world.render(a.id)
                frames[a.id] = f
                cmd = a.step(Observation(f.rgb, f.depth_m, world.pose(a.id), t, world.time_s))
                v = cmd.velocity
                if cmd.stop or v.stop:
                    world.vehicle(a.id).command(0.0, 0.0, 0.0, 0.0)
                else:
                    world.vehicle(a.id).command(v.vx_m_s, v.vy_m_s, v.vz_m_s, v.yaw_rate_rad_s)
                    world.vehicle(a.id).set_gimbal_pitch(v.cam_pitch_rad)
            world.step(dt)
            time.sleep(max(0.0, t_start + (t + 1) * dt - time.monotonic()))  # real time, if we can
        t_end = time.monotonic()
        time.sleep(0.5)  # the frames of the last tick
        plain, heat = browsers
        hz, bps, busiest = plain.rates(t_start + 1.0, t_end)
        _, bps_heat, _ = heat.rates(t_start + 1.0, t_end)
        drones = (plain.last_state or {}).get("drones", [])
        seen = sum(1 for d in drones if d.get("link_ok") and d.get("map_messages", 0) > 0)
        return {
            "gcs_update_hz": hz,
            "gcs_bytes_per_s": bps,
            "gcs_bytes_per_s_heat": bps_heat,
            "gcs_bytes_per_s_max_1s": busiest,
            "gcs_live_mission_s": float(world.time_s),
            "gcs_live_mission_speed": float(world.time_s) / (t_end - t_start),
            "gcs_live_drones_seen": float(seen),
        }
    finally:
        for b in browsers:
            b.close()
        for bus in buses:
            bus.close()
        gcs.terminate()
        try:
            gcs.wait(10)
        except subprocess.TimeoutExpired:
            gcs.kill()
            gcs.wait(10)


def run(quick: bool) -> dict[str, float]:
    """Live mission through a real ground station (``quick``: 80 ticks = 20 s of flight, else 240
    = 60 s), and the mission-time replay (80 or 400 ticks)."""
    _, replay = _mission(80 if quick else 400)
    out = {
        k.replace("gcs_", "gcs_replay_", 1) if k.startswith("gcs_bytes") else k: v for k, v in replay.items()
    }
    out.update(_live(80 if quick else 240))
    return out


if __name__ == "__main__":
    import sys

    quick = "--quick" in sys.argv
    print(json.dumps(run(quick), indent=2))
