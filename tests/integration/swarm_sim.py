"""A swarm mission for the ground station's tests: real Agents, a lockstep World, real ZMQ buses.

Runnable as a process::

    python tests/integration/swarm_sim.py --drones 2 --base-port P --gcs-endpoint tcp://127.0.0.1:Q \
        --prompt chair --speedup 4

Each drone is a :class:`companion.agent.Agent` with its own :class:`companion.link.swarm.SwarmBus`
(PUB ``tcp://127.0.0.1:(P + i)``, subscribed to its peers and to the ground-command PUB), so it
publishes heartbeats, claims, label tables and map deltas exactly as a companion does. The World
steps all vehicles together, in real time divided by ``--speedup`` (or as fast as the CPU allows).

Ground commands: ``set_prompt`` -> ``agent.set_goal`` (prints ``prompt <i> <text>``); ``start``
starts drones waiting on the ground; ``abort`` -> ``agent.return_to(start)`` (prints ``abort <i>``),
and when the agent says STOP (home) the vehicle descends until landed (prints ``landed <i>``).
While a drone is not stepped (waiting, hovering at a found goal, landed) the sim sends its
heartbeats itself, with mode ``idle`` / ``found`` / ``landed``. During the return the heartbeat mode
reads ``return``, during the descent ``land``.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from companion.agent import Agent, Observation  # noqa: E402
from companion.config import CompanionConfig, load_config  # noqa: E402
from companion.core.grid import GridGeometry  # noqa: E402
from companion.link.bus import PeerInfo  # noqa: E402
from companion.link.codec import Claim, GcsCommand, Heartbeat, Message  # noqa: E402
from companion.link.messages import geometry_checksum  # noqa: E402
from companion.link.swarm import SwarmBus  # noqa: E402
from sitl.config import SitlConfig  # noqa: E402
from sitl.scene.generate import default_house, generate_house  # noqa: E402
from sitl.world.lockstep import World, start_poses  # noqa: E402

log = logging.getLogger("swarm_sim")


class TapBus:
    """A drone's bus as the Agent sees it, letting the sim read ground commands and relabel heartbeats."""

    def __init__(self, bus: SwarmBus) -> None:
        self.bus = bus
        self.commands: list[GcsCommand] = []
        self.mode_override: str | None = None

    def send(self, msg: Message) -> None:
        if isinstance(msg, Heartbeat) and self.mode_override is not None:
            msg = Heartbeat(
                x_m=msg.x_m,
                y_m=msg.y_m,
                z_m=msg.z_m,
                yaw_rad=msg.yaw_rad,
                phase=msg.phase,
                mode=self.mode_override,
                battery_frac=msg.battery_frac,
            )
        self.bus.send(msg)

    def receive(self) -> list[Message]:
        msgs = self.bus.receive()
        self.commands.extend(m for m in msgs if isinstance(m, GcsCommand) and m.sender == 0)
        return msgs

    def heartbeat_due(self) -> bool:
        return self.bus.heartbeat_due()

    def peers(self) -> dict[int, PeerInfo]:
        return self.bus.peers()

    def active_claims(self) -> dict[int, Claim]:
        return self.bus.active_claims()

    def full_map_requested(self) -> bool:
        return self.bus.full_map_requested()


