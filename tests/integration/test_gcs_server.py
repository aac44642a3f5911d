"""``goalswarm gcs`` as a process: a drone on the real ZMQ bus, a WebSocket client, REST commands, telemetry."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import zmq
from pymavlink import mavutil
from websockets.sync.client import connect

from companion.config import CompanionConfig
from companion.core.grid import GridGeometry
from companion.link.codec import GcsCommand, Heartbeat, LabelTable, MapDeltaEncoder, geometry_checksum
from companion.link.swarm import SwarmBus
from gcs.tiles import unpack_tiles
from tests.conftest import free_port
from tests.integration.gcs_procs import free_base_port, get_json, post_json, start_gcs


def _udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_gcs_process_fuses_drone_traffic_serves_tiles_and_commands() -> None:
    """Drone 1's heartbeats/map reach the page (state + PNG tiles over /ws), garbage is counted,
    telemetry shows armed/mode, and a confirmed command arrives on the drone's bus; no confirm, no send."""
    base = free_base_port(2)
    cmd_ep = f"tcp://127.0.0.1:{free_port()}"
    tel_port = _udp_port()
    gcs, url = start_gcs(base, cmd_ep, "--origin", "0", "0", "--telemetry", f"udpin:127.0.0.1:{tel_port}")
    ccfg = CompanionConfig()
    w = ccfg.map.width_cells
    geom = GridGeometry(w, ccfg.map.cell_m, 0.0, 0.0)
    crc = geometry_checksum(geom, ccfg.map.n_channels)
    bus = SwarmBus(
        1,
        f"tcp://127.0.0.1:{base + 1}",
        {},
        cfg=ccfg.swarm,
        geom_crc=crc,
        clock=time.monotonic,
        gcs_endpoint=cmd_ep,
    )
    ctx = zmq.Context.instance()
    junk = ctx.socket(zmq.PUB)
    junk.linger = 0
    junk.bind(f"tcp://127.0.0.1:{base + 2}")  # "drone 2" sends garbage
    mav = mavutil.mavlink_connection(f"udpout:127.0.0.1:{tel_port}", source_system=1, source_component=1)
    try:
        data = np.zeros((ccfg.map.n_channels, w, w), np.uint8)
        data[1, 200:260, 200:260] = 255
        data[0, 200:260, 200] = 255
        enc = MapDeltaEncoder(ccfg.map.n_channels, w, 0.5, 0.5)
        delta = enc.encode_delta(data, np.full((w, w), 0.5, np.float32), np.full((w, w), 0.5, np.float32))
        got_cmds: list[GcsCommand] = []
        t_end = time.monotonic() + 20
        state = {}
        while time.monotonic() < t_end:
            bus.send(Heartbeat(x_m=1.25, y_m=-0.5, z_m=2.0, yaw_rad=0.5, phase="room", mode="explore"))
            bus.send(LabelTable(labels={"chair": 0}))
            bus.send(delta)
            junk.send(b"not a swarm frame")
            mav.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_QUADROTOR,
                mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED | 1,
                4,
                4,
            )
            got_cmds += [m for m in bus.receive() if isinstance(m, GcsCommand)]
            state = get_json(url + "/api/state")
            d1 = state["drones"][0]
            if (
                d1["pose"]
                and d1["armed"]
                and state["explored_m2"] > 0
                and get_json(url + "/api/stats")["bus"].get("malformed")
            ):
                break
            time.sleep(0.3)
        d1 = state["drones"][0]
        assert d1["pose"]["x_m"] == 1.25 and d1["phase"] == "room" and d1["agent_mode"] == "explore"
        assert d1["armed"] is True and d1["mode"] == "GUIDED"
        assert state["explored_m2"] == pytest.approx(60 * 60 * 0.05**2)
        assert state["mission"]["prompt"] == "chair"
        stats = get_json(url + "/api/stats")
        assert stats["bus"]["malformed"] >= 1

        with connect(url.replace("http", "ws") + "/ws", open_timeout=10) as ws:
            hello = json.loads(ws.recv(timeout=10))
            assert hello["type"] == "hello" and hello["width_px"] == w
            ws.send("{not json")  # a bad client message is counted, the feed goes on
            tiles, n_state = [], 0
            while n_state < 3:
                m = ws.recv(timeout=10)
                if isinstance(m, bytes):
                    tiles += unpack_tiles(m)[3]
                else:
                    n_state += json.loads(m)["type"] == "state"
            assert {(r, c) for r, c, _ in tiles} == {(r, c) for r in range(6, 9) for c in range(6, 9)}

        assert get_json(url + "/api/stats")["gcs"]["bad_client_messages"] == 1
        code, bad = post_json(url + "/api/command", {"command": "launch_missiles"})
        assert code == 400 and "unknown command" in bad["detail"]
        code, req = post_json(url + "/api/command", {"command": "set_prompt", "prompt": "red chair"})
        assert code == 200 and req["token"]
        time.sleep(0.5)
        assert not [m for m in bus.receive() if isinstance(m, GcsCommand)] and not got_cmds
        code, done = post_json(url + "/api/command/confirm", {"token": req["token"]})
        assert code == 200 and done["sent"] == [{"command": "set_prompt", "prompt": "red chair"}]
        t_end = time.monotonic() + 5
        while time.monotonic() < t_end and not got_cmds:
            got_cmds += [m for m in bus.receive() if isinstance(m, GcsCommand)]
            time.sleep(0.05)
        assert [(m.command, m.prompt) for m in got_cmds] == [("set_prompt", "red chair")]
        code, again = post_json(url + "/api/command/confirm", {"token": req["token"]})
        assert code == 400
        assert gcs.p.poll() is None
    finally:
        mav.close()
        junk.close(0)
        bus.close()
        gcs.stop()
    assert not any("Traceback" in line for line in gcs.lines), "\n".join(gcs.lines[-20:])
