"""Two vehicles in one ``goalswarm sitl``: distinct system ids and ports, each controlled on its own, GCS output."""

from __future__ import annotations

import socket
import time

import pytest
from mav_helpers import M, command, connect, fly_once, local_position
from pymavlink import mavutil
from sitl_proc import sitl_process

from tests.conftest import free_port


def _two_free_tcp_ports() -> tuple[int, int]:
    for _ in range(50):
        a = free_port()
        try:
            with socket.socket() as s:
                s.bind(("127.0.0.1", a + 1))
        except OSError:
            continue
        return a, a + 1
    raise RuntimeError("no two adjacent free ports")


@pytest.mark.slow
def test_two_vehicles_independent() -> None:
    """Vehicle 2 flies and lands while vehicle 1 stays on the ground; the GCS port hears both system ids."""
    p1, _ = _two_free_tcp_ports()
    gcs_port = free_port(socket.SOCK_DGRAM)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=254)
    with sitl_process(
        "--vehicles",
        "2",
        "--base-port",
        str(p1),
        "--port-stride",
        "1",
        "--gcs-port",
        str(gcs_port),
        "--speedup",
        "2",
    ):
        c1, c2 = connect("ardupilot", p1), connect("ardupilot", p1 + 1)
        assert c1.target_system == 1 and c2.target_system == 2
        start1 = local_position(c1)
        moved, peak = fly_once(c2, 2, "ardupilot", 0.5)
        assert moved > 0.8 and peak > 1.1
        end1 = local_position(c1)
        assert abs(end1.x - start1.x) < 0.01 and abs(end1.z - start1.z) < 0.01
        assert not c1.messages["HEARTBEAT"].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        # vehicle 1 still takes its own commands: a refused takeoff (not armed, not GUIDED)
        assert command(c1, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0) == M.MAV_RESULT_FAILED
        # the reason comes as STATUSTEXT just before the ACK (pymavlink keeps the last one of each type)
        assert "not armed" in c1.messages["STATUSTEXT"].text
        seen: set[int] = set()
        deadline = time.monotonic() + 5
        while len(seen) < 2 and time.monotonic() < deadline:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                seen.add(m.get_srcSystem())
        assert seen == {1, 2}
        c1.close()
        c2.close()
    gcs.close()