class FrameDetector:
    """The Agent's Detector over the SITL ground-truth backend, for the frame just rendered."""

    def __init__(self, backend: object, frames: dict[int, object], drone_id: int) -> None:
        self.backend, self.frames, self.i = backend, frames, drone_id

    def detect(self, prompt: str, frame_id: int, rgb: np.ndarray) -> list | None:
        f = self.frames[self.i]
        return self.backend.detect(prompt, f.instance_id, f.depth_m)  # type: ignore[attr-defined]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drones", type=int, default=2)
    ap.add_argument(
        "--base-port", type=int, required=True, help="drone i's swarm PUB on tcp://127.0.0.1:(P + i)"
    )
    ap.add_argument("--gcs-endpoint", required=True, help="ground-command PUB to subscribe to")
    ap.add_argument("--prompt", default="", help="start searching for this at once (else wait for the GCS)")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--scene", default="default", help="'default' or a seed")
    ap.add_argument("--detector", choices=("sitl", "none"), default="sitl")
    ap.add_argument("--sync-every", type=int, default=0, help="override timing.sync_every_ticks (0 = config)")
    ap.add_argument("--config", help="companion YAML")
    ap.add_argument("--land-speed", type=float, default=0.5, help="descent rate after an abort, m/s")
    ap.add_argument("--max-s", type=float, default=600.0, help="stop after this many wall seconds")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    cfg = load_config(args.config, CompanionConfig)
    if args.sync_every > 0:
        cfg.timing.sync_every_ticks = args.sync_every
    scfg = SitlConfig()
    scene = default_house() if args.scene == "default" else generate_house(int(args.scene))
    origin = cfg.map.origin_enu_m or scene.center_xy()
    geom = GridGeometry(cfg.map.width_cells, cfg.map.cell_m, float(origin[0]), float(origin[1]))
    crc = geometry_checksum(geom, cfg.map.n_channels)
    n = args.drones
    starts = start_poses(scene, n)
    world = World(scene, scfg, starts, np.random.default_rng(args.seed))
    frames: dict[int, object] = {}
    backend = None
    if args.detector == "sitl":
        from sitl.detector.backend import SitlDetectorBackend
        from sitl.detector.textmatch import TextMatcher

        backend = SitlDetectorBackend(
            scene, scfg.detector, np.random.default_rng(args.seed + 1), TextMatcher()
        )
    ids = list(range(1, n + 1))
    taps: dict[int, TapBus] = {}
    agents: dict[int, Agent] = {}
    for i in ids:
        bus = SwarmBus(
            i,
            f"tcp://127.0.0.1:{args.base_port + i}",
            {j: f"tcp://127.0.0.1:{args.base_port + j}" for j in ids if j != i},
            cfg=cfg.swarm,
            geom_crc=crc,
            clock=time.monotonic,
            gcs_endpoint=args.gcs_endpoint,
            map_shape=(cfg.map.n_channels, cfg.map.width_cells),
        )
        taps[i] = TapBus(bus)
        det = FrameDetector(backend, frames, i) if backend is not None else None
        agents[i] = Agent(
            i, cfg, det, taps[i], np.random.default_rng(args.seed + 10 + i), n, (origin[0], origin[1])
        )
    state = {i: "idle" for i in ids}
    if args.prompt:
        for i in ids:
            agents[i].set_goal(args.prompt)
            state[i] = "search"
            print(f"prompt {i} {args.prompt}", flush=True)
    print(f"ready drones={n} origin={origin[0]:.3f},{origin[1]:.3f}", flush=True)

    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.__setitem__("now", True))
    dt = cfg.timing.dt_s
    period = dt / max(args.speedup, 1e-6)
    t_end = time.monotonic() + args.max_s
    last_hb = dict.fromkeys(ids, 0.0)
    tick = 0
    try:
        while not stop["now"] and time.monotonic() < t_end:
            t0 = time.monotonic()
            for i in ids:
                tap, agent, veh = taps[i], agents[i], world.vehicle(i)
                stepping = state[i] in ("search", "return")
                if not stepping:
                    tap.receive()  # the agent is not draining it: read commands ourselves
                for cmd in tap.commands:
                    _on_command(i, cmd, agent, state, starts, tap)
                tap.commands.clear()
                if state[i] in ("search", "return"):
                    f = world.render(i)
                    frames[i] = f
                    out = agent.step(Observation(f.rgb, f.depth_m, world.pose(i), tick, world.time_s))
                    v = out.velocity
                    veh.command(v.vx_m_s, v.vy_m_s, v.vz_m_s, v.yaw_rate_rad_s)
                    veh.set_gimbal_pitch(v.cam_pitch_rad)
                    if out.stop:
                        veh.command(0.0, 0.0, 0.0, 0.0)
                        p = world.pose(i)
                        if state[i] == "return":
                            state[i] = "land"
                            tap.mode_override = "land"
                            print(f"home {i} {p.x_m:.2f} {p.y_m:.2f} ({out.mode})", flush=True)
                        else:
                            state[i] = "found"
                            print(f"stop {i} {p.x_m:.2f} {p.y_m:.2f}", flush=True)
                elif state[i] == "land":
                    veh.command(0.0, 0.0, -args.land_speed, 0.0)
                    if veh.state.landed:
                        state[i] = "landed"
                        print(f"landed {i}", flush=True)
                else:
                    veh.command(0.0, 0.0, 0.0, 0.0)
                if (
                    state[i] not in ("search", "return")
                    and time.monotonic() - last_hb[i] >= 1.0 / cfg.swarm.heartbeat_hz
                ):
                    p = world.pose(i)
                    mode = {"idle": "idle", "found": "found", "land": "land", "landed": "landed"}[state[i]]
                    tap.bus.send(
                        Heartbeat(
                            x_m=p.x_m,
                            y_m=p.y_m,
                            z_m=p.z_m,
                            yaw_rad=p.yaw_rad,
                            phase=agent.altitude.phase.value,
                            mode=mode,
                        )
                    )
                    last_hb[i] = time.monotonic()
            world.step(dt)
            tick += 1
            if tick % 40 == 0:
                poses = " ".join(
                    f"{i}:{world.pose(i).x_m:.2f},{world.pose(i).y_m:.2f},{world.pose(i).z_m:.2f},{state[i]}"
                    for i in ids
                )
                print(f"tick {tick} {poses}", flush=True)
            time.sleep(max(0.0, period - (time.monotonic() - t0)))
    finally:
        for tap in taps.values():
            tap.bus.close()
    print("exit", flush=True)
    return 0


def _on_command(
    i: int, cmd: GcsCommand, agent: Agent, state: dict[int, str], starts: list, tap: TapBus
) -> None:
    if cmd.command == "set_prompt" and cmd.prompt.strip():
        agent.set_goal(cmd.prompt)
        print(f"prompt {i} {cmd.prompt}", flush=True)
        if state[i] == "found":
            state[i] = "search"
    elif cmd.command == "start":
        print(f"start {i}", flush=True)
        if state[i] == "idle" and agent.prompt is not None:
            state[i] = "search"
    elif cmd.command == "abort":
        print(f"abort {i}", flush=True)
        if state[i] in ("search", "found", "idle"):
            home = starts[i - 1]
            if state[i] == "idle":
                state[i] = "landed"
                tap.mode_override = "landed"
                print(f"landed {i}", flush=True)
                return
            agent.return_to((home.x_m, home.y_m))
            state[i] = "return"
            tap.mode_override = "return"


if __name__ == "__main__":
    sys.exit(main())
