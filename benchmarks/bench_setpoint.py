"""Setpoint latency: from the companion handing a new command to the link until the autopilot side
has parsed the SET_POSITION_TARGET_LOCAL_NED carrying it, over UDP loopback.

A pymavlink socket plays the autopilot (it sends heartbeats so the link connects and keeps the link
alive); :meth:`AutopilotLink.set_velocity` is called with a unique vx each time, and the clock stops
when the receiving socket has parsed the message with that vx. The 10 Hz stream keeps running in
the background, so a stream repeat never counts as the answer. Metric: ``setpoint_latency_ms_p99``
(target <= 2 ms) and ``setpoint_latency_ms_p50``.
"""

from __future__ import annotations

import socket
import threading
import time

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from companion.core.types import VelocityCommand
from companion.link.mavlink import AutopilotLink, StreamPolicy
from companion.mission_config import LinkConfig

THREADS_USED = {"setpoint_latency_ms_p99": 3}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _heartbeat(ap: mavutil.mavfile) -> None:
    ap.mav.heartbeat_send(
        mavlink2.MAV_TYPE_QUADROTOR,
        mavlink2.MAV_AUTOPILOT_PX4,
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        6 << 16,
        mavlink2.MAV_STATE_ACTIVE,
    )


def run(quick: bool) -> dict[str, float]:
    """Measure ``n`` command-to-parse latencies; returns p50 and p99 in milliseconds."""
    n = 200 if quick else 2000
    port = _free_udp_port()
    link = AutopilotLink(f"udpin:127.0.0.1:{port}", LinkConfig(connect_timeout_s=5.0), 10.0, 1)
    ap = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1, dialect="ardupilotmega"
    )
    lat_ms: list[float] = []
    try:
        _heartbeat(ap)
        done = threading.Event()

        def beat() -> None:
            while not done.wait(0.2):
                _heartbeat(ap)

        t = threading.Thread(target=beat, daemon=True)
        t.start()
        link.connect()
        link.set_stream(StreamPolicy.ALWAYS)
        for i in range(n):
            vx = 0.001 * (i + 1)
            t0 = time.perf_counter()
            link.set_velocity(VelocityCommand(vy_m_s=vx))
            while True:
                msg = ap.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True, timeout=1.0)
                if msg is None:
                    raise RuntimeError("setpoint not received within 1 s")
                if abs(msg.vx - vx) < 1e-6:
                    break
            lat_ms.append((time.perf_counter() - t0) * 1000.0)
            time.sleep(0.001)
        done.set()
        t.join(timeout=1.0)
    finally:
        link.close()
        ap.close()
    arr = np.asarray(lat_ms)
    return {
        "setpoint_latency_ms_p50": float(np.percentile(arr, 50)),
        "setpoint_latency_ms_p99": float(np.percentile(arr, 99)),
    }


if __name__ == "__main__":
    print(run(quick=True))
