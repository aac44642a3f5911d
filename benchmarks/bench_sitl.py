"""SITL autopilot benchmark: MAVLink latency over loopback TCP and autopilot + physics step throughput.

- ``sitl_setpoint_rx_ms_p50/p99``: a pymavlink client's SET_POSITION_TARGET_LOCAL_NED send until
  the emulated autopilot has taken it (the SITL's share of DESIGN's ``setpoint_latency_ms_p99``).
- ``sitl_command_ack_ms_p50/p99``: COMMAND_LONG -> COMMAND_ACK round trip at the client.
- ``sitl_autopilot_steps_per_s``: vehicle-steps per second of autopilot update + dynamics (8 vehicles,
  no scene, no sockets), i.e. how far ``--speedup`` can go.
"""

from __future__ import annotations

import selectors
import socket
import threading
import time

import numpy as np
from pymavlink import mavutil

from companion.core.types import Pose
from sitl.autopilot import Autopilot
from sitl.autopilot.flavor import ARDUPILOT
from sitl.autopilot.link import VehicleLink
from sitl.config import SitlConfig
from sitl.sitl_runner import ClockConfig, SitlRunner
from sitl.world.open_world import OpenWorld

THREADS_USED = {"bench_sitl": 2}
M = mavutil.mavlink


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _autopilots(cfg: SitlConfig, world: OpenWorld, links: list) -> list[Autopilot]:
    return [
        Autopilot(
            i,
            ARDUPILOT,
            world.vehicle(i),
            links[i - 1],
            cfg.autopilot,
            cfg.vehicle,
            cfg.camera,
            (-10, -10),
            (10, 10),
        )
        for i in range(1, world.n_vehicles + 1)
    ]


def _latency(quick: bool) -> dict[str, float]:
    cfg = SitlConfig()
    world = OpenWorld(cfg.vehicle, [Pose(0, 0, 0)])
    sel = selectors.DefaultSelector()
    link = VehicleLink(1, sel, None)
    port = _free_port()
    link.add_tcp_server("127.0.0.1", port)
    (ap,) = _autopilots(cfg, world, [link])
    taken: list[float] = []
    original = ap.accept_setpoint

    def timed(target) -> None:  # noqa: ANN001 - wraps Autopilot.accept_setpoint
        taken.append(time.perf_counter())
        original(target)

    ap.accept_setpoint = timed  # type: ignore[method-assign]
    runner = SitlRunner(world, [ap], [link], sel, ClockConfig())
    th = threading.Thread(target=runner.run, daemon=True)
    th.start()
    conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250)
    conn.wait_heartbeat(timeout=10)
    conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
    n = 100 if quick else 500
    sp_ms, ack_ms = [], []
    for _ in range(n):
        k = len(taken)
        t0 = time.perf_counter()
        conn.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 0b1101_1100_0111, 0, 0, 0, 0.1, 0, 0, 0, 0, 0, 0, 0
        )
        while len(taken) == k and time.perf_counter() - t0 < 1.0:
            time.sleep(0.0002)
        if len(taken) > k:
            sp_ms.append((taken[k] - t0) * 1e3)
        t0 = time.perf_counter()
        conn.mav.command_long_send(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0
        )
        ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
        if ack is not None and ack.command == M.MAV_CMD_REQUEST_MESSAGE:
            ack_ms.append((time.perf_counter() - t0) * 1e3)
    conn.close()
    runner.stop()
    th.join(timeout=5)
    link.close()
    return {
        "sitl_setpoint_rx_ms_p50": float(np.percentile(sp_ms, 50)),
        "sitl_setpoint_rx_ms_p99": float(np.percentile(sp_ms, 99)),
        "sitl_command_ack_ms_p50": float(np.percentile(ack_ms, 50)),
        "sitl_command_ack_ms_p99": float(np.percentile(ack_ms, 99)),
    }


class _NullOut:
    def __init__(self, sysid: int) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=1)

    def send(self, msg) -> None:  # noqa: ANN001 - Outbox protocol
        msg.pack(self.mav)


def _throughput(quick: bool) -> dict[str, float]:
    cfg = SitlConfig()
    n_veh = 8
    world = OpenWorld(cfg.vehicle, [Pose(0.8 * k, 0, 0) for k in range(n_veh)])
    aps = _autopilots(cfg, world, [_NullOut(i) for i in range(1, n_veh + 1)])
    steps = 200 if quick else 2000
    dt = cfg.vehicle.physics_dt_s
    t0 = time.perf_counter()
    for _ in range(steps):
        for ap in aps:
            ap.update(dt)
        world.step(dt)
    el = time.perf_counter() - t0
    return {"sitl_autopilot_steps_per_s": steps * n_veh / el}


def run(quick: bool) -> dict[str, float]:
    """All SITL metrics."""
    return {**_latency(quick), **_throughput(quick)}


if __name__ == "__main__":
    print(run(quick=True))
